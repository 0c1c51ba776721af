"""The emulator's stops from outside the arm, through its dashboard backend."""

from __future__ import annotations

import itertools

import pytest

from protocol.rtde import command_channel as cc
from protocol.rtde.robot_status import RobotMode, RuntimeState, SafetyMode
from protocol.world.robots import UR5E
from robot_emulator.dashboard import DashboardSession, EmulatorEvent
from robot_emulator.dashboard_backend import RobotDashboardBackend
from robot_emulator.programs.swerve import SwerveProgram
from robot_emulator.robot import Robot, RobotIdentity

CRUISE = [0.4, -0.3, 0.2, 0.0, 0.0, 0.1]


def _moving_robot() -> Robot:
    """The swerve program running, the arm at 0.4 rad/s on joint 0."""
    robot = Robot(UR5E, RobotIdentity())
    robot.start_program(SwerveProgram(5, 10.0))
    for k in range(1, 200):
        robot.apply_inputs(
            cc.COMMAND_INPUTS,
            [k, robot.state_seq(), int(cc.CommandMode.SPEEDJ), *CRUISE, 4.0],
            now_ns=k * 2_000_000,
        )
        robot.tick(k * 2_000_000)
    assert robot.arm.qd.tolist() == pytest.approx(CRUISE)
    return robot


def _run(robot: Robot, cycles: int) -> None:
    for _ in range(cycles):
        robot.tick(0)


def _speed(robot: Robot) -> float:
    return float(abs(robot.arm.qd).max())


@pytest.fixture
def robot() -> Robot:
    return _moving_robot()


@pytest.fixture
def dashboard(robot: Robot) -> DashboardSession:
    return DashboardSession(RobotDashboardBackend(robot))


def _say(dashboard: DashboardSession, line: str) -> str:
    return dashboard.handle_line(line).rstrip("\n")


def test_a_protective_stop_brakes_pauses_and_needs_an_unlock(
    robot: Robot, dashboard: DashboardSession
) -> None:
    assert _say(dashboard, "emulator protective stop") == "Emulator: protective stop"
    _run(robot, 1)
    assert robot.values["safety_mode"] == SafetyMode.PROTECTIVE_STOP
    assert robot.values["runtime_state"] == RuntimeState.PAUSED
    assert robot.values["safety_status_bits"] == (1 << 2) | (1 << 10)
    assert robot.arm.protective_stop_reason == "triggered on the dashboard (emulator)"
    _run(robot, 20)  # 0.4 rad/s at the 40 rad/s^2 limit: 5 cycles
    assert _speed(robot) == 0.0
    assert _say(dashboard, "play") == "Failed to execute: play"
    assert _say(dashboard, "unlock protective stop") == "Protective stop releasing"
    assert _say(dashboard, "play") == "Starting program"
    _run(robot, 1)
    assert robot.values["runtime_state"] == RuntimeState.PLAYING


def test_a_safeguard_stop_is_a_controlled_stop_until_reset_and_play(
    robot: Robot, dashboard: DashboardSession
) -> None:
    _say(dashboard, "emulator safeguard stop")
    _run(robot, 1)
    assert robot.values["safety_mode"] == SafetyMode.SAFEGUARD_STOP
    assert robot.values["safety_status_bits"] == (1 << 4) | (1 << 10)
    assert robot.values["runtime_state"] == RuntimeState.PAUSED
    assert robot.robot_mode is RobotMode.RUNNING  # category 2: still powered
    speeds = []
    for _ in range(20):
        _run(robot, 1)
        speeds.append(_speed(robot))
    # At the description's program-stop deceleration, not at the limits.
    step = UR5E.program_stop_deceleration * robot.dt
    assert speeds[0] == pytest.approx(0.4 - 2 * step)
    assert all(a - b <= step + 1e-12 for a, b in itertools.pairwise(speeds))
    _run(robot, round(0.4 / step))
    assert _speed(robot) == 0.0
    assert _say(dashboard, "play") == "Failed to execute: play"
    _say(dashboard, "emulator safeguard reset")
    assert robot.safety_mode is SafetyMode.NORMAL
    assert robot.runtime_state is RuntimeState.PAUSED, "a reset does not resume"
    assert _say(dashboard, "play") == "Starting program"


def test_an_emergency_stop_stops_the_program_and_powers_off(
    robot: Robot, dashboard: DashboardSession
) -> None:
    _say(dashboard, "emulator emergency stop")
    _run(robot, 1)
    assert robot.values["safety_mode"] == SafetyMode.ROBOT_EMERGENCY_STOP
    assert robot.values["robot_mode"] == RobotMode.POWER_OFF
    assert robot.values["runtime_state"] == RuntimeState.STOPPED
    bits = robot.values["safety_status_bits"]
    assert isinstance(bits, int) and bits & (1 << 7)
    _run(robot, 10)  # braked at the acceleration limit
    assert _speed(robot) == 0.0
    # Pressed: the arm stays off.
    _say(dashboard, "power on")
    _say(dashboard, "brake release")
    assert _say(dashboard, "robotmode") == "Robotmode: POWER_OFF"
    _say(dashboard, "emulator emergency release")
    assert _say(dashboard, "safetystatus") == "Safetystatus: NORMAL"
    _say(dashboard, "power on")
    assert _say(dashboard, "robotmode") == "Robotmode: IDLE"
    _say(dashboard, "brake release")
    assert _say(dashboard, "robotmode") == "Robotmode: RUNNING"


def test_local_control_is_reported_and_switched_back(
    robot: Robot, dashboard: DashboardSession
) -> None:
    assert _say(dashboard, "is in remote control") == "true"
    _say(dashboard, "emulator local control")
    assert not robot.remote_control
    assert _say(dashboard, "is in remote control") == "false"
    _say(dashboard, "emulator remote control")
    assert _say(dashboard, "is in remote control") == "true"


@pytest.mark.parametrize("event", list(EmulatorEvent))
def test_each_trigger_twice_is_the_same_as_once(
    robot: Robot, dashboard: DashboardSession, event: EmulatorEvent
) -> None:
    _say(dashboard, f"emulator {event}")
    _run(robot, 1)
    once = dict(robot.values)
    _say(dashboard, f"emulator {event}")
    _run(robot, 1)
    for key in ("safety_mode", "robot_mode", "runtime_state", "safety_status_bits"):
        assert robot.values[key] == once[key], key
