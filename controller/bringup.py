"""Bring-up checks before the first motion command, each refused in words with the fix.

The controller runs them in this order (docs/real-robot.md, "Bring-up"):

1. **The dashboard answers** (:class:`controller.dashboard_client.DashboardClient`).
2. **What it is**: swerve's emulator answers ``emulator identify``
   (:mod:`protocol.rtde.emulator_dashboard`), a real arm does not. The
   configured ``robot_kind`` must agree, so that emulator settings (its
   ground-truth clearance register, its full speed limits) never reach a real
   arm by mistake: ``emulator`` against a real arm is refused; ``real``
   against the emulator is allowed (try a real arm's settings on it first)
   with a warning.
3. **Remote Control** on (e-Series refuses programs on port 30003 in Local
   mode); a controller that does not know the query (CB3) is let through.
4. **Powered, brakes released** (robot mode RUNNING); with ``power_on`` the
   controller sends ``power on`` and ``brake release`` and waits for each.
5. After the RTDE link is up (IN_USE and the program: :mod:`controller.rtde_link`):
   **the arm at the scenario's start pose** within a tolerance
   (:func:`start_pose_error`), or moved there slowly (``move_to_start``,
   :mod:`controller.app`).

Pure apart from the dashboard it is given: tests drive it with a fake.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Final, Protocol

from controller.errors import ControllerError
from protocol.rtde.emulator_dashboard import IDENTIFY_COMMAND, IDENTITY_REPLY

__all__ = [
    "ROBOT_KINDS",
    "BringupError",
    "Dashboard",
    "RobotIdentity",
    "check_remote_control",
    "ensure_running",
    "identify",
    "start_pose_error",
]

log = logging.getLogger(__name__)

ROBOT_KINDS: Final = ("emulator", "real")

_DASHBOARD: Final = "the dashboard server (port 29999)"
_MODE_WORDS: Final = {
    "NO_CONTROLLER": "not reachable from its own controller",
    "DISCONNECTED": "disconnected from its controller",
    "CONFIRM_SAFETY": "waiting for its safety configuration to be confirmed",
    "BOOTING": "booting",
    "POWER_OFF": "powered off",
    "POWER_ON": "powering on",
    "IDLE": "powered with its brakes on",
    "BACKDRIVE": "in backdrive",
    "UPDATING_FIRMWARE": "updating its firmware",
}
_POWERABLE: Final = frozenset({"POWER_OFF", "POWER_ON", "BOOTING", "IDLE"})
POWER_TIMEOUT_S: Final = 30.0
"""How long ``power on`` and ``brake release`` may take each [s] (a real arm
takes a few seconds; URCL waits as long)."""


class BringupError(ControllerError):
    """A bring-up check refused the start; the message says the fix."""


class Dashboard(Protocol):
    """What the checks need of a dashboard connection."""

    def query(self, command: str) -> str:
        """One command, its one-line reply."""
        ...


@dataclass(frozen=True, slots=True)
class RobotIdentity:
    """What answers on the dashboard.

    Attributes:
        emulator: swerve's emulator (it answers ``emulator identify``).
        model: ``get robot model`` (e.g. ``UR5e``).
        serial: ``get serial number``.
    """

    emulator: bool
    model: str
    serial: str

    def describe(self) -> str:
        """E.g. ``UR5e serial 20205500001 (swerve's emulator)``."""
        kind = "swerve's emulator" if self.emulator else "not swerve's emulator"
        return f"{self.model} serial {self.serial} ({kind})"


def identify(dashboard: Dashboard, robot_kind: str) -> RobotIdentity:
    """What the robot is, checked against the configured ``robot_kind``.

    Raises:
        BringupError: ``robot_kind`` is ``emulator`` but a real arm (or
            anything but swerve's emulator) answers.
    """
    if robot_kind not in ROBOT_KINDS:
        raise ValueError(f"robot_kind must be one of {ROBOT_KINDS}, got {robot_kind}")
    identity = RobotIdentity(
        emulator=dashboard.query(IDENTIFY_COMMAND) == IDENTITY_REPLY,
        model=dashboard.query("get robot model"),
        serial=dashboard.query("get serial number"),
    )
    if robot_kind == "emulator" and not identity.emulator:
        raise BringupError(
            f"robot_kind is emulator, but {identity.describe()} answers: for a real "
            "arm set robot_kind = real (--robot-kind real), which also applies the "
            "real-arm speed caps"
        )
    if robot_kind == "real" and identity.emulator:
        log.warning(
            "robot_kind is real, but %s answers: running with a real arm's "
            "settings against the emulator (its ground truth is not read)",
            identity.describe(),
        )
    return identity


def check_remote_control(dashboard: Dashboard) -> None:
    """Refuse a robot in Local control (it would ignore the uploaded program).

    Raises:
        BringupError: ``is in remote control`` answers ``false``.
    """
    reply = dashboard.query("is in remote control").strip().lower()
    if reply == "false":
        raise BringupError(
            "the robot is in Local control, so it ignores programs sent to its "
            "script port: switch the teach pendant to Remote Control (the icon at "
            "its top right; enable it first under Settings > System > Remote "
            "Control)"
        )
    if reply != "true":
        log.warning(
            "the dashboard does not say whether the robot is in Remote Control "
            "(%r); an older controller: make sure it is",
            reply,
        )


def _robot_mode(dashboard: Dashboard) -> str:
    reply = dashboard.query("robotmode")
    prefix = "Robotmode: "
    if not reply.startswith(prefix):
        raise BringupError(f"the dashboard answered robotmode with {reply!r}")
    return reply[len(prefix) :].strip()


def ensure_running(
    dashboard: Dashboard,
    *,
    power_on: bool,
    timeout_s: float = POWER_TIMEOUT_S,
    sleep: Callable[[float], None] = time.sleep,
    monotonic: Callable[[], float] = time.monotonic,
) -> list[str]:
    """The arm powered with its brakes released (robot mode RUNNING).

    Args:
        dashboard: The robot's dashboard.
        power_on: Send ``power on`` and ``brake release`` when needed;
            otherwise a robot that is not RUNNING is refused.
        timeout_s: Wait for each step this long [s].
        sleep: Between polls (injected by tests).
        monotonic: The clock of the timeout (injected by tests).

    Returns:
        The dashboard commands sent (empty when the arm was running already).

    Raises:
        BringupError: Not running and not asked to power on; a mode that no
            dashboard command fixes; or a step that did not finish in time.
    """
    mode = _robot_mode(dashboard)
    if mode == "RUNNING":
        return []
    words = _MODE_WORDS.get(mode, f"in robot mode {mode}")
    if mode not in _POWERABLE:
        raise BringupError(
            f"the arm is {words} (robot mode {mode}): resolve it on the teach pendant"
        )
    if not power_on:
        raise BringupError(
            f"the arm is {words} (robot mode {mode}): power it on and release the "
            f"brakes on the pendant or with `power on` then `brake release` on "
            f"{_DASHBOARD}, or start with --power-on to have the controller do it"
        )
    sent: list[str] = []

    def step(command: str, done: Sequence[str]) -> None:
        reply = dashboard.query(command)
        sent.append(command)
        log.info("dashboard %s: %s", command, reply)
        deadline = monotonic() + timeout_s
        while (now := _robot_mode(dashboard)) not in done:
            if monotonic() > deadline:
                raise BringupError(
                    f"`{command}` did not bring the arm to {' or '.join(done)} "
                    f"within {timeout_s:g} s (robot mode {now}; it said {reply!r}): "
                    "check the pendant (safety popups, an emergency stop)"
                )
            sleep(0.1)

    if mode != "IDLE":
        step("power on", ("IDLE", "RUNNING"))
    step("brake release", ("RUNNING",))
    return sent


def start_pose_error(q: Sequence[float], q0: Sequence[float]) -> tuple[float, int]:
    """The largest joint distance from the start pose [rad] and its joint index."""
    if len(q) != len(q0):
        raise ValueError(f"{len(q)} joints measured, the start pose has {len(q0)}")
    errors = [abs(a - b) for a, b in zip(q, q0, strict=True)]
    worst = max(range(len(errors)), key=errors.__getitem__)
    return errors[worst], worst
