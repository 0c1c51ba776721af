"""The pinocchio model against the emulator's own DH kinematics, and its Jacobians."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from controller import model as model_module
from controller.model import BASE_FRAME, TOOL_FRAME, RobotModel, placement_view
from protocol.world.robots import UR5E
from robot_emulator import kinematics as emulator
from tests.unit.controller.controller_cases import HOME, Array

TOL = 1e-9
FD_STEP = 1e-6
FD_TOL = 1e-7

joint_angles = arrays(
    np.float64, (6,), elements=st.floats(-2 * math.pi, 2 * math.pi, width=64)
)
tcp_offsets = st.one_of(
    st.none(),
    arrays(np.float64, (6,), elements=st.floats(-0.3, 0.3, width=64)),
)

MODEL = RobotModel.from_description(UR5E)


def _model(tcp_offset: Array | None) -> RobotModel:
    return (
        MODEL if tcp_offset is None else RobotModel.from_description(UR5E, tcp_offset)
    )


# ------------------------------------------------------------ against the emulator
@settings(max_examples=150, deadline=None)
@given(joint_angles, tcp_offsets)
def test_tcp_pose_matches_emulator(q: Array, tcp_offset: Array | None) -> None:
    model = _model(tcp_offset)
    model.update(q)
    expected = emulator.tcp_transform(UR5E, q, tcp_offset)
    np.testing.assert_allclose(model.tcp_transform(), expected, atol=TOL)
    np.testing.assert_allclose(model.tcp_position(), expected[:3, 3], atol=TOL)
    np.testing.assert_allclose(model.tcp_rotation(), expected[:3, :3], atol=TOL)


@settings(max_examples=150, deadline=None)
@given(joint_angles)
def test_every_dh_frame_matches_emulator(q: Array) -> None:
    MODEL.update(q)
    frames = emulator.link_transforms(UR5E, q)
    assert len(frames) == UR5E.dof + 1
    for k, expected in enumerate(frames):
        np.testing.assert_allclose(MODEL.link_transform(k), expected, atol=TOL)


@settings(max_examples=150, deadline=None)
@given(joint_angles)
def test_capsule_segments_match_emulator(q: Array) -> None:
    MODEL.update(q)
    segments = MODEL.capsule_segments()
    expected = emulator.capsule_segments_in_base(UR5E, q)
    assert segments.p0.shape == (len(UR5E.capsules), 3)
    for k, (p0, p1, radius) in enumerate(expected):
        np.testing.assert_allclose(segments.p0[k], p0, atol=TOL)
        np.testing.assert_allclose(segments.p1[k], p1, atol=TOL)
        np.testing.assert_allclose(segments.d_l[k], p1 - p0, atol=TOL)
        assert segments.radius[k] == radius
        assert segments.l2[k] == pytest.approx(float((p1 - p0) @ (p1 - p0)))
        # The derived products used by the vectorised distances.
        assert segments.p0_sq[k] == pytest.approx(float(p0 @ p0), abs=TOL)
        assert segments.p0_dot_dl[k] == pytest.approx(float(p0 @ (p1 - p0)), abs=TOL)


@settings(max_examples=50, deadline=None)
@given(joint_angles)
def test_the_placement_view_is_every_frame_in_place(q: Array) -> None:
    # One array over pinocchio's own memory: after an update it holds every
    # frame's placement, rotation column by column, then translation.
    model = RobotModel.from_description(UR5E)
    view = placement_view(model.data)
    assert view is not None
    assert view.shape == (model.model.nframes, 12)
    model.update(q)
    for f in range(model.model.nframes):
        placement = model.data.oMf[f]
        np.testing.assert_array_equal(view[f, :9], placement.rotation.T.ravel())
        np.testing.assert_array_equal(view[f, 9:], placement.translation)


def test_the_segments_without_the_view_are_the_same(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # A pinocchio that lays its placements out otherwise: the per-frame path,
    # the same segments to rounding (a product summed in another order).
    monkeypatch.setattr(model_module, "placement_view", lambda data: None)
    fallback = RobotModel.from_description(UR5E)
    assert fallback._placements is None
    rng = np.random.default_rng(7)
    for _ in range(50):
        q = rng.uniform(-2 * math.pi, 2 * math.pi, 6)
        MODEL.update(q)
        fallback.update(q)
        got, want = MODEL.capsule_segments(), fallback.capsule_segments()
        np.testing.assert_allclose(got.ends, want.ends, rtol=0, atol=1e-15)
        np.testing.assert_allclose(got.d_l, want.d_l, rtol=0, atol=1e-15)
        # The TCP pose read through the view is the pose read from pinocchio.
        np.testing.assert_array_equal(MODEL.tcp_position(), fallback.tcp_position())
        np.testing.assert_array_equal(MODEL.tcp_rotation(), fallback.tcp_rotation())


@settings(max_examples=50, deadline=None)
@given(joint_angles)
def test_the_point_rate_basis_is_the_product_it_stands_for(q: Array) -> None:
    # B = M J, built entry by entry (each an entry of J, negated, or zero).
    MODEL.update(q)
    want = model_module._POINT_RATE_MAP @ MODEL.data.J
    np.testing.assert_array_equal(MODEL.point_rate_basis(), want)


def test_the_tcp_pose_is_a_copy_and_unknown_before_the_first_update() -> None:
    model = RobotModel.from_description(UR5E)
    assert np.isnan(model.tcp_position()).all()
    assert np.isnan(model.tcp_rotation()).all()
    model.update(HOME)
    p, rotation = model.tcp_position(), model.tcp_rotation()
    p[:] = 0.0
    rotation[:] = 0.0
    np.testing.assert_array_equal(model.tcp_position(), model.tcp_transform()[:3, 3])
    np.testing.assert_array_equal(model.tcp_rotation(), model.tcp_transform()[:3, :3])
    held = model.tcp_position()
    model.update(HOME + 0.3)
    assert not np.array_equal(held, model.tcp_position())  # a snapshot, not a view


@settings(max_examples=100, deadline=None)
@given(joint_angles)
def test_coal_capsules_sit_on_the_segments(q: Array) -> None:
    MODEL.update(q)
    expected = emulator.capsule_segments_in_base(UR5E, q)
    objects = MODEL.geometry_model.geometryObjects
    for k, (p0, p1, radius) in enumerate(expected):
        geometry = objects[k].geometry
        placement = MODEL.geometry_data.oMg[k]
        axis = placement.rotation[:, 2]
        half = geometry.halfLength
        assert geometry.radius == radius
        assert 2 * half == pytest.approx(float(np.linalg.norm(p1 - p0)))
        np.testing.assert_allclose(placement.translation - half * axis, p0, atol=TOL)
        np.testing.assert_allclose(placement.translation + half * axis, p1, atol=TOL)
        assert objects[k].name == UR5E.capsules[k].name


@settings(max_examples=100, deadline=None)
@given(joint_angles, tcp_offsets)
def test_tcp_jacobian_matches_emulator(q: Array, tcp_offset: Array | None) -> None:
    model = _model(tcp_offset)
    model.update(q)
    expected = emulator.geometric_jacobian(UR5E, q, tcp_offset)
    np.testing.assert_allclose(model.tcp_jacobian(), expected, atol=TOL)


# ------------------------------------------------------------ finite differences
def _rotation_log(rotation: Array) -> Array:
    log: Array = pin.log3(rotation)
    return log


@settings(max_examples=60, deadline=None)
@given(joint_angles)
def test_tcp_jacobian_matches_finite_differences(q: Array) -> None:
    model = RobotModel.from_description(UR5E, [0.0, 0.0, 0.205, 0.0, 0.0, 0.0])
    model.update(q)
    jacobian = model.tcp_jacobian()
    p = model.tcp_position()
    rotation = model.tcp_rotation()
    numeric = np.zeros((6, 6))
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = FD_STEP
        model.update(q + dq)
        p_plus, r_plus = model.tcp_position(), model.tcp_rotation()
        model.update(q - dq)
        p_minus, r_minus = model.tcp_position(), model.tcp_rotation()
        numeric[:3, i] = (p_plus - p_minus) / (2 * FD_STEP)
        # Angular velocity in the base frame: log(R(q + h) R(q - h)^T) / 2h.
        numeric[3:, i] = _rotation_log(r_plus @ r_minus.T) / (2 * FD_STEP)
    del rotation
    np.testing.assert_allclose(jacobian, numeric, atol=FD_TOL)
    assert p.shape == (3,)


@settings(max_examples=80, deadline=None)
@given(
    joint_angles,
    st.integers(0, 6),
    arrays(np.float64, (3,), elements=st.floats(-0.5, 0.5, width=64)),
)
def test_point_jacobian_matches_finite_differences(
    q: Array, link: int, local: Array
) -> None:
    MODEL.update(q)
    transform = MODEL.link_transform(link)
    point = transform[:3, :3] @ local + transform[:3, 3]
    jacobian = MODEL.point_jacobian(link, point)
    assert jacobian.shape == (3, 6)
    numeric = np.zeros((3, 6))
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = FD_STEP
        moved = []
        for sign in (1.0, -1.0):
            t = emulator.link_transforms(UR5E, q + sign * dq)[link]
            moved.append(t[:3, :3] @ local + t[:3, 3])
        numeric[:, i] = (moved[0] - moved[1]) / (2 * FD_STEP)
    np.testing.assert_allclose(jacobian, numeric, atol=FD_TOL)
    # Joints after the link do not move it.
    assert np.all(jacobian[:, link:] == 0.0)


def test_point_jacobian_of_the_tcp_is_the_tcp_jacobian() -> None:
    MODEL.update(HOME + 0.3)
    np.testing.assert_allclose(
        MODEL.point_jacobian(6, MODEL.tcp_position()),
        MODEL.tcp_jacobian()[:3],
        atol=1e-12,
    )


# ------------------------------------------------------------ structure
def test_one_revolute_joint_per_dh_row_and_limits() -> None:
    model = MODEL.model
    assert model.nq == model.nv == UR5E.dof
    assert [model.names[j] for j in range(1, 7)] == list(UR5E.joint_names)
    for j in range(1, 7):
        assert model.joints[j].shortname() == "JointModelRZ"
    np.testing.assert_array_equal(model.lowerPositionLimit, UR5E.q_min)
    np.testing.assert_array_equal(model.upperPositionLimit, UR5E.q_max)
    np.testing.assert_array_equal(model.velocityLimit, UR5E.qd_max)
    np.testing.assert_array_equal(MODEL.qd_max, UR5E.qd_max)
    np.testing.assert_array_equal(MODEL.q_min, UR5E.q_min)
    np.testing.assert_array_equal(MODEL.q_max, UR5E.q_max)
    assert model.existFrame(TOOL_FRAME)
    assert model.existFrame(BASE_FRAME)
    assert MODEL.n == 6
    assert MODEL.capsule_names == tuple(c.name for c in UR5E.capsules)
    np.testing.assert_array_equal(MODEL.capsule_links, [c.link for c in UR5E.capsules])
    np.testing.assert_array_equal(
        MODEL.capsule_radii, [c.radius for c in UR5E.capsules]
    )


def test_tool0_is_the_flange_composed_with_the_offset() -> None:
    offset = np.array([0.01, -0.02, 0.205, 0.1, -0.2, 0.3])
    model = RobotModel.from_description(UR5E, offset)
    model.update(HOME)
    flange = model.link_transform(6)
    tool = np.eye(4)
    tool[:3, :3] = emulator.matrix_from_rotation_vector(offset[3:])
    tool[:3, 3] = offset[:3]
    np.testing.assert_allclose(model.tcp_transform(), flange @ tool, atol=1e-12)
    np.testing.assert_array_equal(model.tcp_offset, offset)


def test_update_counts_generations_and_keeps_q() -> None:
    model = RobotModel.from_description(UR5E)
    assert model.generation == 0
    model.update(HOME)
    model.update(HOME + 0.1)
    assert model.generation == 2
    np.testing.assert_array_equal(model.q, HOME + 0.1)
    # Returned arrays are copies: mutating them does not change the model.
    position = model.tcp_position()
    position[:] = 0.0
    assert np.any(model.tcp_position() != 0.0)


def test_segments_are_recomputed_after_update() -> None:
    model = RobotModel.from_description(UR5E)
    model.update(HOME)
    first = model.capsule_segments()
    assert model.capsule_segments() is first
    model.update(HOME + 0.2)
    assert model.capsule_segments() is not first


@pytest.mark.parametrize(
    "q", [np.zeros(5), np.zeros(7), np.array([0, 0, 0, 0, 0, math.nan])]
)
def test_update_refuses_bad_q(q: Array) -> None:
    with pytest.raises(ValueError, match="q must be finite"):
        MODEL.update(q)


@pytest.mark.parametrize("offset", [np.zeros(5), [0, 0, math.inf, 0, 0, 0]])
def test_bad_tcp_offset_is_refused(offset: object) -> None:
    with pytest.raises(ValueError, match="tcp_offset"):
        RobotModel.from_description(UR5E, offset)  # type: ignore[arg-type]


@pytest.mark.parametrize("link", [-1, 7, True])
def test_bad_link_index_is_refused(link: int) -> None:
    MODEL.update(HOME)
    with pytest.raises(ValueError, match="DH frame index"):
        MODEL.point_jacobian(link, np.zeros(3))
    with pytest.raises(ValueError, match="DH frame index"):
        MODEL.link_transform(link)


def test_base_link_has_zero_jacobian_and_identity_frame() -> None:
    MODEL.update(HOME)
    assert np.all(MODEL.point_jacobian(0, np.ones(3)) == 0.0)
    np.testing.assert_array_equal(MODEL.link_transform(0), np.eye(4))
