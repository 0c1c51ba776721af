"""Native emulation of swerve's own URScript program, ``swerve_control.script``.

The register protocol is defined once in :mod:`protocol.rtde.command_channel` (read
its theory of operation); this class is what the emulator runs when a program
named ``swerve_control`` arrives on the script port, so that the controller
drives the emulator exactly as it drives a real arm running the script.

For an arm with other than six joints (a non-UR description such as the
iiwa7) the program reads the velocity target from the registers
:func:`protocol.rtde.command_channel.qd_registers` names for its joint count; the
URScript text is the six-joint realisation and has no such variant.

Beyond the script, which can only count cycles, the emulator timestamps every
input update, so the latency it reports is in nanoseconds of its own clock:
from sending the outputs of state ``k`` to decoding the command computed from
state ``k``.
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING, Final

import numpy as np

from protocol.rtde import command_channel as cc

if TYPE_CHECKING:
    from robot_emulator.robot import Robot

__all__ = ["SwerveProgram"]

log = logging.getLogger(__name__)

_SEQ_MASK: Final = 0x7FFFFFFF
_LIMIT_TOLERANCE: Final = 1e-9
"""Relative slack on the speed limit check, for values that round-trip through text."""


class SwerveProgram:
    """The swerve velocity-command program, emulated.

    Args:
        watchdog_cycles: Cycles without a fresh command before decelerating.
        stop_deceleration: Deceleration on watchdog trip or refused command
            [rad/s^2] (leading axis).
    """

    name = cc.PROGRAM_NAME

    def __init__(
        self,
        watchdog_cycles: int = cc.DEFAULT_WATCHDOG_CYCLES,
        stop_deceleration: float = cc.DEFAULT_STOP_DECELERATION,
    ) -> None:
        if watchdog_cycles < 1:
            raise ValueError(f"watchdog_cycles must be >= 1, got {watchdog_cycles}")
        self.watchdog_cycles = watchdog_cycles
        self.stop_deceleration = stop_deceleration
        self.status = cc.ProgramStatus.WAITING
        self._last_cmd_seq: int | None = None
        self._applied_cmd_seq = 0
        """``cmd_seq`` of the last accepted command (a refused one is not in force)."""
        self._cycles_since_fresh = 0
        self._armed = False
        self._start_ns: int | None = None

    def tick(self, robot: Robot, now_ns: int) -> None:
        """One cycle of the program's loop."""
        if self._start_ns is None:
            self._start_ns = now_ns
            # Commands written before the program started are not fresh.
            self._last_cmd_seq = self._int(robot, cc.CMD_SEQ_REGISTER)
        seq = robot.state_seq()
        cmd_seq = self._int(robot, cc.CMD_SEQ_REGISTER)
        written = robot.input_write_ns.get(cc.CMD_SEQ_REGISTER, 0)
        if cmd_seq != self._last_cmd_seq and written >= self._start_ns:
            self._fresh(robot, seq, cmd_seq, written)
        else:
            self._cycles_since_fresh += 1
            if self._armed and self._cycles_since_fresh > self.watchdog_cycles:
                self._armed = False
                if self._stopped_at_rest(robot):
                    # The controller stopped the arm and went quiet (its normal
                    # exit): nothing to stop, so not a trip.
                    self.status = cc.ProgramStatus.WAITING
                    log.info("controller quiet with the arm at rest: waiting")
                    self._write_outputs(robot, seq)
                    return
                robot.latency.watchdog_trips += 1
                self.status = cc.ProgramStatus.WATCHDOG_STOPPED
                robot.arm.stopj(self.stop_deceleration)
                log.warning(
                    "watchdog: no fresh command for %d cycles (%.1f ms); "
                    "decelerating to rest",
                    self._cycles_since_fresh,
                    self._cycles_since_fresh * robot.dt * 1e3,
                )
        self._write_outputs(robot, seq)

    def _fresh(self, robot: Robot, seq: int, cmd_seq: int, written_ns: int) -> None:
        lat = robot.latency
        if self._last_cmd_seq is not None:
            gap = (cmd_seq - self._last_cmd_seq) & _SEQ_MASK
            if 1 < gap < 1 << 30:
                lat.skipped_commands += gap - 1
        self._last_cmd_seq = cmd_seq
        self._cycles_since_fresh = 0
        lat.fresh_commands += 1
        state_seq = self._int(robot, cc.CMD_STATE_SEQ_REGISTER)
        age = (seq - state_seq) & _SEQ_MASK
        if age > 1:
            lat.late_commands += 1
        sent = robot.sent_time(state_seq)
        if sent is not None:
            latency = written_ns - sent
            lat.latency_ns.append(latency)
            robot.values[cc.LATENCY_REGISTER] = latency * 1e-9
        mode = self._int(robot, cc.CMD_MODE_REGISTER)
        qd = [
            self._float(robot, name) for name in cc.qd_registers(robot.description.dof)
        ]
        accel = self._float(robot, cc.ACCEL_REGISTER)
        problem = self._validate(robot, mode, qd, accel)
        if problem is not None:
            lat.rejected_commands += 1
            self.status = cc.ProgramStatus.REJECTED
            self._armed = False
            robot.arm.stopj(self.stop_deceleration)
            log.warning("command %d rejected: %s; decelerating", cmd_seq, problem)
            return
        self._armed = True
        self._applied_cmd_seq = cmd_seq
        self.status = cc.ProgramStatus.ACTIVE
        if mode == cc.CommandMode.SPEEDJ:
            robot.arm.speedj(qd, accel)
        else:
            robot.arm.stopj(accel)

    def _stopped_at_rest(self, robot: Robot) -> bool:
        """The command in force is STOP and every joint is at rest.

        Mirrors ``swerve_control.script`` (``norm`` there, max here: at rest
        both are below :data:`~protocol.rtde.command_channel.WATCHDOG_REST_SPEED`).
        """
        if self._int(robot, cc.CMD_MODE_REGISTER) != cc.CommandMode.STOP:
            return False
        return float(np.max(np.abs(robot.arm.qd))) < cc.WATCHDOG_REST_SPEED

    @staticmethod
    def _validate(robot: Robot, mode: int, qd: list[float], accel: float) -> str | None:
        if mode not in (cc.CommandMode.SPEEDJ, cc.CommandMode.STOP):
            return f"unknown mode {mode}"
        if not all(math.isfinite(x) for x in qd) or not math.isfinite(accel):
            return "non-finite value"
        limits = robot.description.qd_max
        for i, (x, limit) in enumerate(zip(qd, limits, strict=True)):
            if abs(x) > limit * (1 + _LIMIT_TOLERANCE):
                return f"joint {i} speed {x:.4f} rad/s beyond the limit {limit:.4f}"
        a_max = max(robot.description.qdd_max)
        if not 0.0 < accel <= a_max * (1 + _LIMIT_TOLERANCE):
            return f"acceleration {accel:.4f} rad/s^2 outside (0, {a_max:.4f}]"
        return None

    def _write_outputs(self, robot: Robot, seq: int) -> None:
        v = robot.values
        lat = robot.latency
        v[cc.STATE_SEQ_REGISTER] = seq
        v[cc.PROGRAM_STATUS_REGISTER] = int(self.status)
        v[cc.APPLIED_CMD_SEQ_REGISTER] = self._applied_cmd_seq & _SEQ_MASK
        v[cc.LATE_COMMANDS_REGISTER] = lat.late_commands & _SEQ_MASK
        v[cc.WATCHDOG_TRIPS_REGISTER] = lat.watchdog_trips & _SEQ_MASK
        v[cc.REJECTED_COMMANDS_REGISTER] = lat.rejected_commands & _SEQ_MASK

    @staticmethod
    def _int(robot: Robot, name: str) -> int:
        value = robot.input_value(name)
        assert isinstance(value, int)
        return value

    @staticmethod
    def _float(robot: Robot, name: str) -> float:
        value = robot.input_value(name)
        assert isinstance(value, float)
        return value

    def on_stop(self, robot: Robot) -> None:
        """The program ends; its output registers keep their last values.

        As on a real controller: nothing clears them, so a client sees that
        ``swerve_control`` no longer runs from ``runtime_state`` and from
        ``state_seq`` no longer advancing (controller.supervision), not from
        the status register.
        """
