"""The paper's CLIK + repulsive velocity strategy (§2): equations, modes, rollouts."""

from __future__ import annotations

import itertools
import math
from dataclasses import fields

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from controller import native
from controller.geometry import compute_scene
from controller.loop import ControlStep
from controller.model import RobotModel
from controller.simulate import SimulationResult, simulate
from controller.strategies.base import KinematicState, TaskReference
from controller.strategies.clik import (
    activation,
    damping_factor,
    dls_solve,
    saturate,
    task_error,
)
from controller.strategies.clik_repulsive import (
    ClikRepulsive,
    ClikRepulsiveParams,
    influence_radius,
    repulsion_solve,
)
from controller.strategies.params import (
    Mode,
)
from protocol.process.config import ConfigError
from protocol.world.robots import UR5E, get_description
from protocol.world.scenario_file import load_scenario
from tests.support.references import task_reference
from tests.unit.controller.controller_cases import (
    DT,
    HOME,
    Array,
    ground_truth_clearance,
    hold,
    home_pose,
    load_params,
    moving_sphere,
    rotation_angle,
    sphere,
    straight_line,
)
from tests.unit.controller.test_kernels import _obstacles, _random_q

MODEL = RobotModel.from_description(UR5E)
PARAMS = ClikRepulsiveParams()


def _state(q: Array, model: RobotModel = MODEL) -> KinematicState:
    model.update(q)
    return KinematicState.from_model(model)


# ------------------------------------------------------------ parameters
def test_defaults_are_table_1_with_the_simulated_gains_of_table_3() -> None:
    p = ClikRepulsiveParams()
    assert (p.r_inf, p.r_sup, p.v_inf, p.v_sup) == (0.15, 0.20, 0.1, 0.5)
    assert (p.lambda_max, p.epsilon, p.theta_dot_max) == (1e-3, 1e-3, math.pi)
    assert (p.v_rep, p.k_ep, p.k_er) == (2.0, 10.0, 30.0)
    assert p == ClikRepulsiveParams.paper_simulated()
    assert p.mode is Mode.SIX_DOF


def test_real_robot_gains_of_table_3() -> None:
    p = ClikRepulsiveParams.paper_real()
    assert (p.v_rep, p.k_ep, p.k_er) == (1.0, 1.0, 0.16)
    assert (p.r_inf, p.lambda_max, p.theta_dot_max) == (0.15, 1e-3, math.pi)
    assert (
        ClikRepulsiveParams.paper_real(mode=Mode.SCHOENFLIES).mode is Mode.SCHOENFLIES
    )


def _load(table: dict[str, object], *, text: bool = False) -> ClikRepulsiveParams:
    return load_params(ClikRepulsiveParams, "clik_repulsive", table, text=text)


def test_table_overrides_the_defaults_by_the_one_rule() -> None:
    p = _load({"k_ep": "2.5", "v_rep": "1", "use_surface_distance": "false"}, text=True)
    assert (p.k_ep, p.v_rep, p.use_surface_distance) == (2.5, 1.0, False)
    assert isinstance(_load({"v_rep": 1}).v_rep, float)
    assert _load({}) == ClikRepulsiveParams()
    real = _load({"v_rep": 1.0, "k_ep": 1.0, "k_er": 0.16})
    assert real == ClikRepulsiveParams.paper_real()


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ({"bogus": 1}, "bogus"),
        ({"k_ep": "fast"}, "k_ep"),
        ({"k_ep": True}, "k_ep"),
        ({"k_ep": -1.0}, "k_ep"),
        ({"epsilon": 0}, "epsilon"),
        ({"r_sup": 0.1}, "r_sup"),
        ({"v_sup": 0.05}, "v_sup"),
        ({"d_full": 0.15}, "d_full"),
        ({"v_rep": math.nan}, "v_rep"),
        ({"use_surface_distance": "maybe"}, "use_surface_distance"),
        ({"use_surface_distance": 1}, "use_surface_distance"),
        ({"push_epsilon": 0.0}, "push_epsilon"),
        ({"push_damping": "yes"}, "push_damping"),
    ],
)
def test_a_bad_table_names_the_key_at_fault(table: dict[str, object], key: str) -> None:
    with pytest.raises(ConfigError) as caught:
        _load(table)
    assert caught.value.key == f"controller.strategy.clik_repulsive.{key}"


def test_every_field_but_the_mode_is_a_table_key() -> None:
    names = {f.name for f in fields(ClikRepulsiveParams)} - {"mode"}
    table = {name: getattr(PARAMS, name) for name in names}
    assert _load(table) == PARAMS


# ------------------------------------------------------------ eq. 2
def test_damping_factor_schedule() -> None:
    eps, lam_max = 1e-3, 1e-3
    assert damping_factor(eps, eps, lam_max) == 0.0
    assert damping_factor(1.0, eps, lam_max) == 0.0
    assert damping_factor(0.0, eps, lam_max) == lam_max
    # lambda^2 = (1 - (sigma/eps)^2) lambda_max^2
    assert damping_factor(0.5 * eps, eps, lam_max) ** 2 == pytest.approx(
        0.75 * lam_max**2
    )
    values = [damping_factor(s, eps, lam_max) for s in np.linspace(0, eps, 50)]
    assert all(a >= b for a, b in itertools.pairwise(values))
    assert damping_factor(eps * (1 - 1e-9), eps, lam_max) < 1e-4 * lam_max  # continuous


def _dls_reference(
    a: Array, b: Array, eps: float, lam_max: float
) -> tuple[Array, float]:
    """eq. 2 through the SVD, independent of the module."""
    u, s, vt = np.linalg.svd(a, full_matrices=False)
    sigma_min = s[-1] if a.shape[0] <= a.shape[1] else 0.0
    lam = 0.0 if sigma_min >= eps else lam_max * math.sqrt(1 - (sigma_min / eps) ** 2)
    gain = np.divide(s, s * s + lam * lam, out=np.zeros_like(s), where=s > 0)
    return vt.T @ (gain * (u.T @ b)), lam


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from([3, 5, 6]),
    arrays(np.float64, (6, 6), elements=st.floats(-1, 1)),
    arrays(np.float64, (6,), elements=st.floats(-1, 1)),
    st.sampled_from([0, 1, 2, 3]),
)
def test_dls_solve_matches_the_svd_reference(
    rows: int, matrix: Array, rhs: Array, deficiency: int
) -> None:
    a = matrix[:rows].copy()
    for i in range(min(deficiency, rows - 1)):
        a[i + 1] = a[0] * (i + 2)  # repeat rows: rank deficient
    b = rhs[:rows]
    x, lam = dls_solve(a, b, 1e-3, 1e-3)
    expected, expected_lam = _dls_reference(a, b, 1e-3, 1e-3)
    assert lam == pytest.approx(expected_lam, abs=1e-8)
    scale = max(1.0, float(np.linalg.norm(expected)))
    np.testing.assert_allclose(x, expected, atol=1e-6 * scale)


def test_dls_stays_bounded_at_singular_configurations() -> None:
    # Wrist aligned (q5 = 0: axes of joints 4 and 6 parallel) and elbow
    # stretched (q3 = 0): sigma_min(J) ~ 0, so lambda = lambda_max and
    # |J* b| <= |b| / (2 lambda) (since sigma / (sigma^2 + lambda^2) <= 1/2lambda).
    for joint in (4, 2):
        q = HOME.copy()
        q[joint] = 0.0
        kin = _state(q)
        assert np.linalg.svd(kin.J, compute_uv=False)[-1] < 1e-9
        b = np.array([0.1, -0.2, 0.1, 0.5, -0.3, 0.2])
        x, lam = dls_solve(kin.J, b, 1e-3, 1e-3)
        assert lam == pytest.approx(1e-3)
        assert np.all(np.isfinite(x))
        assert np.linalg.norm(x) <= np.linalg.norm(b) / (2 * lam) * (1 + 1e-9)
        # The strategy saturates that into the joint limit, direction kept.
        p, r = kin.p, kin.R
        reference = task_reference(p + np.array([0.02, 0.0, 0.0]), [0.1, 0.0, 0.0], r)
        result = ClikRepulsive(MODEL).step(kin, reference, compute_scene(MODEL, []), DT)
        assert np.all(np.isfinite(result.qd))
        assert np.max(np.abs(result.qd)) <= math.pi * (1 + 1e-12)
        assert result.damping == pytest.approx(1e-3)


# ------------------------------------------------------------ push-gain damping
def _repulsion_reference(
    j_m: Array, normal: Array, speed: float, push_epsilon: float
) -> tuple[Array, float, bool]:
    """The push-gain damped repulsion term, independent of the module.

    ``alpha`` through the SVD of ``J_M`` (with Table 1's eq. 2 damping). The
    term: where ``lambda_p = 0``, eq. 2 for the point Jacobian projected into
    the null space of the mode's rows, ``J~ = J_0p (I - J_c^+ J_c)``, through
    its SVD (what damping only the push rows amounts to); otherwise the Gram
    form with ``lambda_p`` on every row and ``lambda_a`` on the push rows.

    Returns:
        ``qd_o``, ``alpha`` and whether ``lambda_p = 0``.
    """
    u, s, vt = np.linalg.svd(j_m, full_matrices=False)
    lam_p2 = 0.0 if s[-1] >= 1e-3 else 1e-6 * (1 - (s[-1] / 1e-3) ** 2)
    n_tilde = np.zeros(j_m.shape[0])
    n_tilde[:3] = normal
    c = u.T @ n_tilde
    alpha = 1.0 / math.sqrt(float(np.sum(c * c / (s * s + lam_p2))))
    lam_a2 = max(0.0, push_epsilon**2 - alpha**2)
    if lam_p2 > 0.0:
        weights = np.full(j_m.shape[0], lam_p2)
        weights[:3] += lam_a2
        gram = j_m @ j_m.T + np.diag(weights)
        return j_m.T @ np.linalg.inv(gram) @ (speed * n_tilde), alpha, False
    j_c = j_m[3:]
    projected = j_m[:3] @ (np.eye(j_m.shape[1]) - np.linalg.pinv(j_c) @ j_c)
    u, s, vt = np.linalg.svd(projected, full_matrices=False)
    gain = np.divide(s, s * s + lam_a2, out=np.zeros_like(s), where=s > 0)
    return vt.T @ (gain * (u.T @ (speed * normal))), alpha, True


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from([3, 5, 6]),
    arrays(np.float64, (6, 6), elements=st.floats(-1, 1)),
    arrays(np.float64, (3,), elements=st.floats(-1, 1)),
    st.sampled_from(list(itertools.product([1.0, 0.1, 1e-2, 1e-4], [0, 1, 2]))),
    st.floats(0.0, 2.0),
)
def test_repulsion_term_matches_the_svd_reference_and_its_bound(
    rows: int,
    matrix: Array,
    direction: Array,
    shape: tuple[float, int],
    speed: float,
) -> None:
    scale, deficiency = shape
    a = matrix[:rows].copy()
    a[:3] *= scale  # a point that moves little: small push gains
    for i in range(deficiency):
        a[i + 1] = a[0] * (i + 2)  # repeated rows: rank deficient
    norm = float(np.linalg.norm(direction))
    if norm < 1e-3:
        return
    normal = direction / norm
    qd, lam, alpha = repulsion_solve(a, normal, speed, PARAMS)
    expected, expected_alpha, exact_rows = _repulsion_reference(
        a, normal, speed, PARAMS.push_epsilon
    )
    assert alpha == pytest.approx(expected_alpha, rel=1e-6)
    np.testing.assert_allclose(qd, expected, atol=1e-7 * max(1.0, speed / alpha))
    if exact_rows or rows == 3:
        # |qd_o| <= (sqrt(5) / 2) speed / push_epsilon, whatever J_M.
        bound = math.sqrt(5) / 2 * speed / PARAMS.push_epsilon
        assert np.linalg.norm(qd) <= bound * (1 + 1e-9)
    if exact_rows and rows > 3:
        np.testing.assert_allclose(a[3:] @ qd, 0.0, atol=1e-9 * max(1.0, speed / alpha))
    if alpha >= PARAMS.push_epsilon:  # a well-served push: eq. 2 as the paper has it
        n_tilde = np.zeros(rows)
        n_tilde[:3] = normal
        paper, lam_p = dls_solve(a, speed * n_tilde, 1e-3, 1e-3)
        # (+ 1e-300: at speed 0 both are zeros of either sign, and a subnormal
        # speed keeps only a few significant bits in either path)
        atol = 1e-12 * speed / alpha + 1e-300
        np.testing.assert_allclose(qd, paper, rtol=1e-12, atol=atol)
        assert lam == lam_p


def test_push_damping_off_is_eq_2() -> None:
    kin = _state(HOME + np.array([0.0, 0.1, -0.2, 0.1, 0.3, 0.0]))
    j_0p = kin.J[:3] * 1e-3  # a point that can barely move: damped if on
    normal = np.array([0.0, 0.6, 0.8])
    paper = ClikRepulsiveParams(push_damping=False)
    qd, lam, alpha = repulsion_solve(j_0p, normal, 1.5, paper)
    expected, expected_lam = dls_solve(j_0p, 1.5 * normal, 1e-3, 1e-3)
    np.testing.assert_allclose(qd, expected, rtol=1e-12)
    assert lam == expected_lam
    assert alpha < 1e-2
    damped, damped_lam, _ = repulsion_solve(j_0p, normal, 1.5, PARAMS)
    assert damped_lam > 0.95 * PARAMS.push_epsilon
    assert np.linalg.norm(damped) < 1e-2 * np.linalg.norm(expected)


# ------------------------------------------------------------ eq. 8
@settings(max_examples=200, deadline=None)
@given(
    arrays(np.float64, (3,), elements=st.floats(-3, 3)),
    arrays(np.float64, (3,), elements=st.floats(-3, 3)),
)
def test_orientation_error_is_half_the_sum_of_cross_products(
    rv: Array, rv_d: Array
) -> None:
    r = pin.exp3(rv)
    r_d = pin.exp3(rv_d)
    e = task_error(np.zeros(3), r, np.ones(3), r_d)
    expected = 0.5 * sum(np.cross(r[:, c], r_d[:, c]) for c in range(3))
    np.testing.assert_allclose(e[3:], expected, atol=1e-12)
    np.testing.assert_array_equal(e[:3], np.ones(3))  # e_p = P_d - P


def test_orientation_error_points_towards_the_desired_rotation() -> None:
    # A small rotation R_d = exp(theta u) R: e_r ~ theta u, so +K e turns R
    # towards R_d (the convergent sign).
    r = pin.exp3(np.array([0.3, -0.2, 0.1]))
    u = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    r_d = pin.exp3(1e-4 * u) @ r
    e = task_error(np.zeros(3), r, np.zeros(3), r_d)
    np.testing.assert_allclose(e[3:], 1e-4 * u, rtol=1e-6)


def test_clik_converges_with_the_chosen_error_sign() -> None:
    p0, r0 = home_pose()
    target_r = pin.exp3(np.array([0.0, 0.1, 0.05])) @ r0
    target_p = p0 + np.array([0.03, -0.04, 0.02])
    reference = task_reference(target_p, np.zeros(3), target_r)
    result = simulate(
        ClikRepulsive(MODEL),
        MODEL,
        HOME,
        lambda t: reference,
        lambda t: (),
        duration_s=2.0,
    )
    assert np.linalg.norm(result.p_tcp[-1] - target_p) < 1e-6
    assert rotation_angle(result.R_tcp[-1], target_r) < 1e-6


# ------------------------------------------------------------ r, a_v, saturation
@pytest.mark.parametrize(
    ("speed", "radius"),
    [(0.0, 0.15), (0.1, 0.15), (0.2, 0.1625), (0.3, 0.175), (0.5, 0.2), (2.0, 0.2)],
)
def test_influence_radius_is_linear_between_the_table_1_bounds(
    speed: float, radius: float
) -> None:
    assert influence_radius(speed, PARAMS) == pytest.approx(radius)
    vector = influence_radius(np.array([speed, speed]), PARAMS)
    np.testing.assert_allclose(vector, [radius, radius])


def test_activation_is_smooth_and_bounded() -> None:
    r, d_full = 0.15, 0.05
    assert activation(r, r, d_full) == 0.0
    assert activation(0.3, r, d_full) == 0.0
    assert activation(d_full, r, d_full) == 1.0
    assert activation(-0.01, r, d_full) == 1.0  # penetrating: full push-out
    assert activation(0.10, r, d_full) == pytest.approx(0.5)
    grid = np.linspace(-0.02, 0.2, 500)
    values = np.array([activation(float(d), r, d_full) for d in grid])
    assert np.all(np.diff(values) <= 1e-15)  # non-increasing
    # C1: one-sided slopes vanish at both ends of the ramp.
    h = 1e-6
    assert abs(activation(r - h, r, d_full)) / h < 1e-3
    assert abs(1 - activation(d_full + h, r, d_full)) / h < 1e-3


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, (6,), elements=st.floats(-50, 50)))
def test_saturation_preserves_direction_and_bounds_every_joint(qd: Array) -> None:
    limit = np.array([math.pi, math.pi, math.pi, 2.0, 2.0, 1.0])
    out, scale = saturate(qd, limit)
    assert np.all(np.abs(out) <= limit * (1 + 1e-12))
    assert 0.0 < scale <= 1.0
    np.testing.assert_allclose(out, scale * qd)
    if np.any(np.abs(qd) > limit):
        assert np.max(np.abs(out) / limit) == pytest.approx(1.0)
    else:
        assert scale == 1.0
        assert out is qd


def test_joint_limit_is_the_smaller_of_theta_dot_max_and_the_robot() -> None:
    strategy = ClikRepulsive(MODEL, ClikRepulsiveParams(theta_dot_max=2.0))
    np.testing.assert_array_equal(strategy.joint_speed_limit, np.full(6, 2.0))
    strategy = ClikRepulsive(MODEL, ClikRepulsiveParams(theta_dot_max=10.0))
    np.testing.assert_array_equal(strategy.joint_speed_limit, UR5E.qd_max)


# ------------------------------------------------------------ the step
def _pure_clik(kin: KinematicState, reference_p: Array, reference_r: Array) -> Array:
    """q_dot = J^-1 (x_dot + K e) at a regular q (lambda = 0), saturated."""
    e_p = reference_p - kin.p
    e_r = 0.5 * sum(np.cross(kin.R[:, c], reference_r[:, c]) for c in range(3))
    v = np.concatenate([[0.05, 0.0, 0.0] + 10.0 * e_p, 30.0 * e_r])
    qd = np.linalg.solve(kin.J, v)
    ratio = np.max(np.abs(qd)) / math.pi
    return qd / ratio if ratio > 1 else qd


def test_no_obstacle_output_is_the_pure_clik_output() -> None:
    kin = _state(HOME + np.array([0.1, -0.1, 0.1, 0.2, -0.1, 0.3]))
    p_d = kin.p + np.array([0.01, 0.02, -0.01])
    r_d = pin.exp3(np.array([0.02, 0.0, -0.01])) @ kin.R
    reference = task_reference(p_d, [0.05, 0.0, 0.0], r_d)
    result = ClikRepulsive(MODEL).step(kin, reference, compute_scene(MODEL, []), DT)
    np.testing.assert_allclose(result.qd, _pure_clik(kin, p_d, r_d), atol=1e-10)
    np.testing.assert_array_equal(result.qd, result.qd_nominal)
    assert (result.a_v, result.critical_capsule, result.d_min) == (0.0, None, math.inf)


def test_obstacles_out_of_range_change_nothing() -> None:
    kin = _state(HOME)
    reference = task_reference(kin.p + 0.01, [0.05, 0.0, 0.0], kin.R)
    alone = ClikRepulsive(MODEL).step(kin, reference, compute_scene(MODEL, []), DT)
    far = compute_scene(MODEL, [sphere([3.0, 3.0, 3.0]), sphere([-3.0, 0, 1], ident=2)])
    result = ClikRepulsive(MODEL).step(kin, reference, far, DT)
    np.testing.assert_array_equal(result.qd, alone.qd)
    assert result.a_v == 0.0
    assert result.d_min == pytest.approx(far.d_min)
    assert result.critical_obstacle in (1, 2)


@pytest.mark.parametrize("mode", list(Mode))
def test_the_repulsion_term_imposes_the_mode_constraints(mode: Mode) -> None:
    params = ClikRepulsiveParams(mode=mode, v_rep=0.05)  # small: no saturation
    kin = _state(HOME + np.array([0.0, 0.1, -0.2, 0.1, 0.3, 0.0]))
    reference = task_reference(kin.p, np.zeros(3), kin.R)
    segments = MODEL.capsule_segments()
    near = segments.p1[6] + np.array([0.0, 0.0, -0.12])  # under the wrist
    scene = compute_scene(MODEL, [sphere(near)])
    result = ClikRepulsive(MODEL, params).step(kin, reference, scene, DT)
    assert result.saturation == 1.0
    assert result.a_v > 0.0
    qd_o = result.qd - result.qd_nominal
    index = next(i for i, p in enumerate(scene) if p.capsule == result.critical_capsule)
    pair = scene[index]
    x_dot_o = result.a_v * params.v_rep * pair.normal
    # J_M qd_o = [x_dot_o; 0] (eqs. 7, 9-10, 11-12): the critical point moves
    # at the repulsive velocity and the constrained TCP rotations are zero.
    np.testing.assert_allclose(pair.J_p @ qd_o, x_dot_o, atol=1e-9)
    omega = kin.J[3:] @ qd_o
    if mode is Mode.SCHOENFLIES:
        np.testing.assert_allclose(omega[:2], 0.0, atol=1e-9)
    elif mode is Mode.FIXED_ORIENTATION:
        np.testing.assert_allclose(omega, 0.0, atol=1e-9)
    else:
        assert np.linalg.norm(omega) > 1e-6  # Mode I is free to rotate


def test_critical_pair_is_the_deepest_inside_its_own_radius() -> None:
    kin = _state(HOME)
    segments = MODEL.capsule_segments()
    tip = segments.p1[7]
    # Below the tool: a slow obstacle 0.12 m away (r = 0.15: 0.03 inside its
    # region) and a fast one 0.16 m away (v = 0.5: r = 0.2, 0.04 inside).
    # The fast one is the critical one, the slow one the closest.
    slow = sphere(tip + np.array([0.0, 0.0, -(0.12 + 0.045 + 0.05)]), ident=1)
    fast = sphere(
        tip + np.array([0.0, 0.0, -(0.16 + 0.045 + 0.05)]),
        ident=2,
        velocity=[0.5, 0, 0],
    )
    reference = task_reference(kin.p, np.zeros(3), kin.R)
    result = ClikRepulsive(MODEL).step(
        kin, reference, compute_scene(MODEL, [slow, fast]), DT
    )
    assert result.critical_obstacle == 2
    assert result.r == pytest.approx(0.2)
    assert result.d_min == pytest.approx(0.12, abs=1e-9)


def test_paper_distance_option_uses_d_o() -> None:
    kin = _state(HOME)
    # 0.12 m of clearance is inside r = 0.15, but d_o = 0.12 + 0.045 + 0.05.
    obstacle = sphere(MODEL.capsule_segments().p1[7] + [0.0, 0.0, -0.215])
    reference = task_reference(kin.p, np.zeros(3), kin.R)
    scene = compute_scene(MODEL, [obstacle])
    surface = ClikRepulsive(MODEL).step(kin, reference, scene, DT)
    paper = ClikRepulsive(MODEL, ClikRepulsiveParams(use_surface_distance=False))
    assert surface.a_v > 0.0
    assert paper.step(kin, reference, scene, DT).a_v == 0.0


# ------------------------------------------------------------ rollouts
@pytest.mark.parametrize("mode", list(Mode))
def test_static_sphere_on_the_path_is_avoided_and_the_goal_reached(mode: Mode) -> None:
    # The paper's test case 2: a straight line of 0.6 m in 5 s past a fixed
    # sphere placed on the path, 3 cm below the TCP.
    p0, r0 = home_pose()
    goal = p0 + np.array([0.0, 0.6, 0.0])
    obstacles = (sphere(0.5 * (p0 + goal) + [0.0, 0.0, -0.03]),)
    result = simulate(
        ClikRepulsive(MODEL, ClikRepulsiveParams(mode=mode)),
        MODEL,
        HOME,
        straight_line(p0, goal, r0, 5.0),
        lambda t: obstacles,
        duration_s=7.0,
    )
    clearance = [ground_truth_clearance(q, obstacles) for q in result.q[::5]]
    assert min(clearance) > 0.05
    assert np.min(result.d_min) == pytest.approx(min(clearance), abs=5e-3)
    deviation = np.linalg.norm(result.p_tcp - result.p_d, axis=1)
    assert deviation.max() > 0.05  # it did deviate...
    assert np.linalg.norm(result.p_tcp[-1] - goal) < 1e-3  # ...and recovered
    assert np.max(np.abs(result.qd)) <= math.pi


def _sideways_push(mode: Mode) -> tuple[SimulationResult, Array, Array]:
    p0, r0 = home_pose()
    obstacles = moving_sphere(
        p0 + np.array([0.15, 0.35, 0.1]), np.array([0.0, -0.2, -0.05]), 3.0
    )
    result = simulate(
        ClikRepulsive(MODEL, ClikRepulsiveParams(mode=mode)),
        MODEL,
        HOME,
        hold(p0, r0),
        obstacles,
        duration_s=4.0,
    )
    omega = np.array(
        [_state(q).J[3:] @ qd for q, qd in zip(result.q, result.qd, strict=True)]
    )
    clearance = min(
        ground_truth_clearance(q, obstacles(t))
        for t, q in zip(result.t[::5], result.q[::5], strict=True)
    )
    assert clearance > 0.05
    deviation = np.linalg.norm(result.p_tcp - result.p_d, axis=1)
    assert deviation.max() > 0.1  # the obstacle pushed the TCP well away
    return result, omega, r0


def test_mode_iii_keeps_the_orientation_while_the_position_deviates() -> None:
    result, omega, r0 = _sideways_push(Mode.FIXED_ORIENTATION)
    angles = [rotation_angle(r0, r) for r in result.R_tcp]
    assert max(angles) < 1e-6
    assert np.abs(omega).max() < 1e-4


def test_mode_ii_rotates_about_the_vertical_only() -> None:
    # What holds: the repulsion term's TCP angular velocity has zero x and y
    # components in the base frame (J_r4, J_r5 rows of eq. 10), e_r of a
    # rotation about base z is along z, so the total angular velocity stays
    # vertical and R(t) = Rz(phi(t)) R(0): the tool axis never tilts, while
    # phi does change during the avoidance.
    result, omega, r0 = _sideways_push(Mode.SCHOENFLIES)
    assert np.abs(omega[:, :2]).max() < 1e-4
    assert np.abs(omega[:, 2]).max() > 0.1
    relative = [r @ r0.T for r in result.R_tcp]
    assert min(rel[2, 2] for rel in relative) > 1 - 1e-9
    assert max(rotation_angle(r0, r) for r in result.R_tcp) > math.radians(2)


def test_mode_i_is_free_to_tilt_the_tool() -> None:
    result, omega, r0 = _sideways_push(Mode.SIX_DOF)
    assert np.abs(omega[:, :2]).max() > 0.1
    tilt = max(math.acos(min(1.0, float(r0[:, 2] @ r[:, 2]))) for r in result.R_tcp)
    assert tilt > math.radians(2)


def test_control_step_composes_model_scene_and_strategy() -> None:
    model = RobotModel.from_description(UR5E)
    step = ControlStep(model, ClikRepulsive(model))
    p0, r0 = home_pose()
    obstacles = (sphere(p0 + np.array([0.0, 0.12, -0.03])),)
    reference = task_reference(p0, [0.0, 0.05, 0.0], r0)
    result = step.compute(HOME, obstacles, reference, DT)
    kin = _state(HOME)
    expected = ClikRepulsive(MODEL).step(
        kin, reference, compute_scene(MODEL, obstacles), DT
    )
    np.testing.assert_allclose(result.qd, expected.qd, atol=1e-12)
    assert step.last_scene is not None and len(step.last_scene) == len(UR5E.capsules)


# ------------------------------------------------------------ elbow axis approach
AXIS = load_scenario("elbow_axis_approach")
AXIS_Q0 = np.array(AXIS.q0)
AXIS_SAMPLES = np.arange(0.0, AXIS.duration_s, 0.02)


def _axis_rollout(params: ClikRepulsiveParams) -> tuple[SimulationResult, float]:
    """The shipped elbow axis approach, ideal loop: record, min true clearance."""
    MODEL.update(AXIS_Q0)
    p0, r0 = MODEL.tcp_position().copy(), MODEL.tcp_rotation().copy()
    result = simulate(
        ClikRepulsive(MODEL, params),
        MODEL,
        AXIS_Q0,
        hold(p0, r0),
        AXIS.obstacles_at,
        duration_s=AXIS.duration_s,
    )
    clearance = min(
        ground_truth_clearance(q, AXIS.obstacles_at(t))
        for t, q in zip(result.t[::10], result.q[::10], strict=True)
    )
    return result, clearance


def _tcp_path(result: SimulationResult) -> float:
    return float(np.linalg.norm(np.diff(result.p_tcp, axis=0), axis=1).sum())


def test_elbow_axis_approach_is_a_push_the_elbow_cannot_follow() -> None:
    # Held still, the arm is overlapped by 30 mm. At the first activation the
    # elbow is critical and moves along the push at ~3.4e-4 m/rad (the 0.3 mm
    # offset of its axis from the base axis): eq. 2 with the paper's damping
    # asks the base for more than 20 times its limit at a_v ~ 0.26, and the
    # saturation scales the task term down with it; the push-gain damping
    # asks almost nothing.
    still = min(
        ground_truth_clearance(AXIS_Q0, AXIS.obstacles_at(t)) for t in AXIS_SAMPLES
    )
    assert still == pytest.approx(-0.030, abs=1e-4)
    kin = _state(AXIS_Q0)
    reference = task_reference(kin.p, np.zeros(3), kin.R)
    scene = compute_scene(MODEL, AXIS.obstacles_at(2.0))
    paper = ClikRepulsive(MODEL, ClikRepulsiveParams(push_damping=False))
    whirl = paper.step(kin, reference, scene, DT)
    assert whirl.critical_capsule == "elbow"
    assert 0.0 < whirl.a_v < 0.3
    pair = next(p for p in scene if p.capsule == "elbow")
    sigma = np.linalg.svd(pair.J_p, compute_uv=False)
    assert sigma[1] == pytest.approx(3.4e-4, rel=0.01)  # J_0p: rank 2 and ~1
    assert sigma[2] < 1e-12
    _, _, alpha = repulsion_solve(pair.J_p, pair.normal, 1.0, PARAMS)
    # The push lies in the 3.4e-4 direction; lambda_p = 1e-3 floors alpha.
    assert alpha == pytest.approx(math.hypot(sigma[1], 1e-3), rel=0.01)
    assert abs(whirl.qd[0]) == pytest.approx(math.pi)
    assert whirl.saturation < 0.05
    damped = ClikRepulsive(MODEL).step(kin, reference, scene, DT)
    assert damped.saturation == 1.0
    # lambda^2 = lambda_p^2 + push_epsilon^2 - alpha^2 = push_epsilon^2 -
    # sigma^2: the 3.4e-4 direction's gain is sigma / push_epsilon^2.
    useless = damped.a_v * PARAMS.v_rep * sigma[1] / PARAMS.push_epsilon**2
    assert np.linalg.norm(damped.qd) == pytest.approx(useless, rel=0.05)


AXIS_QD_BOUND = math.pi / 2
"""Half the saturation: a command that never saturates. Eq. 2 alone saturates
the base at pi rad/s here from a_v ~ 0.005 on (11 rad/s asked at a_v 0.02)."""
AXIS_PATH_BOUND = 0.5
"""TCP travel [m] allowed on a hold: a push-damped run moves the TCP 0.16-0.22 m
(the sideways drift that eases the elbow off the sphere), eq. 2 alone 6.3 m."""


@pytest.mark.parametrize("mode", list(Mode))
def test_elbow_axis_approach_does_not_whirl(mode: Mode) -> None:
    result, clearance = _axis_rollout(ClikRepulsiveParams(mode=mode))
    still = min(
        ground_truth_clearance(AXIS_Q0, AXIS.obstacles_at(t)) for t in AXIS_SAMPLES
    )
    assert np.abs(result.qd).max() < AXIS_QD_BOUND
    assert _tcp_path(result) < AXIS_PATH_BOUND
    # Never worse than holding still (it cannot be avoided at first order).
    assert clearance >= still - 1e-3


def test_elbow_axis_approach_whirls_with_eq_2_alone() -> None:
    # What the test above guards against: the paper's damping alone.
    result, _ = _axis_rollout(ClikRepulsiveParams(push_damping=False))
    assert np.abs(result.qd[:, 0]).max() == pytest.approx(math.pi)
    assert np.mean(np.abs(result.qd[:, 0]) > 0.99 * math.pi) > 0.2
    assert _tcp_path(result) > 10 * AXIS_PATH_BOUND


@pytest.mark.parametrize("name", ["case2", "case3"])
def test_the_paper_cases_never_engage_the_push_damping(name: str) -> None:
    # Mode III has the smallest push gains (0.22-0.23 m/rad at least in these
    # cases, against push_epsilon = 0.2): the run is the paper's to the bit.
    scenario = load_scenario(name)
    q0 = np.array(scenario.q0)
    MODEL.update(q0)
    p0, r0 = MODEL.tcp_position().copy(), MODEL.tcp_rotation().copy()

    def reference(t: float) -> TaskReference:
        position, velocity = scenario.task.reference(t, (p0[0], p0[1], p0[2]))
        return task_reference(position, velocity, r0)

    runs = [
        simulate(
            ClikRepulsive(
                MODEL, ClikRepulsiveParams(mode=Mode.FIXED_ORIENTATION, **extra)
            ),
            MODEL,
            q0,
            reference,
            scenario.obstacles_at,
            duration_s=scenario.duration_s,
        )
        for extra in ({}, {"push_damping": False})
    ]
    assert runs[0].a_v.max() > 0.5  # the avoidance did act
    np.testing.assert_array_equal(runs[0].qd, runs[1].qd)


@settings(max_examples=150, deadline=None)
@given(
    st.sampled_from(["ur5e", "iiwa7"]),
    st.sampled_from(list(Mode)),
    st.integers(0, 2**32 - 1),
    st.integers(0, 6),
    st.booleans(),
)
def test_the_compiled_step_is_the_numpy_step(
    robot: str, mode: Mode, seed: int, count: int, surface: bool
) -> None:
    # kernels.clik_step runs the whole step in one pass where no damping is
    # needed; the numpy form (forced by a kernel that declines) must give
    # the same command and diagnostics, on spheres, capsules and boxes, in
    # every mode. Where the kernel declines, both are the numpy form.
    rng = np.random.default_rng(seed)
    model = RobotModel.from_description(get_description(robot))
    model.update(_random_q(robot, rng))
    scene = compute_scene(model, _obstacles(model, rng, count))
    kin = KinematicState.from_model(model)
    reference = task_reference(
        kin.p + rng.normal(size=3) * 0.05, rng.normal(size=3) * 0.2, kin.R
    )
    params = ClikRepulsiveParams(mode=mode, use_surface_distance=surface)
    compiled = ClikRepulsive(model, params).step(kin, reference, scene, DT)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(native, "clik_step", lambda *args: 0)
        numpy_form = ClikRepulsive(model, params).step(kin, reference, scene, DT)
    np.testing.assert_allclose(compiled.qd, numpy_form.qd, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(
        compiled.qd_nominal, numpy_form.qd_nominal, rtol=1e-9, atol=1e-9
    )
    assert compiled.e is not None
    assert numpy_form.e is not None
    np.testing.assert_allclose(compiled.e, numpy_form.e, rtol=0, atol=1e-12)
    assert compiled.critical_capsule == numpy_form.critical_capsule
    assert compiled.critical_obstacle == numpy_form.critical_obstacle
    assert compiled.d_min == numpy_form.d_min
    for name in ("a_v", "r", "saturation", "damping"):
        assert getattr(compiled, name) == pytest.approx(
            getattr(numpy_form, name), rel=1e-9, abs=1e-12, nan_ok=True
        ), name


def test_the_compiled_step_declines_where_eq_2_needs_damping() -> None:
    # At the UR5e's wrist singularity (q5 = 0) sigma_min(J) < epsilon: the
    # kernel hands the step back, and the numpy form damps it.
    model = RobotModel.from_description(UR5E)
    model.update(np.array([0.0, -1.57, 1.57, -1.57, 0.0, 0.0]))
    kin = KinematicState.from_model(model)
    scene = compute_scene(model, [])
    reference = task_reference(kin.p + 0.01, np.zeros(3), kin.R)
    strategy = ClikRepulsive(model)
    limit = strategy.joint_speed_limit
    assert strategy._compiled_step(kin, reference, scene, limit) is None
    assert strategy.step(kin, reference, scene, DT).damping > 0.0
