"""UR's robot status enums, as RTDE outputs and the Dashboard Server report them.

``robot_mode``, ``safety_mode`` (and ``safety_status``, 5.4+) and
``runtime_state`` are INT32 outputs of every UR controller (docs/protocol.md,
"Outputs"). Their values follow URCL's ``datatypes.h`` (``RobotMode``,
``SafetyMode``, ``SafetyStatus``) and ur_rtde's ``RuntimeState``; the emulator
reports them and the controller supervises them every cycle
(:mod:`controller.supervision`).
"""

from __future__ import annotations

import enum
from typing import Final

__all__ = [
    "SAFETY_STATUS_LAST",
    "RobotMode",
    "RuntimeState",
    "SafetyMode",
    "enum_name",
]


class RobotMode(enum.IntEnum):
    """``robot_mode``: the arm's power and brake state."""

    NO_CONTROLLER = -1
    DISCONNECTED = 0
    CONFIRM_SAFETY = 1
    BOOTING = 2
    POWER_OFF = 3
    POWER_ON = 4
    """Powered, brakes still engaged (on the way to IDLE)."""
    IDLE = 5
    """Powered, brakes engaged: ``brake release`` makes it RUNNING."""
    BACKDRIVE = 6
    RUNNING = 7
    """Powered, brakes released: the only mode in which a program moves the arm."""
    UPDATING_FIRMWARE = 8


class SafetyMode(enum.IntEnum):
    """``safety_mode`` (``safety_status`` uses the values up to 13)."""

    NORMAL = 1
    REDUCED = 2
    PROTECTIVE_STOP = 3
    RECOVERY = 4
    SAFEGUARD_STOP = 5
    SYSTEM_EMERGENCY_STOP = 6
    ROBOT_EMERGENCY_STOP = 7
    VIOLATION = 8
    FAULT = 9
    VALIDATE_JOINT_ID = 10
    UNDEFINED_SAFETY_MODE = 11
    AUTOMATIC_MODE_SAFEGUARD_STOP = 12
    SYSTEM_THREE_POSITION_ENABLING_STOP = 13
    TP_THREE_POSITION_ENABLING_STOP = 14
    IMMI_EMERGENCY_STOP = 15
    IMMI_SAFEGUARD_STOP = 16
    PROFISAFE_WAITING_FOR_PARAMETERS = 17
    PROFISAFE_AUTOMATIC_MODE_SAFEGUARD_STOP = 18
    PROFISAFE_SAFEGUARD_STOP = 19
    PROFISAFE_EMERGENCY_STOP = 20
    SAFETY_API_SAFEGUARD_STOP = 22  # 21 is unused


SAFETY_STATUS_LAST: Final = SafetyMode.SYSTEM_THREE_POSITION_ENABLING_STOP
"""``safety_status`` takes the :class:`SafetyMode` values 1 to this one."""


class RuntimeState(enum.IntEnum):
    """``runtime_state``: the program's state."""

    STOPPING = 0
    STOPPED = 1
    PLAYING = 2
    PAUSING = 3
    PAUSED = 4
    RESUMING = 5


def enum_name(kind: type[enum.IntEnum], value: int) -> str:
    """``kind``'s name for ``value``, or ``"<value> (unknown)"``: for log lines."""
    try:
        return kind(value).name
    except ValueError:
        return f"{value} (unknown)"
