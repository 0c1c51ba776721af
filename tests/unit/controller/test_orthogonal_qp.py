"""The orthogonal-QP strategy (proximity servoing paper) and controller.qp.

References are written independently: the QPs against a null-space
parametrisation and against exhaustive active-set enumeration, the qualities
against hand computations.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import pytest

import controller.strategies.orthogonal_qp as oqp
from controller.geometry import DistanceScene, compute_scene
from controller.model import RobotModel
from controller.qp import (
    Bounds,
    Equality,
    NoSolutionFound,
    Objective,
    solve_batch,
    solve_equality,
    solve_qp,
)
from controller.simulate import simulate
from controller.strategies import build_strategy
from controller.strategies.base import KinematicState, TaskReference
from controller.strategies.clik_repulsive import ClikRepulsive
from controller.strategies.orthogonal_qp import (
    OrthogonalQp,
    OrthogonalQpParams,
    joint_limit_bounds,
    quality,
    quality_direction,
    quality_distance,
    quality_manipulability,
    sample_directions,
    sigmoid,
    solve_g1,
    solve_g2,
)
from protocol.process.config import ConfigError
from protocol.wire.obstacles import Obstacle
from protocol.world.robots import UR5E, Capsule, RobotDescription
from tests.support.references import task_reference
from tests.unit.controller.controller_cases import (
    DT,
    HOME,
    Array,
    ground_truth_clearance,
    hold,
    home_pose,
    load_params,
    sphere,
    straight_line,
)

MODEL = RobotModel.from_description(UR5E)
RNG = np.random.default_rng(7)

IIWA_LIKE = RobotDescription(
    name="iiwa_like",
    dof=7,
    joint_names=tuple(f"a{i}" for i in range(1, 8)),
    dh_a=(0.0,) * 7,
    dh_d=(0.34, 0.0, 0.4, 0.0, 0.4, 0.0, 0.126),
    dh_alpha=(
        -math.pi / 2,
        math.pi / 2,
        math.pi / 2,
        -math.pi / 2,
        -math.pi / 2,
        math.pi / 2,
        0.0,
    ),
    q_min=(-2.9, -2.0, -2.9, -2.0, -2.9, -2.0, -3.0),
    q_max=(2.9, 2.0, 2.9, 2.0, 2.9, 2.0, 3.0),
    qd_max=(1.7, 1.7, 1.7, 2.2, 2.4, 3.1, 3.1),
    qdd_max=(10.0,) * 7,
    home_q=(0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0),
    program_stop_deceleration=4.0,
    capsules=(
        Capsule(2, (0.0, 0.0, 0.0), (0.0, -0.4, 0.0), 0.06, "upper"),
        Capsule(4, (0.0, 0.0, 0.0), (0.0, 0.4, 0.0), 0.06, "fore"),
        Capsule(7, (0.0, 0.0, -0.1), (0.0, 0.0, 0.0), 0.05, "hand"),
    ),
    elbow_frame=4,
)


def _state(model: RobotModel, q: Array) -> KinematicState:
    model.update(q)
    return KinematicState.from_model(model)


def _random_qp(n: int, m: int) -> tuple[Array, Array, Array, Array]:
    a = RNG.normal(size=(n, n))
    return (
        a @ a.T + 0.5 * np.eye(n),
        RNG.normal(size=n),
        RNG.normal(size=(m, n)),
        RNG.normal(size=m),
    )


# ------------------------------------------------------------ controller.qp
def test_equality_qp_matches_a_null_space_parametrisation() -> None:
    # x = x_p + Z y with G x_p = h, Z a null-space basis: minimise over y.
    h_mat, c, g, h = _random_qp(7, 3)
    x = solve_equality(Objective(h_mat, c), Equality(g, h))
    x_p = np.linalg.pinv(g) @ h
    z = np.linalg.svd(g)[2][3:].T
    y = np.linalg.solve(z.T @ h_mat @ z, -z.T @ (h_mat @ x_p + c))
    np.testing.assert_allclose(x, x_p + z @ y, atol=1e-10)
    np.testing.assert_allclose(g @ x, h, atol=1e-10)


def test_regularised_equality_is_the_penalty_and_batches_are_columns() -> None:
    h_mat, c, g, h = _random_qp(6, 4)
    delta = 1e-2
    x = solve_equality(Objective(h_mat, c), Equality(g, h, delta))
    penalty = np.linalg.solve(h_mat + g.T @ g / delta, -c + g.T @ h / delta)
    np.testing.assert_allclose(x, penalty, atol=1e-10)
    cs = RNG.normal(size=(6, 5))
    hs = RNG.normal(size=(4, 5))
    batch = solve_equality(Objective(h_mat, cs), Equality(g, hs))
    for i in range(5):
        single = solve_equality(Objective(h_mat, cs[:, i]), Equality(g, hs[:, i]))
        np.testing.assert_allclose(batch[:, i], single, atol=1e-12)


def test_rank_deficient_hard_equality_raises_no_solution() -> None:
    h_mat, c, _, _ = _random_qp(4, 2)
    g = np.array([[1.0, 0, 0, 0], [2.0, 0, 0, 0]])
    with pytest.raises(NoSolutionFound):
        solve_equality(Objective(h_mat, c), Equality(g, np.array([1.0, 0.0])))


def _enumerate_box_qp(
    h_mat: Array, c: Array, g: Array, h: Array, *, lower: Array, upper: Array
) -> Array:
    """The optimum by trying every active set: free / at lower / at upper."""
    n = h_mat.shape[0]
    best, best_cost = None, math.inf
    for states in itertools.product((0, 1, 2), repeat=n):
        fixed = [i for i in range(n) if states[i]]
        free = [i for i in range(n) if not states[i]]
        x = np.zeros(n)
        for i in fixed:
            x[i] = lower[i] if states[i] == 1 else upper[i]
        if free:
            hf = h_mat[np.ix_(free, free)]
            rhs_c = c[free] + h_mat[np.ix_(free, fixed)] @ x[fixed]
            gf = g[:, free]
            if np.linalg.matrix_rank(gf) < g.shape[0]:
                continue
            k = np.block([[hf, gf.T], [gf, np.zeros((g.shape[0], g.shape[0]))]])
            sol = np.linalg.solve(
                k, np.concatenate([-rhs_c, h - g[:, fixed] @ x[fixed]])
            )
            x[free] = sol[: len(free)]
        elif np.linalg.norm(g @ x - h) > 1e-9:
            continue
        if np.all(x >= lower - 1e-9) and np.all(x <= upper + 1e-9):
            cost = float(0.5 * x @ h_mat @ x + c @ x)
            if cost < best_cost:
                best, best_cost = x, cost
    assert best is not None
    return best


@pytest.mark.parametrize("seed", range(6))
def test_bounded_qp_matches_exhaustive_active_sets(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 4
    a = rng.normal(size=(n, n))
    h_mat = a @ a.T + 0.3 * np.eye(n)
    c = rng.normal(size=n) * 3.0
    g = rng.normal(size=(1, n))
    h = rng.normal(size=1) * 0.3
    lower, upper = -np.full(n, 0.5), np.full(n, 0.5)
    x = solve_qp(Objective(h_mat, c), Equality(g, h), Bounds(lower, upper))
    np.testing.assert_allclose(
        x, _enumerate_box_qp(h_mat, c, g, h, lower=lower, upper=upper), atol=1e-7
    )


def test_infeasible_and_empty_boxes_raise_no_solution() -> None:
    h_mat = np.eye(2)
    box = Bounds(np.full(2, -0.1), np.full(2, 0.1))
    with pytest.raises(NoSolutionFound):  # x0 + x1 = 1 cannot hold in the box
        solve_qp(
            Objective(h_mat, np.zeros(2)), Equality(np.ones((1, 2)), np.ones(1)), box
        )
    with pytest.raises(NoSolutionFound):
        solve_qp(Objective(h_mat, np.zeros(2)), None, Bounds(np.ones(2), np.zeros(2)))


def test_batch_re_solves_only_columns_that_leave_the_box() -> None:
    h_mat = np.eye(2)
    g = np.array([[1.0, -1.0]])
    cs = np.array([[-0.05, -5.0, 0.0], [0.0, 0.0, 0.0]])  # column 1 runs out
    hs = np.array([[0.0, 0.0, 5.0]])  # column 2: x0 - x1 = 5, infeasible
    box = Bounds(np.full(2, -1.0), np.full(2, 1.0))
    batch = solve_batch(Objective(h_mat, cs), Equality(g, hs), box)
    np.testing.assert_array_equal(batch.bounded, [False, True, True])
    np.testing.assert_array_equal(batch.feasible, [True, True, False])
    np.testing.assert_allclose(batch.x[:, 0], [0.025, 0.025])
    np.testing.assert_allclose(batch.x[:, 1], [1.0, 1.0], atol=1e-9)
    np.testing.assert_array_equal(batch.x[:, 2], [0.0, 0.0])


# ------------------------------------------------------------ the QPs (eqs. 3-12)
def _redundant_system() -> tuple[Array, Array, Array, Array]:
    j1 = RNG.normal(size=(6, 7))
    j2 = RNG.normal(size=(3, 7))
    x1 = RNG.normal(size=6) * 0.1
    x2 = RNG.normal(size=(3, 4)) * 0.3
    return j1, x1, j2, x2


def test_g1_keeps_the_task_and_is_the_null_space_optimum() -> None:
    j1, x1, j2, x2 = _redundant_system()
    mu = 1e-2
    qd, ok = solve_g1(j1, x1, j2, x2, mu=mu, delta1=0.0)
    assert ok.all()
    z = np.linalg.svd(j1)[2][6:].T  # the 1-D null space of J_1
    base = np.linalg.pinv(j1) @ x1
    for i in range(4):
        np.testing.assert_allclose(j1 @ qd[:, i], x1, atol=1e-10)
        # min mu/2 |base + z y|^2 + 1/2 |x2 - J2 (base + z y)|^2 over y
        a = mu * z.T @ z + (j2 @ z).T @ (j2 @ z)
        b = -mu * z.T @ base + (j2 @ z).T @ (x2[:, i] - j2 @ base)
        np.testing.assert_allclose(
            qd[:, i], base + z @ np.linalg.solve(a, b), atol=1e-9
        )


def test_g2_meets_the_avoidance_and_is_the_null_space_optimum() -> None:
    j1, x1, j2, x2 = _redundant_system()
    mu = 1e-2
    qd, ok = solve_g2(j1, x1, j2, x2, mu=mu, delta2=0.0)
    assert ok.all()
    z = np.linalg.svd(j2)[2][3:].T
    for i in range(4):
        np.testing.assert_allclose(j2 @ qd[:, i], x2[:, i], atol=1e-10)
        base = np.linalg.pinv(j2) @ x2[:, i]
        a = mu * z.T @ z + (j1 @ z).T @ (j1 @ z)
        b = -mu * z.T @ base + (j1 @ z).T @ (x1 - j1 @ base)
        np.testing.assert_allclose(
            qd[:, i], base + z @ np.linalg.solve(a, b), atol=1e-9
        )


def test_joint_limits_are_compensated_by_the_other_joints() -> None:
    # Eqs. 11-12: joints at a bound are held there and the others keep
    # J_1 qd = x_1. A tiny k_limit makes the box bite on every joint.
    model = RobotModel.from_description(IIWA_LIKE)
    q = np.array(IIWA_LIKE.home_q)
    kin = _state(model, q)
    x1 = np.zeros(6)
    elbow_end = model.link_transform(4) @ np.array([0.0, 0.4, 0.0, 1.0])
    j2 = model.point_jacobian(4, elbow_end[:3])
    x2 = np.array([[0.0, 0.3], [0.3, 0.0], [0.0, 0.0]])
    k_limit = 0.004
    bounds = joint_limit_bounds(model, q, k_limit)
    np.testing.assert_allclose(bounds.lower, k_limit * (model.q_min - q))
    np.testing.assert_allclose(bounds.upper, k_limit * (model.q_max - q))
    free, _ = solve_g1(kin.J, x1, j2, x2, mu=1e-2, delta1=0.0)
    assert not bounds.contains(free).any()
    held, ok = solve_g1(kin.J, x1, j2, x2, mu=1e-2, delta1=0.0, bounds=bounds)
    assert ok.all()
    assert bounds.contains(held).all()
    np.testing.assert_allclose(kin.J @ held, 0.0, atol=1e-8)
    at_bound = np.isclose(held, bounds.lower[:, None]) | np.isclose(
        held, bounds.upper[:, None]
    )
    assert at_bound.any(axis=0).all()
    assert (np.linalg.norm(held, axis=0) > 1e-4).all()

    # The held solution is the box-constrained optimum (quadprog's, checked
    # against enumeration above): no worse in g_1's cost than the clipped one.
    def cost(qd: Array) -> float:
        r = x2[:, 0] - j2 @ qd
        return float(0.5e-2 * qd @ qd + 0.5 * r @ r)

    assert cost(held[:, 0]) <= cost(np.zeros(7)) + 1e-12


# ------------------------------------------------------------ qualities (eqs. 13-17)
def test_sample_directions_span_the_orthogonal_plane() -> None:
    z_c = np.array([1.0, 2.0, -0.5])
    z_c /= np.linalg.norm(z_c)
    x_c = sample_directions(z_c, 12)
    assert x_c.shape == (12, 3)
    np.testing.assert_allclose(np.linalg.norm(x_c, axis=1), 1.0)
    np.testing.assert_allclose(x_c @ z_c, 0.0, atol=1e-12)
    neighbours = np.einsum("ij,ij->i", x_c[:-1], x_c[1:])
    np.testing.assert_allclose(neighbours, math.cos(math.pi / 6))
    np.testing.assert_allclose(np.cross(x_c[0], x_c[3]), z_c, atol=1e-12)
    assert x_c[0][2] > 0.0  # theta = 0 is "up"
    vertical = sample_directions(np.array([0.0, 0.0, -1.0]), 4)
    np.testing.assert_allclose(vertical[0], [1.0, 0.0, 0.0], atol=1e-12)


def test_q_dist_prefers_free_directions() -> None:
    x_c = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0]])
    p_c = np.zeros(3)
    # A point 0.1 m ahead along +x (inside the first cylinder only) and one
    # outside every cylinder.
    points = np.array([[0.1, 0.0, 0.0], [0.0, 0.0, 0.5]])
    q = quality_distance(x_c, p_c, points, radius=0.1, length=0.25)
    empty = math.sqrt(0.125**2 + 0.1**2)
    np.testing.assert_allclose(q, [0.025 / empty, 1.0, 1.0])
    np.testing.assert_array_equal(
        quality_distance(x_c, p_c, np.zeros((0, 3)), 0.1, 0.25), [1.0, 1.0, 1.0]
    )


def test_q_man_weights_the_two_largest_axes() -> None:
    j_p = np.array(
        [[2.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 0, 0]]
    )  # J J^T = diag(4, 1, 0)
    x_c = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0.6, 0.8, 0]])
    q, smallest = quality_manipulability(x_c, j_p)
    np.testing.assert_allclose(q, [0.8, 0.2, 0.0, (4 * 0.6 + 0.8) / 5], atol=1e-12)
    assert smallest == pytest.approx(0.0)
    still, _ = quality_manipulability(x_c, np.zeros((3, 6)))
    np.testing.assert_array_equal(still, 1.0)


def test_q_dir_sigmoid_and_overall_quality() -> None:
    x_c = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0]])
    np.testing.assert_allclose(
        quality_direction(x_c, np.array([3.0, 0, 0])), [1, 0, 0.5]
    )
    np.testing.assert_array_equal(quality_direction(x_c, np.zeros(3)), 0.5)
    np.testing.assert_allclose(
        quality(
            np.array([0.5]), np.array([0.2]), np.array([0.3]), np.array([0.4]), 0.1
        ),
        [0.5 * 0.2 * 0.8],
    )
    assert sigmoid(0.05, 100.0, 0.05) == 0.5
    assert sigmoid(0.08, 100.0, 0.05) + sigmoid(0.02, 100.0, 0.05) == pytest.approx(1)
    assert sigmoid(0.08, 100.0, 0.05) == pytest.approx(1 / (1 + math.exp(-3)))
    assert 0.0 <= sigmoid(-1e6, 100.0, 0.0) < 1e-300
    assert sigmoid(1e6, 100.0, 0.0) == 1.0


# ------------------------------------------------------------ parameters
def test_parameters_are_validated_naming_the_key() -> None:
    table = "controller.strategy.orthogonal_qp"
    cases: list[tuple[dict[str, Any], str]] = [
        ({"telepathy": 1}, "telepathy"),
        ({"mu": 0}, "mu"),
        ({"samples": 2.5}, "samples"),
        ({"samples": 8.0}, "samples"),
        ({"samples": 0}, "samples"),
        ({"v_avoid": "fast"}, "v_avoid"),
        ({"k_w": True}, "k_w"),
        ({"d_full": 0.2}, "d_full"),
        ({"b": math.inf}, "b"),
    ]
    for mapping, key in cases:
        with pytest.raises(ConfigError) as caught:
            load_params(OrthogonalQpParams, "orthogonal_qp", mapping)
        assert caught.value.key == f"{table}.{key}"
    params = load_params(
        OrthogonalQpParams, "orthogonal_qp", {"samples": "8", "d_min": "0.2"}, text=True
    )
    assert params.samples == 8
    assert isinstance(params.samples, int)
    assert params.d_min == 0.2


# ------------------------------------------------------------ the strategy
def test_nominal_is_clik_without_obstacles_in_range() -> None:
    kin = _state(MODEL, HOME + 0.1)
    reference = task_reference(kin.p + 0.02, [0.05, 0.0, -0.02], kin.R)
    clik = ClikRepulsive(MODEL).step(kin, reference, compute_scene(MODEL, []), DT)
    ours = OrthogonalQp(MODEL).step(kin, reference, compute_scene(MODEL, []), DT)
    # The same eq. 2, to rounding: clik_repulsive runs it compiled
    # (kernels.clik_step), orthogonal_qp through numpy.
    np.testing.assert_allclose(ours.qd, clik.qd, rtol=1e-12, atol=1e-15)
    # An obstacle just beyond d_min changes nothing (to the bit).
    far = compute_scene(MODEL, [sphere(kin.p + np.array([0.0, 0.0, -0.3]))])
    assert far.d.min() > OrthogonalQpParams().d_min
    np.testing.assert_array_equal(
        OrthogonalQp(MODEL).step(kin, reference, far, DT).qd, ours.qd
    )


def _near_tcp(
    distance: float, model: RobotModel = MODEL, q: Array = HOME
) -> tuple[KinematicState, TaskReference, DistanceScene]:
    kin = _state(model, q)
    reference = task_reference(kin.p, np.zeros(3), kin.R)
    # A sphere beside the TCP, radius 0.05, at the given surface clearance.
    scene = compute_scene(model, [sphere(kin.p + 0.3 * kin.R[:, 2])])  # ahead
    pair = scene[scene.argmin()]
    # d_o - d is the sum of the radii: move the centre along the normal.
    centre = pair.p_robot - pair.normal * (distance + (pair.d_o - pair.d))
    scene = compute_scene(model, [sphere(centre)])
    assert scene.d_min == pytest.approx(distance, abs=1e-9)
    return kin, reference, scene


def test_end_effector_obstacle_on_a_6_dof_arm_gives_the_task_up() -> None:
    # The paper's Fig. 8 case: no redundancy left at the TCP, so g_2 decides
    # and the avoidance is orthogonal to z_c.
    kin, reference, scene = _near_tcp(0.08)
    strategy = OrthogonalQp(MODEL)
    result = strategy.step(kin, reference, scene, DT)
    last = strategy.last
    assert last is not None
    assert not last.fallback
    assert not last.keeps_task.any()
    assert result.d_min == pytest.approx(0.08, abs=1e-9)
    pair = scene[scene.argmin()]
    chosen = last.directions[last.chosen]
    assert abs(chosen @ pair.normal) < 1e-12
    assert np.all(np.isfinite(result.qd))


def test_redundant_arm_keeps_the_task_where_self_motion_allows() -> None:
    # The paper's Fig. 9 case on a 7-DOF arm: g_1 holds the TCP.
    model = RobotModel.from_description(IIWA_LIKE)
    q = np.array(IIWA_LIKE.home_q)
    kin = _state(model, q)
    # Outwards from the shoulder-wrist line, in the arm's plane: the elbow's
    # self-motion (out of that plane) is orthogonal to z_c.
    shoulder = model.link_transform(2)[:3, 3]
    wrist = model.link_transform(5)[:3, 3]
    elbow = model.link_transform(4)[:3, 3]
    axis = (wrist - shoulder) / np.linalg.norm(wrist - shoulder)
    out = elbow - shoulder - ((elbow - shoulder) @ axis) * axis
    out /= np.linalg.norm(out)
    scene = compute_scene(model, [sphere(elbow + out * (0.06 + 0.05 + 0.1))])
    reference = task_reference(kin.p, np.zeros(3), kin.R)
    strategy = OrthogonalQp(model, OrthogonalQpParams(d_min=0.15))
    result = strategy.step(kin, reference, scene, DT)
    last = strategy.last
    assert last is not None
    assert scene[scene.argmin()].capsule == "fore"
    # The samples along the elbow's self-motion (+-y here) are met by g_1,
    # which keeps J_1 qd = x_1 (Q_opt >= 0.5); the others need g_2.
    along = np.abs(last.directions[:, 1]) > 0.99
    assert along.sum() == 2
    assert last.keeps_task[along].all()
    assert not last.keeps_task[np.abs(last.directions[:, 1]) < 0.9].any()
    assert (last.q_opt[along] >= 0.5).all()
    assert (last.q_opt[~last.keeps_task] <= 0.5).all()
    assert np.all(np.isfinite(result.qd))


def test_virtual_wall_dominates_close_and_slow_zone_limits_speed() -> None:
    kin, reference, scene = _near_tcp(0.01)
    strategy = OrthogonalQp(MODEL)
    result = strategy.step(kin, reference, scene, DT)
    pair = scene[scene.argmin()]
    assert strategy.last is not None
    assert strategy.last.s < 0.02
    velocity = pair.J_p @ result.qd
    assert velocity @ pair.normal > 0.9 * np.linalg.norm(velocity)  # pushed away
    assert np.abs(result.qd).max() <= OrthogonalQpParams().qd_slow + 1e-12


def test_command_is_continuous_at_d_min() -> None:
    d_min = OrthogonalQpParams().d_min
    kin, _, inside = _near_tcp(d_min - 1e-4)
    reference = task_reference(kin.p, [0.0, 0.1, 0.0], kin.R)
    a = OrthogonalQp(MODEL).step(kin, reference, inside, DT).qd
    kin, _, outside = _near_tcp(d_min + 1e-4)
    b = OrthogonalQp(MODEL).step(kin, reference, outside, DT).qd
    np.testing.assert_allclose(a, b, atol=1e-3 * np.abs(b).max())


def test_failed_qp_falls_back_to_the_wall(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(*args: object, **kwargs: object) -> None:
        raise NoSolutionFound("test")

    monkeypatch.setattr(oqp, "solve_batch", broken)
    kin, reference, scene = _near_tcp(0.06)
    strategy = OrthogonalQp(MODEL)
    result = strategy.step(kin, reference, scene, DT)
    assert strategy.last is not None
    assert strategy.last.fallback
    assert np.all(np.isfinite(result.qd))
    pair = scene[scene.argmin()]
    assert pair.J_p @ result.qd @ pair.normal > 0.0


def test_memory_is_reset_safe() -> None:
    kin, reference, scene = _near_tcp(0.08)
    strategy = OrthogonalQp(MODEL)
    first = strategy.step(kin, reference, scene, DT).qd
    again = strategy.step(kin, reference, scene, DT).qd  # remembers the motion
    strategy.reset()
    np.testing.assert_array_equal(strategy.step(kin, reference, scene, DT).qd, first)
    assert np.all(np.isfinite(again))
    # A jump in q makes the memory stale: as fresh.
    fresh = OrthogonalQp(MODEL)
    fresh.step(_state(MODEL, HOME + 0.3), reference, compute_scene(MODEL, []), DT)
    kin, reference, scene = _near_tcp(0.08)
    np.testing.assert_array_equal(fresh.step(kin, reference, scene, DT).qd, first)


@pytest.mark.parametrize("mode", ["I", "III"])
def test_static_sphere_on_the_path_is_passed(mode: str) -> None:
    # Case 2 in miniature: a straight line through a sphere.
    model = RobotModel.from_description(UR5E)
    q0 = np.array([0.0, -1.9, 1.9, -1.57, -1.57, 0.0])
    model.update(q0)
    p0, r0 = model.tcp_position(), model.tcp_rotation()
    goal = p0 + np.array([0.0, 0.6, 0.0])
    obstacle = (sphere(p0 + np.array([0.0, 0.3, -0.025])),)
    result = simulate(
        build_strategy("orthogonal_qp", model, mode=mode),
        model,
        q0,
        straight_line(p0, goal, r0, 3.0),
        lambda t: obstacle,
        duration_s=4.5,
    )
    clearance = min(ground_truth_clearance(q, obstacle) for q in result.q[::5])
    assert clearance > 0.02
    model.update(result.q_end)
    assert np.linalg.norm(model.tcp_position() - goal) < 0.01
    assert np.all(np.abs(result.qd) <= model.qd_max * (1 + 1e-12))


def test_holding_arm_dodges_a_passing_sphere() -> None:
    p0, r0 = home_pose()
    start = p0 + np.array([0.02, -0.35, -0.04])

    def obstacles(t: float) -> tuple[Obstacle, ...]:
        return (sphere(start + np.array([0.0, 0.15, 0.0]) * min(t, 4.0), ident=1),)

    result = simulate(
        OrthogonalQp(MODEL), MODEL, HOME, hold(p0, r0), obstacles, duration_s=5.0
    )
    clearance = [
        ground_truth_clearance(q, obstacles(t))
        for t, q in zip(result.t[::5], result.q[::5], strict=True)
    ]
    assert min(clearance) > 0.02
    assert np.all(np.isfinite(result.qd))
