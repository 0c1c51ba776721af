"""The safety layer's compiled loops against their numpy references.

:mod:`controller.kernels` computes, in loops, what the numpy code of
:mod:`controller.geometry` and :mod:`controller.self_collision` computes in
array operations; here both run on random arms and scenes (spheres, capsules
and boxes, near and far) and must agree to rounding. Its QP solver must give
quadprog's answers (the same method) on random box-and-row problems.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pinocchio as pin
import quadprog
from hypothesis import example, given, settings
from hypothesis import strategies as st

from controller import kernel_codes, kernels
from controller.geometry import (
    DistanceScene,
    _capsule_pairs,
    _sphere_pairs,
    compute_scene,
)
from controller.model import CapsuleSegments, RobotModel
from controller.safety import (
    PairRows,
    SafetyLayer,
    SafetyParams,
    layer_rows,
    rows_from_scene,
    rows_from_self,
)
from controller.self_collision import SelfCollision, distance_gradient_rows
from controller.strategies.clik import _gram_solve_lapack
from protocol.wire.obstacles import Obstacle, Shape
from protocol.world.robots import get_description
from tests.unit.controller.controller_cases import Array

ROBOTS = ("ur5e", "iiwa7")
TOL = 1e-12
DT = 0.002
EXAMPLES = settings(max_examples=60, deadline=None)


@lru_cache(maxsize=4)
def _model(name: str) -> RobotModel:
    return RobotModel.from_description(get_description(name))


@lru_cache(maxsize=4)
def _self_collision(name: str) -> SelfCollision:
    return SelfCollision.for_model(_model(name))


def _vec3(a: Array) -> tuple[float, float, float]:
    return float(a[0]), float(a[1]), float(a[2])


def _random_q(name: str, rng: np.random.Generator) -> Array:
    desc = get_description(name)
    lo = np.maximum(np.array(desc.q_min), -math.pi)
    hi = np.minimum(np.array(desc.q_max), math.pi)
    q: Array = rng.uniform(lo, hi)
    return q


def _obstacles(
    model: RobotModel, rng: np.random.Generator, count: int
) -> list[Obstacle]:
    """Spheres, capsules and boxes 0-0.4 m from random capsules, some moving."""
    seg = model.capsule_segments()
    out: list[Obstacle] = []
    for i in range(count):
        k = int(rng.integers(len(seg.radius)))
        on_axis = seg.p0[k] + rng.uniform() * seg.d_l[k]
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        centre = on_axis + direction * (seg.radius[k] + rng.uniform(0.0, 0.4))
        velocity = rng.normal(size=3) * rng.uniform(0.0, 0.5)
        shape = [Shape.SPHERE, Shape.CAPSULE, Shape.BOX][i % 3]
        size = {
            Shape.SPHERE: (float(rng.uniform(0.02, 0.1)),),
            Shape.CAPSULE: (
                float(rng.uniform(0.02, 0.08)),
                float(rng.uniform(0.05, 0.3)),
            ),
            Shape.BOX: tuple(float(v) for v in rng.uniform(0.02, 0.1, size=3)),
        }[shape]
        quaternion = rng.normal(size=4)
        quaternion /= np.linalg.norm(quaternion)
        out.append(
            Obstacle(
                i + 3,
                shape,
                _vec3(centre),
                orientation=(
                    float(quaternion[0]),
                    float(quaternion[1]),
                    float(quaternion[2]),
                    float(quaternion[3]),
                ),
                size=size,
                velocity=_vec3(velocity),
            )
        )
    return out


def _reference_obstacle_rows(
    scene: DistanceScene, d_influence: float, offset: float
) -> PairRows:
    """The numpy form: select, then normals, gradients and drifts of those pairs."""
    model = scene.model
    index = np.flatnonzero(scene.d < d_influence)
    if not index.size:
        index = np.array([int(scene.d.argmin())], dtype=np.intp)
    p_robot, normal = scene.points_and_normals(index)
    j, k = np.divmod(index, len(model.capsule_names))
    gradient = distance_gradient_rows(model, scene.segments.link[k], p_robot, normal)
    drift = offset - (normal * scene.obstacle_velocity[j]).sum(axis=1)
    return PairRows(
        d=scene.d[index],
        gradient=gradient,
        drift=drift,
        obstacle=scene.obstacle_ids[j],
        capsule=k,
        capped=np.ones(index.size, dtype=np.bool_),
    )


def _assert_rows_equal(got: PairRows, want: PairRows) -> None:
    assert got.d.shape == want.d.shape
    np.testing.assert_allclose(got.d, want.d, rtol=0, atol=TOL)
    np.testing.assert_allclose(got.gradient, want.gradient, rtol=0, atol=TOL)
    np.testing.assert_allclose(got.drift, want.drift, rtol=0, atol=TOL)
    assert np.array_equal(got.obstacle, want.obstacle)
    assert np.array_equal(got.capsule, want.capsule)
    assert np.array_equal(got.capped, want.capped)


@EXAMPLES
@given(
    st.sampled_from(ROBOTS),
    st.integers(0, 2**32 - 1),
    st.integers(1, 9),
    st.floats(0.02, 0.5),
    st.sampled_from([0.0, -0.25]),
)
@example("ur5e", 0, 3, 0.02, 0.0)  # nothing in range: the closest pair alone
def test_obstacle_rows_match_the_numpy_form(
    name: str, seed: int, count: int, d_influence: float, offset: float
) -> None:
    rng = np.random.default_rng(seed)
    model = _model(name)
    model.update(_random_q(name, rng))
    scene = compute_scene(model, _obstacles(model, rng, count))
    rows, d_self = layer_rows(scene, d_influence, drift_offset=offset)
    _assert_rows_equal(rows, _reference_obstacle_rows(scene, d_influence, offset))
    assert d_self == math.inf
    _assert_rows_equal(
        rows_from_scene(scene, d_influence),
        _reference_obstacle_rows(scene, d_influence, 0.0),
    )


def test_a_sphere_centred_on_a_link_axis_gets_a_normal_across_the_link() -> None:
    model = _model("ur5e")
    model.update(np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0]))
    seg = model.capsule_segments()
    centre = seg.p0[2] + 0.5 * seg.d_l[2]  # on the forearm's axis: no direction
    scene = compute_scene(
        model, [Obstacle(1, Shape.SPHERE, _vec3(centre), size=(0.05,))]
    )
    rows = rows_from_scene(scene, 0.15)
    _assert_rows_equal(rows, _reference_obstacle_rows(scene, 0.15, 0.0))
    _, normal = scene.points_and_normals(np.flatnonzero(scene.d < 0.15))
    assert np.allclose(np.linalg.norm(normal, axis=1), 1.0)


@EXAMPLES
@given(st.sampled_from(ROBOTS), st.integers(0, 2**32 - 1), st.floats(0.02, 0.6))
def test_self_rows_match_the_self_scene(
    name: str, seed: int, d_influence: float
) -> None:
    rng = np.random.default_rng(seed)
    model = _model(name)
    model.update(_random_q(name, rng))
    own = _self_collision(name)
    obstacles = _obstacles(model, rng, 2)
    scene = compute_scene(model, obstacles)
    rows, d_self = layer_rows(scene, d_influence, own)
    self_scene = own.scene()
    want = rows_from_self(self_scene, d_influence)
    first = _reference_obstacle_rows(scene, d_influence, 0.0).d.size
    tail = PairRows(
        rows.d[first:],
        rows.gradient[first:],
        rows.drift[first:],
        rows.obstacle[first:],
        rows.capsule[first:],
        rows.capped[first:],
    )
    _assert_rows_equal(tail, want)
    assert abs(d_self - self_scene.d_min) <= TOL


def _reference_fast_path(
    layer: SafetyLayer, q: Array, desired: Array, previous: Array, rows: PairRows
) -> bool:
    """Whether ``desired`` passes the guard's tests and every damper (numpy)."""
    p = layer.params
    cap = (
        layer.speed_cap(layer.cap_distance_ahead(rows, previous))
        if rows.capped.any()
        else float(layer.qd_max.max())
    )
    v = np.minimum(layer.qd_max, cap)
    if not (
        np.all(np.abs(desired) <= v)
        and np.max(np.abs(desired - previous) / (layer.qdd_max * DT)) <= 1.0
    ):
        return False
    near = rows.d < layer.d_influence
    span = layer.d_influence - p.d_safe
    rate = rows.gradient[near] @ desired + rows.drift[near]
    if np.any(rate < -layer.xi * (rows.d[near] - p.d_safe) / span):
        return False
    for margin, speed in ((q - layer.q_min, desired), (layer.q_max - q, -desired)):
        inside = margin < layer.joint_influence
        bound = (
            -layer.joint_xi[inside]
            * (margin[inside] - p.joint_margin)
            / (layer.joint_influence[inside] - p.joint_margin)
        )
        if np.any(speed[inside] < bound):
            return False
    return True


@settings(max_examples=150, deadline=None)
@given(
    st.sampled_from(ROBOTS),
    st.integers(0, 2**32 - 1),
    st.sampled_from([0.02, 0.2, 1.0]),
    st.booleans(),
)
def test_the_fast_path_accepts_exactly_what_satisfies_every_constraint(
    name: str, seed: int, scale: float, near_limits: bool
) -> None:
    desc = get_description(name)
    rng = np.random.default_rng(seed)
    model = _model(name)
    q = _random_q(name, rng)
    if near_limits:  # some joints within their dampers' reach
        pick = rng.random(desc.dof) < 0.5
        edge = np.where(rng.random(desc.dof) < 0.5, desc.q_min, desc.q_max)
        q = np.where(pick, np.array(edge) - np.sign(edge) * rng.uniform(0.01, 0.3), q)
    model.update(q)
    layer = SafetyLayer(
        desc.qd_max, desc.qdd_max, desc.q_min, desc.q_max, DT, SafetyParams()
    )
    scene = compute_scene(model, _obstacles(model, rng, 3))
    rows, _ = layer_rows(scene, layer.d_influence, _self_collision(name))
    qd_max = np.array(desc.qd_max)
    desired = rng.uniform(-qd_max, qd_max) * scale
    previous = (
        desired + rng.uniform(-1.0, 1.0, desc.dof) * np.array(desc.qdd_max) * DT * 0.9
    )
    result = layer.filter(q, desired, previous, rows)
    assert (not result.modified) == _reference_fast_path(
        layer, q, desired, previous, rows
    )
    assert result.d_min == (float(rows.d.min()) if rows.d.size else math.inf)
    if not result.modified:
        assert np.array_equal(result.qd, desired)


def test_a_non_finite_command_never_takes_the_fast_path() -> None:
    desc = get_description("ur5e")
    model = _model("ur5e")
    q = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
    model.update(q)
    layer = SafetyLayer(desc.qd_max, desc.qdd_max, desc.q_min, desc.q_max, DT)
    rows = rows_from_scene(compute_scene(model, []), layer.d_influence)
    desired = np.zeros(6)
    desired[3] = math.nan
    try:
        layer.filter(q, desired, np.zeros(6), rows)
    except ValueError as exc:
        assert "finite" in str(exc)
    else:
        raise AssertionError("a NaN command was let through")


def _quadprog_reference(
    a_mat: Array, b: Array, lo: Array, hi: Array, *, desired: Array, w: Array
) -> Array | None:
    """The same QP by quadprog (fixed joints moved out); None if inconsistent."""
    free = hi > lo
    if not free.any():
        return (
            lo.copy() if not b.size or float((a_mat @ lo - b).min()) >= -1e-12 else None
        )
    k = int(free.sum())
    rows = a_mat[:, free]
    bound = b - a_mat[:, ~free] @ lo[~free]
    c_t = np.concatenate([np.eye(k), -np.eye(k), rows]).T
    c = np.concatenate([lo[free], -hi[free], bound])
    try:
        solution = quadprog.solve_qp(
            np.diag(w[free]), w[free] * desired[free], c_t, c, 0
        )[0]
    except ValueError:
        return None
    x: Array = lo.copy()
    x[free] = solution
    return x


@settings(max_examples=400, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 7), st.integers(0, 20))
def test_the_compiled_qp_agrees_with_quadprog(seed: int, n: int, r: int) -> None:
    rng = np.random.default_rng(seed)
    a_mat = rng.normal(size=(r, n)) * rng.uniform(0.01, 1.0)
    if r >= 2 and rng.random() < 0.3:  # two parallel rows, as two pairs on one link
        a_mat[1] = a_mat[0] * rng.uniform(0.5, 2.0)
    b = rng.normal(size=r) * rng.uniform(0.0, 1.0)
    lo = -rng.uniform(0.1, 3.0, size=n)
    hi = rng.uniform(0.1, 3.0, size=n)
    if rng.random() < 0.2:  # a joint decelerating at its bound: box a point
        j = int(rng.integers(n))
        hi[j] = lo[j]
    desired = rng.normal(size=n) * 2.0
    w = rng.uniform(0.5, 2.0, size=n) if rng.random() < 0.5 else np.ones(n)
    x = np.empty(n)
    status = kernels.box_qp(a_mat, b, lo, hi, desired, w, x)
    want = _quadprog_reference(a_mat, b, lo, hi, desired=desired, w=w)
    assert status != kernel_codes.QP_DEGENERATE
    if status == kernel_codes.QP_INFEASIBLE:
        assert want is None or (r and float((a_mat @ want - b).min()) < -1e-9)
        return
    assert want is not None
    np.testing.assert_allclose(x, want, rtol=0, atol=1e-9)
    assert np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12)
    if r:
        assert float((a_mat @ x - b).min()) >= -1e-9


def layer_case(
    name: str, rng: np.random.Generator
) -> tuple[Array, SafetyLayer, DistanceScene]:
    """A random arm pose (the cached model set to it), its layer, 4 obstacles' scene."""
    desc = get_description(name)
    model = _model(name)
    q = _random_q(name, rng)
    model.update(q)
    layer = SafetyLayer(desc.qd_max, desc.qdd_max, desc.q_min, desc.q_max, DT)
    return q, layer, compute_scene(model, _obstacles(model, rng, 4))


def layer_commands(
    name: str, rows: PairRows, rng: np.random.Generator, *, closing: bool
) -> tuple[Array, Array]:
    """A desired command (``closing``: into the obstacles, so the dampers bind)
    and a previous one [rad/s]."""
    qd_max = np.array(get_description(name).qd_max)
    desired = rng.uniform(-qd_max, qd_max)
    if closing and rows.d.size:
        push = -rows.gradient.sum(axis=0)
        desired = push / max(float(np.abs(push).max()), 1e-9) * qd_max * 0.9
    return desired, desired * rng.uniform(0.0, 1.0)


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(ROBOTS), st.integers(0, 2**32 - 1), st.booleans())
def test_the_quadprog_fallback_gives_the_compiled_filters_command(
    name: str, seed: int, closing: bool
) -> None:
    """The path taken when the compiled solver breaks down solves the same QP."""
    rng = np.random.default_rng(seed)
    q, layer, scene = layer_case(name, rng)
    rows, _ = layer_rows(scene, layer.d_influence, _self_collision(name))
    desired, previous = layer_commands(name, rows, rng, closing=closing)
    result = layer.filter(q, desired, previous, rows)
    if not result.modified:
        return
    qd, infeasible, slack_max, _ = layer._filter_quadprog(
        q, desired, previous, rows, result.speed_cap
    )
    assert infeasible == result.infeasible
    np.testing.assert_allclose(qd, result.qd, rtol=0, atol=1e-7)
    assert abs(slack_max - result.slack_max) <= 1e-7


def _segment_case(
    rng: np.random.Generator, links: int, axes: int, points: int
) -> tuple[np.ndarray, ...]:
    """Random link segments, obstacle axes and zero-length axes (spheres), mixed."""
    p0 = rng.uniform(-0.5, 0.5, (links, 3))
    d_l = rng.normal(size=(links, 3)) * rng.uniform(0.02, 0.5, (links, 1))
    q0 = rng.uniform(-0.6, 0.6, (axes + points, 3))
    d2 = rng.normal(size=(axes + points, 3)) * rng.uniform(
        0.01, 0.8, (axes + points, 1)
    )
    d2[axes:] = 0.0
    if axes >= 2:  # an axis parallel to a link, an axis crossing one
        d2[0] = d_l[0] * 1.3
        q0[1] = p0[0] + 0.5 * d_l[0] - 0.2 * d2[1]
    return p0, d_l, q0, d2


@EXAMPLES
@given(
    st.integers(0, 2**32 - 1), st.integers(1, 9), st.integers(0, 4), st.integers(0, 4)
)
def test_segment_pairs_match_the_numpy_forms(
    seed: int, links: int, axes: int, points: int
) -> None:
    # One compiled pass for sphere and capsule obstacles alike: the capsule
    # rows equal Ericson's vectorised form, the sphere rows the paper's
    # eqs. 4-6 (geometry._sphere_pairs), to 1e-12.
    if axes + points == 0:
        points = 1
    rng = np.random.default_rng(seed)
    p0, d_l, q0, d2 = _segment_case(rng, links, axes, points)
    l2 = np.einsum("ij,ij->i", d_l, d_l)
    seg = CapsuleSegments.build(
        np.vstack([p0, p0 + d_l]),
        l2=l2,
        inv_l2=1.0 / l2,
        radius=np.full(links, 0.05),
        link=np.arange(links, dtype=np.intp),
    )
    n = axes + points
    x, t, d_o = (np.full((n, links), np.nan) for _ in range(3))
    kernels.segment_pairs(seg.p0, seg.d_l, seg.l2, seg.inv_l2, q0, d2, x, t, d_o)
    if axes:
        s_ref, t_ref, d_ref = _capsule_pairs(seg, q0[:axes], d2[:axes])
        np.testing.assert_allclose(d_o[:axes], d_ref, rtol=0, atol=TOL)
        # Parallel axes have a segment of closest points: either end of the
        # rounding may pick another point of it, at the same distance. Other
        # pairs have one, but its parameters (in [0, 1]) come out of products
        # of squared lengths and carry the two forms' different rounding,
        # amplified by 1 / sin^2 of the angle between the axes (seen: 1.1e-12
        # at sin^2 0.03, 1.7e-12 at a smaller angle): 1e-11 plus that growth,
        # while the distances above hold to 1e-12.
        a_e = l2[None, :] * np.einsum("ij,ij->i", d2[:axes], d2[:axes])[:, None]
        b = d2[:axes] @ d_l.T
        sin2 = (a_e - b * b) / np.where(a_e > 0.0, a_e, 1.0)
        unique = sin2 > 1e-9
        tol = 1e-11 + 1e-15 / np.where(unique, sin2, 1.0)
        for got, want in ((x[:axes], s_ref), (t[:axes], t_ref)):
            error = np.abs(got - want)[unique]
            assert np.all(error <= tol[unique]), (error.max(), sin2[unique].min())
    if points:
        centres = q0[axes:]
        rows = np.column_stack(
            [centres, np.ones(points), np.einsum("ij,ij->i", centres, centres)]
        )
        x_ref, d_ref = _sphere_pairs(seg, rows)
        np.testing.assert_allclose(x[axes:], x_ref, rtol=0, atol=TOL)
        np.testing.assert_allclose(d_o[axes:], d_ref, rtol=0, atol=1e-9)
        assert np.all(t[axes:] == 0.0)


def _raw_obstacles(rng: np.random.Generator, count: int) -> np.ndarray:
    """Random rows of kernel_codes.TABLE_COLUMNS: every shape, some at rest."""
    raw = np.zeros((count, len(kernel_codes.TABLE_COLUMNS)))
    for j in range(count):
        shape = int(rng.integers(0, 3))
        quaternion = rng.normal(size=4)
        size = rng.uniform(0.01, 0.3, 3)
        if shape == kernel_codes.SHAPE_SPHERE:
            size[1:] = 0.0
        elif shape == kernel_codes.SHAPE_CAPSULE:
            size[2] = 0.0
        velocity = rng.normal(size=3) * rng.uniform(0.0, 1.0) * (j % 3 != 0)
        raw[j] = (
            shape, *rng.uniform(-1, 1, 3), *quaternion / np.linalg.norm(quaternion),
            *velocity, 3 * j + 1, *size,
        )  # fmt: skip
    return raw


@EXAMPLES
@given(st.integers(0, 2**32 - 1), st.integers(1, 6), st.integers(1, 9))
def test_obstacle_table_places_every_shape(seed: int, count: int, links: int) -> None:
    # A capsule's axis from centre - h k along 2 h k, k its rotation's third
    # column; spheres and boxes a point at the centre; rho the radius (0 for a
    # box); r_capsule + rho per pair; the speeds and whether any moves.
    rng = np.random.default_rng(seed)
    raw = _raw_obstacles(rng, count)
    radii = rng.uniform(0.02, 0.1, links)
    q0, d2, velocity = (np.full((count, 3), np.nan) for _ in range(3))
    speed, rho = np.full(count, np.nan), np.full(count, np.nan)
    radius_sum = np.full((count, links), np.nan)
    ids = np.full(count, -1, dtype=np.intp)
    moving = kernels.obstacle_table(
        raw, radii, q0, d2, velocity, speed, rho, radius_sum, ids
    )
    for j, row in enumerate(raw):
        shape, centre, (qx, qy, qz, qw) = int(row[0]), row[1:4], row[4:8]
        if shape == kernel_codes.SHAPE_CAPSULE:
            axis = pin.Quaternion(qw, qx, qy, qz).toRotationMatrix()[:, 2]
            np.testing.assert_allclose(q0[j], centre - row[13] * axis, atol=TOL)
            np.testing.assert_allclose(d2[j], 2.0 * row[13] * axis, atol=TOL)
        else:
            np.testing.assert_array_equal(q0[j], centre)
            np.testing.assert_array_equal(d2[j], 0.0)
        assert rho[j] == (0.0 if shape == kernel_codes.SHAPE_BOX else row[12])
        np.testing.assert_array_equal(velocity[j], row[8:11])
        vx, vy, vz = row[8:11].tolist()
        assert speed[j] == math.sqrt(vx * vx + vy * vy + vz * vz)
        np.testing.assert_array_equal(radius_sum[j], radii + rho[j])
        assert ids[j] == 3 * j + 1
    assert moving == bool(np.any(speed > 0.0))


@EXAMPLES
@given(
    st.integers(0, 2**32 - 1), st.integers(1, 9), st.integers(1, 5),
    st.sampled_from([0.0, 0.004, 0.1]),
)  # fmt: skip
def test_obstacle_pairs_are_segment_pairs_moved_on(
    seed: int, links: int, count: int, lead: float
) -> None:
    # The fused call is the lead, segment_pairs and the clearance, to the bit.
    rng = np.random.default_rng(seed)
    p0, d_l, q0, d2 = _segment_case(rng, links, count, 0)
    l2 = np.einsum("ij,ij->i", d_l, d_l)
    inv_l2 = 1.0 / l2
    velocity = rng.normal(size=(count, 3))
    radius_sum = rng.uniform(0.02, 0.2, (count, links))
    q_now = np.full((count, 3), np.nan)
    x, t, d_o, d = (np.full((count, links), np.nan) for _ in range(4))
    kernels.obstacle_pairs(
        p0, d_l, l2, inv_l2, q0, d2, velocity, lead, radius_sum, q_now, x, t, d_o, d
    )
    moved = q0 + lead * velocity
    x_ref, t_ref, d_o_ref = (np.full((count, links), np.nan) for _ in range(3))
    kernels.segment_pairs(p0, d_l, l2, inv_l2, moved, d2, x_ref, t_ref, d_o_ref)
    for got, want in ((q_now, moved), (x, x_ref), (t, t_ref), (d_o, d_o_ref)):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(d, d_o_ref - radius_sum)


@EXAMPLES
@given(
    st.integers(0, 2**32 - 1),
    st.integers(1, 6),
    st.integers(0, 3),
    st.sampled_from([1e-3, 1e-2]),
)
def test_gram_solve_is_eq_2_undamped_and_hands_damping_back(
    seed: int, k: int, extra: int, epsilon: float
) -> None:
    rng = np.random.default_rng(seed)
    n = k + extra
    a = rng.normal(size=(k, n))
    b = rng.normal(size=k)
    y = np.full(k, np.nan)
    sigma_min = float(np.linalg.svd(a, compute_uv=False).min())
    solved = kernels.gram_solve(a, b, epsilon, np.empty((k, k)), y)
    if sigma_min > epsilon * (1 + 1e-9):
        assert solved == 1
        y_ref, lam = _gram_solve_lapack(a, b, epsilon, 1e-3)
        assert lam == 0.0
        # Both solve J J^T y = b (Cholesky here, LU there): they agree to
        # rounding times the Gram matrix's condition number.
        cond = (float(np.linalg.svd(a, compute_uv=False).max()) / sigma_min) ** 2
        scale = float(np.abs(y_ref).max())
        np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-14 * cond * scale)
    # A J that loses rank needs the damping: the kernel hands it back.
    singular = a.copy()
    singular[-1] = singular[0] if k > 1 else 0.0
    assert kernels.gram_solve(singular, b, epsilon, np.empty((k, k)), y) == 0
    # More rows than columns: never undamped here.
    tall = rng.normal(size=(n + 1, n))
    assert (
        kernels.gram_solve(
            tall,
            rng.normal(size=n + 1),
            epsilon,
            np.empty((n + 1, n + 1)),
            np.empty(n + 1),
        )
        == 0
    )
