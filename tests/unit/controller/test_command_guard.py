"""The controller's command guard: finite, speed and acceleration limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.command_guard import CommandGuard, GuardVerdict
from protocol.world.robots import get_description

UR5E = get_description("ur5e")
DT = 0.002
QD_MAX = np.array(UR5E.qd_max)
DQD_MAX = np.array(UR5E.qdd_max) * DT


def _guard() -> CommandGuard:
    return CommandGuard(UR5E.qd_max, UR5E.qdd_max, DT)


def test_small_change_passes_unchanged() -> None:
    guard = _guard()
    qd = np.full(6, 0.5 * DQD_MAX[0])
    out, verdict = guard(qd)
    assert verdict is GuardVerdict.PASSED
    np.testing.assert_array_equal(out, qd)
    assert guard.speed_clamps == guard.accel_clamps == guard.blocked == 0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_is_blocked_and_previous_kept(bad: float) -> None:
    guard = _guard()
    guard.reset(np.full(6, 0.01))
    qd = np.zeros(6)
    qd[3] = bad
    out, verdict = guard(qd)
    assert verdict is GuardVerdict.BLOCKED
    np.testing.assert_array_equal(out, np.zeros(6))
    assert guard.blocked == 1
    np.testing.assert_array_equal(guard.previous, np.full(6, 0.01))


def test_wrong_shape_is_blocked() -> None:
    guard = _guard()
    assert guard(np.zeros(7))[1] is GuardVerdict.BLOCKED


def test_step_from_rest_ramps_at_the_acceleration_limit_keeping_direction() -> None:
    guard = _guard()
    target = np.array([1.0, -0.5, 0.25, 0.0, 0.0, 0.1])
    out, verdict = guard(target)
    assert verdict is GuardVerdict.CLAMPED
    assert guard.accel_clamps == 1
    assert np.max(np.abs(out) / DQD_MAX) == pytest.approx(1.0)
    # Same direction: out is a positive multiple of the target.
    unit = target / np.linalg.norm(target)
    np.testing.assert_allclose(out / np.linalg.norm(out), unit)
    # Repeating the target converges to it within ceil(|target|/dqd) cycles.
    cycles = 1
    while verdict is not GuardVerdict.PASSED:
        out, verdict = guard(target)
        cycles += 1
    np.testing.assert_allclose(out, target)
    assert cycles == math.ceil(1.0 / DQD_MAX[0])  # 12 clamped, then the rest


def test_speed_is_scaled_as_a_vector() -> None:
    guard = _guard()
    target = np.array([2 * QD_MAX[0], QD_MAX[1], 0.0, 0.0, 0.0, 0.0])
    guard.reset(target / 2)  # at the limit already: only the speed clamp acts
    out, _ = guard(target)
    np.testing.assert_allclose(out, target / 2)
    assert guard.speed_clamps == 1


def test_reset_ramps_from_the_measured_velocity() -> None:
    guard = _guard()
    guard.reset(np.full(6, 0.3))
    out, verdict = guard(np.full(6, 0.3))
    assert verdict is GuardVerdict.PASSED
    np.testing.assert_allclose(out, 0.3)
    guard.reset([math.nan] * 6)
    np.testing.assert_array_equal(guard.previous, np.zeros(6))


def test_bad_limits_are_refused() -> None:
    with pytest.raises(ValueError, match="shapes"):
        CommandGuard((1.0, 1.0), (1.0,), DT)
    with pytest.raises(ValueError, match="> 0"):
        CommandGuard((1.0,), (0.0,), DT)


finite = st.floats(-20.0, 20.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.lists(finite, min_size=6, max_size=6), min_size=1, max_size=30))
def test_any_sequence_respects_speed_and_acceleration_limits(
    commands: list[list[float]],
) -> None:
    guard = _guard()
    previous = np.zeros(6)
    for qd in commands:
        out, verdict = guard(np.array(qd))
        assert verdict is not GuardVerdict.BLOCKED
        assert np.all(np.abs(out) <= QD_MAX * (1 + 1e-12))
        assert np.all(np.abs(out - previous) <= DQD_MAX * (1 + 1e-9))
        previous = out.copy()


def _reference_guard(
    qd: np.ndarray, previous: np.ndarray, qd_max: np.ndarray, dqd_max: np.ndarray
) -> np.ndarray:
    """The guard's rules 2 and 3 in array form (module docstring)."""
    cmd = qd
    speed_ratio = float(np.max(np.abs(cmd) / qd_max))
    if speed_ratio > 1.0:
        cmd = cmd / speed_ratio
    change = cmd - previous
    accel_ratio = float(np.max(np.abs(change) / dqd_max))
    if accel_ratio > 1.0:
        cmd = previous + change / accel_ratio
    return cmd


@settings(max_examples=300, deadline=None)
@given(
    st.integers(1, 7),
    st.integers(0, 2**32 - 1),
    st.floats(0.0, 3.0),
)
def test_the_scalar_guard_is_the_array_form_to_the_bit(
    n: int, seed: int, spread: float
) -> None:
    rng = np.random.default_rng(seed)
    qd_max = rng.uniform(0.5, 3.2, n)
    qdd_max = rng.uniform(1.0, 40.0, n)
    guard = CommandGuard(qd_max.tolist(), qdd_max.tolist(), 0.002)
    previous = np.zeros(n)
    for _ in range(20):
        qd = rng.normal(size=n) * spread * qd_max
        want = _reference_guard(qd, previous, guard.qd_max, guard.dqd_max)
        got, verdict = guard(qd)
        np.testing.assert_array_equal(got, want)
        assert verdict is not GuardVerdict.BLOCKED
        previous = want.copy()
        np.testing.assert_array_equal(guard.previous, previous)


def test_the_speed_sum_bound_is_the_previous_speeds_and_one_change_each() -> None:
    guard = CommandGuard([3.0, 3.0, 2.0], [40.0, 40.0, 10.0], 0.002)
    assert guard.speed_sum_bound() == pytest.approx(0.08 + 0.08 + 0.02)
    guard.reset([1.0, -2.0, 0.5])
    assert guard.speed_sum_bound() == pytest.approx(3.5 + 0.18)
    guard([1.02, -2.0, 0.5])
    assert guard.speed_sum_bound() == pytest.approx(3.52 + 0.18)


@pytest.mark.parametrize("shape", [(1, 6), (6, 1), (5,), ()])
def test_a_command_of_another_shape_is_refused(shape: tuple[int, ...]) -> None:
    guard = _guard()
    guard.reset(np.full(6, 0.01))
    out, verdict = guard(np.full(shape, 0.02))
    assert verdict is GuardVerdict.BLOCKED and guard.blocked == 1
    np.testing.assert_array_equal(out, np.zeros(6))
    np.testing.assert_array_equal(guard.previous, np.full(6, 0.01))
