"""Robot time keeps pace with the wall clock when the host misses cycles."""

from __future__ import annotations

import numpy as np

from protocol.world.robots import UR5E
from robot_emulator.config import EmulatorConfig
from robot_emulator.programs.swerve import SwerveProgram
from robot_emulator.robot import MAX_CATCH_UP_CYCLES, Robot, RobotIdentity
from robot_emulator.server import EmulatorServer

NS_PER_TICK = 2_000_000


def _moving_robot() -> Robot:
    """A UR5e whose base turns at a steady 0.2 rad/s (speedj, reached)."""
    robot = Robot(UR5E, RobotIdentity())
    assert robot.arm.speedj([0.2, 0, 0, 0, 0, 0], 10.0)
    for k in range(1, 20):
        robot.tick(k * NS_PER_TICK)
    np.testing.assert_allclose(robot.arm.qd[0], 0.2)
    return robot


def test_missed_cycles_advance_robot_time_and_the_arm_under_its_command() -> None:
    robot = _moving_robot()
    before_q, before_tick = robot.arm.q[0], robot.tick_count
    robot.catch_up(25)
    robot.tick(45 * NS_PER_TICK)
    assert robot.tick_count == before_tick + 26
    assert robot.values["timestamp"] == 42.0 + robot.tick_count * robot.dt
    # 26 cycles at 0.2 rad/s: the arm moved on as a real one would have.
    np.testing.assert_allclose(robot.arm.q[0] - before_q, 26 * 0.002 * 0.2)


def test_a_long_stall_steps_the_physics_at_most_the_cap() -> None:
    robot = _moving_robot()
    before_q, before_tick = robot.arm.q[0], robot.tick_count
    robot.catch_up(MAX_CATCH_UP_CYCLES + 300)
    assert robot.tick_count == before_tick + MAX_CATCH_UP_CYCLES + 300
    steps = MAX_CATCH_UP_CYCLES
    np.testing.assert_allclose(robot.arm.q[0] - before_q, steps * 0.002 * 0.2)


def test_the_program_and_its_watchdog_do_not_run_in_missed_cycles() -> None:
    robot = Robot(UR5E, RobotIdentity())
    program = SwerveProgram()
    robot.start_program(program)
    robot.tick(NS_PER_TICK)
    trips = robot.latency.watchdog_trips
    robot.catch_up(100)  # far past the 5-cycle watchdog
    assert robot.latency.watchdog_trips == trips


class _SteppedClock:
    """0.1 ms per read, and one 21 ms jump (a stolen vCPU) after tick 5."""

    def __init__(self, server_ticks: list[int]) -> None:
        self.now = 0
        self.ticks = server_ticks
        self.jumped = False

    def __call__(self) -> int:
        self.now += 100_000
        if not self.jumped and self.ticks and self.ticks[0] >= 5:
            self.jumped = True
            self.now += 21_000_000
        return self.now


def test_an_overrun_catches_the_robot_up_with_the_clock() -> None:
    robot = Robot(UR5E, RobotIdentity())
    counter: list[int] = [0]
    clock = _SteppedClock(counter)
    server = EmulatorServer(EmulatorConfig(), robot, clock=clock)

    def stop() -> bool:
        counter[0] = server.stats.ticks
        return server.stats.ticks >= 12

    try:
        server.serve(stop)
    finally:
        server.close()
    stats = server.stats
    assert stats.overruns == 1
    assert stats.missed_ticks in (9, 10)  # ~21 ms late: whole periods skipped
    assert robot.tick_count == stats.ticks + stats.missed_ticks
    # Robot time is within a cycle of the clock (before the fix: 10 behind).
    assert abs(robot.tick_count * NS_PER_TICK - clock.now) <= NS_PER_TICK
    assert robot.values["timestamp"] == 42.0 + robot.tick_count * robot.dt
