"""The bring-up checks against a scripted dashboard: each refusal names the fix."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

import numpy as np
import pytest

from controller.bringup import (
    BringupError,
    check_remote_control,
    ensure_running,
    identify,
    start_pose_error,
)
from controller.config import (
    REAL_ARM_CAPS,
    ControllerConfig,
    command_limits,
    speed_caps,
)
from controller.policy import tcp_capped
from protocol.process.config import ConfigError
from protocol.world.robots import IIWA7, UR5E


class FakeDashboard:
    """Answers from a table; ``power on`` and ``brake release`` change the mode."""

    def __init__(self, *, emulator: bool = True, mode: str = "RUNNING") -> None:
        self.emulator = emulator
        self.mode = mode
        self.remote = "true"
        self.sent: list[str] = []
        self.powers_on = True

    def query(self, command: str) -> str:
        self.sent.append(command)
        if command == "emulator identify":
            return (
                "Emulator: swerve robot_emulator"
                if self.emulator
                else f"could not understand: '{command}'"
            )
        if command == "power on":
            if self.powers_on:
                self.mode = "IDLE"
            return "Powering on"
        if command == "brake release":
            self.mode = "RUNNING"
            return "Brake releasing"
        replies: dict[str, Callable[[], str]] = {
            "get robot model": lambda: "UR5e",
            "get serial number": lambda: "20235500123",
            "is in remote control": lambda: self.remote,
            "robotmode": lambda: f"Robotmode: {self.mode}",
        }
        return replies[command]()


def test_the_emulator_is_known_as_such() -> None:
    identity = identify(FakeDashboard(), "emulator")
    assert identity.emulator and identity.model == "UR5e"
    assert identity.describe() == "UR5e serial 20235500123 (swerve's emulator)"


def test_emulator_settings_are_refused_against_a_real_arm() -> None:
    with pytest.raises(BringupError) as refused:
        identify(FakeDashboard(emulator=False), "emulator")
    text = str(refused.value)
    assert "UR5e serial 20235500123 (not swerve's emulator) answers" in text
    assert "robot_kind = real (--robot-kind real)" in text


def test_real_settings_against_the_emulator_only_warn(
    caplog: pytest.LogCaptureFixture,
) -> None:
    with caplog.at_level(logging.WARNING):
        identity = identify(FakeDashboard(), "real")
    assert identity.emulator
    assert "robot_kind is real, but UR5e serial" in caplog.text
    assert not identify(FakeDashboard(emulator=False), "real").emulator
    with pytest.raises(ValueError, match="robot_kind"):
        identify(FakeDashboard(), "simulated")


def test_local_control_is_refused_with_where_to_switch() -> None:
    dashboard = FakeDashboard()
    check_remote_control(dashboard)
    dashboard.remote = "false"
    with pytest.raises(BringupError, match=r"Local control.*Remote Control"):
        check_remote_control(dashboard)


def test_a_controller_without_the_query_is_let_through_with_a_warning(
    caplog: pytest.LogCaptureFixture,
) -> None:
    dashboard = FakeDashboard()
    dashboard.remote = "could not understand: 'is in remote control'"
    with caplog.at_level(logging.WARNING):
        check_remote_control(dashboard)
    assert "does not say whether the robot is in Remote Control" in caplog.text


def test_a_running_arm_needs_nothing() -> None:
    dashboard = FakeDashboard()
    assert ensure_running(dashboard, power_on=False) == []
    assert dashboard.sent == ["robotmode"]


@pytest.mark.parametrize(
    ("mode", "words"),
    [("POWER_OFF", "powered off"), ("IDLE", "powered with its brakes on")],
)
def test_an_arm_not_running_is_refused_unless_asked_to_power_on(
    mode: str, words: str
) -> None:
    dashboard = FakeDashboard(mode=mode)
    with pytest.raises(BringupError) as refused:
        ensure_running(dashboard, power_on=False)
    assert f"the arm is {words} (robot mode {mode})" in str(refused.value)
    assert "--power-on" in str(refused.value)
    assert "power on" not in dashboard.sent


def test_power_on_sends_what_is_missing_and_waits_for_each_step() -> None:
    off = FakeDashboard(mode="POWER_OFF")
    assert ensure_running(off, power_on=True) == ["power on", "brake release"]
    assert off.mode == "RUNNING"
    idle = FakeDashboard(mode="IDLE")
    assert ensure_running(idle, power_on=True) == ["brake release"]


def test_a_power_on_that_does_not_happen_times_out_in_words() -> None:
    dashboard = FakeDashboard(mode="POWER_OFF")
    dashboard.powers_on = False  # an emergency stop is pressed, say
    clock = iter(float(t) for t in range(1000))
    with pytest.raises(BringupError) as refused:
        ensure_running(
            dashboard,
            power_on=True,
            timeout_s=5.0,
            sleep=lambda _s: None,
            monotonic=lambda: next(clock),
        )
    text = str(refused.value)
    assert "`power on` did not bring the arm to IDLE or RUNNING within 5 s" in text
    assert "emergency stop" in text


def test_a_mode_no_command_fixes_is_refused() -> None:
    with pytest.raises(BringupError, match=r"in backdrive.*pendant"):
        ensure_running(FakeDashboard(mode="BACKDRIVE"), power_on=True)
    with pytest.raises(BringupError, match="answered robotmode"):
        ensure_running(_Garbled(), power_on=True)


class _Garbled(FakeDashboard):
    def query(self, command: str) -> str:
        return "Robot mode?"


def test_the_start_pose_error_is_the_worst_joint() -> None:
    error, joint = start_pose_error([0, 0.1, -0.3, 0], [0, 0, 0, 0])
    assert error == pytest.approx(0.3)
    assert joint == 2
    with pytest.raises(ValueError, match="joints"):
        start_pose_error([0, 0], [0, 0, 0])


def test_real_arms_get_the_bring_up_caps_unless_told_otherwise() -> None:
    emulator = ControllerConfig()
    assert speed_caps(emulator) == dict.fromkeys(REAL_ARM_CAPS)
    real = ControllerConfig(robot_kind="real")
    assert speed_caps(real) == REAL_ARM_CAPS
    raised = ControllerConfig(robot_kind="real", joint_speed_cap=2.0, tcp_speed_cap=0)
    assert speed_caps(raised) == {
        "joint_speed_cap": 2.0,
        "joint_accel_cap": 4.0,
        "tcp_speed_cap": None,  # 0: no cap
    }
    assert speed_caps(ControllerConfig(tcp_speed_cap=0.1))["tcp_speed_cap"] == 0.1


def test_the_tcp_cap_scales_the_whole_command() -> None:
    jacobian = np.zeros((6, 3))
    jacobian[0, 0] = 1.0  # joint 0 moves the TCP along x at 1 m/rad
    qd = np.array([0.5, 2.0, -1.0])
    capped = tcp_capped(qd, jacobian, 0.25)
    assert capped == pytest.approx(qd * 0.5)  # same direction, slower
    assert tcp_capped(qd, jacobian, 1.0) is qd
    nan = np.array([math.nan, 0.0, 0.0])
    assert tcp_capped(nan, jacobian, 0.25) is nan  # the guard refuses it


def test_speedj_accelerates_at_the_fastest_joint_limit_the_layer_uses() -> None:
    ur5e = command_limits(ControllerConfig(), UR5E.qd_max, UR5E.qdd_max)
    assert ur5e.qdd_max == UR5E.qdd_max and ur5e.speedj_acceleration == 40.0
    iiwa = command_limits(ControllerConfig(), IIWA7.qd_max, IIWA7.qdd_max)
    assert iiwa.qdd_max == IIWA7.qdd_max
    assert iiwa.speedj_acceleration == max(IIWA7.qdd_max) == 13.76
    # A command acceleration lowers every joint's limit to it: layer, guard
    # and speedj agree (the iiwa's slower joints keep their own).
    slow = command_limits(ControllerConfig(command_acceleration=10.0), IIWA7.qd_max,
                          IIWA7.qdd_max)  # fmt: skip
    assert slow.qdd_max == tuple(min(a, 10.0) for a in IIWA7.qdd_max)
    assert slow.speedj_acceleration == 10.0
    real = command_limits(ControllerConfig(robot_kind="real"), UR5E.qd_max,
                          UR5E.qdd_max)  # fmt: skip
    assert real.qd_max == (1.0,) * 6 and real.qdd_max == (4.0,) * 6
    assert real.speedj_acceleration == 4.0
    with pytest.raises(ConfigError, match="command_acceleration"):
        ControllerConfig(command_acceleration=0.0)
