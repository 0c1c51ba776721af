"""What the robot reports about itself, judged every cycle: may the loop command it?

A real UR stops on its own, whatever the controller sends: a protective stop
(a collision or a limit the arm's safety system detected), a safeguard stop (a
light curtain, a door), an emergency stop, a power loss, or the program stopped
or paused from the teach pendant. Each shows in the state package the
controller reads every cycle (docs/protocol.md, "Outputs"):

* ``safety_mode`` leaves NORMAL (REDUCED is not a stop: the arm's own safety
  limits are lower, and it keeps moving within them);
* ``robot_mode`` leaves RUNNING (powered, brakes released);
* ``runtime_state`` leaves PLAYING (program stopped or paused);
* the swerve program's status register reads NOT_RUNNING while a program plays,
  or its ``state_seq`` register stops advancing (:class:`Supervisor`): another
  program replaced ``swerve_control``. Output registers keep their last value
  when a program stops, so on a real arm the heartbeat is what shows it.

:func:`assess` turns one state into a :class:`RobotCondition` (None when the
arm is commandable) that names what happened in words, with the remedy a person
at the cell applies. The controller then stops commanding at once
(docs/real-robot.md, "When the robot stops"). Pure: no I/O, no clock.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final

from protocol.rtde import command_channel as cc
from protocol.rtde.robot_status import RobotMode, RuntimeState, SafetyMode, enum_name

__all__ = [
    "HEARTBEAT_STATES",
    "Halt",
    "RobotCondition",
    "Supervisor",
    "assess",
    "condition_of",
]


class Halt(enum.StrEnum):
    """Why the arm does not follow commands, most severe first."""

    EMERGENCY_STOP = "emergency stop"
    SAFETY_FAULT = "safety fault"
    RECOVERY = "recovery mode"
    PROTECTIVE_STOP = "protective stop"
    SAFEGUARD_STOP = "safeguard stop"
    ENABLING_STOP = "enabling-device stop"
    NOT_RUNNING = "arm not running"
    PROGRAM_STOPPED = "program stopped"
    PROGRAM_PAUSED = "program paused"
    PROGRAM_REPLACED = "program replaced"


_DASHBOARD: Final = "the dashboard server (port 29999)"

REMEDIES: Final[Mapping[Halt, str]] = {
    Halt.EMERGENCY_STOP: "release the emergency-stop button, then power the arm on and "
    "release the brakes (pendant, or `power on` and `brake release` on "
    f"{_DASHBOARD})",
    Halt.SAFETY_FAULT: "read the cause in the pendant's log, then restart the safety "
    f"system (pendant, or `restart safety` on {_DASHBOARD}) and power on",
    Halt.RECOVERY: "the arm is outside its safety limits: move it back inside them "
    "from the pendant (recovery mode)",
    Halt.PROTECTIVE_STOP: "remove the cause, then clear it on the pendant or with "
    f"`unlock protective stop` on {_DASHBOARD} (refused within 5 s of the stop)",
    Halt.SAFEGUARD_STOP: "a safeguard input is open (light curtain, door, scanner): "
    "clear it, and reset it if the cell's safety configuration asks for a reset",
    Halt.ENABLING_STOP: "the three-position enabling device was released: hold it "
    "in its middle position",
    Halt.NOT_RUNNING: "power the arm on and release the brakes (pendant, or "
    f"`power on` then `brake release` on {_DASHBOARD})",
    Halt.PROGRAM_STOPPED: "the program was stopped (pendant, or `stop` on "
    f"{_DASHBOARD}); start the controller again, which uploads it",
    Halt.PROGRAM_PAUSED: "the program was paused (pendant, or `pause` on "
    f"{_DASHBOARD}); `play` resumes it (the controller waits for that only "
    "with on_robot_stop = wait)",
    Halt.PROGRAM_REPLACED: f"another program replaced {cc.PROGRAM_NAME} (pendant, "
    "a second client on the script port): stop it, then start the controller again",
}
"""What the person at the cell does about each halt."""

_EMERGENCY: Final = frozenset(
    {
        SafetyMode.SYSTEM_EMERGENCY_STOP,
        SafetyMode.ROBOT_EMERGENCY_STOP,
        SafetyMode.IMMI_EMERGENCY_STOP,
        SafetyMode.PROFISAFE_EMERGENCY_STOP,
    }
)
_SAFEGUARD: Final = frozenset(
    {
        SafetyMode.SAFEGUARD_STOP,
        SafetyMode.AUTOMATIC_MODE_SAFEGUARD_STOP,
        SafetyMode.IMMI_SAFEGUARD_STOP,
        SafetyMode.PROFISAFE_AUTOMATIC_MODE_SAFEGUARD_STOP,
        SafetyMode.PROFISAFE_SAFEGUARD_STOP,
        SafetyMode.SAFETY_API_SAFEGUARD_STOP,
    }
)
_ENABLING: Final = frozenset(
    {
        SafetyMode.SYSTEM_THREE_POSITION_ENABLING_STOP,
        SafetyMode.TP_THREE_POSITION_ENABLING_STOP,
    }
)
_COMMANDABLE_SAFETY: Final = frozenset({SafetyMode.NORMAL, SafetyMode.REDUCED})
_PAUSED: Final = frozenset(
    {RuntimeState.PAUSING, RuntimeState.PAUSED, RuntimeState.RESUMING}
)


@dataclass(frozen=True, slots=True)
class RobotCondition:
    """A state in which the arm does not follow commands.

    Attributes:
        halt: What happened.
        robot_mode: ``robot_mode`` as reported.
        safety_mode: ``safety_mode`` as reported.
        runtime_state: ``runtime_state`` as reported.
    """

    halt: Halt
    robot_mode: int
    safety_mode: int
    runtime_state: int

    @property
    def remedy(self) -> str:
        """What to do about it, in words."""
        return REMEDIES[self.halt]

    @property
    def detail(self) -> str:
        """The reported modes by name."""
        return (
            f"safety mode {enum_name(SafetyMode, self.safety_mode)}, robot mode "
            f"{enum_name(RobotMode, self.robot_mode)}, program "
            f"{enum_name(RuntimeState, self.runtime_state)}"
        )

    def describe(self) -> str:
        """One log line: what, the modes, and the remedy."""
        return f"{self.halt} ({self.detail}): {self.remedy}"

    def as_dict(self) -> dict[str, object]:
        """JSON-ready, for ``summary.json``."""
        return {
            "halt": str(self.halt),
            "robot_mode": enum_name(RobotMode, self.robot_mode),
            "safety_mode": enum_name(SafetyMode, self.safety_mode),
            "runtime_state": enum_name(RuntimeState, self.runtime_state),
            "remedy": self.remedy,
        }


def _halt(
    robot_mode: int, safety_mode: int, runtime_state: int, program_status: int | None
) -> Halt | None:
    if safety_mode not in _COMMANDABLE_SAFETY:
        if safety_mode in _EMERGENCY:
            return Halt.EMERGENCY_STOP
        if safety_mode == SafetyMode.PROTECTIVE_STOP:
            return Halt.PROTECTIVE_STOP
        if safety_mode == SafetyMode.RECOVERY:
            return Halt.RECOVERY
        if safety_mode in _SAFEGUARD:
            return Halt.SAFEGUARD_STOP
        if safety_mode in _ENABLING:
            return Halt.ENABLING_STOP
        return Halt.SAFETY_FAULT  # violation, fault, and whatever else is not normal
    if robot_mode != RobotMode.RUNNING:
        return Halt.NOT_RUNNING
    if runtime_state in _PAUSED:
        return Halt.PROGRAM_PAUSED
    if runtime_state != RuntimeState.PLAYING:
        return Halt.PROGRAM_STOPPED
    if program_status == cc.ProgramStatus.NOT_RUNNING:
        return Halt.PROGRAM_REPLACED
    return None


def assess(
    robot_mode: int,
    safety_mode: int,
    runtime_state: int,
    program_status: int | None = None,
) -> RobotCondition | None:
    """Whether the arm follows commands; None if it does.

    Args:
        robot_mode: ``robot_mode`` (:class:`protocol.rtde.robot_status.RobotMode`).
        safety_mode: ``safety_mode`` (:class:`~protocol.rtde.robot_status.SafetyMode`).
        runtime_state: ``runtime_state``
            (:class:`~protocol.rtde.robot_status.RuntimeState`).
        program_status: The swerve program's status register
            (:class:`protocol.rtde.command_channel.ProgramStatus`), None if not
            read: NOT_RUNNING while a program plays means another program runs.

    Returns:
        The most severe reason the arm does not follow commands (safety first,
        then power and brakes, then the program), or None.
    """
    halt = _halt(robot_mode, safety_mode, runtime_state, program_status)
    if halt is None:
        return None
    return RobotCondition(halt, robot_mode, safety_mode, runtime_state)


def condition_of(values: Mapping[str, object]) -> RobotCondition | None:
    """:func:`assess` on a state package's values (by RTDE field name)."""
    status = values.get(cc.PROGRAM_STATUS_REGISTER)
    return assess(
        _int(values["robot_mode"]),
        _int(values["safety_mode"]),
        _int(values["runtime_state"]),
        None if status is None else _int(status),
    )


HEARTBEAT_STATES: Final = 10
"""State packages in a row with the same ``state_seq`` while a program plays
that mean ``swerve_control`` no longer runs (it writes a new one every cycle);
10 is 20 ms at 500 Hz."""


class Supervisor:
    """:func:`condition_of` for every state, plus the program's heartbeat.

    Args:
        frozen_after: Packages in a row with an unchanged ``state_seq``
            register (while nothing else is wrong) that make a
            :attr:`Halt.PROGRAM_REPLACED`.
    """

    def __init__(self, frozen_after: int = HEARTBEAT_STATES) -> None:
        if frozen_after < 1:
            raise ValueError(f"frozen_after must be >= 1, got {frozen_after}")
        self.frozen_after = frozen_after
        self._last_seq: object = None
        self._repeats = 0

    def check(self, values: Mapping[str, object]) -> RobotCondition | None:
        """The condition of the robot in this state package; None if commandable."""
        condition = condition_of(values)
        seq = values.get(cc.STATE_SEQ_REGISTER)
        if condition is not None or seq is None:
            self.reset()
            return condition
        if seq == self._last_seq:
            self._repeats += 1
        else:
            self._last_seq, self._repeats = seq, 0
        if self._repeats < self.frozen_after:
            return None
        return RobotCondition(
            Halt.PROGRAM_REPLACED,
            _int(values["robot_mode"]),
            _int(values["safety_mode"]),
            _int(values["runtime_state"]),
        )

    def reset(self) -> None:
        """Forget the heartbeat (after a halt, a reconnect, a re-upload)."""
        self._last_seq, self._repeats = None, 0


def _int(value: object) -> int:
    if not isinstance(value, int):
        raise TypeError(f"expected an INT32 field, got {value!r}")
    return value
