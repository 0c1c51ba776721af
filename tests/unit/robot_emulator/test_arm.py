"""Unit tests for the pure joint motion model ``robot_emulator.arm``."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from protocol.world.robots import UR5E
from robot_emulator.arm import Arm, CommandedMode
from robot_emulator.kinematics import Vector

DT = 0.002
HOME = np.array(UR5E.home_q)
QD_MAX = np.array(UR5E.qd_max)
QDD_MAX = np.array(UR5E.qdd_max)
Q_MIN = np.array(UR5E.q_min)
Q_MAX = np.array(UR5E.q_max)
TAU = 2 * math.pi


def _arm(q0: Vector | list[float] | None = None) -> Arm:
    return Arm(UR5E, HOME if q0 is None else q0, dt=DT)


def _run_until_done(arm: Arm, max_steps: int = 100_000) -> int:
    for n in range(1, max_steps + 1):
        arm.step()
        if arm.motion_done:
            return n
    raise AssertionError("motion never completed")


class LimitWatch:
    """Steps an arm and checks the speed, acceleration and position limits."""

    def __init__(self, arm: Arm) -> None:
        self.arm = arm
        self.max_q_excess = -math.inf

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            before = self.arm.qd
            self.arm.step()
            q, qd, qdd = self.arm.q, self.arm.qd, self.arm.qdd
            assert np.all(np.abs(qd) <= QD_MAX * (1 + 1e-12)), qd
            assert np.all(np.abs(qdd) <= QDD_MAX * (1 + 1e-9)), qdd
            assert np.all(np.abs(qd - before) <= QDD_MAX * DT * (1 + 1e-9))
            assert np.all(q >= Q_MIN), q
            assert np.all(q <= Q_MAX), q
            np.testing.assert_array_equal(self.arm.target_q, q)
            np.testing.assert_array_equal(self.arm.target_qd, qd)
            np.testing.assert_array_equal(self.arm.target_qdd, qdd)
            excess = max(float(np.max(q - Q_MAX)), float(np.max(Q_MIN - q)))
            self.max_q_excess = max(self.max_q_excess, excess)


# ------------------------------------------------------------------ construction
def test_starts_at_rest_and_idle() -> None:
    arm = _arm()
    np.testing.assert_array_equal(arm.q, HOME)
    np.testing.assert_array_equal(arm.qd, np.zeros(6))
    np.testing.assert_array_equal(arm.target_q, HOME)
    assert arm.commanded_mode is CommandedMode.IDLE
    assert arm.is_at_rest
    assert arm.motion_done
    assert not arm.protective_stop
    assert arm.protective_stop_reason is None
    arm.step()
    np.testing.assert_array_equal(arm.q, HOME)


@pytest.mark.parametrize(
    ("q0", "dt", "match"),
    [
        ([0.0] * 5, DT, "shape"),
        ([math.nan] + [0.0] * 5, DT, "finite"),
        ([7.0] + [0.0] * 5, DT, "outside"),
        ([0.0] * 6, 0.0, "dt"),
        ([0.0] * 6, math.inf, "dt"),
    ],
)
def test_bad_construction_is_rejected(q0: list[float], dt: float, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Arm(UR5E, q0, dt=dt)


def test_state_is_returned_as_copies() -> None:
    arm = _arm()
    arm.q[0] = 100.0
    arm.qd[0] = 100.0
    np.testing.assert_array_equal(arm.q, HOME)
    np.testing.assert_array_equal(arm.qd, np.zeros(6))


# ------------------------------------------------------------------ speedj
@pytest.mark.parametrize("a", [0.5, 4.0, 10.0, 40.0])
def test_speedj_leading_axis_ramp_timing(a: float) -> None:
    arm = _arm()
    target = np.array([0.8, -0.4, 0.2, 0.0, 0.1, -0.6])
    start = arm.qd
    delta = target - start
    assert arm.speedj(target, a)
    assert arm.commanded_mode is CommandedMode.SPEEDJ
    steps = 0
    while not np.array_equal(arm.qd, target):
        arm.step()
        steps += 1
        # A linear synchronous ramp: every moving joint has covered the same
        # fraction of its change.
        fractions = (arm.qd - start)[delta != 0] / delta[delta != 0]
        assert np.ptp(fractions) <= 1e-12
        assert np.abs(arm.qdd).max() <= a * (1 + 1e-9)
        assert steps < 10_000
    expected = np.abs(delta).max() / a
    assert expected <= steps * DT < expected + DT + 1e-12
    assert arm.motion_done
    # then the speed is held
    arm.step()
    np.testing.assert_array_equal(arm.qd, target)
    np.testing.assert_array_equal(arm.qdd, np.zeros(6))


def test_speedj_from_a_moving_state_ramps_from_the_current_speed() -> None:
    arm = _arm()
    arm.speedj([0.5] * 6, 40.0)
    _run_until_done(arm)
    target = np.array([0.5, -0.5, 0.5, 0.5, 0.0, 0.5])
    arm.speedj(target, 2.0)  # leading change 1.0 rad/s on joint 1 -> 0.5 s
    steps = _run_until_done(arm)
    assert steps * DT == pytest.approx(0.5, abs=DT)
    np.testing.assert_array_equal(arm.qd, target)


def test_speedj_integrates_position() -> None:
    arm = _arm()
    arm.speedj([1.0, 0, 0, 0, 0, 0], 40.0)  # 25 ms ramp: 12.5 mrad
    for _ in range(500):  # 1 s
        arm.step()
    assert arm.q[0] - HOME[0] == pytest.approx(1.0 - 0.0125, abs=2 * DT)


def test_speedj_speed_is_clamped_preserving_direction() -> None:
    arm = _arm()
    arm.speedj([2 * math.pi, math.pi, 0.0, -math.pi / 2, 0.0, 0.0], 40.0)
    np.testing.assert_allclose(
        arm.speed_target, [math.pi, math.pi / 2, 0.0, -math.pi / 4, 0.0, 0.0]
    )
    _run_until_done(arm)
    np.testing.assert_allclose(arm.qd, [math.pi, math.pi / 2, 0, -math.pi / 4, 0, 0])


def test_speedj_acceleration_is_clamped_to_the_limit() -> None:
    arm = _arm()
    arm.speedj([2.0, 0, 0, 0, 0, 0], 1000.0)
    steps = _run_until_done(arm)
    assert steps * DT == pytest.approx(2.0 / 40.0, abs=DT)
    assert np.abs(arm.qdd).max() <= 40.0 * (1 + 1e-9)


# ------------------------------------------------------------------ stopj
def test_stopj_decelerates_synchronously() -> None:
    arm = _arm()
    arm.speedj([1.0, -2.0, 0.5, 0.0, 0.0, 0.0], 40.0)
    _run_until_done(arm)
    start = arm.qd
    assert arm.stopj(4.0)
    assert arm.commanded_mode is CommandedMode.STOPJ
    assert not arm.motion_done
    steps = 0
    while not arm.is_at_rest:
        arm.step()
        steps += 1
        fractions = arm.qd[start != 0] / start[start != 0]
        assert np.ptp(fractions) <= 1e-12
        assert np.abs(arm.qdd).max() <= 4.0 * (1 + 1e-9)
    assert 2.0 / 4.0 <= steps * DT < 2.0 / 4.0 + DT + 1e-12
    assert arm.motion_done
    np.testing.assert_array_equal(arm.qd, np.zeros(6))


def test_stopj_clamps_deceleration_to_the_limit() -> None:
    arm = _arm()
    arm.speedj([math.pi] * 6, 40.0)
    _run_until_done(arm)
    arm.stopj(1e6)
    steps = _run_until_done(arm)
    assert steps * DT == pytest.approx(math.pi / 40.0, abs=DT)


# ------------------------------------------------------------------ movej
def test_movej_trapezoid_reaches_target() -> None:
    arm = _arm()
    target = HOME + np.array([1.0, -0.5, 0.25, 0.0, 0.3, 2.0])
    v, a = 1.0, 2.0
    assert arm.movej(target, v, a)
    assert arm.commanded_mode is CommandedMode.MOVEJ
    watch = LimitWatch(arm)
    peak = 0.0
    steps = 0
    while not arm.motion_done:
        watch.step()
        steps += 1
        peak = max(peak, float(np.abs(arm.qd).max()))
        # straight line in joint space
        moving = target != HOME
        progress = (arm.q - HOME)[moving] / (target - HOME)[moving]
        assert np.ptp(progress) <= 1e-9
    np.testing.assert_allclose(arm.q, target, atol=1e-12)
    distance = 2.0  # leading axis
    expected = distance / v + v / a  # trapezoid: cruise reached
    assert steps * DT == pytest.approx(expected, abs=2 * DT)
    assert peak == pytest.approx(v, rel=1e-9)
    assert arm.is_at_rest


def test_movej_short_move_is_a_triangle() -> None:
    arm = _arm()
    target = HOME.copy()
    target[3] += 0.1
    arm.movej(target, math.pi, 10.0)
    steps = _run_until_done(arm)
    assert steps * DT == pytest.approx(2 * math.sqrt(0.1 / 10.0), abs=2 * DT)
    np.testing.assert_allclose(arm.q, target, atol=1e-12)


def test_movej_while_moving_stops_first() -> None:
    arm = _arm()
    arm.speedj([0.5, 0, 0, 0, 0, 0], 40.0)
    _run_until_done(arm)
    target = HOME.copy()
    arm.movej(target, 1.0, 5.0)
    watch = LimitWatch(arm)
    for _ in range(100_000):
        watch.step()
        if arm.motion_done:
            break
    np.testing.assert_allclose(arm.q, target, atol=1e-12)
    assert arm.is_at_rest


def test_movej_to_the_current_position_is_done_at_once() -> None:
    arm = _arm()
    arm.movej(HOME, 1.0, 1.0)
    assert arm.motion_done
    arm.step()
    np.testing.assert_array_equal(arm.q, HOME)


def test_movej_exactly_to_a_limit_does_not_protective_stop() -> None:
    arm = _arm([6.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    target = np.array([TAU, 0.0, 0.0, 0.0, 0.0, 0.0])
    arm.movej(target, math.pi, 40.0)
    _run_until_done(arm, 10_000)
    assert not arm.protective_stop
    np.testing.assert_allclose(arm.q, target, atol=1e-12)


def test_movej_outside_the_range_is_rejected() -> None:
    arm = _arm()
    with pytest.raises(ValueError, match="outside"):
        arm.movej([7.0, 0, 0, 0, 0, 0], 1.0, 1.0)
    assert arm.commanded_mode is CommandedMode.IDLE


# ------------------------------------------------------------------ servoj
def test_servoj_converges_without_overshoot() -> None:
    arm = _arm()
    target = HOME + np.array([0.5, -0.3, 0.2, 0.1, -0.1, 1.0])
    assert arm.servoj(target, 0.002, 0.1, 300.0)
    assert arm.commanded_mode is CommandedMode.SERVOJ
    watch = LimitWatch(arm)
    direction = np.sign(target - HOME)
    for _ in range(5000):
        watch.step()
        assert np.all((target - arm.q) * direction >= -1e-9), "overshoot"
        if arm.motion_done:
            break
    assert arm.motion_done
    np.testing.assert_allclose(arm.q, target, atol=1e-6)


def test_servoj_time_constant_follows_gain_and_lookahead() -> None:
    # Far from the speed and braking caps the model is first order with
    # rate k = gain / (1 + gain * lookahead): e(t) = e0 exp(-k t).
    arm = _arm()
    target = HOME.copy()
    target[0] += 0.01
    gain, lookahead = 300.0, 0.1
    arm.servoj(target, 0.002, lookahead, gain)
    rate = gain / (1 + gain * lookahead)
    steps = 250
    for _ in range(steps):
        arm.step()
    error = target[0] - arm.q[0]
    assert error == pytest.approx(0.01 * (1 - rate * DT) ** steps, rel=0.05)


@pytest.mark.parametrize(
    ("t", "lookahead", "gain", "match"),
    [
        (0.0, 0.1, 300.0, "t"),
        (0.002, 0.01, 300.0, "lookahead_time"),
        (0.002, 0.3, 300.0, "lookahead_time"),
        (0.002, 0.1, 50.0, "gain"),
        (0.002, 0.1, 3000.0, "gain"),
        (0.002, math.nan, 300.0, "lookahead_time"),
    ],
)
def test_servoj_bad_parameters_are_rejected(
    t: float, lookahead: float, gain: float, match: str
) -> None:
    arm = _arm()
    with pytest.raises(ValueError, match=match):
        arm.servoj(HOME, t, lookahead, gain)
    assert arm.commanded_mode is CommandedMode.IDLE


# ------------------------------------------------------------------ protective stop
@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_protective_stop_before_the_position_limit(direction: float) -> None:
    start = np.zeros(6)
    start[3] = 5.5 * direction
    arm = _arm(start)
    qd = np.zeros(6)
    qd[3] = math.pi * direction
    arm.speedj(qd, 40.0)
    watch = LimitWatch(arm)
    for _ in range(2000):
        watch.step()
        if arm.protective_stop:
            break
    assert arm.protective_stop
    side = "upper" if direction > 0 else "lower"
    assert arm.protective_stop_reason == (
        f"joint 3 (wrist_1_joint) would pass its {side} limit {TAU * direction:.4f} rad"
    )
    assert arm.commanded_mode is CommandedMode.IDLE
    assert arm.protective_stop_count == 1
    # the stop engaged about one braking distance (pi^2 / 80) before the limit
    assert TAU - abs(arm.q[3]) == pytest.approx(math.pi**2 / 80, abs=0.02)
    # commands are ignored, and unlocking fails, while braking
    assert not arm.is_at_rest
    assert not arm.speedj(np.zeros(6), 1.0)
    assert arm.ignored_command_count == 1
    assert not arm.unlock_protective_stop()
    while not arm.is_at_rest:
        watch.step()
        assert np.abs(arm.qdd[3]) == pytest.approx(40.0) or arm.is_at_rest
    watch.step(100)
    assert watch.max_q_excess < 0.0, "the limit was reached"
    assert arm.limit_clip_count == 0
    assert not arm.motion_done
    # unlock at rest, then moving away from the limit is allowed
    assert arm.unlock_protective_stop()
    assert not arm.protective_stop
    assert arm.protective_stop_reason is None
    assert arm.commanded_mode is CommandedMode.IDLE
    assert arm.speedj(-qd / 10, 10.0)
    watch.step(50)
    assert not arm.protective_stop
    # but heading back into the limit stops again
    assert arm.speedj(qd, 40.0)
    watch.step(300)
    assert arm.protective_stop
    assert arm.protective_stop_count == 2
    assert watch.max_q_excess < 0.0


def test_servoj_target_beyond_the_limit_protective_stops() -> None:
    start = np.zeros(6)
    start[0] = 6.0
    arm = _arm(start)
    target = start.copy()
    target[0] = 7.0
    arm.servoj(target, 0.002, 0.03, 2000.0)
    watch = LimitWatch(arm)
    watch.step(1000)
    assert arm.protective_stop
    assert "joint 0 (shoulder_pan_joint)" in (arm.protective_stop_reason or "")
    assert watch.max_q_excess < 0.0


def test_unlock_without_a_stop_is_a_no_op() -> None:
    arm = _arm()
    assert arm.unlock_protective_stop()
    assert not arm.protective_stop


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_commands_are_rejected_and_change_nothing(bad: float) -> None:
    arm = _arm()
    twin = _arm()
    for a in (arm, twin):
        a.speedj([0.3, 0.2, 0.1, 0, 0, 0], 2.0)
        for _ in range(10):
            a.step()
    speeds = [0.1] * 5 + [bad]
    with pytest.raises(ValueError, match="finite"):
        arm.speedj(speeds, 1.0)
    with pytest.raises(ValueError, match="a must"):
        arm.speedj([0.1] * 6, bad)
    with pytest.raises(ValueError, match="finite"):
        arm.servoj(speeds, 0.002, 0.1, 300.0)
    with pytest.raises(ValueError, match="finite"):
        arm.movej(speeds, 1.0, 1.0)
    with pytest.raises(ValueError, match="v must"):
        arm.movej(HOME, bad, 1.0)
    with pytest.raises(ValueError, match="a must"):
        arm.stopj(bad)
    assert arm.commanded_mode is CommandedMode.SPEEDJ
    for _ in range(100):
        arm.step()
        twin.step()
    np.testing.assert_array_equal(arm.q, twin.q)
    np.testing.assert_array_equal(arm.qd, twin.qd)
    assert arm.command_count == 1


@pytest.mark.parametrize("a", [0.0, -1.0])
def test_non_positive_acceleration_is_rejected(a: float) -> None:
    arm = _arm()
    with pytest.raises(ValueError, match="> 0"):
        arm.speedj([0.1] * 6, a)
    with pytest.raises(ValueError, match="> 0"):
        arm.stopj(a)


def test_wrong_shape_is_rejected() -> None:
    arm = _arm()
    with pytest.raises(ValueError, match="shape"):
        arm.speedj([0.1] * 7, 1.0)
    with pytest.raises(ValueError, match="numbers"):
        arm.speedj(["x"] * 6, 1.0)


# ------------------------------------------------------------------ limits always hold
speed_vectors = arrays(np.float64, (6,), elements=st.floats(-10.0, 10.0))
accelerations = st.floats(0.01, 200.0)
commands = st.one_of(
    st.tuples(st.just("speedj"), speed_vectors, accelerations),
    st.tuples(st.just("stopj"), st.just(np.zeros(6)), accelerations),
    st.tuples(
        st.just("servoj"),
        arrays(np.float64, (6,), elements=st.floats(-8.0, 8.0)),
        st.floats(100.0, 2000.0),
    ),
    st.tuples(
        st.just("movej"),
        arrays(np.float64, (6,), elements=st.floats(-TAU, TAU)),
        accelerations,
    ),
)


@settings(max_examples=200, deadline=None)
@given(
    start=arrays(np.float64, (6,), elements=st.floats(-TAU, TAU)),
    program=st.lists(st.tuples(commands, st.integers(1, 150)), min_size=1, max_size=8),
)
def test_limits_hold_under_random_commands(
    start: Vector,
    program: list[tuple[tuple[str, Vector, float], int]],
) -> None:
    arm = _arm(start)
    watch = LimitWatch(arm)
    for (kind, vector, scalar), steps in program:
        if arm.protective_stop and arm.is_at_rest:
            arm.unlock_protective_stop()
        if kind == "speedj":
            arm.speedj(vector, scalar)
        elif kind == "stopj":
            arm.stopj(scalar)
        elif kind == "servoj":
            arm.servoj(vector, DT, 0.03, scalar)
        else:
            arm.movej(vector, 10.0, scalar)
        watch.step(steps)
    # The position clip in step() is a safety net: at most rounding for it.
    assert arm.limit_clip_max <= 1e-12
