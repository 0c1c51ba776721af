"""The emulator's swerve program fed hostile commands, with the arm's safety checked.

:class:`SwerveBench` is a :class:`~robot_emulator.robot.Robot` running
:class:`~robot_emulator.programs.swerve.SwerveProgram`, stepped one control
cycle at a time without sockets. Every step checks what must hold whatever the
command registers say: joint speeds within ``qd_max``, per-cycle speed changes
within ``qdd_max * dt``, positions finite and within the joint range; and, for
every fresh command, that the program refused it exactly when an independent
oracle (:func:`command_is_valid`) says it is unsafe. Shared by the property
test in tests/unit/robot_emulator and the fuzz harness tests/fuzz/fuzz_swerve.py.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from protocol.rtde import Value
from protocol.rtde import command_channel as cc
from protocol.world.robots import UR5E
from robot_emulator.programs.swerve import SwerveProgram
from robot_emulator.robot import Robot, RobotIdentity

__all__ = ["COMMAND", "Command", "SwerveBench", "command_is_valid"]

COMMAND: Final = struct.Struct(">iii7d")
"""cmd_seq, cmd_state_seq, mode, qd[6], accel: the command recipe's wire layout."""
_REL: Final = 1e-9
_ABS: Final = 1e-12


@dataclass(frozen=True)
class Command:
    """One write of the command registers."""

    cmd_seq: int
    state_seq: int
    mode: int
    qd: tuple[float, ...]
    accel: float

    @classmethod
    def unpack(cls, data: bytes) -> Command:
        """From :data:`COMMAND` bytes."""
        seq, state, mode, *rest = COMMAND.unpack(data)
        return cls(seq, state, mode, tuple(rest[:6]), rest[6])

    def values(self) -> tuple[Value, ...]:
        """In :data:`protocol.rtde.command_channel.COMMAND_INPUTS` order."""
        # As the RTDE codec delivers them: DOUBLE registers are always floats.
        floats = (*(float(x) for x in self.qd), float(self.accel))
        return (self.cmd_seq, self.state_seq, self.mode, *floats)


def command_is_valid(command: Command) -> bool:
    """The documented rule, written independently of the program's own check.

    A command is applied only if its mode is STOP or SPEEDJ, every value is
    finite, every joint speed is within its limit and the acceleration is in
    (0, limit] (protocol/rtde/command_channel.py, theory of operation, step 5).
    """
    values = (*command.qd, command.accel)
    return (
        command.mode in (0, 1)
        and all(math.isfinite(x) for x in values)
        and all(
            abs(x) <= limit * (1 + _REL)
            for x, limit in zip(command.qd, UR5E.qd_max, strict=True)
        )
        and 0.0 < command.accel <= max(UR5E.qdd_max) * (1 + _REL)
    )


class SwerveBench:
    """A robot running the swerve program, stepped by hand.

    Args:
        watchdog_cycles: The program's watchdog, in cycles.
    """

    def __init__(self, watchdog_cycles: int = cc.DEFAULT_WATCHDOG_CYCLES) -> None:
        self.robot = Robot(UR5E, RobotIdentity())
        self.robot.start_program(SwerveProgram(watchdog_cycles))
        self.now_ns = 1_000_000_000
        self._last_seq: int | None = None
        self.fresh = 0
        self.rejected = 0
        self._tick()

    def _tick(self) -> None:
        self.now_ns += round(self.robot.dt * 1e9)
        self.robot.tick(self.now_ns)

    def step(self, command: Command | None) -> None:
        """Write ``command`` (None: write nothing) and run one cycle, checked.

        Raises:
            AssertionError: the arm broke a limit, or the program's verdict on
                a fresh command disagrees with :func:`command_is_valid`.
        """
        robot = self.robot
        arm = robot.arm
        qd_before = arm.qd.copy()
        if command is not None:
            robot.apply_inputs(cc.COMMAND_INPUTS, command.values(), self.now_ns)
        running = robot.program is not None and not robot.program_paused
        rejected_before = robot.latency.rejected_commands
        fresh = (
            command is not None and running and command.cmd_seq != self._seq_in_force()
        )
        self._tick()
        if fresh:
            assert command is not None
            self.fresh += 1
            refused = robot.latency.rejected_commands - rejected_before
            self.rejected += refused
            assert refused == (0 if command_is_valid(command) else 1), (
                f"program verdict disagrees with the rule for {command}"
            )
        self._last_seq = command.cmd_seq if command is not None else self._last_seq
        self.check_arm(qd_before)

    def _seq_in_force(self) -> int:
        # The program treats the register as fresh when it changed since the
        # last cycle; before any write the register reads 0.
        return 0 if self._last_seq is None else self._last_seq

    def check_arm(self, qd_before: npt.NDArray[np.float64]) -> None:
        """The limits that hold on every step, whatever was commanded."""
        arm = self.robot.arm
        d = UR5E
        q = arm.q
        qd = arm.qd
        assert np.all(np.isfinite(q)) and np.all(np.isfinite(qd))
        assert np.all(np.abs(qd) <= np.asarray(d.qd_max) * (1 + _REL) + _ABS), qd
        dv = np.abs(qd - qd_before)
        assert np.all(
            dv <= np.asarray(d.qdd_max) * self.robot.dt * (1 + 1e-6) + _ABS
        ), dv
        assert np.all(q >= np.asarray(d.q_min) - _ABS)
        assert np.all(q <= np.asarray(d.q_max) + _ABS)
