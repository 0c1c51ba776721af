"""Task switching at the closest point (slides eqs. 1-4, LM + WLN, self pairs)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.geometry import compute_scene
from controller.loop import ControlStep
from controller.model import RobotModel
from controller.self_collision import SelfCollision, self_obstacle_id
from controller.simulate import simulate
from controller.strategies.base import KinematicState, TaskReference
from controller.strategies.params import Mode
from controller.strategies.task_switching import (
    TaskSwitching,
    TaskSwitchingParams,
    clamp_joint_limits,
    cut_off_distance,
    lm_step,
    switch_task,
    switching_gain,
    switching_gains,
)
from protocol.process.config import ConfigError
from protocol.world.robots import UR5E
from tests.support.references import task_reference
from tests.unit.controller.controller_cases import (
    DT,
    Array,
    ground_truth_clearance,
    load_params,
    sphere,
    straight_line,
)

MODEL = RobotModel.from_description(UR5E)
Q0 = np.array([0.0, -1.9, 1.9, -1.57, -1.57, 0.0])


def _state(q: Array, model: RobotModel = MODEL) -> KinematicState:
    model.update(q)
    return KinematicState.from_model(model)


# ------------------------------------------------------------ eq. 4
def test_switching_gain_is_eq_4() -> None:
    # Receding: 0 whatever the distance.
    assert switching_gain(0.001, 1e-6, 0.05, 5) == 0.0
    # d >= d_m: (d_m / d)^n, by hand: (0.05 / 0.1)^5 = 1/32.
    assert switching_gain(0.1, -1e-4, 0.05, 5) == pytest.approx(1.0 / 32.0)
    assert switching_gain(0.1, 0.0, 0.05, 5) == pytest.approx(1.0 / 32.0)
    assert switching_gain(0.15, -1e-4, 0.05, 2) == pytest.approx(1.0 / 9.0)
    # At the boundary and inside it: 1 (continuous at d_m).
    assert switching_gain(0.05, -1e-4, 0.05, 5) == 1.0
    assert switching_gain(0.02, -1e-4, 0.05, 5) == 1.0
    assert switching_gain(-0.01, -1e-4, 0.05, 5) == 1.0


def test_vectorised_gains_agree_and_cut_off() -> None:
    d_next = np.array([0.2, 0.1, 0.05, 0.01, -0.02, 0.1, 0.199, 0.1995])
    delta = np.array([-1, -1, -1, -1, -1, 1, -1, -1]) * 1e-4
    d_m = np.full(8, 0.05)
    d_cut = np.full(8, cut_off_distance(0.05, 5, 1e-3))
    lam = switching_gains(d_next, delta, d_m, 5, d_cut)
    for i in range(8):
        expected = switching_gain(float(d_next[i]), float(delta[i]), 0.05, 5)
        if d_next[i] >= d_cut[i]:
            expected = 0.0
        assert lam[i] == pytest.approx(expected, rel=1e-12)
    assert lam[0] == 0.0  # 0.2 m > d_cut = 0.199 m
    assert lam[6] > 0.0


def test_cut_off_distance_is_where_the_gain_reaches_lambda_cut() -> None:
    d_cut = cut_off_distance(0.05, 5, 1e-3)
    assert (0.05 / d_cut) ** 5 == pytest.approx(1e-3)
    assert d_cut == pytest.approx(0.05 * 1000**0.2)


# ------------------------------------------------------------ eq. 3
def test_switch_task_is_eq_3_with_the_pseudo_inverse() -> None:
    rng = np.random.default_rng(0)
    g = rng.normal(size=6)
    qd_nom = rng.normal(size=6)
    d_dot = float(g @ qd_nom)
    g_pinv = np.linalg.pinv(g[None, :])[:, 0]  # independent J^+
    for lam in (0.0, 0.3, 0.5, 1.0):
        expected = (
            -lam * g_pinv * d_dot + (np.eye(6) - lam * np.outer(g_pinv, g)) @ qd_nom
        )
        got = switch_task(qd_nom, g, d_dot, lam, epsilon=1e-3, lambda_max=1e-3)
        np.testing.assert_allclose(got, expected, atol=1e-12)
        # Distance rate (1 - 2 lambda) d_dot: mirrored at 1, stopped at 1/2.
        assert g @ got == pytest.approx((1 - 2 * lam) * d_dot, abs=1e-12)
        # The motion orthogonal to J_avoid is the nominal one.
        projector = np.eye(6) - np.outer(g, g) / (g @ g)
        np.testing.assert_allclose(projector @ got, projector @ qd_nom, atol=1e-12)


def test_switch_task_with_a_zero_avoidance_jacobian_is_nominal() -> None:
    qd_nom = np.arange(6.0)
    np.testing.assert_array_equal(
        switch_task(qd_nom, np.zeros(6), -1.0, 1.0, epsilon=1e-3, lambda_max=1e-3),
        qd_nom,
    )
    # Below epsilon the pseudo-inverse is damped: finite, smaller than 1/|g|.
    g = np.full(6, 1e-9)
    out = switch_task(qd_nom, g, -1.0, 1.0, epsilon=1e-3, lambda_max=1e-3)
    assert np.all(np.isfinite(out))


# ------------------------------------------------------------ LM, WLN
def test_lm_step_is_sugiharas_damped_normal_equations() -> None:
    kin = _state(Q0 + 0.1)
    rng = np.random.default_rng(1)
    rhs = rng.normal(size=6)
    e = np.array([0.1, 0.0, -0.05, 0.02, 0.0, 0.0])
    w_e = np.ones(6)
    step, w_n = lm_step(kin.J, rhs, e, w_e, 1e-3)
    assert w_n == pytest.approx(0.5 * (0.01 + 0.0025 + 0.0004) + 1e-3)
    # Independent: Tikhonov least squares [J; sqrt(W_N) I] x = [rhs; 0].
    stacked = np.vstack([kin.J, math.sqrt(w_n) * np.eye(6)])
    reference = np.linalg.lstsq(stacked, np.concatenate([rhs, np.zeros(6)]), rcond=None)
    np.testing.assert_allclose(step, reference[0], atol=1e-10)
    # W_E weighs rows: a zero weight ignores that row.
    w_e = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 0.0])
    step, _ = lm_step(kin.J, rhs, np.zeros(6), w_e, 1e-3)
    stacked = np.vstack([kin.J[:5], math.sqrt(1e-3) * np.eye(6)])
    reference = np.linalg.lstsq(
        stacked, np.concatenate([rhs[:5], np.zeros(6)]), rcond=None
    )
    np.testing.assert_allclose(step, reference[0], atol=1e-10)


def test_lm_step_exists_at_a_singularity() -> None:
    kin = _state(np.array([0.0, -1.9, 0.0, -1.57, -1.57, 0.0]))  # elbow stretched
    step, _ = lm_step(kin.J, np.ones(6), np.zeros(6), np.ones(6), 1e-3)
    assert np.all(np.isfinite(step))


def test_wln_clamp_stops_joints_leaving_their_range() -> None:
    q = np.array([0.0, 0.99, -0.99, 0.5, 0.0, 0.0])
    q_min, q_max = np.full(6, -1.0), np.full(6, 1.0)
    qd = np.array([1.0, 10.0, -10.0, -10.0, 1.0, -1.0])
    out = clamp_joint_limits(qd, q, q_min, q_max, 0.002)
    # Joint 1 would pass q_max moving up, joint 2 q_min moving down.
    np.testing.assert_array_equal(out, [1.0, 0.0, 0.0, -10.0, 1.0, -1.0])
    # Moving back into the range from outside is allowed.
    outside = np.array([0.0, 1.2, -1.2, 0.0, 0.0, 0.0])
    back = np.array([0.0, -1.0, 1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(
        clamp_joint_limits(back, outside, q_min, q_max, 0.002), back
    )


# ------------------------------------------------------------ parameters
def test_defaults_and_text_overrides() -> None:
    p = TaskSwitchingParams()
    assert p.n == 5  # the slides
    assert (p.mode, p.self_collision) == (Mode.SIX_DOF, True)
    q = load_params(
        TaskSwitchingParams,
        "task_switching",
        {"n": "3", "d_m": "0.04", "self_collision": "false"},
        text=True,
    )
    assert (q.n, q.d_m, q.self_collision) == (3, 0.04, False)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("n", 2.5),
        ("n", 0),
        ("n", True),
        ("d_m", 0.0),
        ("d_m_self", -0.1),
        ("dd_rate", 0.0),
        ("lambda_cut", 1.0),
        ("lambda_cut", 0.0),
        ("k_ep", -1.0),
        ("k_recover", -1.0),
        ("w_n_bar", math.nan),
        ("epsilon", "soon"),
        ("self_collision", "maybe"),
        ("telepathy", 1),
    ],
)
def test_bad_parameters_name_the_key(key: str, value: object) -> None:
    with pytest.raises(ConfigError) as caught:
        load_params(TaskSwitchingParams, "task_switching", {key: value})
    assert caught.value.key == f"controller.strategy.task_switching.{key}"


# ------------------------------------------------------------ the strategy
def _approach(kin: KinematicState, towards: Array, speed: float) -> TaskReference:
    """A reference moving the TCP towards a point at ``speed``, holding R."""
    direction = (towards - kin.p) / np.linalg.norm(towards - kin.p)
    return task_reference(kin.p, speed * direction, kin.R)


def test_far_obstacle_gives_the_nominal_lm_step() -> None:
    strategy = TaskSwitching(MODEL, TaskSwitchingParams(self_collision=False))
    kin = _state(Q0)
    reference = task_reference(kin.p + 0.01, [0.05, 0.0, 0.0], kin.R)
    result = strategy.step(
        kin, reference, compute_scene(MODEL, [sphere([2, 2, 2])]), DT
    )
    e = result.e
    assert e is not None
    expected, _ = lm_step(
        kin.J,
        reference.x_dot + np.array([10.0] * 3 + [30.0] * 3) * e,
        e,
        np.ones(6),
        1e-3,
    )
    np.testing.assert_allclose(result.qd, expected, atol=1e-12)
    assert result.a_v == 0.0


def test_obstacle_in_the_way_is_mirrored_inside_d_m() -> None:
    strategy = TaskSwitching(
        MODEL, TaskSwitchingParams(self_collision=False, k_recover=0.0)
    )
    kin = _state(Q0)
    centre = kin.p + np.array([0.0, 0.0, -(0.045 + 0.05 + 0.03)])  # d = 0.03 < d_m
    scene = compute_scene(MODEL, [sphere(centre)])
    reference = _approach(kin, centre, 0.1)
    result = strategy.step(kin, reference, scene, DT)
    assert result.a_v == 1.0
    pair = scene[scene.argmin()]
    g = pair.normal @ pair.J_p
    # The nominal approaches; the command recedes at the same rate (lambda = 1).
    assert g @ result.qd_nominal < 0.0
    assert g @ result.qd == pytest.approx(-(g @ result.qd_nominal), rel=1e-9)
    assert result.critical_obstacle == 1


def test_recovery_pushes_back_to_d_m_while_holding() -> None:
    # Holding robot, static obstacle 2 cm inside d_m: eq. 3 alone does
    # nothing (Delta d = 0); the recovery term opens at k_recover (d_m - d).
    kin = _state(Q0)
    centre = kin.p + np.array([0.0, 0.0, -(0.045 + 0.05 + 0.03)])
    scene = compute_scene(MODEL, [sphere(centre)])
    pair = scene[scene.argmin()]
    g = pair.normal @ pair.J_p
    hold = task_reference(kin.p, np.zeros(3), kin.R)
    paper = TaskSwitching(
        MODEL, TaskSwitchingParams(self_collision=False, k_recover=0.0)
    )
    result = paper.step(kin, hold, scene, DT)
    assert g @ result.qd == pytest.approx(0.0, abs=1e-12)
    ours = TaskSwitching(
        MODEL, TaskSwitchingParams(self_collision=False, k_recover=4.0)
    )
    result = ours.step(kin, hold, scene, DT)
    assert result.a_v == 1.0
    assert g @ result.qd == pytest.approx(4.0 * (0.05 - pair.d), rel=1e-9)


def test_between_d_m_and_d_cut_the_gain_is_d_m_over_d_to_the_n() -> None:
    strategy = TaskSwitching(MODEL, TaskSwitchingParams(self_collision=False))
    kin = _state(Q0)
    centre = kin.p + np.array([0.0, 0.0, -(0.045 + 0.05 + 0.1)])  # d = 0.1
    scene = compute_scene(MODEL, [sphere(centre)])
    result = strategy.step(kin, _approach(kin, centre, 0.1), scene, DT)
    pair = scene[scene.argmin()]
    g = pair.normal @ pair.J_p
    d_next = pair.d + float(g @ result.qd_nominal) * DT
    assert result.a_v == pytest.approx((0.05 / d_next) ** 5, rel=1e-9)
    assert g @ result.qd == pytest.approx(
        (1 - 2 * result.a_v) * (g @ result.qd_nominal), rel=1e-6
    )
    # Receding instead: lambda = 0, nominal.
    away = strategy.step(kin, _approach(kin, 2 * kin.p - centre, 0.1), scene, DT)
    np.testing.assert_array_equal(away.qd, away.qd_nominal)


def test_the_rate_limit_caps_delta_d_in_the_first_term() -> None:
    params = TaskSwitchingParams(self_collision=False, dd_rate=0.01)
    kin = _state(Q0)
    centre = kin.p + np.array([0.0, 0.0, -(0.045 + 0.05 + 0.03)])
    scene = compute_scene(MODEL, [sphere(centre, velocity=[0.0, 0.0, 0.5])])
    reference = task_reference(kin.p, np.zeros(3), kin.R)
    result = TaskSwitching(MODEL, params).step(kin, reference, scene, DT)
    pair = scene[scene.argmin()]
    g = pair.normal @ pair.J_p
    d_dot = float(g @ result.qd_nominal) - float(pair.normal @ pair.obstacle_velocity)
    assert d_dot < -0.01  # the obstacle closes at 0.5 m/s
    expected = switch_task(
        result.qd_nominal, g, -0.01, 1.0, epsilon=1e-3, lambda_max=1e-3
    )
    np.testing.assert_allclose(result.qd, expected, atol=1e-12)


def test_the_closest_approaching_pair_acts_not_a_closer_receding_one() -> None:
    strategy = TaskSwitching(MODEL, TaskSwitchingParams(self_collision=False))
    kin = _state(Q0)
    below = kin.p + np.array([0.0, 0.0, -(0.045 + 0.05 + 0.02)])  # d = 0.02, receding
    ahead = kin.p + np.array([0.0, 0.045 + 0.05 + 0.06, 0.0])  # d = 0.06
    scene = compute_scene(
        MODEL, [sphere(below, ident=1), sphere(ahead, ident=2, velocity=[0, -0.2, 0])]
    )
    reference = task_reference(kin.p, [0.0, 0.0, 0.05], kin.R)  # up: away from 1
    result = strategy.step(kin, reference, scene, DT)
    assert result.critical_obstacle == 2
    assert result.a_v > 0.0
    assert result.d_min == pytest.approx(scene.d_min)  # obstacle 1's pair


@pytest.mark.parametrize(
    ("mode", "rows"),
    [(Mode.SCHOENFLIES, slice(3, 5)), (Mode.FIXED_ORIENTATION, slice(3, 6))],
)
def test_modes_ii_and_iii_leave_the_orientation_rates_nominal(
    mode: Mode, rows: slice
) -> None:
    strategy = TaskSwitching(
        MODEL, TaskSwitchingParams(mode=mode, self_collision=False)
    )
    kin = _state(Q0 + 0.05)
    centre = kin.p + np.array([0.02, 0.0, -(0.045 + 0.05 + 0.03)])
    scene = compute_scene(MODEL, [sphere(centre)])
    result = strategy.step(kin, _approach(kin, centre, 0.1), scene, DT)
    assert result.a_v > 0.5
    assert result.saturation == 1.0
    np.testing.assert_allclose(
        kin.J[rows] @ result.qd, kin.J[rows] @ result.qd_nominal, atol=1e-9
    )
    assert not np.allclose(result.qd, result.qd_nominal)
    # Mode I may change them.
    free = TaskSwitching(MODEL, TaskSwitchingParams(self_collision=False))
    result_i = free.step(kin, _approach(kin, centre, 0.1), scene, DT)
    assert not np.allclose(
        kin.J[3:] @ result_i.qd, kin.J[3:] @ result_i.qd_nominal, atol=1e-6
    )


def _close_self_configuration() -> tuple[Array, int]:
    """A q with a kept self pair at 5-15 mm, and that pair's index."""
    sc = SelfCollision.for_model(MODEL)
    rng = np.random.default_rng(2)
    for _ in range(5000):
        q = rng.uniform(-math.pi, math.pi, 6)
        MODEL.update(q)
        scene = sc.scene()
        near = np.flatnonzero((scene.d > 0.005) & (scene.d < 0.015))
        if near.size and scene.d.min() > 0.005:
            return q, int(near[0])
    pytest.fail("no close self configuration found")


def test_self_pairs_switch_the_task_like_obstacles() -> None:
    q, i = _close_self_configuration()
    kin = _state(q)
    sc = SelfCollision.for_model(MODEL, q_start=q)
    scene = sc.scene()
    g = scene.gradient_rows([i])[0]
    # A reference whose LM step drives the pair together: x_dot = J (-g).
    x_dot = kin.J @ (-0.5 * g / np.linalg.norm(g))
    reference = TaskReference(kin.p, kin.R, x_dot[:3], x_dot[3:])
    with_self = compute_scene(MODEL, [], sc)
    on = TaskSwitching(MODEL).step(kin, reference, with_self, DT)
    off = TaskSwitching(MODEL, TaskSwitchingParams(self_collision=False)).step(
        kin, reference, with_self, DT
    )
    bare = TaskSwitching(MODEL).step(kin, reference, compute_scene(MODEL, []), DT)
    np.testing.assert_array_equal(bare.qd, off.qd)  # no set in the scene: none
    assert g @ off.qd < 0.0  # without self collision the pair closes
    assert on.critical_obstacle == self_obstacle_id(int(scene.b[i]))
    assert on.critical_capsule == MODEL.capsule_names[int(scene.a[i])]
    assert on.a_v == 1.0
    assert g @ on.qd > 0.0  # mirrored: the pair opens
    assert on.d_min == math.inf  # d_min stays the obstacle clearance


def test_the_step_selects_one_self_pair_set_and_delivers_it() -> None:
    model = RobotModel.from_description(UR5E)
    model.update(Q0)
    step = ControlStep(model, TaskSwitching(model))
    step.prepare()
    own = step.self_collision
    assert own.model is model and len(own.a) > 0
    q, _ = _close_self_configuration()
    hold = TaskReference(model.tcp_position(), model.tcp_rotation(), *np.zeros((2, 3)))
    step.compute(q, (), hold, DT)
    scene = step.last_scene
    assert scene is not None and scene.self_pairs is not None
    assert step.self_collision is own  # selected once, at the start q
    np.testing.assert_array_equal(scene.self_pairs.d, own.scene().d)


# ------------------------------------------------------------ closed loop
def test_static_sphere_on_the_path_is_passed_at_a_standoff() -> None:
    # Case 2 in miniature: the TCP crosses a sphere placed on its line.
    model = RobotModel.from_description(UR5E)
    kin = _state(Q0, model)
    start, goal = kin.p.copy(), kin.p + np.array([0.0, 0.4, 0.0])
    obstacle = (sphere(kin.p + np.array([0.0, 0.2, -0.02])),)
    result = simulate(
        TaskSwitching(model),
        model,
        Q0,
        straight_line(start, goal, kin.R, 3.0),
        lambda t: obstacle,
        duration_s=4.0,
    )
    clearance = [ground_truth_clearance(q, obstacle) for q in result.q[::5]]
    assert min(clearance) > 0.04  # near d_m 2^(1/5) = 0.057, never inside
    assert float(result.a_v.max()) > 0.5
    model.update(result.q_end)
    assert np.linalg.norm(model.tcp_position() - goal) < 1e-3
