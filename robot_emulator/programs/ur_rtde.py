"""Native emulation of ur_rtde's control script (``rtde_control.script``).

SDU ur_rtde's ``RTDEControlInterface`` uploads a URScript program to port 30003
and then drives it through RTDE registers (docs/protocol.md, "ur-rtde's
register protocol"). The emulator cannot run URScript, so when a program
named ``rtde_control`` arrives it runs this class instead, which follows the
same register protocol:

* ``input_int_register_<off>`` holds the command id, ``output_int_register_<off>``
  the acknowledgement (1 ready for a command, 2 done with it), where ``off`` is
  the register offset ur_rtde injects into the script (0, or 24 with
  ``FLAG_UPPER_RANGE_REGISTERS``).
* Real-time commands (speedJ, servoJ, …) are processed every cycle with the
  latest register values and acknowledged "ready" at once.
* Command 0 clears the "executing" flag; any other command runs once per edge
  and ends with "done" (2), except stopScript (255), which stops the program.
* Asynchronous moves (``moveJ(..., asynchronous=True)``, async ``stopJ``)
  report through ``output_int_register_<2+off>`` as the script's
  ``write_async_progress_register`` does: bit 15 "running", bits 0-14
  progress, bits 16-23 a write counter and bits 24-30 an operation id.
* ``setWatchdog(f)`` arms UR's ``rtde_set_watchdog(..., f, "stop")``: every
  RTDE update of the command register is a kick; without one for ``1/f`` s the
  program stops.

Commands the emulator does not model are logged once and acknowledged as done,
so a client does not hang for ur_rtde's 300 s wait.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import TYPE_CHECKING, Final

if TYPE_CHECKING:
    from robot_emulator.robot import Robot

__all__ = ["URRtdeProgram"]

log = logging.getLogger(__name__)

READY: Final = 1
DONE: Final = 2
# ur_rtde RobotCommand::Type ids (SDU include/ur_rtde/rtde.h)
NO_CMD: Final = 0
MOVEJ: Final = 1
SPEEDJ: Final = 9
SERVOJ: Final = 11
SPEED_STOP: Final = 15
SERVO_STOP: Final = 16
STOPL: Final = 33
STOPJ: Final = 34
SET_WATCHDOG: Final = 35
STOP_SCRIPT: Final = 255
REALTIME: Final = frozenset(
    {6, 9, 10, 11, 24, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71}
)
"""Commands ur_rtde's script processes every cycle (docs/protocol.md)."""
ASYNC_RUNNING_BIT: Final = 1 << 15
ASYNC_FINISHED: Final = -1
ASYNC_COUNTER_MODULO: Final = 128
"""The write counter and operation id wrap after 127 (7 bits each)."""
DEFAULT_STOP_DECELERATION: Final = 10.0
"""speedStop()/servoStop() default deceleration in ur_rtde [rad/s^2]."""


class URRtdeProgram:
    """ur_rtde's ``rtde_control`` script, emulated.

    Args:
        register_offset: 0 for the lower register range, 24 for the upper.
    """

    name = "rtde_control"

    def __init__(self, register_offset: int = 0) -> None:
        self.offset = register_offset
        self._cmd = f"input_int_register_{register_offset}"
        self._ack = f"output_int_register_{register_offset}"
        self._executing = False
        self._waiting_for: int | None = None
        self._watchdog_period_ns: int | None = None
        self._unmodelled_seen: set[int] = set()
        self._started = False
        self._async_reg = f"output_int_register_{2 + register_offset}"
        self._async_running = False
        self._async_op_id = 0
        self._async_writes = 0

    def _i(self, robot: Robot, index: int) -> int:
        value = robot.input_value(f"input_int_register_{index + self.offset}")
        assert isinstance(value, int)
        return value

    def _d(self, robot: Robot, first: int, count: int) -> list[float]:
        out = []
        for i in range(first, first + count):
            value = robot.input_value(f"input_double_register_{i + self.offset}")
            assert isinstance(value, float)
            out.append(value)
        return out

    def tick(self, robot: Robot, now_ns: int) -> None:
        """One cycle of the script's main loop."""
        v = robot.values
        if not self._started:  # script start: reset_async_progress, signal_ready
            self._started = True
            self._write_async(robot, ASYNC_FINISHED)
            v[self._ack] = READY
        if self._watchdog_tripped(robot, now_ns):
            return
        cmd = self._i(robot, 0)
        if cmd in REALTIME:
            self._realtime(robot, cmd)
            v[self._ack] = READY
        elif cmd == NO_CMD:
            self._executing = False
            self._waiting_for = None
            v[self._ack] = READY
        elif not self._executing:
            self._executing = True
            self._start(robot, cmd)
        if self._waiting_for is not None and robot.arm.motion_done:
            self._waiting_for = None
            v[self._ack] = DONE
        if self._async_running and robot.arm.motion_done:
            self._async_running = False
            self._write_async(robot, ASYNC_FINISHED)

    def _write_async(self, robot: Robot, value: int) -> None:
        """The script's ``write_async_progress_register``: 0 starts, < 0 ends."""
        self._async_writes = (self._async_writes + 1) % ASYNC_COUNTER_MODULO
        if value == 0:
            self._async_op_id = (self._async_op_id + 1) % ASYNC_COUNTER_MODULO
        reg = (self._async_writes << 16) | (self._async_op_id << 24)
        if value >= 0:
            reg |= ASYNC_RUNNING_BIT | min(value, ASYNC_RUNNING_BIT - 1)
        robot.values[self._async_reg] = reg

    def _start_async(self, robot: Robot) -> None:
        self._async_running = True
        self._write_async(robot, 0)

    def _watchdog_tripped(self, robot: Robot, now_ns: int) -> bool:
        if self._watchdog_period_ns is None:
            return False
        last = robot.input_write_ns.get(self._cmd, 0)
        if now_ns - last <= self._watchdog_period_ns:
            return False
        robot.latency.watchdog_trips += 1
        robot.stop_program(reason="RTDE watchdog: no update of " + self._cmd)
        return True

    def _realtime(self, robot: Robot, cmd: int) -> None:
        if cmd == SPEEDJ:
            d = self._d(robot, 0, 8)
            self._guard(robot, lambda: robot.arm.speedj(d[0:6], d[6]))
        elif cmd == SERVOJ:
            d = self._d(robot, 0, 11)
            # servoJ(q, speed, acceleration, time, lookahead_time, gain)
            self._guard(robot, lambda: robot.arm.servoj(d[0:6], d[8], d[9], d[10]))
        elif cmd not in self._unmodelled_seen:
            self._unmodelled_seen.add(cmd)
            log.warning("ur_rtde real-time command %d is not emulated", cmd)

    def _start(self, robot: Robot, cmd: int) -> None:
        """Begin a non-real-time command; acknowledge DONE when it completes."""
        arm = robot.arm
        if cmd == MOVEJ:
            d = self._d(robot, 0, 8)
            asynchronous = self._i(robot, 1) == 1
            if self._guard(robot, lambda: arm.movej(d[0:6], d[6], d[7])):
                if asynchronous:
                    self._start_async(robot)
                    robot.values[self._ack] = DONE
                else:
                    self._waiting_for = cmd
            else:
                robot.values[self._ack] = DONE
        elif cmd in (SPEED_STOP, SERVO_STOP, STOPJ, STOPL):
            (a,) = self._d(robot, 0, 1)
            if self._async_running:  # stop_async_move: the move thread is killed
                self._async_running = False
                self._write_async(robot, ASYNC_FINISHED)
            if not self._guard(robot, lambda: arm.stopj(a)):
                arm.stopj(DEFAULT_STOP_DECELERATION)
            if cmd in (STOPJ, STOPL) and self._i(robot, 1) == 1:
                self._start_async(robot)  # asynchronous stop: ends at rest
                robot.values[self._ack] = DONE
            else:
                self._waiting_for = cmd
        elif cmd == SET_WATCHDOG:
            (frequency,) = self._d(robot, 0, 1)
            if frequency > 0:
                self._watchdog_period_ns = int(1e9 / frequency)
                log.info("ur_rtde watchdog armed at %.3g Hz", frequency)
            robot.values[self._ack] = DONE
        elif cmd == STOP_SCRIPT:
            robot.stop_program(reason="stopScript")
        else:
            if cmd not in self._unmodelled_seen:
                self._unmodelled_seen.add(cmd)
                log.warning("ur_rtde command %d is not emulated; acknowledged", cmd)
            robot.values[self._ack] = DONE

    @staticmethod
    def _guard(robot: Robot, command: Callable[[], object]) -> bool:
        """Run an arm command; a non-finite argument is refused, not applied."""
        try:
            command()
        except ValueError as exc:
            robot.latency.rejected_commands += 1
            log.warning("ur_rtde command refused: %s", exc)
            return False
        return True

    def on_stop(self, robot: Robot) -> None:
        """Program end: all watchdogs are removed (URScript manual)."""
        self._watchdog_period_ns = None
