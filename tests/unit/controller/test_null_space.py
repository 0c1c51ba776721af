"""Null-space collision avoidance (seed paper 001): equations, modes, rollouts."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from controller.geometry import DistancePair, DistanceScene, compute_scene
from controller.model import RobotModel
from controller.simulate import simulate
from controller.strategies.base import KinematicState, TaskReference
from controller.strategies.clik import activation
from controller.strategies.null_space import (
    NullSpace,
    NullSpaceParams,
    avoidance_velocity,
    dls_pinv,
    mode_levels,
    priority_solve,
)
from controller.strategies.params import Mode
from protocol.process.config import ConfigError
from protocol.world.robots import UR5E
from protocol.world.scenario_file import load_scenario
from tests.support.references import task_reference
from tests.unit.controller.controller_cases import (
    DT,
    HOME,
    Array,
    ground_truth_clearance,
    home_pose,
    load_params,
    only_pairs,
    rotation_angle,
    sphere,
    straight_line,
)

MODEL = RobotModel.from_description(UR5E)
Q = HOME + np.array([0.0, 0.1, -0.2, 0.1, 0.3, 0.0])


def _state(q: Array) -> KinematicState:
    MODEL.update(q)
    return KinematicState.from_model(MODEL)


def _svd_dls(a: Array, lam: float) -> Array:
    """Independent damped pseudo-inverse: V diag(s / (s^2 + lam^2)) U^T."""
    u, s, vt = np.linalg.svd(a, full_matrices=False)
    out: Array = vt.T @ np.diag(s / (s * s + lam * lam)) @ u.T
    return out


# ------------------------------------------------------------ parameters
def test_defaults_and_text_overrides() -> None:
    p = NullSpaceParams()
    assert (p.k_ep, p.k_er, p.epsilon, p.lambda_max) == (10.0, 30.0, 1e-3, 1e-3)
    assert (p.d_a, p.d_full, p.mode, p.one_sided) == (0.15, 0.05, Mode.SIX_DOF, True)
    q = load_params(
        NullSpaceParams, "null_space", {"k_ca": "4", "one_sided": "false"}, text=True
    )
    assert (q.k_ca, q.one_sided) == (4.0, False)


@pytest.mark.parametrize(
    ("mapping", "key"),
    [
        ({"k_cA": 1.0}, "k_cA"),
        ({"d_a": 0.0}, "d_a"),
        ({"d_full": 0.2}, "d_full"),
        ({"v_ca": -1.0}, "v_ca"),
        ({"k_ca": "fast"}, "k_ca"),
        ({"k_ca": True}, "k_ca"),
        ({"epsilon_a": math.inf}, "epsilon_a"),
        ({"lambda_max_a": -0.1}, "lambda_max_a"),
        ({"one_sided": "maybe"}, "one_sided"),
    ],
)
def test_bad_parameters_name_the_key(mapping: dict[str, object], key: str) -> None:
    with pytest.raises(ConfigError) as caught:
        load_params(NullSpaceParams, "null_space", mapping)
    assert caught.value.key == f"controller.strategy.null_space.{key}"


# ------------------------------------------------------------ the equations
@settings(max_examples=40, deadline=None)
@given(
    arrays(np.float64, (4, 6), elements=st.floats(-1.0, 1.0)),
    st.floats(1e-3, 0.5),
)
def test_dls_pinv_matches_the_svd_form(a: Array, epsilon: float) -> None:
    a_star, lam = dls_pinv(a, epsilon, 0.05)
    sigma_min = np.linalg.svd(a, compute_uv=False)[-1]
    if abs(sigma_min - epsilon) > 1e-9:  # at the threshold rounding decides
        assert (lam == 0.0) == (sigma_min >= epsilon)
    if lam > 0.0 or sigma_min > 1e-6:
        np.testing.assert_allclose(a_star, _svd_dls(a, lam), atol=1e-8)


def test_dls_pinv_falls_back_to_the_pseudo_inverse_without_damping() -> None:
    a = np.array([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])  # rank 1
    a_star, lam = dls_pinv(a, 1e-3, 0.0)
    assert lam == 0.0
    np.testing.assert_allclose(a_star, np.linalg.pinv(a), atol=1e-12)


def test_priority_solve_is_the_two_level_closed_form() -> None:
    # Nakamura et al. 1987: qd = J1+ x1 + (J2 N1)+ (x2 - J2 J1+ x1), with
    # exact pseudo-inverses (no damping).
    rng = np.random.default_rng(1)
    j1, j2 = rng.normal(size=(2, 6)), rng.normal(size=(3, 6))
    x1, x2 = rng.normal(size=2), rng.normal(size=3)
    qd = priority_solve([(j1, x1, 1e-9, 0.0), (j2, x2, 1e-9, 0.0)], 6)
    p1 = np.linalg.pinv(j1)
    n1 = np.eye(6) - p1 @ j1
    expected = p1 @ x1 + np.linalg.pinv(j2 @ n1) @ (x2 - j2 @ p1 @ x1)
    np.testing.assert_allclose(qd, expected, atol=1e-10)
    np.testing.assert_allclose(j1 @ qd, x1, atol=1e-10)  # level 1 exact


def test_square_augmented_system_is_eq_11_with_both_tasks_exact() -> None:
    # The paper's case on a 7-joint arm: a 6-D task plus one constraint row
    # gives a square J_a, and priority or not, qd = J_a^-1 x_a.
    rng = np.random.default_rng(2)
    j_t, j_c = rng.normal(size=(6, 7)), rng.normal(size=(1, 7))
    x_t, x_c = rng.normal(size=6), rng.normal(size=1)
    qd = priority_solve([(j_c, x_c, 1e-9, 0.0), (j_t, x_t, 1e-9, 0.0)], 7)
    np.testing.assert_allclose(
        qd, np.linalg.solve(np.vstack([j_t, j_c]), np.r_[x_t, x_c]), atol=1e-9
    )


def test_six_dof_task_has_no_null_space_so_the_task_gives_way() -> None:
    # 6 joints, 6-D task: with the constraint first the task is met only in
    # least squares over the 5-D null space of the constraint row.
    rng = np.random.default_rng(3)
    j_t, j_c = rng.normal(size=(6, 6)), rng.normal(size=(1, 6))
    x_t, x_c = rng.normal(size=6), np.array([0.7])
    qd = priority_solve([(j_c, x_c, 1e-6, 0.0), (j_t, x_t, 1e-6, 0.0)], 6)
    assert float((j_c @ qd)[0]) == pytest.approx(0.7, abs=1e-10)
    residual = x_t - j_t @ qd
    assert np.linalg.norm(residual) > 1e-3
    # ...and the residual is the least one: orthogonal to J_t N_c's range.
    n_c = np.eye(6) - np.linalg.pinv(j_c) @ j_c
    np.testing.assert_allclose((j_t @ n_c).T @ residual, 0.0, atol=1e-9)


def test_avoidance_velocity_is_a_limited_spring() -> None:
    assert avoidance_velocity(0.10, 0.15, 10.0, 1.0) == pytest.approx(0.5)
    assert avoidance_velocity(0.0, 0.15, 10.0, 1.0) == 1.0  # limited
    assert avoidance_velocity(-0.1, 0.15, 10.0, 2.0) == 2.0
    assert avoidance_velocity(0.15, 0.15, 10.0, 1.0) == 0.0  # sphere of influence
    assert avoidance_velocity(0.3, 0.15, 10.0, 1.0) == 0.0


def test_mode_levels() -> None:
    # The task levels below J_a: Mode I the whole task; Mode II the tilt, then
    # position and yaw together; Mode III the orientation, then the position.
    assert mode_levels(Mode.SIX_DOF) == ((0, 1, 2, 3, 4, 5),)
    assert mode_levels(Mode.SCHOENFLIES) == ((3, 4), (0, 1, 2, 5))
    assert mode_levels(Mode.FIXED_ORIENTATION) == ((3, 4, 5), (0, 1, 2))


# ------------------------------------------------------------ the strategy
def _wrist_pair(
    kin: KinematicState, gap: float
) -> tuple[DistanceScene, list[DistancePair]]:
    """A sphere under the wrist: a scene of its closest pair alone, and the pair."""
    near = MODEL.capsule_segments().p1[6] + np.array([0.0, 0.0, -0.12])
    scene = compute_scene(MODEL, [sphere(near)])
    pair = scene[scene.argmin()]
    # Move the sphere along the normal so the clearance is `gap`.
    centre = near - (gap - pair.d) * pair.normal
    scene = compute_scene(MODEL, [sphere(centre)])
    return only_pairs(scene, [scene.argmin()]), [scene[scene.argmin()]]


def test_no_obstacle_gives_the_clik_velocity() -> None:
    kin = _state(Q)
    reference = task_reference(kin.p + 0.01, [0.05, 0.0, 0.0], kin.R)
    result = NullSpace(MODEL).step(kin, reference, compute_scene(MODEL, []), DT)
    rate = np.r_[reference.v_d + 10.0 * (reference.p_d - kin.p), np.zeros(3)]
    np.testing.assert_allclose(result.qd, np.linalg.solve(kin.J, rate), atol=1e-9)
    far = compute_scene(MODEL, [sphere([3.0, 3.0, 3.0])])
    far_result = NullSpace(MODEL).step(kin, reference, far, DT)
    np.testing.assert_array_equal(far_result.qd, result.qd)
    assert far_result.a_v == 0.0 and far_result.critical_obstacle == 1


@pytest.mark.parametrize("mode", list(Mode))
def test_full_activation_imposes_the_constraint_and_the_mode_rows(mode: Mode) -> None:
    params = NullSpaceParams(mode=mode, one_sided=False, lambda_max_a=0.0)
    kin = _state(Q)
    reference = task_reference(kin.p, [0.02, 0.0, 0.0], kin.R)
    one, pairs = _wrist_pair(kin, 0.03)  # inside d_full: f = 1
    (pair,) = pairs
    result = NullSpace(MODEL, params).step(kin, reference, one, DT)
    assert result.a_v == 1.0 and result.saturation == 1.0
    # Eq. 12's row: the critical point moves along the closest-point line
    # at y_dot_ca = min(k_ca (d_a - d), v_ca) = min(10 * 0.12, 1) = 1 m/s.
    assert float(pair.normal @ pair.J_p @ result.qd) == pytest.approx(1.0, abs=1e-8)
    omega = kin.J[3:] @ result.qd
    if mode is Mode.SCHOENFLIES:
        np.testing.assert_allclose(omega[:2], 0.0, atol=1e-8)  # no tilt
    elif mode is Mode.FIXED_ORIENTATION:
        np.testing.assert_allclose(omega, 0.0, atol=1e-8)  # no rotation


def test_blend_is_linear_in_f_between_the_two_velocities() -> None:
    params = NullSpaceParams(v_ca=0.05)  # small: no saturation
    strategy = NullSpace(MODEL, params)
    kin = _state(Q)
    reference = task_reference(kin.p, [0.0, -0.05, 0.0], kin.R)
    one, pairs = _wrist_pair(kin, 0.1)
    result = strategy.step(kin, reference, one, DT)
    f = 0.5 * (1.0 + math.cos(math.pi * (0.1 - 0.05) / (0.15 - 0.05)))
    assert result.a_v == pytest.approx(f) == pytest.approx(activation(0.1, 0.15, 0.05))
    rate = np.r_[reference.v_d, np.zeros(3)]
    qd_wbm = np.asarray(np.linalg.solve(kin.J, rate), dtype=np.float64)
    qd_ca = strategy.avoidance_joint_velocity(kin.J, rate, qd_wbm, pairs)
    np.testing.assert_allclose(result.qd, (1 - f) * qd_wbm + f * qd_ca, atol=1e-12)
    np.testing.assert_allclose(result.qd_nominal, qd_wbm, atol=1e-9)


def test_one_sided_constraint_leaves_a_receding_link_alone() -> None:
    kin = _state(Q)
    one, pairs = _wrist_pair(kin, 0.04)
    (pair,) = pairs
    j_ca = pair.normal @ pair.J_p
    # A task that moves the critical point away at 2 m/s (> v_ca = 1 m/s).
    qd_away = 2.0 * j_ca / float(j_ca @ j_ca)
    v = kin.J @ qd_away
    reference = task_reference(kin.p, v[:3], kin.R)._replace(w_d=v[3:])
    one_sided = NullSpace(MODEL, NullSpaceParams(theta_dot_max=100.0)).step(
        kin, reference, one, DT
    )
    np.testing.assert_allclose(one_sided.qd, one_sided.qd_nominal, atol=1e-9)
    two_sided = NullSpace(
        MODEL, NullSpaceParams(theta_dot_max=100.0, one_sided=False, lambda_max_a=0.0)
    ).step(kin, reference, one, DT)
    assert float(j_ca @ two_sided.qd) == pytest.approx(1.0, abs=1e-8)  # slowed


def test_several_pairs_in_range_each_get_a_constraint_row() -> None:
    # Two spheres, one at each side of the wrist, both inside d_full: both
    # critical points recede at their y_dot_ca (eq. 8 with p = 2 rows).
    kin = _state(Q)
    seg = MODEL.capsule_segments()
    a = seg.p1[6] + np.array([0.0, 0.0, -0.1])
    b = seg.p0[2] + 0.5 * seg.d_l[2] + np.array([0.0, 0.0, 0.12])
    scene = compute_scene(MODEL, [sphere(a, ident=1), sphere(b, ident=2)])
    closest = [int(np.argmin(scene.d[j * 8 : (j + 1) * 8])) + 8 * j for j in (0, 1)]
    pairs = [scene[i] for i in closest]
    one = only_pairs(scene, closest)
    assert all(p.d < 0.05 for p in pairs)
    params = NullSpaceParams(one_sided=False, lambda_max_a=0.0, v_ca=0.2)
    reference = task_reference(kin.p, [0.0, 0.0, 0.0], kin.R)
    result = NullSpace(MODEL, params).step(kin, reference, one, DT)
    assert result.saturation == 1.0
    for pair in pairs:
        target = avoidance_velocity(pair.d, 0.15, 10.0, 0.2)
        assert float(pair.normal @ pair.J_p @ result.qd) == pytest.approx(
            target, abs=1e-7
        )


def _null_basis(a: Array) -> Array:
    """Orthonormal basis of the null space of ``a`` (columns), from its SVD."""
    _, s, vt = np.linalg.svd(a)
    rank = int(np.sum(s > 1e-9 * s[0])) if s.size else 0
    basis: Array = vt[rank:].T
    return basis


def _lexicographic(levels: list[tuple[Array, Array]], n: int) -> Array:
    """Independent task priority: each level in least squares over an explicit
    basis ``Z`` of the joint velocities that keep the levels above optimal."""
    qd, z = np.zeros(n), np.eye(n)
    for jac, rate in levels:
        a = jac @ z
        step, *_ = np.linalg.lstsq(a, rate - jac @ qd, rcond=1e-9)
        qd = qd + z @ step
        z = z @ _null_basis(a)
    return qd


@pytest.mark.parametrize("mode", list(Mode))
def test_levels_below_the_constraint_are_the_lexicographic_optimum(mode: Mode) -> None:
    # One row at f = 1, no damping: J_a = [J_ca] alone first, then the kept
    # rows, then the traded ones (Mode II: position and yaw in one level, so
    # a yaw error is still corrected while the avoidance is active).
    params = NullSpaceParams(
        mode=mode,
        one_sided=False,
        lambda_max_a=0.0,
        lambda_max=0.0,
        v_ca=0.05,  # y_dot_ca = min(10 * 0.12, 0.05): no saturation
    )
    kin = _state(Q)
    c, s = math.cos(0.01), math.sin(0.01)
    r_d = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ kin.R
    reference = task_reference(
        kin.p + np.array([0.0, 0.01, 0.0]), [0.0, 0.05, 0.0], r_d
    )
    # A sphere above wrist 1: J_ca is independent of the tilt and position
    # rows, so [J_ca; J_r4; J_r5; J_p] is square and the yaw is what gives.
    near = MODEL.capsule_segments().p0[5] + 0.5 * MODEL.capsule_segments().d_l[5]
    near = near + np.array([0.0, 0.0, 0.12])
    closest = compute_scene(MODEL, [sphere(near)])
    closest_pair = closest[closest.argmin()]
    scene = compute_scene(
        MODEL, [sphere(near - (0.03 - closest_pair.d) * closest_pair.normal)]
    )
    pairs = [scene[scene.argmin()]]
    one = only_pairs(scene, [scene.argmin()])
    (pair,) = pairs
    assert pair.capsule == "wrist_1" and pair.d == pytest.approx(0.03)
    result = NullSpace(MODEL, params).step(kin, reference, one, DT)
    assert result.a_v == 1.0 and result.saturation == 1.0
    gains = np.r_[[10.0] * 3, [30.0] * 3]  # K = diag(k_ep I_3, k_er I_3)
    rate = np.r_[reference.v_d, reference.w_d] + gains * result.e
    rows = {
        Mode.SIX_DOF: [[0, 1, 2, 3, 4, 5]],
        Mode.SCHOENFLIES: [[3, 4], [0, 1, 2, 5]],
        Mode.FIXED_ORIENTATION: [[3, 4, 5], [0, 1, 2]],
    }[mode]
    j_ca = (pair.normal @ pair.J_p)[None, :]
    levels = [(j_ca, np.array([0.05]))] + [(kin.J[r], rate[r]) for r in rows]
    np.testing.assert_allclose(result.qd, _lexicographic(levels, 6), atol=1e-8)
    assert float(pair.normal @ pair.J_p @ result.qd) == pytest.approx(0.05)
    if mode is Mode.SCHOENFLIES:
        # The yaw is corrected towards R_d (+z) in least squares with the
        # position; left alone at a last level it had no joint left, and the
        # square [J_ca; J_r4; J_r5; J_p] gave |qd| ~ 1e14 before saturation.
        assert float(kin.J[5] @ result.qd) > 0.2
        assert np.abs(result.qd).max() < 1.0


# ------------------------------------------------------------ closed loop
@pytest.mark.parametrize("mode", [Mode.SIX_DOF, Mode.FIXED_ORIENTATION])
def test_static_sphere_on_the_path_is_avoided_and_the_goal_reached(mode: Mode) -> None:
    p0, r0 = home_pose()
    goal = p0 + np.array([0.0, 0.6, 0.0])
    obstacles = (sphere(0.5 * (p0 + goal) + [0.0, 0.0, -0.025]),)
    result = simulate(
        NullSpace(MODEL, NullSpaceParams(mode=mode)),
        MODEL,
        HOME,
        straight_line(p0, goal, r0, 5.0),
        lambda t: obstacles,
        duration_s=7.0,
    )
    clearance = min(ground_truth_clearance(q, obstacles) for q in result.q[::5])
    assert clearance > 0.05
    deviation = np.linalg.norm(result.p_tcp - result.p_d, axis=1)
    assert deviation.max() > 0.05
    assert np.linalg.norm(result.p_tcp[-1] - goal) < 1e-3
    turned = max(rotation_angle(r0, r) for r in result.R_tcp[::10])
    if mode is Mode.FIXED_ORIENTATION:
        assert turned < 1e-3  # exact up to the damping of the kept level
    assert np.max(np.abs(result.qd)) <= math.pi


def _scenario_rollout(name: str, mode: Mode) -> dict[str, float]:
    """The ideal run of ``controller.ideal`` for a scenario file, plus 1 s."""
    scenario = load_scenario(name)
    q0 = np.asarray(scenario.q0, dtype=np.float64)
    MODEL.update(q0)
    p0 = MODEL.tcp_position()
    start = (float(p0[0]), float(p0[1]), float(p0[2]))
    r0 = MODEL.tcp_rotation().copy()
    zero = np.zeros(3)

    def reference(t: float) -> TaskReference:
        ref = scenario.task.reference(min(t, scenario.duration_s), start)
        v_d = np.asarray(ref.linear_velocity) if t <= scenario.duration_s else zero
        return TaskReference(np.asarray(ref.position), r0, v_d, zero)

    result = simulate(
        NullSpace(MODEL, NullSpaceParams(mode=mode)),
        MODEL,
        q0,
        reference,
        scenario.obstacles_at,
        duration_s=scenario.duration_s + 1.0,
    )
    end = np.array(scenario.task.end_position(start), dtype=np.float64)
    return {
        "deviation": float(np.linalg.norm(result.p_tcp - result.p_d, axis=1).max()),
        "turned": max(rotation_angle(r0, r) for r in result.R_tcp[::10]),
        "qd_peak": float(np.abs(result.qd).max()),
        "clearance": min(
            ground_truth_clearance(q, scenario.obstacles_at(float(t)))
            for q, t in zip(result.q[::10], result.t[::10], strict=True)
        ),
        "final_error": float(np.linalg.norm(result.p_tcp[-1] - end)),
    }


@pytest.mark.parametrize(
    ("name", "mode"),
    [
        ("case2", Mode.SCHOENFLIES),
        ("case2", Mode.FIXED_ORIENTATION),
        ("case3", Mode.SCHOENFLIES),
    ],
)
def test_modes_ii_and_iii_avoid_with_a_bounded_detour(name: str, mode: Mode) -> None:
    # Regression: with the kept rows inside J_a and Mode II's yaw alone at the
    # last level, case 2 gave 0.34 m (II) / 0.21 m (III) off the path, 145 deg
    # of yaw (II) and saturated joints; case 3 (II) 57 deg. Mode I gives
    # 0.15 m / 0.12 m, 0.15 deg and 1.2 rad/s.
    figures = _scenario_rollout(name, mode)
    assert figures["clearance"] > 0.05
    assert figures["deviation"] < 0.16
    assert figures["turned"] < math.radians(1.0)
    assert figures["qd_peak"] < 1.5  # well below theta_dot_max = pi
    assert figures["final_error"] < 1e-3
