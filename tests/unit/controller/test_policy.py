"""The per-cycle policy (controller.policy): stale, blocked, guard, chatter.

The rules are checked here directly, without processes; the simulations run
the same policy the networked loop runs and are judged by the emulator's
ground truth (``ground_truth_clearance``), not by the controller's belief.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.command_guard import CommandGuard
from controller.geometry import compute_scene
from controller.loop import ControlStep
from controller.model import RobotModel
from controller.policy import (
    NO_TASK_SPEED,
    PROGRESS_GAIN,
    BlockedMonitor,
    ChatterMeter,
    CommandKind,
    CyclePolicy,
    PolicyParams,
    extrapolate,
)
from controller.safety import SafetyLayer
from controller.simulate import simulate
from controller.strategies import build_strategy
from controller.strategies.base import KinematicState, StepResult, TaskReference
from protocol.wire.obstacles import Obstacle, Shape
from protocol.world.robots import UR5E
from protocol.world.scenario_file import load_scenario
from tests.support.references import task_reference
from tests.unit.controller.controller_cases import (
    DT,
    HOME,
    ground_truth_clearance,
    hold,
    home_pose,
    sphere,
    straight_line,
)

MODEL = RobotModel.from_description(UR5E)


def home_pose_of_q(q: Any) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]:
    """TCP position and rotation at ``q`` (UR5e)."""
    model = RobotModel.from_description(UR5E)
    model.update(np.array(q))
    return model.tcp_position(), model.tcp_rotation()


def _layer() -> SafetyLayer:
    return SafetyLayer(UR5E.qd_max, UR5E.qdd_max, UR5E.q_min, UR5E.q_max, DT)


def _guard() -> CommandGuard:
    return CommandGuard(UR5E.qd_max, UR5E.qdd_max, DT)


class _Constant:
    """A stand-in strategy that always asks for the same joint velocity."""

    name: ClassVar[str] = "constant"
    Params: ClassVar[type[Any]] = object

    def __init__(self, qd: np.ndarray[Any, Any]) -> None:
        self.qd = qd

    @property
    def params(self) -> Any:
        return None

    def prepare(self, model: RobotModel) -> None:
        """Nothing to set up."""

    def step(
        self, kin: KinematicState, task: TaskReference, scene: Any, dt: float
    ) -> StepResult:
        return StepResult(qd=self.qd.copy(), qd_nominal=self.qd.copy())


def _policy(qd: np.ndarray[Any, Any], safety: SafetyLayer | None) -> CyclePolicy:
    model = RobotModel.from_description(UR5E)
    model.update(HOME)
    policy = CyclePolicy(ControlStep(model, _Constant(qd)), _guard(), safety)
    policy.prepare()
    policy.reset(np.zeros(6))
    return policy


# ------------------------------------------------------------------ extrapolation
def test_stale_obstacles_move_on_and_grow_up_to_the_horizon() -> None:
    ball = sphere((0.5, 0.0, 0.3), 0.05, 7, (0.2, 0.0, -0.1))
    (moved,) = extrapolate([ball], 0.4, 0.5, 1.0)
    assert moved.id == 7 and moved.velocity == ball.velocity
    assert moved.position == pytest.approx((0.58, 0.0, 0.26))
    assert moved.size == pytest.approx((0.05 + 0.5 * 0.4,))
    (late,) = extrapolate([ball], 3.0, 0.5, 1.0)
    assert late.size == pytest.approx((0.05 + 0.5,))  # capped at the horizon
    capsule = Obstacle(2, Shape.CAPSULE, (0, 0, 1), size=(0.04, 0.3))
    box = Obstacle(3, Shape.BOX, (0, 1, 0), size=(0.1, 0.2, 0.3))
    c, b = extrapolate([capsule, box], 0.2, 0.5, 1.0)
    assert c.size == pytest.approx((0.14, 0.3))  # the radius, not the length
    assert b.size == pytest.approx((0.2, 0.3, 0.4))


def test_fresh_obstacles_are_measured_where_they_are_now() -> None:
    # A pose 8 ms old of a sphere moving at 0.5 m/s is 4 mm behind the truth:
    # the cycle measures it moved on by its age, not inflated.
    ball = sphere((0.5, 0.0, 0.3), 0.05, 7, (-0.5, 0.0, 0.0))
    now = sphere((0.5 - 0.5 * 0.008, 0.0, 0.3), 0.05, 7, (-0.5, 0.0, 0.0))
    policy = _policy(np.zeros(6), _layer())
    ref = hold(*home_pose())(0.0)
    policy.cycle(HOME, np.zeros(6), (ball,), age_s=0.008, reference=ref, dt=DT)
    seen = policy.step.last_scene
    assert seen is not None
    model = RobotModel.from_description(UR5E)
    model.update(HOME)
    np.testing.assert_allclose(seen.d, compute_scene(model, [now]).d, atol=1e-12)
    policy.cycle(HOME, np.zeros(6), (ball,), age_s=0.0, reference=ref, dt=DT)
    seen = policy.step.last_scene
    assert seen is not None
    np.testing.assert_allclose(seen.d, compute_scene(model, [ball]).d, atol=1e-12)


# ------------------------------------------------------------------ blocked monitor
def test_blocked_after_the_time_released_with_hysteresis() -> None:
    monitor = BlockedMonitor(PolicyParams(blocked_after_s=1.0, release_after_s=0.5))
    # Stuck, but not for long enough: the count starts again.
    for _ in range(5):
        monitor.update(0.1, 0.05, True, 0.0)
    assert monitor.update(0.1, 0.05, False, 0.0) is None
    changes = [monitor.update(0.1, 0.05, True, 0.0) for _ in range(10)]
    assert changes[:9] == [None] * 9 and changes[9] == "blocked"
    assert monitor.blocked and monitor.episodes == 1
    # Progress that flickers above the release threshold does not release.
    for ratio in (0.9, 0.9, 0.0, 0.9, 0.9, 0.0):
        assert monitor.update(0.1, 0.05, True, ratio) is None
    changes = [monitor.update(0.1, 0.05, True, 0.9) for _ in range(5)]
    assert changes[-1] == "released" and not monitor.blocked
    assert monitor.blocked_s == pytest.approx(1.1)


def test_a_task_at_its_reference_is_never_blocked() -> None:
    monitor = BlockedMonitor(PolicyParams())
    for _ in range(2000):
        assert monitor.update(DT, 0.001, True, 0.0) is None
    assert monitor.episodes == 0


def test_progress_is_the_share_of_the_velocity_the_task_asks_for() -> None:
    jac = np.eye(6)
    here = np.zeros(3)
    moving = task_reference(here, np.array([0.1, 0.0, 0.0]), np.eye(3))
    ahead = np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert BlockedMonitor.progress(jac, ahead, moving, here) == pytest.approx(1.0)
    assert BlockedMonitor.progress(jac, -0.5 * ahead, moving, here) == pytest.approx(
        -0.5
    )
    # 0.1 m behind a held reference: the task asks for k * 0.1 m/s toward it.
    behind = task_reference(np.array([0.1, 0, 0]), np.zeros(3), np.eye(3))
    assert BlockedMonitor.progress(jac, ahead, behind, here) == pytest.approx(0.5)
    held = task_reference(here, np.zeros(3), np.eye(3))
    assert BlockedMonitor.progress(jac, np.zeros(6), held, here) == 1.0


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([0.0, 1e-3, 1.0]))
def test_progress_is_its_array_form(seed: int, scale: float) -> None:
    # The compiled ratio against (J_p qd) . v_task / |v_task|^2 in numpy, for
    # tasks from standing (ratio 1) to fast, to rounding.
    rng = np.random.default_rng(seed)
    jac, qd = rng.normal(size=(6, 6)), rng.normal(size=6)
    here, goal = rng.normal(size=3), rng.normal(size=3) * scale * 0.01
    reference = task_reference(here + goal, rng.normal(size=3) * scale, np.eye(3))
    v_task = reference.v_d + PROGRESS_GAIN * (reference.p_d - here)
    norm2 = float(v_task @ v_task)
    want = 1.0 if norm2 < NO_TASK_SPEED**2 else float(jac[:3] @ qd @ v_task) / norm2
    got = BlockedMonitor.progress(jac, qd, reference, here)
    assert got == pytest.approx(want, rel=1e-12, abs=1e-12)


# ------------------------------------------------------------------ chatter
@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_chatter_counts_as_its_array_form(seed: int) -> None:
    # The scalar loop against the array rules it replaced: fast = |qd| >
    # speed, a reversal a fast sign against the last fast one while near.
    rng = np.random.default_rng(seed)
    meter = ChatterMeter(6, speed=0.05, distance=0.15)
    last, reversals = np.zeros(6), 0
    for _ in range(60):
        qd = rng.normal(size=6) * 0.1
        qd[rng.random(6) < 0.1] = np.nan
        d_min = float(rng.choice([0.1, 0.5, np.nan]))
        meter.update(0.002, qd, d_min)
        fast = np.abs(qd) > 0.05
        sign = np.where(fast, np.sign(qd), 0.0)
        if d_min < 0.15:
            reversals += int(np.count_nonzero(fast & (last != 0.0) & (sign != last)))
        last = np.where(fast, sign, last)
        assert meter.reversals == reversals


def test_chatter_counts_fast_reversals_near_obstacles_only() -> None:
    meter = ChatterMeter(2, speed=0.05, distance=0.15)
    for qd in ([0.2, 0.0], [0.01, 0.0], [-0.2, 0.0], [0.2, 0.0]):
        meter.update(0.5, np.array(qd), 0.1)
    assert meter.reversals == 2  # the slow command in between does not reset
    meter.update(0.5, np.array([-0.2, 0.0]), 0.5)  # far: not counted
    assert meter.reversals == 2
    assert meter.per_second == pytest.approx(2 / 2.0)


# ------------------------------------------------------------------ the cycle
def test_no_data_yet_stops_the_arm_and_says_so_once() -> None:
    policy = _policy(np.full(6, 0.3), _layer())
    ref = hold(*home_pose())(0.0)
    first = policy.cycle(HOME, np.zeros(6), (), age_s=None, reference=ref, dt=DT)
    second = policy.cycle(HOME, np.zeros(6), (), age_s=None, reference=ref, dt=DT)
    assert first.kind is CommandKind.STOP and not np.any(first.qd)
    assert first.stale and len(first.events) == 1
    assert "none received" in first.events[0]
    assert second.events == ()
    assert policy.stale_episodes == 1 and policy.stale_cycles == 2


def test_without_the_layer_stale_data_stops_the_arm_as_the_raw_method_did() -> None:
    policy = _policy(np.full(6, 0.3), None)
    ref = hold(*home_pose())(0.0)
    decision = policy.cycle(HOME, np.zeros(6), (), age_s=0.5, reference=ref, dt=DT)
    assert decision.kind is CommandKind.STOP and decision.stale


@pytest.mark.parametrize("with_layer", [False, True])
def test_a_non_finite_strategy_command_becomes_stop(with_layer: bool) -> None:
    qd = np.array([0.1, math.nan, 0, 0, 0, 0])
    policy = _policy(qd, _layer() if with_layer else None)
    ref = hold(*home_pose())(0.0)
    decision = policy.cycle(HOME, np.zeros(6), (), age_s=0.0, reference=ref, dt=DT)
    assert decision.kind is CommandKind.STOP and not np.any(decision.qd)
    assert any("non-finite" in e for e in decision.events)


def test_a_free_command_passes_the_layer_and_the_guard_unchanged() -> None:
    qd = np.array([0.01, -0.01, 0.005, 0.0, 0.01, 0.0])
    policy = _policy(qd, _layer())
    ref = hold(*home_pose())(0.0)
    decision = policy.cycle(HOME, np.zeros(6), (), age_s=0.0, reference=ref, dt=DT)
    assert decision.kind is CommandKind.SPEEDJ
    np.testing.assert_array_equal(decision.qd, qd)
    assert decision.safety is not None and not decision.safety.modified


# ------------------------------------------------------------------ simulations
def _frozen_feed(
    freeze_at: float, truth: Callable[[float], tuple[Obstacle, ...]]
) -> tuple[Callable[[float], tuple[Obstacle, ...]], Callable[[float], float]]:
    """The feed's view when it freezes at ``freeze_at``: (obstacles_fn, age_fn)."""

    def obstacles(t: float) -> tuple[Obstacle, ...]:
        return truth(min(t, freeze_at))

    def age(t: float) -> float:
        return max(0.0, t - freeze_at)

    return obstacles, age


def _crossing(t: float) -> tuple[Obstacle, ...]:
    """A sphere (r 0.06 m) crossing the home pose's forearm along -y at 0.15 m/s.

    At rest the forearm is touched at 2.35 s; the sphere goes on to y = -0.3 m.
    """
    start = np.array([-0.2, 0.45, 0.588])
    velocity = np.array([0.0, -0.15, 0.0])
    moving = t < 5.0
    return (sphere(start + velocity * min(t, 5.0), 0.06, 1, velocity * moving),)


def _frozen_run(safety: SafetyLayer | None) -> tuple[Any, list[float]]:
    # The feed freezes at 1.0 s and comes back at 2.5 s; the truth moves on.
    feed, age = _frozen_feed(1.0, _crossing)
    thawed = lambda t: _crossing(t) if t >= 2.5 else feed(t)  # noqa: E731
    age_fn = lambda t: 0.0 if t >= 2.5 else age(t)  # noqa: E731
    p0, r0 = home_pose()
    model = RobotModel.from_description(UR5E)
    result = simulate(
        build_strategy("clik_repulsive", model), model, HOME, hold(p0, r0), thawed,
        duration_s=4.0, guard=_guard(), safety=safety, age_fn=age_fn,
    )  # fmt: skip
    truth = [
        ground_truth_clearance(q, _crossing(t))
        for t, q in zip(result.t[::5], result.q[::5], strict=True)
    ]
    return result, truth


def test_a_frozen_feed_does_not_park_the_arm_in_a_crossing_spheres_path() -> None:
    assert ground_truth_clearance(HOME, _crossing(2.4)) < 0.0, "at rest it is hit"
    _, raw_truth = _frozen_run(None)
    assert min(raw_truth) < 0.0, "the raw stale rule (stop where it is) is hit"
    result, truth = _frozen_run(_layer())
    assert min(truth) > 0.0
    stale = result.stale == 1.0
    assert stale.any() and not stale[-1]
    assert result.policy.stale_episodes == 1


def test_a_goal_inside_a_sphere_is_reported_blocked_and_the_arm_holds_still() -> None:
    # The goal itself lies inside a static sphere: no strategy can reach it.
    # The layer keeps the standoff; the task stops progressing; the policy
    # says so in words, counts it and holds the arm still.
    p0, r0 = home_pose()
    goal = p0 + np.array([0.0, -0.3, 0.0])
    ball = (sphere(goal, 0.06, 4),)
    model = RobotModel.from_description(UR5E)
    strategy = build_strategy("clik_repulsive", model)
    result = simulate(
        strategy, model, HOME, straight_line(p0, goal, r0, 2.0), lambda t: ball,
        duration_s=5.0, guard=_guard(), safety=_layer(),
    )  # fmt: skip
    clearance = [ground_truth_clearance(q, ball) for q in result.q[::5]]
    assert min(clearance) > 0.0
    policy = result.policy
    assert policy.blocked.episodes >= 1
    assert policy.blocked.blocked_s > 1.0
    held = np.flatnonzero(result.blocked == 1.0)
    # Within a quarter second of being held the arm is (nearly) at rest.
    assert np.abs(result.qd[held[0] + 125 :]).max() < 0.02


def test_dodging_a_passing_sphere_is_not_blocked() -> None:
    # Case 3's sphere crosses 45 mm from the held TCP: the strategy moves the
    # TCP away from its reference on purpose and comes back. That is not a
    # blocked task: the layer must not make it hold still (it would be
    # carried along by the sphere), and the goal is reached.
    scenario = load_scenario("case3")
    p0, r0 = home_pose_of_q(scenario.q0)
    model = RobotModel.from_description(UR5E)
    result = simulate(
        build_strategy("clik_repulsive", model), model, np.array(scenario.q0),
        hold(p0, r0), scenario.obstacles_at, duration_s=scenario.duration_s + 1.0,
        guard=_guard(), safety=_layer(),
    )  # fmt: skip
    assert result.policy.blocked.episodes == 0
    model = RobotModel.from_description(UR5E)
    model.update(result.q_end)
    assert np.linalg.norm(model.tcp_position() - p0) < 0.005


def _blocked_goal_policy() -> tuple[CyclePolicy, Callable[[float], TaskReference], Any]:
    """A goal inside a static sphere (as above), as a policy to step by hand."""
    p0, r0 = home_pose()
    goal = p0 + np.array([0.0, -0.3, 0.0])
    ball = (sphere(goal, 0.06, 4),)
    model = RobotModel.from_description(UR5E)
    model.update(HOME)
    policy = CyclePolicy(
        ControlStep(model, build_strategy("clik_repulsive", model)), _guard(), _layer()
    )
    policy.prepare()
    policy.reset(np.zeros(6))
    return policy, straight_line(p0, goal, r0, 2.0), ball


def test_decide_then_account_is_the_cycle_and_the_hold_acts_from_the_next() -> None:
    # The loop sends decide()'s command and runs account() after the send:
    # the same commands, blocked flags and events as cycle(), cycle by cycle.
    one, reference_fn, ball = _blocked_goal_policy()
    two, _, _ = _blocked_goal_policy()
    q_one, q_two = HOME.copy(), HOME.copy()
    qd_one, qd_two = np.zeros(6), np.zeros(6)
    blocked_at = None
    for k in range(2000):
        reference = reference_fn(k * DT)
        a = one.cycle(q_one, qd_one, ball, age_s=0.0, reference=reference, dt=DT)
        decided = two.decide(q_two, qd_two, ball, age_s=0.0, reference=reference, dt=DT)
        b = two.account(decided)
        np.testing.assert_array_equal(a.qd, b.qd)
        assert (a.blocked, a.events, a.kind) == (b.blocked, b.events, b.kind)
        # What decide() returns is sent before the bookkeeping: it carries
        # the blocked state the command was decided under.
        if b.blocked and blocked_at is None:
            blocked_at = k
            assert not decided.blocked
        q_one, qd_one = q_one + a.qd * DT, a.qd
        q_two, qd_two = q_two + b.qd * DT, b.qd
    assert blocked_at is not None, "the task was never blocked"
    assert one.blocked.episodes == two.blocked.episodes >= 1


def test_the_blocked_probe_is_not_counted_as_a_layer_cycle() -> None:
    # While blocked, the policy asks the layer whether the strategy's own
    # command would get through: a what-if that must not count as a cycle.
    policy, reference_fn, ball = _blocked_goal_policy()
    layer = policy.safety
    assert layer is not None
    q, qd = HOME.copy(), np.zeros(6)
    held = 0
    for k in range(2000):
        d = policy.cycle(q, qd, ball, age_s=0.0, reference=reference_fn(k * DT), dt=DT)
        held += d.blocked
        q, qd = q + d.qd * DT, d.qd
    assert held > 100
    assert layer.cycles == 2000
