"""Unit tests for the emulator's own DH forward kinematics."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from protocol.world.robots import UR5E
from robot_emulator.kinematics import (
    Kinematics,
    Vector,
    capsule_segments_in_base,
    elbow_position,
    geometric_jacobian,
    link_transforms,
    matrix_from_rotation_vector,
    pose_from_transform,
    rotation_vector_from_matrix,
    tcp_pose,
    tcp_speed,
    tcp_transform,
    transform_from_pose,
)

A2, A3 = UR5E.dh_a[1], UR5E.dh_a[2]
D1, D4, D5, D6 = UR5E.dh_d[0], UR5E.dh_d[3], UR5E.dh_d[4], UR5E.dh_d[5]
HALF_PI = math.pi / 2

joint_angles = arrays(
    np.float64, (6,), elements=st.floats(-2 * math.pi, 2 * math.pi, width=64)
)
joint_speeds = arrays(np.float64, (6,), elements=st.floats(-math.pi, math.pi))
unit_axes = arrays(np.float64, (3,), elements=st.floats(-1.0, 1.0)).filter(
    lambda v: float(np.linalg.norm(v)) > 1e-3
)


def _reference_fk(q: npt.ArrayLike) -> list[npt.NDArray[np.float64]]:
    """Textbook standard DH, one explicit matrix product per joint."""
    frames = [np.eye(4)]
    for i, theta in enumerate(np.asarray(q, dtype=float)):
        a, d, alpha = UR5E.dh_a[i], UR5E.dh_d[i], UR5E.dh_alpha[i]
        rz = np.array(
            [
                [math.cos(theta), -math.sin(theta), 0, 0],
                [math.sin(theta), math.cos(theta), 0, 0],
                [0, 0, 1, 0],
                [0, 0, 0, 1],
            ]
        )
        tz = np.eye(4)
        tz[2, 3] = d
        tx = np.eye(4)
        tx[0, 3] = a
        rx = np.array(
            [
                [1, 0, 0, 0],
                [0, math.cos(alpha), -math.sin(alpha), 0],
                [0, math.sin(alpha), math.cos(alpha), 0],
                [0, 0, 0, 1],
            ]
        )
        frames.append(frames[-1] @ rz @ tz @ tx @ rx)
    return frames


def _rotation(axis: Vector, angle: float) -> npt.NDArray[np.float64]:
    """Rotation matrix about ``axis`` by ``angle``, independent of the module."""
    u = axis / np.linalg.norm(axis)
    k = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    rotation: npt.NDArray[np.float64] = (
        np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)
    )
    return rotation


# ------------------------------------------------------------ known poses
def test_zero_configuration_tcp() -> None:
    # At q = 0 the arm is stretched along -x: x = a2 + a3, the wrist offsets
    # d4 and d6 point along -y, d5 points down.
    pose = tcp_pose(UR5E, np.zeros(6))
    assert pytest.approx(-0.8172) == A2 + A3
    assert pose[:3] == pytest.approx([A2 + A3, -(D4 + D6), D1 - D5], abs=1e-12)
    assert pose[:3] == pytest.approx([-0.8172, -0.2329, 0.0628], abs=1e-12)
    # Tool z along -y_base, tool y along +z_base: Rx(+pi/2).
    assert pose[3:] == pytest.approx([HALF_PI, 0.0, 0.0], abs=1e-12)


def test_upright_configuration_tcp() -> None:
    # Shoulder lift -pi/2 and wrist 1 -pi/2: upper arm and forearm vertical.
    q = [0.0, -HALF_PI, 0.0, -HALF_PI, 0.0, 0.0]
    transform = tcp_transform(UR5E, q)
    assert transform[:3, 3] == pytest.approx(
        [0.0, -(D4 + D6), D1 - A2 - A3 + D5], abs=1e-12
    )
    assert transform[2, 3] == pytest.approx(1.0794, abs=1e-12)


def test_home_configuration_tcp_points_down() -> None:
    transform = tcp_transform(UR5E, UR5E.home_q)
    assert transform[:3, 3] == pytest.approx([A3 - D5, -D4, D1 - A2 - D6], abs=1e-12)
    expected = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    assert transform[:3, :3] == pytest.approx(expected, abs=1e-12)
    # A half turn about (1, 1, 0)/sqrt(2): either sign is a valid vector.
    rotation_vector = tcp_pose(UR5E, UR5E.home_q)[3:]
    assert np.linalg.norm(rotation_vector) == pytest.approx(math.pi)
    assert np.abs(rotation_vector) == pytest.approx(
        [math.pi / math.sqrt(2), math.pi / math.sqrt(2), 0.0], abs=1e-12
    )


def test_elbow_is_on_the_elbow_axis() -> None:
    assert elbow_position(UR5E, np.zeros(6)) == pytest.approx([A2, 0.0, D1])
    # Turning the elbow joint (joint index 2) does not move the elbow point.
    q = np.array(UR5E.home_q)
    moved = q.copy()
    moved[2] += 1.0
    assert elbow_position(UR5E, moved) == pytest.approx(elbow_position(UR5E, q))


def test_zero_configuration_capsules() -> None:
    segments = {
        capsule.name: segment
        for capsule, segment in zip(
            UR5E.capsules, capsule_segments_in_base(UR5E, np.zeros(6)), strict=True
        )
    }
    p0, p1, radius = segments["upper_arm"]
    assert p0 == pytest.approx([0.0, -0.138, D1])
    assert p1 == pytest.approx([A2, -0.138, D1])
    assert radius == 0.055
    p0, p1, _ = segments["forearm"]
    assert p0 == pytest.approx([A2, -0.007, D1])
    assert p1 == pytest.approx([A2 + A3, -0.007, D1])
    _, p1, _ = segments["wrist_2"]
    assert p1 == pytest.approx([A2 + A3, -D4, D1 - D5])


# ------------------------------------------------------------ against a reference
@settings(max_examples=200, deadline=None)
@given(joint_angles)
def test_link_transforms_match_textbook_dh(q: Vector) -> None:
    ours = link_transforms(UR5E, q)
    reference = _reference_fk(q)
    assert len(ours) == UR5E.dof + 1
    for mine, theirs in zip(ours, reference, strict=True):
        np.testing.assert_allclose(mine, theirs, atol=1e-12)
    np.testing.assert_allclose(tcp_transform(UR5E, q), reference[-1], atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(joint_angles)
def test_capsules_move_rigidly_with_their_frame(q: Vector) -> None:
    frames = _reference_fk(q)
    for capsule, (p0, p1, radius) in zip(
        UR5E.capsules, capsule_segments_in_base(UR5E, q), strict=True
    ):
        transform = frames[capsule.link]
        np.testing.assert_allclose(
            p0, transform[:3, :3] @ capsule.p0 + transform[:3, 3], atol=1e-12
        )
        np.testing.assert_allclose(
            p1, transform[:3, :3] @ capsule.p1 + transform[:3, 3], atol=1e-12
        )
        assert radius == capsule.radius


# ------------------------------------------------------------ rotation vectors
@settings(max_examples=300, deadline=None)
@given(unit_axes, st.floats(0.0, math.pi - 1e-6))
def test_rotation_vector_round_trip(axis: Vector, angle: float) -> None:
    rotation_vector = axis / np.linalg.norm(axis) * angle
    rotation = matrix_from_rotation_vector(rotation_vector)
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(
        rotation, _rotation(axis, angle) if angle else np.eye(3), atol=1e-14
    )
    np.testing.assert_allclose(
        rotation_vector_from_matrix(rotation), rotation_vector, atol=1e-12
    )


@settings(max_examples=300, deadline=None)
@given(
    unit_axes,
    st.one_of(
        st.floats(0.0, 1e-6),  # near zero
        st.floats(math.pi - 1e-6, math.pi),  # near a half turn
        st.floats(0.0, math.pi),
    ),
)
def test_matrix_round_trip_including_near_zero_and_pi(
    axis: Vector, angle: float
) -> None:
    rotation = _rotation(axis, angle)
    rotation_vector = rotation_vector_from_matrix(rotation)
    assert np.linalg.norm(rotation_vector) <= math.pi + 1e-12
    assert np.linalg.norm(rotation_vector) == pytest.approx(angle, abs=1e-12)
    np.testing.assert_allclose(
        matrix_from_rotation_vector(rotation_vector), rotation, atol=1e-12
    )


@pytest.mark.parametrize(
    ("rotation", "expected_abs"),
    [
        (np.diag([1.0, -1.0, -1.0]), [math.pi, 0.0, 0.0]),
        (np.diag([-1.0, 1.0, -1.0]), [0.0, math.pi, 0.0]),
        (np.diag([-1.0, -1.0, 1.0]), [0.0, 0.0, math.pi]),
        (np.eye(3), [0.0, 0.0, 0.0]),
    ],
)
def test_rotation_vector_of_exact_half_turns(
    rotation: npt.NDArray[np.float64], expected_abs: list[float]
) -> None:
    assert np.abs(rotation_vector_from_matrix(rotation)) == pytest.approx(
        expected_abs, abs=1e-15
    )


@pytest.mark.parametrize("angle", [1e-15, 1e-10, 3e-9, 1e-7])
def test_tiny_rotations_keep_relative_accuracy(angle: float) -> None:
    rotation_vector = np.array([0.6, -0.8, 0.0]) * angle
    rotation = matrix_from_rotation_vector(rotation_vector)
    np.testing.assert_allclose(
        rotation_vector_from_matrix(rotation), rotation_vector, rtol=1e-6, atol=0
    )
    # first order: R = I + [r]x, so R[2, 1] = rx and R[0, 2] = ry
    assert rotation[2, 1] == pytest.approx(0.6 * angle, rel=1e-9)
    assert rotation[0, 2] == pytest.approx(-0.8 * angle, rel=1e-9)


def test_rotation_vector_near_pi_keeps_its_sign() -> None:
    axis = np.array([0.2, -0.5, 0.8])
    axis /= np.linalg.norm(axis)
    angle = math.pi - 1e-7
    got = rotation_vector_from_matrix(_rotation(axis, angle))
    np.testing.assert_allclose(got, axis * angle, atol=1e-12)


def test_pose_transform_round_trip() -> None:
    pose = np.array([0.1, -0.2, 0.3, 0.4, -0.5, 0.6])
    np.testing.assert_allclose(pose_from_transform(transform_from_pose(pose)), pose)
    with pytest.raises(ValueError, match="shape"):
        transform_from_pose([1.0, 2.0])


# ------------------------------------------------------------ Jacobian
def _finite_difference_jacobian(
    kinematics: Kinematics, q: Vector, h: float = 1e-6
) -> npt.NDArray[np.float64]:
    """Central differences of the TCP position and orientation."""
    jac = np.zeros((6, 6))
    for i in range(6):
        step = np.zeros(6)
        step[i] = h
        plus = kinematics.tcp_transform(q + step)
        minus = kinematics.tcp_transform(q - step)
        jac[:3, i] = (plus[:3, 3] - minus[:3, 3]) / (2 * h)
        # R(q + h) R(q - h)^T = exp([omega]x 2h) in the base frame.
        delta = plus[:3, :3] @ minus[:3, :3].T
        jac[3:, i] = rotation_vector_from_matrix(delta) / (2 * h)
    return jac


@settings(max_examples=100, deadline=None)
@given(joint_angles)
def test_jacobian_matches_finite_differences(q: Vector) -> None:
    kinematics = Kinematics(UR5E)
    np.testing.assert_allclose(
        kinematics.geometric_jacobian(q),
        _finite_difference_jacobian(kinematics, q),
        atol=1e-8,
    )


@settings(max_examples=50, deadline=None)
@given(joint_angles)
def test_jacobian_with_tcp_offset_matches_finite_differences(q: Vector) -> None:
    offset = np.array([0.02, -0.03, 0.15, 0.3, -0.2, 0.1])
    kinematics = Kinematics(UR5E, tcp_offset=offset)
    np.testing.assert_allclose(
        kinematics.geometric_jacobian(q),
        _finite_difference_jacobian(kinematics, q),
        atol=1e-8,
    )
    np.testing.assert_allclose(
        geometric_jacobian(UR5E, q, tcp_offset=offset),
        kinematics.geometric_jacobian(q),
    )


@settings(max_examples=100, deadline=None)
@given(joint_angles, joint_speeds)
def test_tcp_speed_is_jacobian_times_qd(q: Vector, qd: Vector) -> None:
    expected = geometric_jacobian(UR5E, q) @ qd
    np.testing.assert_allclose(tcp_speed(UR5E, q, qd), expected, atol=1e-14)
    # and it is the time derivative of the TCP position
    h = 1e-6
    velocity = (
        tcp_transform(UR5E, q + h * qd)[:3, 3] - tcp_transform(UR5E, q - h * qd)[:3, 3]
    ) / (2 * h)
    np.testing.assert_allclose(expected[:3], velocity, atol=1e-7)


@settings(max_examples=50, deadline=None)
@given(joint_angles, joint_speeds)
def test_elbow_velocity_matches_finite_differences(q: Vector, qd: Vector) -> None:
    kinematics = Kinematics(UR5E)
    h = 1e-6
    expected = (
        kinematics.elbow_position(q + h * qd) - kinematics.elbow_position(q - h * qd)
    ) / (2 * h)
    np.testing.assert_allclose(kinematics.elbow_velocity(q, qd), expected, atol=1e-7)


# ------------------------------------------------------------ the Kinematics object
@settings(max_examples=50, deadline=None)
@given(joint_angles, joint_speeds)
def test_update_agrees_with_the_separate_functions(q: Vector, qd: Vector) -> None:
    update = Kinematics(UR5E).update(q, qd)
    np.testing.assert_allclose(update.tcp_pose, tcp_pose(UR5E, q), atol=1e-15)
    np.testing.assert_allclose(update.tcp_speed, tcp_speed(UR5E, q, qd), atol=1e-15)
    np.testing.assert_allclose(
        update.elbow_position, elbow_position(UR5E, q), atol=1e-15
    )
    pose, speed, elbow = update
    assert pose.shape == (6,)
    assert speed.shape == (6,)
    assert elbow.shape == (3,)


def test_tcp_offset_composes_with_the_flange() -> None:
    offset = np.array([0.0, 0.0, 0.1, 0.0, 0.0, HALF_PI])
    q = np.array(UR5E.home_q)
    flange = tcp_transform(UR5E, q)
    with_offset = tcp_transform(UR5E, q, tcp_offset=offset)
    np.testing.assert_allclose(with_offset, flange @ transform_from_pose(offset))
    # 0.1 m along the flange's z, which points down at home.
    assert with_offset[2, 3] == pytest.approx(flange[2, 3] - 0.1)
    kinematics = Kinematics(UR5E)
    kinematics.set_tcp_offset(offset)
    np.testing.assert_allclose(kinematics.tcp_transform(q), with_offset)
    np.testing.assert_allclose(kinematics.tcp_offset, offset)
    kinematics.set_tcp_offset(None)
    np.testing.assert_allclose(kinematics.tcp_transform(q), flange)


def test_results_are_not_aliased_to_internal_buffers() -> None:
    kinematics = Kinematics(UR5E)
    first = kinematics.update(np.zeros(6), np.zeros(6))
    transforms = kinematics.link_transforms(np.zeros(6))
    kinematics.update(np.array(UR5E.home_q), np.ones(6))
    assert first.tcp_pose[:3] == pytest.approx([-0.8172, -0.2329, 0.0628])
    assert first.elbow_position == pytest.approx([A2, 0.0, D1])
    assert transforms[-1][:3, 3] == pytest.approx([-0.8172, -0.2329, 0.0628])


@pytest.mark.parametrize("bad", [np.zeros(5), np.zeros((6, 1)), np.zeros(7)])
def test_wrong_shape_is_rejected(bad: Vector) -> None:
    with pytest.raises(ValueError, match="shape"):
        tcp_pose(UR5E, bad)
    with pytest.raises(ValueError, match="shape"):
        tcp_speed(UR5E, np.zeros(6), bad)


@pytest.mark.parametrize("offset", [[0.0] * 5, [math.nan] * 6])
def test_bad_tcp_offset_is_rejected(offset: list[float]) -> None:
    with pytest.raises(ValueError, match="tcp_offset"):
        Kinematics(UR5E, tcp_offset=offset)
