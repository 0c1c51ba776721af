r"""The emulator's own forward kinematics, from the description's DH table.

The emulator plays the robot controller, which computes ``actual_TCP_pose``,
``actual_TCP_speed`` and ``elbow_position`` from the joint encoders. It does so
here with numpy from the standard-DH table of a
:class:`~protocol.world.robots.RobotDescription`, independently of the controller's
pinocchio model, so a kinematics bug on one side cannot hide behind shared
code (a cross-check test holds the two together to 1e-9).

Conventions (see :mod:`protocol.world.robots.description`):

* Standard DH, ``T_i_ip1 = Rz(q[i]) Tz(d[i]) Tx(a[i]) Rx(alpha[i])``, so
  ``T_base_link[i + 1] = T_base_link[i] @ T_i_ip1`` with ``T_base_link[0] = I``.
  Frame ``dof`` is the tool flange; the TCP is the flange frame composed with
  the TCP offset (UR's ``set_tcp`` pose, in the flange frame).
* Poses are UR's ``[x, y, z, rx, ry, rz]``: position [m] and rotation vector
  (unit axis times angle [rad], angle in ``[0, pi]``), of the TCP in the base
  frame.
* Twists are ``[vx, vy, vz, wx, wy, wz]``: the linear velocity of the TCP
  point [m/s] and the angular velocity [rad/s], both in the base frame, as in
  RTDE ``actual_TCP_speed``.
* The geometric Jacobian ``J`` (6, dof) maps ``qd`` to that twist. Column
  ``i`` (0-based joint index, ``q[i]``) is ``[z_i x (p_tcp - p_i); z_i]``
  with ``z_i``, ``p_i`` the z axis and origin of frame ``i``: ``q[i]`` turns
  about the z axis of the frame before it.
* The elbow (RTDE ``elbow_position``) is the origin of DH frame
  ``description.elbow_frame``. For the UR5e that is frame 2, the frame after
  the second joint (shoulder lift): its origin is on the axis of the elbow
  joint ``q[2]`` (``z_2``) where that axis meets the arm's DH plane (the
  plane through the base axis). Frame 3, the frame after the elbow joint,
  would be the wrist-1 point instead. The physical elbow housing is
  offset 0.007-0.138 m along ``z_2`` from there; UR documents only "position
  of the robot elbow in base coordinates", and the DH point is the one any
  DH-based implementation reproduces.

Performance: :meth:`Kinematics.update` computes pose, twist and elbow from
``q`` and ``qd`` in one FK pass, within a budget of 60 µs at 500 Hz (a bench
test holds it there); calling :meth:`Kinematics.tcp_pose` and
:meth:`Kinematics.tcp_speed` separately costs two passes. The per-call work is
one vectorised ``cos``/``sin``, one broadcast to fill the six DH matrices, six
4x4 products into a preallocated buffer, a hand-written cross product
(``np.cross`` alone would cost about the whole update) and scalar maths for
the rotation vector. Figures: docs/performance.md, "Costs of the parts".
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Final, NamedTuple

import numpy as np
import numpy.typing as npt

from protocol.world.robots import RobotDescription

__all__ = [
    "Kinematics",
    "KinematicsUpdate",
    "Matrix",
    "Segment",
    "Vector",
    "capsule_segments_in_base",
    "elbow_position",
    "geometric_jacobian",
    "link_transforms",
    "matrix_from_rotation_vector",
    "pose_from_transform",
    "rotation_vector_from_matrix",
    "tcp_pose",
    "tcp_speed",
    "tcp_transform",
    "transform_from_pose",
]

Vector = npt.NDArray[np.float64]
"""A 1-D float64 array; the shape is given where it is used."""

Matrix = npt.NDArray[np.float64]
"""A 2-D (or stacked 3-D) float64 array; the shape is given where it is used."""

Segment = tuple[Vector, Vector, float]
"""A capsule in the base frame: endpoints ``p0``, ``p1`` (3,) [m], radius [m]."""

_SMALL_ANGLE: Final = 1e-8
"""Below this angle [rad] the rotation-vector maps use their Taylor series."""

_NEAR_PI_COS: Final = -0.9
"""Below this cos(angle) the log map reads the axis off the symmetric part."""


class KinematicsUpdate(NamedTuple):
    """What the emulator publishes each cycle, from one FK pass.

    Attributes:
        tcp_pose: ``[x, y, z, rx, ry, rz]`` of the TCP in the base frame
            [m, rad], shape (6,).
        tcp_speed: ``[vx, vy, vz, wx, wy, wz]`` of the TCP in the base frame
            [m/s, rad/s], shape (6,).
        elbow_position: Elbow point in the base frame [m], shape (3,).
    """

    tcp_pose: Vector
    tcp_speed: Vector
    elbow_position: Vector


# --------------------------------------------------------------- rotations
def matrix_from_rotation_vector(rotation_vector: npt.ArrayLike) -> Matrix:
    r"""Rotation matrix of a rotation vector (Rodrigues' formula).

    ``R = cos(theta) I + A [r]x + B r r^T`` with ``theta = |r|``,
    ``A = sin(theta) / theta`` and ``B = (1 - cos(theta)) / theta^2``, using
    their Taylor series below a tiny angle.

    Args:
        rotation_vector: Unit axis times angle [rad], shape (3,).

    Returns:
        The rotation matrix, shape (3, 3).
    """
    x, y, z = (float(v) for v in np.asarray(rotation_vector, dtype=np.float64))
    theta2 = x * x + y * y + z * z
    theta = math.sqrt(theta2)
    if theta < _SMALL_ANGLE:
        a = 1.0 - theta2 / 6.0
        b = 0.5 - theta2 / 24.0
        c = 1.0 - 0.5 * theta2
    else:
        a = math.sin(theta) / theta
        half = math.sin(0.5 * theta)
        b = 2.0 * half * half / theta2
        c = math.cos(theta)
    bx, by, bz = b * x, b * y, b * z
    return np.array(
        [
            [c + bx * x, bx * y - a * z, bx * z + a * y],
            [bx * y + a * z, c + by * y, by * z - a * x],
            [bx * z - a * y, by * z + a * x, c + bz * z],
        ],
        dtype=np.float64,
    )


def _rotation_vector(r: list[list[float]]) -> tuple[float, float, float]:
    """Rotation vector of a rotation matrix given as nested lists.

    Args:
        r: The rotation matrix, at least 3x3 (extra rows/columns ignored).

    Returns:
        ``(rx, ry, rz)`` [rad], angle in ``[0, pi]``.
    """
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = (row[:3] for row in r[:3])
    vx = r21 - r12
    vy = r02 - r20
    vz = r10 - r01
    sin_theta = 0.5 * math.sqrt(vx * vx + vy * vy + vz * vz)
    cos_theta = 0.5 * (r00 + r11 + r22 - 1.0)
    theta = math.atan2(sin_theta, cos_theta)
    if cos_theta > _NEAR_PI_COS:
        # (R - R^T) = 2 sin(theta) [u]x: well conditioned away from pi.
        if sin_theta < _SMALL_ANGLE:
            factor = 0.5 + theta * theta / 12.0
        else:
            factor = 0.5 * theta / sin_theta
        return (factor * vx, factor * vy, factor * vz)
    # Near pi, (R + R^T)/2 - cos(theta) I = (1 - cos(theta)) u u^T: take the
    # column of the largest diagonal entry, then the sign from R - R^T.
    one_minus_cos = 1.0 - cos_theta
    d0 = r00 - cos_theta
    d1 = r11 - cos_theta
    d2 = r22 - cos_theta
    if d0 >= d1 and d0 >= d2:
        ux = math.sqrt(max(d0, 0.0) / one_minus_cos)
        scale = 0.5 / (one_minus_cos * ux)
        uy = (r01 + r10) * scale
        uz = (r02 + r20) * scale
    elif d1 >= d2:
        uy = math.sqrt(max(d1, 0.0) / one_minus_cos)
        scale = 0.5 / (one_minus_cos * uy)
        ux = (r01 + r10) * scale
        uz = (r12 + r21) * scale
    else:
        uz = math.sqrt(max(d2, 0.0) / one_minus_cos)
        scale = 0.5 / (one_minus_cos * uz)
        ux = (r02 + r20) * scale
        uy = (r12 + r21) * scale
    if ux * vx + uy * vy + uz * vz < 0.0:
        ux, uy, uz = -ux, -uy, -uz
    return (theta * ux, theta * uy, theta * uz)


def rotation_vector_from_matrix(rotation: npt.ArrayLike) -> Vector:
    r"""Rotation vector (axis times angle) of a rotation matrix, UR convention.

    The angle comes from ``atan2(|vee(R - R^T)| / 2, (trace(R) - 1) / 2)``,
    which is accurate over the whole range. Away from ``pi`` the axis is
    ``vee(R - R^T) / (2 sin(theta))`` (with the Taylor series of
    ``theta / sin(theta)`` near 0); near ``pi``, where that vanishes, the axis
    is read off ``(R + R^T)/2 - cos(theta) I = (1 - cos(theta)) u u^T`` and its
    sign taken from ``R - R^T``. At exactly ``pi`` both signs are valid.

    Args:
        rotation: A rotation matrix, shape (3, 3) (a 4x4 transform's upper
            left block is used if given a 4x4).

    Returns:
        ``[rx, ry, rz]`` [rad], shape (3,), with norm in ``[0, pi]``.
    """
    matrix = np.asarray(rotation, dtype=np.float64)
    return np.array(_rotation_vector(matrix.tolist()), dtype=np.float64)


def transform_from_pose(pose: npt.ArrayLike) -> Matrix:
    """Homogeneous transform of a UR pose.

    Args:
        pose: ``[x, y, z, rx, ry, rz]`` [m, rad], shape (6,).

    Returns:
        The 4x4 transform ``[[R, p], [0, 1]]``.

    Raises:
        ValueError: If ``pose`` does not have shape (6,).
    """
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (6,):
        msg = f"a pose has shape (6,), got {p.shape}"
        raise ValueError(msg)
    transform = np.eye(4)
    transform[:3, :3] = matrix_from_rotation_vector(p[3:])
    transform[:3, 3] = p[:3]
    return transform


def pose_from_transform(transform: npt.ArrayLike) -> Vector:
    """UR pose of a homogeneous transform.

    Args:
        transform: A 4x4 homogeneous transform.

    Returns:
        ``[x, y, z, rx, ry, rz]`` [m, rad], shape (6,).
    """
    rows = np.asarray(transform, dtype=np.float64).tolist()
    rx, ry, rz = _rotation_vector(rows)
    return np.array([rows[0][3], rows[1][3], rows[2][3], rx, ry, rz])


# -------------------------------------------------------------- kinematics
class Kinematics:
    """Forward kinematics of one description, with buffers built once.

    Build one per arm and call :meth:`update` each control cycle. The methods
    accept joint vectors of shape (dof,) [rad] (and [rad/s] for ``qd``) and
    return fresh arrays the caller may keep.

    Args:
        description: The robot (DH table, capsules, elbow frame).
        tcp_offset: TCP pose in the flange frame ``[x, y, z, rx, ry, rz]``
            [m, rad], shape (6,); ``None`` puts the TCP on the flange.

    Raises:
        ValueError: If ``tcp_offset`` is not a finite (6,) pose.
    """

    def __init__(
        self, description: RobotDescription, tcp_offset: npt.ArrayLike | None = None
    ) -> None:
        self._description = description
        n = description.dof
        self._dof = n
        a = np.array(description.dh_a)
        d = np.array(description.dh_d)
        alpha = np.array(description.dh_alpha)
        ca = np.cos(alpha)
        sa = np.sin(alpha)
        zero = np.zeros(n)
        one = np.ones(n)
        # Rows 0 and 1 of each DH matrix are cos(q) * K_cos + sin(q) * K_sin.
        self._k_cos = np.stack(
            [np.stack([one, zero, zero, a], 1), np.stack([zero, ca, -sa, zero], 1)], 1
        )
        self._k_sin = np.stack(
            [np.stack([zero, -ca, sa, zero], 1), np.stack([one, zero, zero, a], 1)], 1
        )
        self._dh = np.zeros((n, 4, 4))
        self._dh[:, 2, 1] = sa
        self._dh[:, 2, 2] = ca
        self._dh[:, 2, 3] = d
        self._dh[:, 3, 3] = 1.0
        self._frames = np.zeros((n + 1, 4, 4))
        self._frames[0] = np.eye(4)
        self._elbow = description.elbow_frame
        capsules = description.capsules
        self._capsule_links = np.array([c.link for c in capsules], dtype=np.intp)
        self._capsule_p0 = np.array([c.p0 for c in capsules], dtype=np.float64)
        self._capsule_p1 = np.array([c.p1 for c in capsules], dtype=np.float64)
        self._capsule_radii = tuple(c.radius for c in capsules)
        self._flange_to_tcp: Matrix | None = None
        self._tcp_offset = np.zeros(6)
        self.set_tcp_offset(tcp_offset)

    @property
    def description(self) -> RobotDescription:
        """The robot this instance computes for."""
        return self._description

    @property
    def tcp_offset(self) -> Vector:
        """TCP pose in the flange frame [m, rad], shape (6,) (a copy)."""
        return self._tcp_offset.copy()

    def set_tcp_offset(self, tcp_offset: npt.ArrayLike | None) -> None:
        """Set the TCP offset, as URScript ``set_tcp`` does.

        Args:
            tcp_offset: TCP pose in the flange frame ``[x, y, z, rx, ry, rz]``
                [m, rad], shape (6,); ``None`` or all zeros puts the TCP on
                the flange.

        Raises:
            ValueError: If ``tcp_offset`` is not a finite (6,) pose.
        """
        if tcp_offset is None:
            self._tcp_offset = np.zeros(6)
            self._flange_to_tcp = None
            return
        offset = np.array(tcp_offset, dtype=np.float64)
        if offset.shape != (6,) or not np.all(np.isfinite(offset)):
            msg = f"tcp_offset must be a finite pose of shape (6,), got {offset!r}"
            raise ValueError(msg)
        self._tcp_offset = offset
        self._flange_to_tcp = None if not offset.any() else transform_from_pose(offset)

    # ------------------------------------------------------------ internals
    def _joint_vector(self, values: npt.ArrayLike, what: str) -> Vector:
        vector = np.asarray(values, dtype=np.float64)
        if vector.shape != (self._dof,):
            msg = f"{what} must have shape ({self._dof},), got {vector.shape}"
            raise ValueError(msg)
        return vector

    def _chain(self, q: npt.ArrayLike) -> Matrix:
        """Fill and return the internal (dof+1, 4, 4) buffer of T_base_link_i."""
        angles = self._joint_vector(q, "q")
        dh = self._dh
        cos_q = np.cos(angles)[:, None, None]
        sin_q = np.sin(angles)[:, None, None]
        dh[:, :2, :] = cos_q * self._k_cos + sin_q * self._k_sin
        frames = self._frames
        for i in range(self._dof):
            np.matmul(frames[i], dh[i], out=frames[i + 1])
        return frames

    def _tcp(self, frames: Matrix) -> Matrix:
        """T_base_tcp (4, 4) from a filled frame buffer (may be a view)."""
        flange: Matrix = frames[self._dof]
        if self._flange_to_tcp is None:
            return flange
        tcp: Matrix = flange @ self._flange_to_tcp
        return tcp

    def _jacobian(self, frames: Matrix, point: Vector, count: int) -> Matrix:
        """Linear/angular Jacobian (6, dof) of ``point`` moved by joints < count."""
        z = frames[:count, :3, 2]
        lever = point - frames[:count, :3, 3]
        jac = np.zeros((6, self._dof))
        jac[0, :count] = z[:, 1] * lever[:, 2] - z[:, 2] * lever[:, 1]
        jac[1, :count] = z[:, 2] * lever[:, 0] - z[:, 0] * lever[:, 2]
        jac[2, :count] = z[:, 0] * lever[:, 1] - z[:, 1] * lever[:, 0]
        jac[3:, :count] = z.T
        return jac

    # ------------------------------------------------------------ public API
    def link_transforms(self, q: npt.ArrayLike) -> list[Matrix]:
        """Transforms of every DH frame in the base frame.

        Args:
            q: Joint positions [rad], shape (dof,).

        Returns:
            ``dof + 1`` transforms ``T_base_link_i`` (4, 4), ``i = 0..dof``;
            entry 0 is the identity and entry ``dof`` the flange.
        """
        return [frame.copy() for frame in self._chain(q)]

    def tcp_transform(self, q: npt.ArrayLike) -> Matrix:
        """Transform of the TCP in the base frame.

        Args:
            q: Joint positions [rad], shape (dof,).

        Returns:
            ``T_base_tcp``, shape (4, 4).
        """
        return self._tcp(self._chain(q)).copy()

    def tcp_pose(self, q: npt.ArrayLike) -> Vector:
        """TCP pose in the base frame, as RTDE ``actual_TCP_pose``.

        Args:
            q: Joint positions [rad], shape (dof,).

        Returns:
            ``[x, y, z, rx, ry, rz]`` [m, rad], shape (6,).
        """
        return pose_from_transform(self._tcp(self._chain(q)))

    def geometric_jacobian(self, q: npt.ArrayLike) -> Matrix:
        """Geometric Jacobian of the TCP, base frame.

        Args:
            q: Joint positions [rad], shape (dof,).

        Returns:
            ``J`` (6, dof): rows 0-2 map ``qd`` to the TCP point's linear
            velocity [m/s], rows 3-5 to the angular velocity [rad/s], both in
            the base frame.
        """
        frames = self._chain(q)
        return self._jacobian(frames, self._tcp(frames)[:3, 3], self._dof)

    def tcp_speed(self, q: npt.ArrayLike, qd: npt.ArrayLike) -> Vector:
        """TCP twist in the base frame, as RTDE ``actual_TCP_speed``.

        Args:
            q: Joint positions [rad], shape (dof,).
            qd: Joint velocities [rad/s], shape (dof,).

        Returns:
            ``J @ qd = [vx, vy, vz, wx, wy, wz]`` [m/s, rad/s], shape (6,).
        """
        velocities = self._joint_vector(qd, "qd")
        return self.geometric_jacobian(q) @ velocities

    def elbow_position(self, q: npt.ArrayLike) -> Vector:
        """Elbow point in the base frame, as RTDE ``elbow_position``.

        Args:
            q: Joint positions [rad], shape (dof,).

        Returns:
            Origin of DH frame ``elbow_frame`` [m], shape (3,).
        """
        return self._chain(q)[self._elbow, :3, 3].copy()

    def elbow_velocity(self, q: npt.ArrayLike, qd: npt.ArrayLike) -> Vector:
        """Linear velocity of the elbow point, as RTDE ``elbow_velocity``.

        Args:
            q: Joint positions [rad], shape (dof,).
            qd: Joint velocities [rad/s], shape (dof,).

        Returns:
            Velocity of the elbow point in the base frame [m/s], shape (3,).
        """
        velocities = self._joint_vector(qd, "qd")
        frames = self._chain(q)
        jac = self._jacobian(frames, frames[self._elbow, :3, 3], self._elbow)
        return jac[:3] @ velocities

    def capsule_segments_in_base(self, q: npt.ArrayLike) -> list[Segment]:
        """The description's capsules placed in the base frame.

        Args:
            q: Joint positions [rad], shape (dof,).

        Returns:
            One ``(p0, p1, radius)`` per capsule, in description order, with
            ``p0``, ``p1`` (3,) in the base frame [m] and ``radius`` [m].
        """
        frames = self._chain(q)[self._capsule_links]
        rotations = frames[:, :3, :3]
        origins = frames[:, :3, 3]
        p0 = np.einsum("kij,kj->ki", rotations, self._capsule_p0) + origins
        p1 = np.einsum("kij,kj->ki", rotations, self._capsule_p1) + origins
        return [(p0[k], p1[k], radius) for k, radius in enumerate(self._capsule_radii)]

    def update(self, q: npt.ArrayLike, qd: npt.ArrayLike) -> KinematicsUpdate:
        """TCP pose, TCP twist and elbow point from one FK pass (hot path).

        Args:
            q: Joint positions [rad], shape (dof,).
            qd: Joint velocities [rad/s], shape (dof,).

        Returns:
            The pose (6,) [m, rad], twist (6,) [m/s, rad/s] and elbow (3,)
            [m], all in the base frame.
        """
        velocities = self._joint_vector(qd, "qd")
        frames = self._chain(q)
        tcp = self._tcp(frames)
        rows = tcp.tolist()
        rx, ry, rz = _rotation_vector(rows)
        pose = np.array([rows[0][3], rows[1][3], rows[2][3], rx, ry, rz])
        speed = self._jacobian(frames, tcp[:3, 3], self._dof) @ velocities
        elbow = frames[self._elbow, :3, 3].copy()
        return KinematicsUpdate(pose, speed, elbow)


# ------------------------------------------------- functions over a description
@lru_cache(maxsize=8)
def _kinematics_for(description: RobotDescription) -> Kinematics:
    """A shared flange-TCP :class:`Kinematics` per description."""
    return Kinematics(description)


def _kinematics(
    description: RobotDescription, tcp_offset: npt.ArrayLike | None
) -> Kinematics:
    if tcp_offset is None:
        return _kinematics_for(description)
    return Kinematics(description, tcp_offset)


def link_transforms(description: RobotDescription, q: npt.ArrayLike) -> list[Matrix]:
    """Transforms ``T_base_link_i`` (4, 4) for ``i = 0..dof``.

    Args:
        description: The robot.
        q: Joint positions [rad], shape (dof,).

    Returns:
        ``dof + 1`` transforms; entry 0 is the identity (base), entry ``dof``
        the flange.
    """
    return _kinematics_for(description).link_transforms(q)


def tcp_transform(
    description: RobotDescription,
    q: npt.ArrayLike,
    tcp_offset: npt.ArrayLike | None = None,
) -> Matrix:
    """Transform ``T_base_tcp`` (4, 4).

    Args:
        description: The robot.
        q: Joint positions [rad], shape (dof,).
        tcp_offset: TCP pose in the flange frame [m, rad], shape (6,);
            ``None`` puts the TCP on the flange.

    Returns:
        The TCP transform in the base frame, shape (4, 4).
    """
    return _kinematics(description, tcp_offset).tcp_transform(q)


def tcp_pose(
    description: RobotDescription,
    q: npt.ArrayLike,
    tcp_offset: npt.ArrayLike | None = None,
) -> Vector:
    """TCP pose ``[x, y, z, rx, ry, rz]`` in the base frame [m, rad], (6,).

    Args:
        description: The robot.
        q: Joint positions [rad], shape (dof,).
        tcp_offset: TCP pose in the flange frame [m, rad], shape (6,);
            ``None`` puts the TCP on the flange.

    Returns:
        The pose with UR's rotation-vector convention, shape (6,).
    """
    return _kinematics(description, tcp_offset).tcp_pose(q)


def geometric_jacobian(
    description: RobotDescription,
    q: npt.ArrayLike,
    tcp_offset: npt.ArrayLike | None = None,
) -> Matrix:
    """Geometric Jacobian of the TCP (6, dof), linear over angular, base frame.

    Args:
        description: The robot.
        q: Joint positions [rad], shape (dof,).
        tcp_offset: TCP pose in the flange frame [m, rad], shape (6,);
            ``None`` puts the TCP on the flange.

    Returns:
        ``J`` with ``J @ qd = [v_tcp [m/s]; omega [rad/s]]`` in the base frame.
    """
    return _kinematics(description, tcp_offset).geometric_jacobian(q)


def tcp_speed(
    description: RobotDescription,
    q: npt.ArrayLike,
    qd: npt.ArrayLike,
    tcp_offset: npt.ArrayLike | None = None,
) -> Vector:
    """TCP twist ``J @ qd`` in the base frame [m/s, rad/s], shape (6,).

    Args:
        description: The robot.
        q: Joint positions [rad], shape (dof,).
        qd: Joint velocities [rad/s], shape (dof,).
        tcp_offset: TCP pose in the flange frame [m, rad], shape (6,);
            ``None`` puts the TCP on the flange.

    Returns:
        ``[vx, vy, vz, wx, wy, wz]``, as RTDE ``actual_TCP_speed``.
    """
    return _kinematics(description, tcp_offset).tcp_speed(q, qd)


def elbow_position(description: RobotDescription, q: npt.ArrayLike) -> Vector:
    """Elbow point (origin of DH frame ``elbow_frame``) in the base frame.

    Args:
        description: The robot.
        q: Joint positions [rad], shape (dof,).

    Returns:
        The elbow position [m], shape (3,).
    """
    return _kinematics_for(description).elbow_position(q)


def capsule_segments_in_base(
    description: RobotDescription, q: npt.ArrayLike
) -> list[Segment]:
    """The description's capsules in the base frame.

    Args:
        description: The robot.
        q: Joint positions [rad], shape (dof,).

    Returns:
        One ``(p0 (3,) [m], p1 (3,) [m], radius [m])`` per capsule, in
        description order.
    """
    return _kinematics_for(description).capsule_segments_in_base(q)
