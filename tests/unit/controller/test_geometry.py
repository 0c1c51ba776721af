"""Distance pairs: the paper's eqs. 4-6, segment-segment, boxes, lazy Jacobians."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from controller.geometry import (
    DistanceScene,
    SceneBuilder,
    SegmentCase,
    StaleSceneError,
    compute_pairs,
    compute_scene,
    segment_point_distance,
    segment_segment_closest,
)
from controller.model import RobotModel
from controller.self_collision import SelfCollision
from protocol.wire.obstacles import Obstacle, Shape
from protocol.world.robots import UR5E
from robot_emulator.kinematics import capsule_segments_in_base, link_transforms
from tests.unit.controller.controller_cases import (
    HOME,
    Array,
    closest_on_segment,
    quaternion_matrix,
    segment_box_distance,
    segment_segment_reference,
    sphere,
)

MODEL = RobotModel.from_description(UR5E)
M = len(UR5E.capsules)

points = arrays(np.float64, (3,), elements=st.floats(-1.0, 1.0, width=64))
joint_angles = arrays(
    np.float64, (6,), elements=st.floats(-2 * math.pi, 2 * math.pi, width=64)
)
unit_quaternions = arrays(np.float64, (4,), elements=st.floats(-1.0, 1.0)).filter(
    lambda v: float(np.linalg.norm(v)) > 0.1
)


def _unit(v: Array) -> tuple[float, float, float, float]:
    u = v / np.linalg.norm(v)
    return (float(u[0]), float(u[1]), float(u[2]), float(u[3]))


# ------------------------------------------------------------ eqs. 4-6
def test_case_a_beyond_the_distal_end() -> None:
    # cos(beta) < 0: P_r is the distal extremity, d_o = d_d (eq. 4).
    p0, p1 = np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
    p_o = np.array([1.5, 0.3, 0.0])
    x, d_o, case = segment_point_distance(p0, p1, p_o)
    assert int(case) == SegmentCase.A_DISTAL.value == 4
    assert x == 1.0
    assert d_o == pytest.approx(float(np.linalg.norm(p_o - p1)))


def test_case_b_beside_the_link() -> None:
    # cos(alpha) >= 0 and cos(beta) >= 0: d_o = |d_l x d_p| / d_l,
    # x = d_p cos(alpha) / d_l (eq. 5).
    p0, p1 = np.array([0.0, 0.0, 0.0]), np.array([2.0, 0.0, 0.0])
    p_o = np.array([0.5, 0.3, -0.4])
    x, d_o, case = segment_point_distance(p0, p1, p_o)
    assert int(case) == SegmentCase.B_INTERIOR.value == 5
    d_l, d_p = p1 - p0, p_o - p0
    cos_alpha = float(d_l @ d_p) / (np.linalg.norm(d_l) * np.linalg.norm(d_p))
    assert x == pytest.approx(np.linalg.norm(d_p) * cos_alpha / np.linalg.norm(d_l))
    assert x == pytest.approx(0.25)
    assert d_o == pytest.approx(
        np.linalg.norm(np.cross(d_l, d_p)) / np.linalg.norm(d_l)
    )
    assert d_o == pytest.approx(0.5)


def test_case_c_behind_the_proximal_end() -> None:
    # cos(alpha) < 0: P_r is the proximal extremity, d_o = d_p (eq. 6).
    p0, p1 = np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    p_o = np.array([0.2, 0.0, -0.1])
    x, d_o, case = segment_point_distance(p0, p1, p_o)
    assert int(case) == SegmentCase.C_PROXIMAL.value == 6
    assert x == 0.0
    assert d_o == pytest.approx(float(np.linalg.norm(p_o - p0)))


def test_boundaries_between_cases_are_continuous() -> None:
    p0, p1 = np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
    for p_o, expected in (([0.0, 0.5, 0.0], 0.0), ([1.0, 0.5, 0.0], 1.0)):
        x, d_o, case = segment_point_distance(p0, p1, np.array(p_o))
        assert case == SegmentCase.B_INTERIOR  # cos = 0 belongs to (b)
        assert x == pytest.approx(expected)
        assert d_o == pytest.approx(0.5)


def test_zero_length_link_is_case_c() -> None:
    p0 = np.array([0.1, 0.2, 0.3])
    x, d_o, case = segment_point_distance(p0, p0, np.array([0.1, 0.2, 1.3]))
    assert float(x) == 0.0
    assert int(case) == SegmentCase.C_PROXIMAL
    assert d_o == pytest.approx(1.0)


@settings(max_examples=400, deadline=None)
@given(points, points, points)
def test_segment_point_matches_the_projection_reference(
    p0: Array, p1: Array, p_o: Array
) -> None:
    x, d_o, _ = segment_point_distance(p0, p1, p_o)
    t, closest = closest_on_segment(p0, p1, p_o)
    assert float(d_o) == pytest.approx(float(np.linalg.norm(p_o - closest)), abs=1e-9)
    if float((p1 - p0) @ (p1 - p0)) > 1e-12:
        assert float(x) == pytest.approx(t, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(joint_angles, st.lists(points, min_size=1, max_size=6))
def test_vectorised_sphere_pairs_equal_the_literal_eqs_4_to_6(
    q: Array, centres: list[Array]
) -> None:
    MODEL.update(q)
    obstacles = [sphere(c, 0.03, i) for i, c in enumerate(centres)]
    scene = compute_scene(MODEL, obstacles)
    segments = MODEL.capsule_segments()
    for j, centre in enumerate(centres):
        x, d_o, _ = segment_point_distance(segments.p0, segments.p1, centre[None, :])
        # 1e-7 m: a point on the segment has d = sqrt(round-off) ~ 1e-9 one way
        # and exactly 0 the other (hypothesis found q = 0, centre on link 0).
        np.testing.assert_allclose(scene.d_o[j * M : (j + 1) * M], d_o, atol=1e-7)
        np.testing.assert_allclose(scene.x[j * M : (j + 1) * M], x, atol=1e-9)


# ------------------------------------------------------------ segment-segment
@settings(max_examples=400, deadline=None)
@given(points, points, points, points)
def test_segment_segment_matches_the_exhaustive_reference(
    p0: Array, p1: Array, q0: Array, q1: Array
) -> None:
    s, t = segment_segment_closest(p0, p1, q0, q1)
    assert 0.0 <= float(s) <= 1.0
    assert 0.0 <= float(t) <= 1.0
    distance = float(np.linalg.norm(p0 + s * (p1 - p0) - q0 - t * (q1 - q0)))
    _, _, expected = segment_segment_reference(p0, p1, q0, q1)
    # 1e-8 m: a 1e-8 m long segment (hypothesis found one) loses digits to
    # the 1 / |d|^2 of the clamped solution; a micron is far below any use.
    assert distance == pytest.approx(expected, abs=1e-8)


def test_segment_segment_degenerate_and_parallel() -> None:
    a, b = np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
    # Parallel, overlapping: distance 0.2 along the overlap.
    s, t = segment_segment_closest(
        a, b, np.array([0.5, 0.2, 0.0]), np.array([1.5, 0.2, 0.0])
    )
    point = a + s * (b - a)
    other = np.array([0.5, 0.2, 0.0]) + t * np.array([1.0, 0.0, 0.0])
    assert np.linalg.norm(point - other) == pytest.approx(0.2)
    # Point against segment, both ways, and point against point.
    p = np.array([0.3, 0.4, 0.0])
    s, t = segment_segment_closest(a, b, p, p)
    assert float(s) == pytest.approx(0.3)
    assert float(t) == 0.0
    s, t = segment_segment_closest(p, p, a, b)
    assert float(s) == 0.0
    assert float(t) == pytest.approx(0.3)
    s, t = segment_segment_closest(p, p, a, a)
    assert (float(s), float(t)) == (0.0, 0.0)


# ------------------------------------------------------------ scenes
@settings(max_examples=100, deadline=None)
@given(joint_angles, points, st.floats(0.01, 0.2))
def test_sphere_pairs_against_the_emulator_geometry(
    q: Array, centre: Array, radius: float
) -> None:
    MODEL.update(q)
    scene = compute_scene(MODEL, [sphere(centre, radius, 7, (0.1, -0.2, 0.3))])
    assert len(scene) == M
    for k, (a, b, r_capsule) in enumerate(capsule_segments_in_base(UR5E, q)):
        _, closest = closest_on_segment(a, b, centre)
        expected = float(np.linalg.norm(centre - closest)) - r_capsule - radius
        assert scene.d[k] == pytest.approx(expected, abs=1e-9)
        pair = scene[k]
        assert pair.capsule == UR5E.capsules[k].name
        assert pair.obstacle_id == 7
        assert pair.d == pytest.approx(expected, abs=1e-9)
        np.testing.assert_allclose(pair.p_robot, closest, atol=1e-9)
        assert np.linalg.norm(pair.normal) == pytest.approx(1.0)
        if pair.d_o > 1e-6:
            # d_hat_o points from the obstacle centre to P_r.
            np.testing.assert_allclose(
                pair.normal, (closest - centre) / pair.d_o, atol=1e-7
            )
        np.testing.assert_allclose(
            pair.p_obstacle, centre + radius * pair.normal, atol=1e-9
        )
        np.testing.assert_allclose(pair.obstacle_velocity, [0.1, -0.2, 0.3])
        assert pair.obstacle_speed == pytest.approx(math.sqrt(0.14))


@settings(max_examples=100, deadline=None)
@given(
    joint_angles, points, unit_quaternions, st.floats(0.01, 0.1), st.floats(0.01, 0.3)
)
@example(  # near parallel to the base capsule: the reference's solve was off
    q=np.zeros(6),
    centre=np.array([0.0, 0.0, 0.125]),
    quaternion=np.array([1.0, 1.1920929e-07, 1.1920929e-07, 1.1920929e-07]),
    radius=0.0625,
    half_length=0.25,
)
def test_capsule_obstacles_against_the_reference(
    q: Array, centre: Array, quaternion: Array, radius: float, half_length: float
) -> None:
    MODEL.update(q)
    orientation = _unit(quaternion)
    obstacle = Obstacle(
        3,
        Shape.CAPSULE,
        (float(centre[0]), float(centre[1]), float(centre[2])),
        orientation,
        (radius, half_length),
    )
    scene = compute_scene(MODEL, [obstacle])
    axis = quaternion_matrix(orientation)[:, 2] * half_length
    q0, q1 = centre - axis, centre + axis
    for k, (a, b, r_capsule) in enumerate(capsule_segments_in_base(UR5E, q)):
        _, _, distance = segment_segment_reference(a, b, q0, q1)
        assert scene.d[k] == pytest.approx(distance - r_capsule - radius, abs=1e-8)
        pair = scene[k]
        assert pair.d_o == pytest.approx(distance, abs=1e-8)
        # P_r on the link axis, the obstacle witness on the obstacle surface:
        # they are d_o - radius = d + r_capsule apart along the normal.
        if pair.d_o > radius:
            gap = pair.p_robot - pair.p_obstacle
            assert float(np.linalg.norm(gap)) == pytest.approx(
                pair.d + r_capsule, abs=1e-8
            )
            np.testing.assert_allclose(
                gap / np.linalg.norm(gap), pair.normal, atol=1e-6
            )


@settings(max_examples=40, deadline=None)
@given(joint_angles, points, unit_quaternions)
def test_box_obstacles_against_the_sampled_reference(
    q: Array, centre: Array, quaternion: Array
) -> None:
    MODEL.update(q)
    orientation = _unit(quaternion)
    half = np.array([0.05, 0.1, 0.15])
    obstacle = Obstacle(
        4,
        Shape.BOX,
        (float(centre[0]), float(centre[1]), float(centre[2])),
        orientation,
        (0.05, 0.1, 0.15),
    )
    scene = compute_scene(MODEL, [obstacle])
    rotation = quaternion_matrix(orientation)
    for k, (a, b, r_capsule) in enumerate(capsule_segments_in_base(UR5E, q)):
        reference = segment_box_distance(a, b, centre, rotation, half) - r_capsule
        pair = scene[k]
        if reference > 1e-3:
            assert pair.d == pytest.approx(reference, abs=1e-5)
            # P_r on the axis, one radius behind the robot's surface witness.
            witness = pair.p_robot - r_capsule * pair.normal
            assert float(np.linalg.norm(witness - pair.p_obstacle)) == pytest.approx(
                pair.d, abs=1e-5
            )
        else:
            assert pair.d <= reference + 1e-5
        _, on_axis = closest_on_segment(a, b, pair.p_robot)
        np.testing.assert_allclose(on_axis, pair.p_robot, atol=1e-9)
        assert np.linalg.norm(pair.normal) == pytest.approx(1.0)


def test_penetration_is_negative() -> None:
    MODEL.update(HOME)
    segments = MODEL.capsule_segments()
    middle = 0.5 * (segments.p0[4] + segments.p1[4])  # on the forearm's axis
    offset = middle + np.array([0.0, 0.0, 0.02])
    scene = compute_scene(MODEL, [sphere(offset, 0.05)])
    assert scene.d[4] == pytest.approx(0.02 - 0.045 - 0.05)
    assert scene.d_min < 0
    np.testing.assert_allclose(scene[4].normal, [0.0, 0.0, -1.0], atol=1e-12)


def test_centre_on_the_axis_gets_a_perpendicular_normal() -> None:
    MODEL.update(HOME)
    segments = MODEL.capsule_segments()
    middle = 0.5 * (segments.p0[4] + segments.p1[4])
    scene = compute_scene(MODEL, [sphere(middle, 0.05)])
    pair = scene[4]
    # d_o from the dot-product form resolves ~1e-8 m near the axis.
    assert pair.d_o == pytest.approx(0.0, abs=1e-7)
    assert np.linalg.norm(pair.normal) == pytest.approx(1.0)
    assert abs(float(pair.normal @ segments.d_l[4])) < 1e-12
    assert np.all(np.isfinite(scene.normal))


def test_mixed_shapes_keep_obstacle_order_and_ids() -> None:
    MODEL.update(HOME)
    obstacles = [
        sphere([0.3, 0.3, 0.3], 0.05, 10),
        Obstacle(11, Shape.BOX, (-0.3, 0.2, 0.3), size=(0.05, 0.05, 0.05)),
        Obstacle(12, Shape.CAPSULE, (0.0, 0.4, 0.4), size=(0.04, 0.1)),
        sphere([-0.5, -0.3, 0.5], 0.05, 13),
    ]
    scene = compute_scene(MODEL, obstacles)
    assert len(scene) == 4 * M
    np.testing.assert_array_equal(scene.obstacle_ids, [10, 11, 12, 13])
    np.testing.assert_array_equal(scene.obstacle_index, np.repeat(np.arange(4), M))
    np.testing.assert_array_equal(scene.capsule_index, np.tile(np.arange(M), 4))
    alone = [compute_scene(MODEL, [o]) for o in obstacles]
    for j, single in enumerate(alone):
        np.testing.assert_allclose(scene.d[j * M : (j + 1) * M], single.d, atol=1e-12)
        np.testing.assert_allclose(
            scene.normal[j * M : (j + 1) * M], single.normal, atol=1e-12
        )
        for k in range(M):
            assert scene[j * M + k].obstacle_id == obstacles[j].id
    assert scene.d_min == pytest.approx(float(scene.d.min()))
    assert scene.argmin() == int(np.argmin(scene.d))


def test_a_lead_measures_each_obstacle_moved_on_at_its_velocity() -> None:
    MODEL.update(HOME)
    v = {10: (0.5, -0.2, 0.1), 11: (-0.3, 0.0, 0.4), 12: (0.0, 0.0, 0.0)}
    seen = (
        Obstacle(10, Shape.SPHERE, (0.3, 0.3, 0.3), size=(0.05,), velocity=v[10]),
        Obstacle(11, Shape.BOX, (-0.3, 0.2, 0.3), size=(0.05, 0.05, 0.05),
                 velocity=v[11]),
        Obstacle(12, Shape.CAPSULE, (0.0, 0.4, 0.4), size=(0.04, 0.1)),
    )  # fmt: skip
    lead = 0.012
    now = [
        Obstacle(o.id, o.shape, (o.position[0] + lead * v[o.id][0],
                 o.position[1] + lead * v[o.id][1], o.position[2] + lead * v[o.id][2]),
                 size=o.size, velocity=o.velocity)
        for o in seen
    ]  # fmt: skip
    builder = SceneBuilder(MODEL)
    ahead = builder(seen, lead)
    moved = compute_scene(MODEL, now)
    np.testing.assert_allclose(ahead.d, moved.d, atol=1e-12)
    np.testing.assert_allclose(ahead.normal, moved.normal, atol=1e-12)
    np.testing.assert_allclose(ahead[0].p_obstacle, moved[0].p_obstacle, atol=1e-12)
    # No lead, or no velocity: the poses as seen (the table is reused).
    np.testing.assert_array_equal(builder(seen).d, compute_scene(MODEL, seen).d)
    still = (seen[2],)
    np.testing.assert_array_equal(builder(still, lead).d, compute_scene(MODEL, still).d)


def test_lazy_pair_vectors_equal_the_array_vectors() -> None:
    MODEL.update(HOME + 0.2)
    obstacles = [sphere([0.1 * i, 0.3, 0.4], 0.05, i) for i in range(5)]
    lazy = compute_scene(MODEL, obstacles)
    eager = compute_scene(MODEL, obstacles)
    arrays_ = (eager.p_robot, eager.p_obstacle, eager.normal)
    for i in range(len(lazy)):
        pair = lazy[i]
        np.testing.assert_allclose(pair.p_robot, arrays_[0][i], atol=1e-12)
        np.testing.assert_allclose(pair.p_obstacle, arrays_[1][i], atol=1e-12)
        np.testing.assert_allclose(pair.normal, arrays_[2][i], atol=1e-12)
        np.testing.assert_array_equal(
            pair.J_p, MODEL.point_jacobian(pair.link, pair.p_robot)
        )
        assert pair.link == UR5E.capsules[pair.capsule_index].link


def test_pair_jacobian_matches_finite_differences_of_the_witness() -> None:
    q = HOME + np.array([0.1, -0.2, 0.3, 0.1, 0.2, -0.1])
    MODEL.update(q)
    scene = compute_scene(MODEL, [sphere([-0.45, 0.0, 0.35], 0.05)])
    pair = scene[scene.argmin()]
    # The witness point, held fixed in its link's DH frame.
    frame = link_transforms(UR5E, q)[pair.link]
    local = frame[:3, :3].T @ (pair.p_robot - frame[:3, 3])
    numeric = np.zeros((3, 6))
    step = 1e-6
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = step
        ends = []
        for sign in (1.0, -1.0):
            moved = link_transforms(UR5E, q + sign * dq)[pair.link]
            ends.append(moved[:3, :3] @ local + moved[:3, 3])
        numeric[:, i] = (ends[0] - ends[1]) / (2 * step)
    np.testing.assert_allclose(pair.J_p, numeric, atol=1e-7)


def test_stale_scene_refuses_pairs_but_keeps_arrays() -> None:
    model = RobotModel.from_description(UR5E)
    model.update(HOME)
    scene = compute_scene(model, [sphere([0.3, 0.3, 0.3])])
    model.update(HOME + 0.1)
    with pytest.raises(StaleSceneError) as caught:
        scene[0]
    assert (caught.value.scene_generation, caught.value.model_generation) == (1, 2)
    assert scene.d.shape == (M,)


def test_empty_scene() -> None:
    MODEL.update(HOME)
    scene = compute_scene(MODEL, [])
    assert len(scene) == 0
    assert scene.d_min == math.inf
    assert list(scene) == []
    with pytest.raises(ValueError, match="empty"):
        scene.argmin()
    assert DistanceScene.empty(MODEL).d.shape == (0,)


def test_indexing_and_slices() -> None:
    MODEL.update(HOME)
    scene = compute_scene(MODEL, [sphere([0.3, 0.3, 0.3])])
    assert scene[-1].capsule_index == M - 1
    assert [p.capsule_index for p in scene[2:4]] == [2, 3]
    with pytest.raises(IndexError):
        scene[M]
    pairs = compute_pairs(MODEL, [sphere([0.3, 0.3, 0.3])])
    assert [p.d for p in pairs] == pytest.approx(list(scene.d))


def test_builder_reuses_the_table_of_the_same_tuple() -> None:
    model = RobotModel.from_description(UR5E)
    builder = SceneBuilder(model)
    obstacles = (sphere([0.3, 0.3, 0.3]), sphere([0.2, -0.3, 0.3], ident=2))
    model.update(HOME)
    first = builder(obstacles)
    model.update(HOME + 0.3)
    second = builder(obstacles)
    reference = compute_scene(model, list(obstacles))
    np.testing.assert_allclose(second.d, reference.d, atol=1e-12)
    assert not np.allclose(first.d, second.d)


@settings(max_examples=80, deadline=None)
@given(
    joint_angles,
    points,
    unit_quaternions,
    st.tuples(*[st.floats(0.01, 0.3)] * 3),
)
def test_compiled_box_pairs_are_coals_distances(
    q: Array, centre: Array, quaternion: Array, half: tuple[float, float, float]
) -> None:
    # kernels.box_pairs (exact, per piece of the convex squared distance)
    # against coal's GJK on every link; where an axis meets the box the scene
    # takes coal's signed distance itself.
    MODEL.update(q)
    position = (float(centre[0]), float(centre[1]), float(centre[2]))
    box = Obstacle(4, Shape.BOX, position, _unit(quaternion), half)
    scene = compute_scene(MODEL, [box])
    seg = MODEL.capsule_segments()
    m = seg.p0.shape[0]
    d, d_o, x = np.zeros((1, m)), np.zeros((1, m)), np.zeros((1, m))
    coal_pairs: dict[int, tuple[Array, Array]] = {}
    rotation = quaternion_matrix(_unit(quaternion))
    placed = (0, np.array(position), rotation, np.array(half))
    SceneBuilder(MODEL)._box_pairs(
        box, placed, seg, list(range(m)), d=d, d_o=d_o, x=x, out=coal_pairs
    )
    for k in range(m):
        pair = scene[k]
        # coal's GJK stops about 1e-6 m short (the exact value is the sampled
        # reference's, test_box_obstacles_against_the_sampled_reference).
        assert pair.d == pytest.approx(float(d[0, k]), abs=1e-5)
        if d_o[0, k] > 1e-3:
            # Outside: a closest pair (a face parallel to the axis has many):
            # the box's witness on the box, the gap along the normal.
            gap = pair.p_robot - pair.p_obstacle
            assert float(np.linalg.norm(gap)) == pytest.approx(pair.d_o, abs=1e-9)
            np.testing.assert_allclose(gap / pair.d_o, pair.normal, atol=1e-9)
            local = rotation.T @ (pair.p_obstacle - centre)
            assert np.all(np.abs(local) <= np.array(half) + 1e-9)


def test_the_scene_carries_the_self_pairs_measured_once() -> None:
    model = RobotModel.from_description(UR5E)
    model.update(HOME)
    own = SelfCollision.for_model(model, q_start=HOME)
    q = np.array([0.0, -2.6, 2.7, -2.4, -1.57, 0.0])  # folded
    model.update(q)
    scene = compute_scene(model, [sphere([0.3, 0.3, 0.3])], own)
    first = scene.self_pairs
    assert first is not None and first is scene.self_pairs  # one measurement
    np.testing.assert_array_equal(first.d, own.scene().d)
    assert first.d_min < 0.2  # folded: the wrist near the arm
    assert compute_scene(model, [sphere([0.3, 0.3, 0.3])]).self_pairs is None
    assert compute_scene(model, [], own).self_pairs is not None  # no obstacles
    stale = compute_scene(model, [], own)
    model.update(HOME)
    with pytest.raises(StaleSceneError):
        _ = stale.self_pairs


def test_scene_names_and_range_without_jacobians() -> None:
    MODEL.update(HOME)
    scene = compute_scene(
        MODEL, [sphere([3.0, 0, 0]), sphere([0.3, 0.3, 0.3], ident=7)]
    )
    inside = scene.within(1.0)
    assert inside == sorted(inside) and inside
    assert all(scene.d[i] < 1.0 for i in inside)
    assert all(i >= len(MODEL.capsule_names) for i in inside)  # only the near one
    i = scene.argmin()
    pair = scene[i]
    assert scene.pair_names(i) == (pair.capsule, pair.obstacle_id) == (pair.capsule, 7)
