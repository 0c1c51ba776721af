"""Patel et al.'s configuration control (weighted DLS, eq. 37, SOCA/MOCA/SCA)."""

from __future__ import annotations

import math
from dataclasses import fields, replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from controller.geometry import compute_pairs, compute_scene
from controller.model import RobotModel
from controller.self_collision import SelfCollision
from controller.simulate import simulate
from controller.strategies.base import KinematicState, TaskReference
from controller.strategies.configuration_control import (
    ConfigurationControl,
    ConfigurationControlParams,
    ConstraintTasks,
    collision_task,
    main_task_weights,
    robustness_factor,
    scene_task_rows,
    self_collision_task,
    self_scene_tasks,
    sigma_min_estimate,
    task_weight,
    weighted_dls,
)
from controller.strategies.params import Mode
from protocol.process.config import ConfigError
from protocol.wire.obstacles import Obstacle, Shape
from protocol.world.robots import UR5E
from protocol.world.robots.description import Capsule, RobotDescription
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
    rotation_angle,
    sphere,
)

MODEL = RobotModel.from_description(UR5E)
PARAMS = ConfigurationControlParams()
TABLE = "controller.strategy.configuration_control"

# A 7-DOF arm (KUKA iiwa 14-like standard DH) for the dof-generic checks.
_HALF = math.pi / 2
SEVEN = RobotDescription(
    name="test7",
    dof=7,
    joint_names=tuple(f"j{i}" for i in range(7)),
    dh_a=(0.0,) * 7,
    dh_d=(0.36, 0.0, 0.42, 0.0, 0.40, 0.0, 0.126),
    dh_alpha=(-_HALF, _HALF, _HALF, -_HALF, -_HALF, _HALF, 0.0),
    q_min=(-2.9,) * 7,
    q_max=(2.9,) * 7,
    qd_max=(1.5,) * 7,
    qdd_max=(10.0,) * 7,
    home_q=(0.0, 0.6, 0.0, -1.2, 0.0, 0.8, 0.0),
    program_stop_deceleration=4.0,
    capsules=(
        Capsule(1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.2), 0.06, "link2"),
        Capsule(2, (0.0, 0.0, 0.0), (0.0, -0.2, 0.0), 0.06, "link3"),
        Capsule(4, (0.0, 0.0, 0.0), (0.0, 0.2, 0.0), 0.05, "link5"),
        Capsule(6, (0.0, 0.0, 0.0), (0.0, 0.0, 0.1), 0.04, "link7"),
    ),
    elbow_frame=3,
)


def _state(q: Array, model: RobotModel = MODEL) -> KinematicState:
    model.update(q)
    return KinematicState.from_model(model)


def _no_self(
    mode: Mode = Mode.SIX_DOF, model: RobotModel = MODEL
) -> ConfigurationControl:
    return ConfigurationControl(model, replace(PARAMS, self_collision=False, mode=mode))


# ------------------------------------------------------------ parameters
def _load(
    table: dict[str, object], *, text: bool = False
) -> ConfigurationControlParams:
    return load_params(
        ConfigurationControlParams, "configuration_control", table, text=text
    )


def test_table_overrides_the_defaults_by_the_one_rule() -> None:
    p = _load({"k": "0.5", "max_tasks": "4", "moving_obstacles": "false"}, text=True)
    assert (p.k, p.max_tasks, p.moving_obstacles) == (0.5, 4, False)
    assert _load({}) == PARAMS
    assert _load({"sigma_bound": "gerschgorin"}) == (
        replace(PARAMS, sigma_bound="gerschgorin")
    )


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ({"bogus": 1}, "bogus"),
        ({"k": "strong"}, "k"),
        ({"k": True}, "k"),
        ({"k": 0.0}, "k"),
        ({"d_soi": -0.1}, "d_soi"),
        ({"d_soi_self": 0}, "d_soi_self"),
        ({"k_c": -1}, "k_c"),
        ({"length": 0}, "length"),
        ({"w_lock": 0.5}, "w_lock"),
        ({"w_v_max": 1e-5, "w_v_min": 1e-4}, "w_v_max"),
        ({"c_v": 0.0}, "w_v_min"),
        ({"max_tasks": 0}, "max_tasks"),
        ({"max_tasks": 2.5}, "max_tasks"),
        ({"max_tasks": 4.0}, "max_tasks"),
        ({"w_c_max": math.inf}, "w_c_max"),
        ({"sigma_bound": "svd"}, "sigma_bound"),
        ({"sigma_bound": "Gerschgorin"}, "sigma_bound"),
        ({"self_collision": "perhaps"}, "self_collision"),
    ],
)
def test_a_bad_table_names_the_key_at_fault(table: dict[str, object], key: str) -> None:
    with pytest.raises(ConfigError) as caught:
        _load(table)
    assert caught.value.key == f"{TABLE}.{key}"


def test_every_field_but_the_mode_is_a_table_key() -> None:
    table = {
        f.name: getattr(PARAMS, f.name) for f in fields(PARAMS) if f.name != "mode"
    }
    assert _load(table) == PARAMS


# ------------------------------------------------------------ eq. 37
def test_task_weight_is_eq_37_capped() -> None:
    p = replace(PARAMS, k=0.1, d_soi=0.15, w_c_max=1e3)
    d = np.array([0.05, 0.02, 0.15, 0.2, 0.005, 0.0, -0.01])
    expected = [
        0.1 * (1 / 0.05**2 - 1 / 0.15**2),  # 35.556
        0.1 * (1 / 0.02**2 - 1 / 0.15**2),  # 245.56
        0.0,  # on the SOI
        0.0,  # outside
        1e3,  # 0.1 / 0.005^2 = 4000: capped
        1e3,  # contact
        1e3,  # penetrating
    ]
    np.testing.assert_allclose(task_weight(d, p), expected, rtol=1e-12)
    assert task_weight(np.array([0.05]), p, 0.1)[0] == pytest.approx(0.1 * (400 - 100))
    # Continuous at the SOI and monotone inside.
    inside = np.linspace(0.149999, 0.001, 200)
    w = task_weight(inside, p)
    assert w[0] < 1e-3
    assert np.all(np.diff(w) >= 0.0)


def test_main_task_weights_per_mode() -> None:
    p = replace(PARAMS, w_p=2.0, length=0.5, w_o=3.0, w_lock=100.0)
    np.testing.assert_array_equal(main_task_weights(p), [8, 8, 8, 3, 3, 3])
    schoenflies = replace(p, mode=Mode.SCHOENFLIES)
    np.testing.assert_array_equal(
        main_task_weights(schoenflies), [8, 8, 8, 100, 100, 3]
    )
    fixed = replace(p, mode=Mode.FIXED_ORIENTATION)
    np.testing.assert_array_equal(main_task_weights(fixed), [8, 8, 8, 100, 100, 100])


# ------------------------------------------------------------ robustness factor
@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, (6, 7), elements=st.floats(-1, 1)), st.integers(6, 7))
def test_sigma_min_exact_and_gerschgorin_bound(matrix: Array, cols: int) -> None:
    j = matrix[:, :cols]
    exact = np.linalg.svd(j, compute_uv=False)[-1]
    assert sigma_min_estimate(j, "exact") == pytest.approx(exact, abs=1e-7)
    assert sigma_min_estimate(j, "gerschgorin") <= exact + 1e-9


def test_gerschgorin_is_exact_for_orthogonal_rows() -> None:
    j = np.diag([0.3, 2.0, 1.0, 0.7, 1.5, 0.9])
    assert sigma_min_estimate(j, "gerschgorin") == pytest.approx(0.3)
    assert sigma_min_estimate(j, "exact") == pytest.approx(0.3)


def test_robustness_factor_is_inverse_sigma_clamped() -> None:
    p = replace(PARAMS, c_v=1e-4, w_v_min=1e-5, w_v_max=1e-2)
    assert robustness_factor(0.5, p) == pytest.approx(2e-4)  # c_v / sigma
    assert robustness_factor(0.05, p) == pytest.approx(2e-3)
    assert robustness_factor(100.0, p) == 1e-5  # floor
    assert robustness_factor(1e-3, p) == 1e-2  # ceiling
    assert robustness_factor(0.0, p) == 1e-2  # singular
    fixed = replace(PARAMS, c_v=0.0, w_v_min=0.02, w_v_max=0.02)
    assert robustness_factor(0.001, fixed) == robustness_factor(1.0, fixed) == 0.02


def test_robustness_factor_grows_at_a_singularity() -> None:
    strategy = _no_self()
    q = HOME.copy()
    q[4] = 0.0  # wrist singular
    kin = _state(q)
    reference = task_reference(kin.p + 0.02, [0.1, 0.0, 0.0], kin.R)
    singular = strategy.step(kin, reference, compute_scene(MODEL, []), DT)
    assert singular.damping == pytest.approx(math.sqrt(PARAMS.w_v_max))
    assert np.all(np.isfinite(singular.qd))
    assert np.max(np.abs(singular.qd)) <= math.pi * (1 + 1e-12)
    regular = strategy.step(_state(HOME + 0.1), reference, compute_scene(MODEL, []), DT)
    assert regular.damping < 0.3 * singular.damping


# ------------------------------------------------------------ Appendix A
def _stacked_least_squares(
    j_e: Array,
    w_e: Array,
    x: Array,
    w_v: float,
    *,
    rows: Array,
    w_c: Array,
    z: Array,
) -> Array:
    """The minimiser of E as one ordinary least-squares problem (lstsq)."""
    n = j_e.shape[1]
    a = np.vstack(
        [
            np.sqrt(w_e)[:, None] * j_e,
            np.sqrt(w_c)[:, None] * rows,
            math.sqrt(w_v) * np.eye(n),
        ]
    )
    b = np.concatenate([np.sqrt(w_e) * x, np.sqrt(w_c) * z, np.zeros(n)])
    solution: Array = np.linalg.lstsq(a, b, rcond=None)[0]
    return solution


@settings(max_examples=100, deadline=None)
@given(
    st.integers(6, 7),
    st.integers(0, 3),
    arrays(np.float64, (10, 7), elements=st.floats(-1, 1)),
    arrays(np.float64, (9,), elements=st.floats(0.01, 50)),
    arrays(np.float64, (9,), elements=st.floats(-1, 1)),
    st.floats(1e-6, 1e-1),
)
def test_weighted_dls_is_the_minimiser_of_E(  # noqa: PLR0917
    n: int, c: int, matrix: Array, weights: Array, rhs: Array, w_v: float
) -> None:
    j_e, rows = matrix[:6, :n], matrix[6 : 6 + c, :n]
    w_e, w_c = weights[:6], weights[6 : 6 + c]
    x, z = rhs[:6], rhs[6 : 6 + c]
    tasks = ConstraintTasks(rows, z, w_c, np.zeros(c))
    q_dot = weighted_dls(j_e, w_e, x, w_v, tasks)
    expected = _stacked_least_squares(j_e, w_e, x, w_v, rows=rows, w_c=w_c, z=z)
    np.testing.assert_allclose(
        q_dot, expected, atol=1e-6 * max(1.0, np.abs(expected).max())
    )
    if c == 0:
        np.testing.assert_array_equal(weighted_dls(j_e, w_e, x, w_v), q_dot)


def test_weighted_dls_special_cases() -> None:
    rng = np.random.default_rng(3)
    j_e = rng.normal(size=(6, 7))
    w_e = np.ones(6)
    x = rng.normal(size=6)
    row = rng.normal(size=(1, 7))
    # A heavy task on a redundant arm is met without giving up the main task:
    # configuration control uses the self-motion first.
    heavy = ConstraintTasks(row, np.array([0.3]), np.array([1e6]), np.zeros(1))
    q_dot = weighted_dls(j_e, w_e, x, 1e-9, heavy)
    assert float(row[0] @ q_dot) == pytest.approx(0.3, abs=1e-5)
    np.testing.assert_allclose(j_e @ q_dot, x, atol=1e-5)
    # A zero-weight task changes nothing.
    idle = ConstraintTasks(row, np.array([5.0]), np.zeros(1), np.zeros(1))
    np.testing.assert_allclose(
        weighted_dls(j_e, w_e, x, 1e-3, idle), weighted_dls(j_e, w_e, x, 1e-3)
    )
    # Non-redundant (6 x 6) and a conflicting heavy task: the task wins.
    square = j_e[:, :6]
    conflict = ConstraintTasks(
        row[:, :6], np.array([0.3]), np.array([1e8]), np.zeros(1)
    )
    q6 = weighted_dls(square, w_e, x, 1e-9, conflict)
    assert float(row[0, :6] @ q6) == pytest.approx(0.3, abs=1e-4)


# ------------------------------------------------------------ critical pairs
def _obstacle_mix(p: Array) -> list[Obstacle]:
    return [
        sphere(p + np.array([0.05, 0.08, -0.02]), 0.04, 1, [0.0, -0.3, 0.1]),
        Obstacle(
            2,
            Shape.CAPSULE,
            tuple(p + np.array([-0.12, 0.0, 0.05])),
            size=(0.03, 0.1),
            orientation=(0.0, 0.3826834, 0.0, 0.9238795),
            velocity=(0.2, 0.0, 0.0),
        ),
        Obstacle(
            3,
            Shape.BOX,
            tuple(p + np.array([0.0, -0.15, 0.0])),
            size=(0.05, 0.04, 0.06),
        ),
    ]


@pytest.mark.parametrize("moving", [True, False])
def test_scene_rows_match_the_pairwise_reference(moving: bool) -> None:
    kin = _state(HOME + np.array([0.2, -0.1, 0.2, -0.3, 0.1, 0.4]))
    scene = compute_scene(MODEL, _obstacle_mix(kin.p))
    p = replace(PARAMS, moving_obstacles=moving, d_soi=0.3)
    indices = np.flatnonzero(scene.d < p.d_soi)
    assert indices.size >= 6
    fast = scene_task_rows(kin, scene, indices, p)
    for c, i in enumerate(indices.tolist()):
        pair = scene[i]
        reference = collision_task(pair, p)
        u = -pair.normal
        np.testing.assert_allclose(fast.J_c[c], u @ pair.J_p, atol=1e-12)
        np.testing.assert_allclose(fast.J_c[c], reference.J_c[0], atol=1e-12)
        assert fast.z_dot_r[c] == pytest.approx(reference.z_dot_r[0], abs=1e-12)
        assert fast.W_c[c] == pytest.approx(reference.W_c[0])
        approach = min(float(u @ pair.obstacle_velocity), 0.0) if moving else 0.0
        assert reference.z_dot_r[0] == pytest.approx(
            approach - p.k_c * (p.d_soi - pair.d)
        )


def test_critical_direction_row_is_minus_the_clearance_rate() -> None:
    # J_c q_dot is the speed of P_ci towards the obstacle: d_dot = -J_c q_dot.
    q = HOME + np.array([0.1, 0.2, -0.1, 0.3, 0.2, -0.1])
    kin = _state(q)
    obstacle = [sphere(kin.p + np.array([0.05, 0.1, 0.0]), 0.05)]
    scene = compute_scene(MODEL, obstacle)
    i = scene.argmin()
    row = scene_task_rows(kin, scene, np.array([i]), PARAMS).J_c[0]
    q_dot = np.array([0.3, -0.2, 0.5, 0.1, -0.4, 0.2])
    h = 1e-6
    MODEL.update(q + h * q_dot)
    d_plus = compute_scene(MODEL, obstacle).d[i]
    MODEL.update(q - h * q_dot)
    d_minus = compute_scene(MODEL, obstacle).d[i]
    assert (d_plus - d_minus) / (2 * h) == pytest.approx(-float(row @ q_dot), abs=1e-6)


def test_moving_obstacle_reference_only_for_approach() -> None:
    kin = _state(HOME)
    p0 = kin.p
    p = replace(PARAMS, k_c=0.0)
    for velocity, expected_sign in (([0.0, 0.0, 0.3], -1), ([0.0, 0.0, -0.3], 0)):
        # Sphere below the TCP: moving up approaches, moving down recedes.
        pairs = compute_pairs(MODEL, [sphere(p0 - [0.0, 0.0, 0.12], 0.03, 1, velocity)])
        closest = min(pairs, key=lambda pair: pair.d)
        z = collision_task(closest, p).z_dot_r[0]
        if expected_sign:
            u = -closest.normal
            assert z == pytest.approx(float(u @ closest.obstacle_velocity))
            assert z < -0.2
        else:
            assert z == 0.0
    still = collision_task(closest, replace(p, moving_obstacles=False)).z_dot_r[0]
    assert still == 0.0


# ------------------------------------------------------------ the strategy
def test_nominal_is_the_weighted_solution_without_tasks() -> None:
    strategy = _no_self()
    kin = _state(HOME + 0.1)
    reference = task_reference(kin.p + 0.01, [0.05, 0.0, -0.02], kin.R)
    result = strategy.step(kin, reference, compute_scene(MODEL, []), DT)
    # Independent: x_dot_r = [v_d + K_pP e_p; K_pO e_O] and the lstsq form.
    e_p = reference.p_d - kin.p
    x_dot_r = np.concatenate([reference.v_d + 10.0 * e_p, np.zeros(3)])
    assert result.e is not None
    np.testing.assert_allclose(result.e[3:], 0.0, atol=1e-12)
    w_v = result.damping**2
    expected = _stacked_least_squares(
        kin.J,
        main_task_weights(PARAMS),
        x_dot_r,
        w_v,
        rows=np.zeros((0, 6)),
        w_c=np.zeros(0),
        z=np.zeros(0),
    )
    np.testing.assert_allclose(result.qd, expected, atol=1e-9)
    np.testing.assert_allclose(kin.J @ result.qd, x_dot_r, atol=2e-3)
    assert result.a_v == 0.0
    assert result.critical_capsule is None


def test_an_obstacle_inside_the_soi_adds_its_task() -> None:
    strategy = _no_self()
    kin = _state(HOME)
    reference = task_reference(kin.p, np.zeros(3), kin.R)
    scene = compute_scene(MODEL, [sphere(kin.p + np.array([0.0, 0.0, -0.12]), 0.03, 7)])
    result = strategy.step(kin, reference, scene, DT)
    closest = scene[scene.argmin()]
    assert result.critical_obstacle == 7
    assert result.critical_capsule == closest.capsule
    assert result.d_min == pytest.approx(closest.d)
    w_c = task_weight(np.array([closest.d]), PARAMS)[0]
    assert result.a_v == pytest.approx(w_c / PARAMS.w_c_max)
    assert result.r == PARAMS.d_soi
    # The critical point moves away from the obstacle (holding otherwise).
    u = -closest.normal
    assert float(u @ closest.J_p @ result.qd) < -0.01
    np.testing.assert_array_equal(result.qd_nominal, np.zeros(6) + result.qd_nominal)
    assert np.linalg.norm(result.qd_nominal) < 1e-12


def test_max_tasks_keeps_the_closest() -> None:
    kin = _state(HOME)
    near = [
        sphere(kin.p + np.array([0.0, 0.0, -0.1 - 0.02 * i]), 0.03, i) for i in range(5)
    ]
    scene = compute_scene(MODEL, near)
    p = replace(PARAMS, max_tasks=3, self_collision=False)
    tasks, labels, _ = ConfigurationControl(MODEL, p)._obstacle_tasks(kin, scene)
    inside = np.sort(scene.d[scene.d < p.d_soi])
    assert tasks.size == 3
    np.testing.assert_allclose(np.sort(tasks.d), inside[:3])
    assert len(labels) == 3


def test_mode_iii_holds_the_orientation_mode_i_may_give_it_up() -> None:
    kin = _state(HOME + np.array([0.0, 0.1, -0.2, 0.1, 0.2, 0.0]))
    reference = task_reference(kin.p, np.zeros(3), kin.R)
    scene = compute_scene(MODEL, [sphere(kin.p + np.array([0.0, 0.06, -0.1]), 0.03)])
    omega = {}
    for mode in Mode:
        result = _no_self(mode=mode).step(kin, reference, scene, DT)
        twist = kin.J @ result.qd
        omega[mode] = twist[3:]
        assert np.linalg.norm(twist[:3]) > 1e-3  # it does avoid
    assert np.linalg.norm(omega[Mode.FIXED_ORIENTATION]) < 0.05 * np.linalg.norm(
        omega[Mode.SIX_DOF]
    )
    # Schoenflies: only the rotation about the base z axis is free.
    assert np.linalg.norm(omega[Mode.SCHOENFLIES][:2]) < 0.05 * np.linalg.norm(
        omega[Mode.SIX_DOF][:2]
    )


def test_seven_dof_uses_the_self_motion() -> None:
    model = RobotModel.from_description(SEVEN)
    kin = _state(np.array(SEVEN.home_q), model)
    reference = task_reference(kin.p, np.zeros(3), kin.R)
    # An obstacle beside the elbow, along the elbow's self-motion circle
    # (about the shoulder-wrist line): the collision task is met by the
    # self-motion, and the pose task loses (almost) nothing.
    seg = model.capsule_segments()
    shoulder, elbow, wrist = np.array([0.0, 0.0, 0.36]), seg.p0[2], seg.p0[3]
    tangent = np.cross(wrist - shoulder, elbow - shoulder)
    tangent /= np.linalg.norm(tangent)
    scene = compute_scene(model, [sphere(elbow + 0.15 * tangent, 0.03)])
    result = _no_self(model=model).step(kin, reference, scene, DT)
    assert result.qd.shape == (7,)
    assert result.a_v > 0.0
    assert result.saturation == 1.0
    i = scene.argmin()
    task = scene_task_rows(kin, scene, np.array([i]), PARAMS)
    achieved = float(task.J_c[0] @ result.qd)
    assert achieved == pytest.approx(task.z_dot_r[0], rel=0.05)
    assert achieved < -0.1
    assert np.linalg.norm(kin.J @ result.qd) < 0.02 * abs(achieved)
    assert np.all(np.abs(result.qd) <= model.qd_max * (1 + 1e-12))
    # The same pair through the generic per-pair path.
    np.testing.assert_allclose(
        collision_task(scene[i], PARAMS).J_c[0], task.J_c[0], atol=1e-12
    )


# ------------------------------------------------------------ self collision
def test_self_pairs_come_in_the_scene_as_additional_tasks() -> None:
    # Folded: the wrist near the upper arm, several self pairs inside d_soi_self.
    q = np.array([0.0, -2.6, 2.7, -2.4, -1.57, 0.0])
    model = RobotModel.from_description(UR5E)
    model.update(HOME)
    own = SelfCollision.for_model(model, q_start=HOME)
    p = replace(PARAMS, d_soi_self=0.2)
    kin = _state(q, model)
    scene = compute_scene(model, [], own)
    assert scene.self_pairs is not None
    tasks = self_scene_tasks(scene.self_pairs, p)
    assert tasks.size > 0
    reference = task_reference(kin.p, np.zeros(3), kin.R)
    result = ConfigurationControl(model, p).step(kin, reference, scene, DT)
    plain = ConfigurationControl(model, replace(p, self_collision=False)).step(
        kin, reference, scene, DT
    )
    np.testing.assert_array_equal(result.qd_nominal, plain.qd)
    heaviest = int(np.argmax(tasks.W_c))
    assert float(tasks.J_c[heaviest] @ result.qd) < -1e-3  # the two points part
    # Without the set in the scene there is nothing to avoid.
    bare = ConfigurationControl(model, p).step(
        kin, reference, compute_scene(model, []), DT
    )
    np.testing.assert_array_equal(bare.qd, plain.qd)
    # Pairs outside d_soi_self add nothing.
    far = replace(p, d_soi_self=1e-3)
    assert scene.self_pairs.d_min > far.d_soi_self
    idle = ConfigurationControl(model, far).step(kin, reference, scene, DT)
    np.testing.assert_array_equal(idle.qd, plain.qd)


def test_self_scene_tasks_match_the_pairwise_form() -> None:
    q = np.array([0.0, -2.6, 2.7, -2.4, -1.57, 0.0])  # folded: wrist near the arm
    kin = _state(q)
    sc = SelfCollision.for_model(MODEL, q_start=HOME)
    scene = sc.scene()
    p = replace(PARAMS, d_soi_self=0.2)
    tasks = self_scene_tasks(scene, p)
    inside = np.flatnonzero(scene.d < p.d_soi_self)
    assert tasks.size == inside.size > 0
    for c, i in enumerate(inside.tolist()):
        reference = self_collision_task(scene[i], p)
        np.testing.assert_allclose(tasks.J_c[c], reference.J_c[0], atol=1e-12)
        assert tasks.W_c[c] == pytest.approx(reference.W_c[0])
    assert kin.q is not None


def test_sca_keeps_the_wrist_off_the_arm() -> None:
    # Pull the TCP towards the shoulder: the folding arm approaches itself.
    model = RobotModel.from_description(UR5E)
    model.update(HOME)
    r0 = model.tcp_rotation()
    goal = np.array([0.0, -0.13, 0.25])
    runs = {}
    for enabled in (True, False):
        strategy = ConfigurationControl(model, replace(PARAMS, self_collision=enabled))
        result = simulate(
            strategy, model, HOME, hold(goal, r0), lambda t: (), duration_s=2.0
        )
        sc = SelfCollision.for_model(model, q_start=HOME)
        worst = math.inf
        for q in result.q[::10]:
            model.update(q)
            worst = min(worst, sc.scene().d_min)
        runs[enabled] = worst
    assert runs[False] < 0.01  # without SCA the capsules touch
    assert runs[True] > runs[False] + 0.01


# ------------------------------------------------------------ closed loop
def test_case2_static_sphere_on_the_path() -> None:
    scenario = load_scenario("case2")
    model = RobotModel.from_description(UR5E)
    q0 = np.array(scenario.q0)
    model.update(q0)
    x, y, z = model.tcp_position().tolist()
    start = (x, y, z)
    r0 = model.tcp_rotation()

    def reference(t: float) -> TaskReference:
        ref = scenario.task.reference(min(t, scenario.duration_s), start)
        v_d = ref.linear_velocity if t <= scenario.duration_s else (0.0, 0.0, 0.0)
        return task_reference(ref.position, v_d, r0)

    result = simulate(
        _no_self(model=model),
        model,
        q0,
        reference,
        scenario.obstacles_at,
        duration_s=scenario.duration_s + 1.5,
    )
    clearance = [
        ground_truth_clearance(q, scenario.obstacles_at(t))
        for t, q in zip(result.t[::5], result.q[::5], strict=True)
    ]
    assert min(clearance) > 0.02
    end = np.array(scenario.task.end_position(start), dtype=np.float64)
    model.update(result.q_end)
    assert np.linalg.norm(model.tcp_position() - end) < 2e-3
    assert rotation_angle(r0, model.tcp_rotation()) < math.radians(1.0)
    assert np.all(np.abs(result.qd) <= MODEL.qd_max * (1 + 1e-12))
    assert float(np.abs(np.diff(result.qd, axis=0)).max()) / DT < 40.0  # smooth


def test_hold_with_an_approaching_sphere_recovers_the_pose() -> None:
    p0, r0 = home_pose()
    start = p0 + np.array([0.0, 0.3, -0.03])

    def obstacles(t: float) -> tuple[Obstacle, ...]:
        moving = t < 1.5
        position = start + np.array([0.0, -0.2, 0.0]) * min(t, 1.5)
        return (sphere(position, 0.04, 1, [0.0, -0.2, 0.0] if moving else [0, 0, 0]),)

    def away(t: float) -> tuple[Obstacle, ...]:
        return obstacles(t) if t < 2.5 else ()

    result = simulate(_no_self(), MODEL, HOME, hold(p0, r0), away, duration_s=4.0)
    clearance = [
        ground_truth_clearance(q, away(t))
        for t, q in zip(result.t[::5], result.q[::5], strict=True)
    ]
    assert min(clearance) > 0.0
    assert np.max(np.linalg.norm(result.p_tcp - p0, axis=1)) > 0.01  # it gave way
    assert np.linalg.norm(result.p_tcp[-1] - p0) < 1e-3  # and came back
