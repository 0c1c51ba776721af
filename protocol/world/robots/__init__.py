"""Robot descriptions as pure data, shared by the emulator and the controller.

Use :func:`get_description` to look a robot up by name, or import a constant
such as :data:`UR5E` or :data:`IIWA7` directly. See
:mod:`protocol.world.robots.description` for the frame and DH conventions, and
``README.md`` beside this file for how a robot other than a six-joint UR arm
travels over RTDE.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Final

from protocol.world.robots.description import Capsule, Point3, RobotDescription
from protocol.world.robots.iiwa7 import IIWA7
from protocol.world.robots.tool import check_tool, with_tool
from protocol.world.robots.ur5e import UR5E

__all__ = [
    "DESCRIPTIONS",
    "IIWA7",
    "UR5E",
    "Capsule",
    "Point3",
    "RobotDescription",
    "check_tool",
    "get_description",
    "with_tool",
]

DESCRIPTIONS: Final[Mapping[str, RobotDescription]] = MappingProxyType(
    {UR5E.name: UR5E, IIWA7.name: IIWA7}
)
"""Every known description, keyed by its lower-case ``name``."""


def get_description(name: str) -> RobotDescription:
    """Return the description of a robot by name.

    Args:
        name: Robot name, case-insensitive, surrounding whitespace ignored
            (e.g. ``"ur5e"`` or ``"UR5e"``).

    Returns:
        The robot's description.

    Raises:
        KeyError: If no description has that name; the message lists the
            known names.
    """
    key = name.strip().lower()
    try:
        return DESCRIPTIONS[key]
    except KeyError:
        known = ", ".join(sorted(DESCRIPTIONS))
        msg = f"no robot description named {name!r}; known robots: {known}"
        raise KeyError(msg) from None
