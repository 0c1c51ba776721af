"""Zenoh key expressions, in one place.

Every key sits under ``swerve/<cell>/``, so that several cells (or several test
runs) share a zenoh network without hearing each other. ``cell`` defaults to
``default``.
"""

from __future__ import annotations

from typing import Final

__all__ = [
    "DEFAULT_CELL",
    "SINGLE_ARM",
    "arm_capsules_key",
    "arm_debug_key",
    "arm_debug_selector",
    "arm_truth_key",
    "describe_key",
    "feed_liveliness_key",
    "scene_key",
]

DEFAULT_CELL: Final = "default"
_PREFIX: Final = "swerve"
SINGLE_ARM: Final = "arm"
"""The arm name of a controller outside a cell (in debug keys)."""


def _check(cell: str) -> str:
    if not cell or any(c in cell for c in "/*$?#"):
        raise ValueError(f"cell name must be a plain key chunk: {cell!r}")
    return cell


def scene_key(cell: str = DEFAULT_CELL) -> str:
    """Where the feed publishes :class:`protocol.wire.obstacles.Scene` messages."""
    return f"{_PREFIX}/{_check(cell)}/obstacles/scene"


def describe_key(cell: str = DEFAULT_CELL) -> str:
    """The feed's queryable: answers with the current scene and its scenario."""
    return f"{_PREFIX}/{_check(cell)}/obstacles/describe"


def feed_liveliness_key(cell: str = DEFAULT_CELL) -> str:
    """The feed's liveliness token: present while the feed runs."""
    return f"{_PREFIX}/{_check(cell)}/obstacles/alive"


def _check_arm(arm: str) -> str:
    if not arm or any(c in arm for c in "/*$?#"):
        raise ValueError(f"arm name must be a plain key chunk: {arm!r}")
    return arm


def arm_capsules_key(cell: str, arm: str) -> str:
    """Where an arm's controller publishes its link capsules (its belief).

    The payload is a :class:`protocol.wire.obstacles.Scene` whose obstacles are the
    arm's link capsules in the cell's **world** frame at the measured joint
    positions, ``source`` the arm's name (:mod:`protocol.world.cell`).
    """
    return f"{_PREFIX}/{_check(cell)}/arms/{_check_arm(arm)}/capsules"


def arm_truth_key(cell: str, arm: str) -> str:
    """Where an arm's emulator publishes its true link capsules (simulation only).

    Same payload as :func:`arm_capsules_key`, from the emulator's own
    kinematics; the other emulators of the cell take it as ground truth.
    """
    return f"{_PREFIX}/{_check(cell)}/arms/{_check_arm(arm)}/truth"


def arm_debug_key(cell: str, arm: str) -> str:
    """Where an arm's controller publishes its debug/status frames.

    The payload is a :class:`protocol.wire.debug.DebugFrame` at a low rate
    (at most :data:`protocol.wire.debug.MAX_RATE_HZ`); the live view subscribes
    to ``swerve/<cell>/arms/*/debug``. A controller outside a cell uses the arm
    name :data:`SINGLE_ARM`.
    """
    return f"{_PREFIX}/{_check(cell)}/arms/{_check_arm(arm)}/debug"


def arm_debug_selector(cell: str = DEFAULT_CELL) -> str:
    """Every arm's debug frames of ``cell`` (a key expression for subscribers)."""
    return f"{_PREFIX}/{_check(cell)}/arms/*/debug"
