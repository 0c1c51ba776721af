"""The swerve velocity command channel: a register protocol on RTDE's upper range.

UR reserves the integer and double registers 24..47 for external RTDE clients
(docs/protocol.md, "Register ranges"), so the channel lives
there and leaves 0..23 to fieldbus adapters and to ur_rtde's own script.

Theory of operation
-------------------
The robot side (the URScript program ``swerve_control.script`` on a real arm,
or the emulator's native emulation of it) runs once per control cycle:

1. It increments ``state_seq`` and writes it to ``output_int_register_24``, so
   every RTDE data package names the cycle it was sampled in.
2. It reads the input registers. A command is *fresh* when ``cmd_seq``
   differs from the last one applied. A fresh command in mode ``SPEEDJ`` is
   applied with ``speedj(qd, accel)``; mode ``STOP`` decelerates with
   ``stopj(accel)``.
3. The command echoes ``cmd_state_seq``, the ``state_seq`` of the state it was
   computed from. The robot measures the control latency from sending state
   k to receiving the command computed from it, and counts the command as
   *late* when it was not in place for cycle k+1.
4. Without a fresh command for ``watchdog_cycles`` cycles the program
   decelerates to rest within the acceleration limit, reports
   ``ProgramStatus.WATCHDOG_STOPPED``, and resumes on the next fresh command.
5. A non-finite command, or one beyond the joint speed or acceleration
   limits, is rejected: the arm decelerates to rest and
   ``rejected_commands`` counts it.

Everything here is data: the emulator and the controller both read it, and the
URScript program spells the same numbers.

Joint counts other than six (the extension)
-------------------------------------------
RTDE's joint fields (``actual_q``, ``actual_qd``, ``target_q`` ...) are
``VECTOR6D``: six doubles, whatever the arm. Every UR arm has six joints, and
for ``dof == 6`` the channel is exactly the map above: :func:`command_inputs`
and :func:`state_outputs` return :data:`COMMAND_INPUTS` and
:data:`STATE_OUTPUTS` unchanged, so a UR client, a UR arm and the URScript
program see nothing new (a test holds the UR5e recipes byte for byte). For a
non-UR model with ``dof = n`` joints served over RTDE (the emulator's
``--robot iiwa7``; on real hardware, whatever bridge speaks RTDE for it):

* **State.** The standard ``VECTOR6D`` fields carry joints 0-5 (zero-padded
  when ``n < 6``). Joint ``j >= 6`` travels in output double registers at a
  fixed address: ``actual_q[j]`` in ``output_double_register_{30 + j}``
  (36-41) and ``actual_qd[j]`` in ``output_double_register_{36 + j}`` (42-47),
  written by the robot side every cycle whatever program runs (they are joint
  state, not program output). :func:`joint_position_registers` and
  :func:`joint_velocity_registers` name them; :func:`state_outputs` appends
  them to the channel outputs. ``target_*`` and the other per-joint fields
  keep joints 0-5 only.
* **Command.** The velocity target of joint ``j >= 6`` travels in
  ``input_double_register_{25 + j}`` (31-36), after the acceleration
  register 30, which keeps its address. The input recipe lists the ``n``
  velocity registers in joint order and the acceleration last
  (:func:`command_inputs`), so a data package is always
  ``(cmd_seq, cmd_state_seq, mode, qd[0..n-1], accel)`` for any ``n``.
* **Limits.** Twelve joints at most (:data:`MAX_DOF`): the state extension
  fills output double registers 36-47, the top of the range UR leaves to
  external clients; registers 26-35 stay free for the channel itself.

Why registers rather than, say, a second ``VECTOR6D`` field: RTDE has no
variable-length vectors, every ``VECTOR6D`` output already means something to
UR clients, and registers 24-47 are the range UR reserves for external
clients, so the extension adds no variable a UR controller lacks. A UR
client that never asks for these registers is not affected; one that reads
them from a UR arm reads zeros. The URScript program
(``protocol/rtde/urscript/swerve_control.script``) is the UR (six-joint)
realisation and reads none of the extension registers.
"""

from __future__ import annotations

import enum
from typing import Final

__all__ = [
    "ACCEL_REGISTER",
    "APPLIED_CMD_SEQ_REGISTER",
    "CLEARANCE_REGISTER",
    "CMD_MODE_REGISTER",
    "CMD_SEQ_REGISTER",
    "CMD_STATE_SEQ_REGISTER",
    "COMMAND_INPUTS",
    "DEFAULT_STOP_DECELERATION",
    "DEFAULT_WATCHDOG_CYCLES",
    "LATENCY_REGISTER",
    "LATE_COMMANDS_REGISTER",
    "MAX_DOF",
    "PROGRAM_NAME",
    "PROGRAM_STATUS_REGISTER",
    "QD_REGISTERS",
    "REJECTED_COMMANDS_REGISTER",
    "STATE_OUTPUTS",
    "STATE_SEQ_REGISTER",
    "VECTOR6_JOINTS",
    "WATCHDOG_REST_SPEED",
    "WATCHDOG_TRIPS_REGISTER",
    "CommandMode",
    "ProgramStatus",
    "command_inputs",
    "joint_position_registers",
    "joint_vector",
    "joint_velocity_registers",
    "qd_registers",
    "split_joint_vector",
    "state_outputs",
]

PROGRAM_NAME: Final = "swerve_control"
"""The ``def`` name of the URScript program; the emulator recognises it by this."""

DEFAULT_WATCHDOG_CYCLES: Final = 5
"""Cycles without a fresh command before the robot decelerates (10 ms at 500 Hz)."""

DEFAULT_STOP_DECELERATION: Final = 10.0
"""Deceleration of the leading axis on a watchdog trip or a refused command
[rad/s^2]: from the joint speed limit (pi rad/s) to rest in 0.31 s."""

WATCHDOG_REST_SPEED: Final = 1e-3
"""When the command in force is STOP and every joint is slower than this
[rad/s], a controller that goes quiet is not a watchdog trip: it stopped the
arm and left (its normal exit); the program waits instead."""

# ------------------------------------------------------------------ inputs
CMD_SEQ_REGISTER: Final = "input_int_register_24"
"""Command counter, incremented by the controller for every command (wraps at 2**31)."""
CMD_STATE_SEQ_REGISTER: Final = "input_int_register_25"
"""The ``state_seq`` of the robot state the command was computed from."""
CMD_MODE_REGISTER: Final = "input_int_register_26"
"""A :class:`CommandMode`."""
QD_REGISTERS: Final = tuple(f"input_double_register_{i}" for i in range(24, 30))
"""Joint velocity target, base to wrist 3 [rad/s]."""
ACCEL_REGISTER: Final = "input_double_register_30"
"""Acceleration of the leading axis for speedj / deceleration for stop [rad/s^2]."""

COMMAND_INPUTS: Final = (
    CMD_SEQ_REGISTER,
    CMD_STATE_SEQ_REGISTER,
    CMD_MODE_REGISTER,
    *QD_REGISTERS,
    ACCEL_REGISTER,
)
"""The one input recipe a controller sets up, in this order."""

# ----------------------------------------------------------------- outputs
STATE_SEQ_REGISTER: Final = "output_int_register_24"
"""Control-cycle counter written by the program each cycle (wraps at 2**31)."""
PROGRAM_STATUS_REGISTER: Final = "output_int_register_25"
"""A :class:`ProgramStatus`."""
APPLIED_CMD_SEQ_REGISTER: Final = "output_int_register_26"
"""``cmd_seq`` of the command in force this cycle."""
LATE_COMMANDS_REGISTER: Final = "output_int_register_27"
"""Commands that were not in place for the cycle after their state (count)."""
WATCHDOG_TRIPS_REGISTER: Final = "output_int_register_28"
"""Times the command watchdog stopped the arm (count)."""
REJECTED_COMMANDS_REGISTER: Final = "output_int_register_29"
"""Commands refused as non-finite or beyond the limits (count)."""
LATENCY_REGISTER: Final = "output_double_register_24"
"""Robot-side control latency of the last fresh command [s]: from sending state
``cmd_state_seq`` to receiving the command (cycle resolution on a real arm)."""

CLEARANCE_REGISTER: Final = "output_double_register_25"
"""Emulator only: ground-truth minimum clearance between the arm's capsules and
the obstacles [m] this cycle (+inf encoded as 1e9 when there are none). A real
arm running the script leaves it at 0, so read it only from an emulator."""

STATE_OUTPUTS: Final = (
    STATE_SEQ_REGISTER,
    PROGRAM_STATUS_REGISTER,
    APPLIED_CMD_SEQ_REGISTER,
    LATE_COMMANDS_REGISTER,
    WATCHDOG_TRIPS_REGISTER,
    REJECTED_COMMANDS_REGISTER,
    LATENCY_REGISTER,
)
"""The channel's outputs; a controller adds them to its output recipe."""


# --------------------------------------------- joint counts other than six
VECTOR6_JOINTS: Final = 6
"""Joints a ``VECTOR6D`` field carries: every UR arm's joint count."""

MAX_DOF: Final = 12
"""Most joints the channel carries (output double registers 36-47 hold
``actual_q`` and ``actual_qd`` of joints 6-11)."""

_EXTRA_Q_BASE: Final = 30
"""``actual_q[j]``, ``j >= 6``, is ``output_double_register_{30 + j}``."""
_EXTRA_QD_BASE: Final = 36
"""``actual_qd[j]``, ``j >= 6``, is ``output_double_register_{36 + j}``."""
_EXTRA_QD_CMD_BASE: Final = 25
"""The velocity target of joint ``j >= 6`` is ``input_double_register_{25 + j}``."""


def _check_dof(dof: int) -> int:
    """``dof`` as an int in ``1..MAX_DOF``.

    Raises:
        ValueError: If ``dof`` is not an int in ``1..MAX_DOF``.
    """
    if isinstance(dof, bool) or not isinstance(dof, int) or not 1 <= dof <= MAX_DOF:
        msg = f"the command channel carries 1 to {MAX_DOF} joints, got dof = {dof!r}"
        raise ValueError(msg)
    return dof


def qd_registers(dof: int) -> tuple[str, ...]:
    """The input registers of the joint velocity target, in joint order.

    Args:
        dof: Number of joints, ``1..MAX_DOF``.

    Returns:
        ``input_double_register_24..`` for joints 0-5, then
        ``input_double_register_31..`` for joints 6 and up; exactly
        :data:`QD_REGISTERS` for ``dof == 6``.

    Raises:
        ValueError: If ``dof`` is outside ``1..MAX_DOF``.
    """
    n = _check_dof(dof)
    extra = tuple(
        f"input_double_register_{_EXTRA_QD_CMD_BASE + j}"
        for j in range(VECTOR6_JOINTS, n)
    )
    return QD_REGISTERS[: min(n, VECTOR6_JOINTS)] + extra


def command_inputs(dof: int) -> tuple[str, ...]:
    """The input recipe of an arm with ``dof`` joints, in this order.

    ``(cmd_seq, cmd_state_seq, mode, qd[0..dof-1], accel)``: a data package on
    it is the same tuple for any joint count.

    Args:
        dof: Number of joints, ``1..MAX_DOF``.

    Returns:
        The register names; exactly :data:`COMMAND_INPUTS` for ``dof == 6``.

    Raises:
        ValueError: If ``dof`` is outside ``1..MAX_DOF``.
    """
    return (
        CMD_SEQ_REGISTER,
        CMD_STATE_SEQ_REGISTER,
        CMD_MODE_REGISTER,
        *qd_registers(dof),
        ACCEL_REGISTER,
    )


def joint_position_registers(dof: int) -> tuple[str, ...]:
    """Output registers carrying ``actual_q`` of joints 6 and up.

    Args:
        dof: Number of joints, ``1..MAX_DOF``.

    Returns:
        ``output_double_register_{30 + j}`` for ``j = 6..dof-1`` (empty for
        ``dof <= 6``).

    Raises:
        ValueError: If ``dof`` is outside ``1..MAX_DOF``.
    """
    n = _check_dof(dof)
    return tuple(
        f"output_double_register_{_EXTRA_Q_BASE + j}" for j in range(VECTOR6_JOINTS, n)
    )


def joint_velocity_registers(dof: int) -> tuple[str, ...]:
    """Output registers carrying ``actual_qd`` of joints 6 and up.

    Args:
        dof: Number of joints, ``1..MAX_DOF``.

    Returns:
        ``output_double_register_{36 + j}`` for ``j = 6..dof-1`` (empty for
        ``dof <= 6``).

    Raises:
        ValueError: If ``dof`` is outside ``1..MAX_DOF``.
    """
    n = _check_dof(dof)
    return tuple(
        f"output_double_register_{_EXTRA_QD_BASE + j}" for j in range(VECTOR6_JOINTS, n)
    )


def state_outputs(dof: int) -> tuple[str, ...]:
    """The channel's outputs for an arm with ``dof`` joints.

    Args:
        dof: Number of joints, ``1..MAX_DOF``.

    Returns:
        :data:`STATE_OUTPUTS`, then the ``actual_q`` and ``actual_qd``
        registers of joints 6 and up; exactly :data:`STATE_OUTPUTS` for
        ``dof <= 6``.

    Raises:
        ValueError: If ``dof`` is outside ``1..MAX_DOF``.
    """
    return STATE_OUTPUTS + joint_position_registers(dof) + joint_velocity_registers(dof)


def split_joint_vector(
    values: tuple[float, ...] | list[float],
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Split a joint vector into its ``VECTOR6D`` part and its extension.

    Args:
        values: One value per joint, ``1..MAX_DOF`` of them.

    Returns:
        ``(vector6, extra)``: joints 0-5 (zero-padded to six entries) for the
        standard field, and joints 6 and up for the extension registers.

    Raises:
        ValueError: If there are no values or more than :data:`MAX_DOF`.
    """
    items = tuple(float(v) for v in values)
    _check_dof(len(items))
    head = items[:VECTOR6_JOINTS]
    padding = (0.0,) * (VECTOR6_JOINTS - len(head))
    return head + padding, items[VECTOR6_JOINTS:]


def joint_vector(
    vector6: tuple[float, ...] | list[float],
    extra: tuple[float, ...] | list[float],
    dof: int,
) -> tuple[float, ...]:
    """Assemble a joint vector of ``dof`` entries from a package's values.

    The inverse of :func:`split_joint_vector`.

    Args:
        vector6: A ``VECTOR6D`` field's six values (joints 0-5).
        extra: The extension registers' values (joints 6 and up), in joint
            order, ``max(dof - 6, 0)`` of them.
        dof: Number of joints, ``1..MAX_DOF``.

    Returns:
        ``dof`` floats, base joint first.

    Raises:
        ValueError: If ``dof`` is out of range, ``vector6`` does not have six
            entries or ``extra`` has the wrong length.
    """
    n = _check_dof(dof)
    if len(vector6) != VECTOR6_JOINTS:
        msg = f"a VECTOR6D has {VECTOR6_JOINTS} entries, got {len(vector6)}"
        raise ValueError(msg)
    expected = max(n - VECTOR6_JOINTS, 0)
    if len(extra) != expected:
        msg = f"{n} joints need {expected} extension values, got {len(extra)}"
        raise ValueError(msg)
    return tuple(float(v) for v in vector6[: min(n, VECTOR6_JOINTS)]) + tuple(
        float(v) for v in extra
    )


class CommandMode(enum.IntEnum):
    """What the controller asks for in ``CMD_MODE_REGISTER``."""

    STOP = 0
    """Decelerate to rest at the given acceleration (``stopj``)."""
    SPEEDJ = 1
    """Track the joint velocity target (``speedj``)."""


class ProgramStatus(enum.IntEnum):
    """What the robot reports in ``PROGRAM_STATUS_REGISTER``."""

    NOT_RUNNING = 0
    """The program is not running (never started, stopped, or replaced)."""
    WAITING = 1
    """Running, no command received yet; the arm is at rest."""
    ACTIVE = 2
    """Running and applying fresh commands."""
    WATCHDOG_STOPPED = 3
    """No fresh command within the watchdog time: decelerating or at rest."""
    REJECTED = 4
    """The last command was refused (non-finite or over a limit): decelerating."""
