"""The emulator serving a 7-joint arm through the command channel's extension."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from protocol.process.config import ConfigError
from protocol.rtde import command_channel as cc
from protocol.world.robots import IIWA7, UR5E
from robot_emulator.app import build_robot, robot_name
from robot_emulator.config import DEFAULT_ROBOT, EmulatorConfig
from robot_emulator.errors import EmulatorError
from robot_emulator.programs.swerve import SwerveProgram
from robot_emulator.robot import Robot, RobotIdentity

NS_PER_TICK = 2_000_000


def _robot(description: object = IIWA7) -> Robot:
    robot = Robot(description, RobotIdentity())  # type: ignore[arg-type]
    robot.start_program(SwerveProgram())
    return robot


def _command(robot: Robot, seq: int, qd: tuple[float, ...], now_ns: int) -> None:
    dof = robot.description.dof
    values = (seq, robot.state_seq(), int(cc.CommandMode.SPEEDJ), *qd, 5.0)
    robot.apply_inputs(cc.command_inputs(dof), values, now_ns)


def _q(robot: Robot, field: str, registers: tuple[str, ...]) -> tuple[float, ...]:
    vector6 = robot.values[field]
    assert isinstance(vector6, tuple)
    extra = [robot.values[name] for name in registers]
    return cc.joint_vector(vector6, extra, robot.description.dof)  # type: ignore[arg-type]


def test_state_carries_seven_joints() -> None:
    robot = _robot()
    q_regs = cc.joint_position_registers(7)
    qd_regs = cc.joint_velocity_registers(7)
    assert len(robot.values["actual_q"]) == 6  # type: ignore[arg-type]
    np.testing.assert_allclose(_q(robot, "actual_q", q_regs), IIWA7.home_q)
    now = NS_PER_TICK
    robot.tick(now)
    for k in range(1, 200):
        _command(robot, k, (0.0, 0.0, 0.0, 0.0, 0.0, 0.1, 0.3), now)
        now += NS_PER_TICK
        robot.tick(now)
        robot.note_sent(now)
    assert robot.latency.rejected_commands == 0
    qd = _q(robot, "actual_qd", qd_regs)
    assert qd[6] == pytest.approx(0.3)
    assert qd[5] == pytest.approx(0.1)
    q = _q(robot, "actual_q", q_regs)
    np.testing.assert_allclose(q, robot.arm.q)
    assert q[6] > IIWA7.home_q[6] + 0.1
    # target_* keep joints 0-5 only.
    assert len(robot.values["target_qd"]) == 6  # type: ignore[arg-type]


def test_joint_seven_speed_limit_is_checked() -> None:
    robot = _robot()
    robot.tick(NS_PER_TICK)
    too_fast = IIWA7.qd_max[6] * 1.01
    _command(robot, 1, (0.0,) * 6 + (too_fast,), NS_PER_TICK)
    robot.tick(2 * NS_PER_TICK)
    assert robot.latency.rejected_commands == 1
    assert robot.values[cc.PROGRAM_STATUS_REGISTER] == cc.ProgramStatus.REJECTED


def test_ur5e_state_leaves_the_extension_registers_alone() -> None:
    robot = _robot(UR5E)
    for k in range(1, 20):
        _command(robot, k, (0.1,) * 6, k * NS_PER_TICK)
        robot.tick((k + 1) * NS_PER_TICK)
    for name in (*cc.joint_position_registers(12), *cc.joint_velocity_registers(12)):
        assert robot.values[name] == 0.0
    assert robot.values["actual_qd"] == pytest.approx((0.1,) * 6)


def test_more_joints_than_the_channel_carries_are_refused() -> None:
    chain = 13
    big = dataclasses.replace(
        IIWA7,
        dof=chain,
        joint_names=tuple(f"j{i}" for i in range(chain)),
        dh_a=(0.0,) * chain,
        dh_d=(0.1,) * chain,
        dh_alpha=(0.0,) * chain,
        q_min=(-1.0,) * chain,
        q_max=(1.0,) * chain,
        qd_max=(1.0,) * chain,
        qdd_max=(1.0,) * chain,
        home_q=(0.0,) * chain,
        capsules=(),
        elbow_frame=3,
    )
    with pytest.raises(ValueError, match="1 to 12 joints"):
        Robot(big, RobotIdentity())


def test_robot_comes_from_the_flag_else_the_scenario_else_ur5e() -> None:
    assert robot_name(EmulatorConfig()) == DEFAULT_ROBOT == "ur5e"
    assert robot_name(EmulatorConfig(scenario="iiwa_case2")) == "iiwa7"
    assert robot_name(EmulatorConfig(scenario="case2")) == "ur5e"
    assert robot_name(EmulatorConfig(robot="iiwa7")) == "iiwa7"
    assert robot_name(EmulatorConfig(robot="ur5e", scenario="iiwa_case2")) == "ur5e"
    assert build_robot(EmulatorConfig(scenario="iiwa_case2")).description is IIWA7
    robot = build_robot(EmulatorConfig(robot="iiwa7", program="swerve_control"))
    assert robot.description is IIWA7
    assert robot.program is not None


def test_robot_errors_are_clear() -> None:
    with pytest.raises(ConfigError) as caught:
        EmulatorConfig(robot="ur99")
    assert caught.value.key == "robot_emulator.robot"
    assert "iiwa7" in caught.value.reason
    with pytest.raises(EmulatorError, match="robot iiwa7"):
        build_robot(EmulatorConfig(robot="iiwa7", q0=(0.0,) * 6))
    with pytest.raises(EmulatorError, match="cannot load scenario"):
        robot_name(EmulatorConfig(scenario="no_such_scenario"))
