r"""The controller's kinematic and collision model: pinocchio + coal from a DH table.

:meth:`RobotModel.from_description` builds a :class:`pinocchio.Model` from the
standard-DH table of a :class:`~protocol.world.robots.RobotDescription` and a
:class:`pinocchio.GeometryModel` of :class:`coal.Capsule` s from its capsules.
The emulator computes its own FK from the same table with numpy
(``robot_emulator.kinematics``); a unit test holds the two together to 1e-9.

Construction
------------
Standard DH row ``i`` (0-based) maps DH frame ``i`` to ``i + 1``::

    T_i_ip1 = Rz(q[i]) @ C_i,    C_i = Tz(d[i]) @ Tx(a[i]) @ Rx(alpha[i])

Pinocchio's joint ``j = i + 1`` (1-based, ``JointModelRZ``) turns about the z
axis of DH frame ``i``, so its placement in its parent joint's frame is
``C_{i-1}`` (identity for the first joint) and ``oMi[j] = T_0_i @ Rz(q[i])``.
DH frame ``k >= 1`` is then the operational frame ``dh_<k>`` on joint ``k``
with placement ``C_{k-1}``: ``oMf[dh_k] = T_0_k``. DH frame 0 is the base
(pinocchio's universe). The numbering coincides: *DH frame ``k`` is rigidly
attached to pinocchio joint ``k``*, which is why :meth:`RobotModel.point_jacobian`
takes one index for both. The TCP frame ``tool0`` is the flange (DH frame
``dof``) composed with the optional TCP offset (UR's ``set_tcp`` pose in the
flange frame).

A capsule of the description (segment ``p0``-``p1`` in DH frame ``link``,
radius) becomes ``coal.Capsule(radius, |p1 - p0|)``. Careful: the second
argument of coal's constructor is the *full* length ``lz`` (coal stores
``halfLength = lz / 2``), and coal centres the capsule on its local origin
with its axis along local z. Its placement in
DH frame ``link`` is therefore the midpoint ``(p0 + p1) / 2`` with a rotation
taking ``e_z`` to ``(p1 - p0) / |p1 - p0|`` (identity for a sphere,
``p0 == p1``), composed with ``C_{link-1}`` to hang it on joint ``link``.

Per cycle
---------
:meth:`RobotModel.update` calls ``pin.computeJointJacobians(model, data, q)``,
which runs the forward kinematics pass itself (pinocchio documents that it
"computes also the forward kinematics"), then ``updateFramePlacements``: one
FK pass, no second ``forwardKinematics``. ``updateGeometryPlacements`` runs
only when :attr:`RobotModel.geometry_data` is read (coal's signed distance
for a capsule axis inside a box).
Everything else (TCP Jacobian, point Jacobians, capsule segments) reads those
results; segments are computed once per update on first request.

Performance: ``capsule_segments`` is computed on the first call after an
update, by one compiled pass (``controller.kernels.capsule_ends``) over a view
of pinocchio's frame placements in place (:func:`placement_view`). Each Python
access to a pinocchio object costs about as much as a small product (a
conversion, an allocation), so the hot paths read as few as possible (figures:
docs/performance.md, "Costs of the parts").
"""

from __future__ import annotations

import math
from functools import cached_property, lru_cache
from typing import Final

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from controller import native
from controller.arrays import IndexArray, Matrix, Vector
from protocol.world.robots import RobotDescription

__all__ = [
    "BASE_FRAME",
    "TOOL_FRAME",
    "CapsuleSegments",
    "RobotModel",
    "placement_view",
]

TOOL_FRAME: Final = "tool0"
"""Name of the TCP frame (flange composed with the TCP offset)."""
BASE_FRAME: Final = "base"
"""Name of DH frame 0, the robot base frame (UR's "base")."""
_DH_FRAME_PREFIX: Final = "dh_"
_MIN_AXIS_LENGTH: Final = 1e-12
"""A capsule segment shorter than this [m] is treated as a sphere."""
_POSE_SIZE: Final = 6


class CapsuleSegments:
    r"""All capsules of the robot placed in the base frame at the current ``q``.

    Capsule ``k`` is the set of points within ``radius[k]`` of the segment
    ``p0[k]``-``p1[k]``, in description order. ``p0`` is the paper's
    proximal control point and ``p1`` the distal one (Figure 1), as the
    description orders them. ``p0_dot_dl``, ``p0_sq`` and ``point_matrix``
    serve only the numpy reference forms of :mod:`controller.geometry` (the
    compiled hot path reads the endpoints): they are computed on first use,
    not every cycle.

    Attributes:
        p0: First (proximal) endpoints in the base frame [m], shape (m, 3).
        p1: Second (distal) endpoints in the base frame [m], shape (m, 3).
        d_l: Segment vectors ``p1 - p0`` (the paper's ``d_l``) [m], (m, 3).
        l2: Squared lengths ``|d_l|^2`` [m^2], shape (m,).
        inv_l2: ``1 / l2``, and 0 for a point segment [1/m^2], shape (m,).
        p0_dot_dl: ``p0 . d_l`` [m^2], shape (m,).
        p0_sq: ``|p0|^2`` [m^2], shape (m,).
        point_matrix: ``(5, 2m)``: for a row ``[P, 1, |P|^2]`` of a point
            ``P``, columns ``k`` give ``d_l . (P - p0)`` and columns ``m + k``
            give ``|P - p0|^2`` (one matrix product for all pairs).
        radius: Radii [m], shape (m,).
        link: DH frame index of each capsule (= pinocchio joint id), shape (m,).
        ends: ``[p0; p1]`` [m], shape (2m, 3) (``p0`` and ``p1`` are its views).
    """

    def __init__(
        self,
        ends: Matrix,
        *,
        l2: Vector,
        inv_l2: Vector,
        radius: Vector,
        link: IndexArray,
        d_l: Matrix | None = None,
    ) -> None:
        m = ends.shape[0] // 2
        self.ends = ends
        self.p0: Matrix = ends[:m]
        self.p1: Matrix = ends[m:]
        self.d_l: Matrix = self.p1 - self.p0 if d_l is None else d_l
        self.l2 = l2
        self.inv_l2 = inv_l2
        self.radius = radius
        self.link = link

    @classmethod
    def build(
        cls,
        ends: Matrix,
        *,
        l2: Vector,
        inv_l2: Vector,
        radius: Vector,
        link: IndexArray,
    ) -> CapsuleSegments:
        """Segments from the endpoints.

        Args:
            ends: ``[p0; p1]``, all first endpoints then all second ones, in
                the base frame [m], shape (2m, 3).
            l2: Squared lengths [m^2], shape (m,) (constant: rigid capsules).
            inv_l2: Their inverses, 0 for point segments [1/m^2], shape (m,).
            radius: Radii [m], shape (m,).
            link: DH frame indices, shape (m,).

        Returns:
            The segments (``p0`` and ``p1`` are views of ``ends``).
        """
        return cls(ends, l2=l2, inv_l2=inv_l2, radius=radius, link=link)

    @cached_property
    def _products(self) -> tuple[Vector, Vector]:
        """``(|p0|^2, p0 . d_l)``, each (m,)."""
        m = self.p0.shape[0]
        # p0 * [p0; p1] summed over xyz: (2, m) = [|p0|^2; p0 . p1].
        products = (self.p0 * self.ends.reshape(2, m, 3)).sum(axis=2)
        return products[0], products[1] - products[0]

    @property
    def p0_sq(self) -> Vector:
        """``|p0|^2`` [m^2], shape (m,)."""
        return self._products[0]

    @property
    def p0_dot_dl(self) -> Vector:
        """``p0 . d_l`` [m^2], shape (m,)."""
        return self._products[1]

    @cached_property
    def point_matrix(self) -> Matrix:
        """``(5, 2m)`` (class docstring): one matrix product for all point pairs."""
        m = self.p0.shape[0]
        matrix = np.empty((5, 2 * m))
        # Rows 0-2, linear in the endpoints: [d_l^T, -2 p0^T] = ends^T @ C.
        np.matmul(self.ends.T, _linear_rows(m), out=matrix[:3])
        matrix[3, :m] = -self.p0_dot_dl
        matrix[3, m:] = self.p0_sq
        matrix[4, :m] = 0.0
        matrix[4, m:] = 1.0
        return matrix


@lru_cache(maxsize=8)
def _linear_rows(m: int) -> Matrix:
    """``C`` (2m, 2m) with ``[p0; p1]^T @ C = [(p1 - p0)^T, -2 p0^T]``."""
    c = np.zeros((2 * m, 2 * m))
    index = np.arange(m)
    c[index, index] = -1.0
    c[m + index, index] = 1.0
    c[index, m + index] = -2.0
    return c


def _dh_constant(a: float, d: float, alpha: float) -> pin.SE3:
    """``C = Tz(d) @ Tx(a) @ Rx(alpha)``, the q-independent part of a DH row."""
    ca, sa = np.cos(alpha), np.sin(alpha)
    rotation = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
    return pin.SE3(rotation, np.array([a, 0.0, d]))


def _rotation_z_to(axis: Vector) -> Matrix:
    """A rotation whose third column is the unit vector ``axis`` (3,)."""
    quaternion = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), axis)
    rotation: Matrix = quaternion.toRotationMatrix()
    return rotation


def _tcp_offset_se3(tcp_offset: npt.ArrayLike | None) -> pin.SE3:
    """The flange-to-TCP transform of a UR TCP pose ``[x, y, z, rx, ry, rz]``."""
    if tcp_offset is None:
        return pin.SE3.Identity()
    offset = np.array(tcp_offset, dtype=np.float64)
    if offset.shape != (_POSE_SIZE,) or not np.all(np.isfinite(offset)):
        msg = f"tcp_offset must be a finite pose of shape (6,), got {offset!r}"
        raise ValueError(msg)
    return pin.SE3(pin.exp3(offset[3:]), offset[:3])


def _point_rate_map() -> Matrix:
    r"""``M`` (12, 6) with ``[u, vec(u p^T)] @ M @ J = u . J_P`` (see below).

    With pinocchio's world Jacobian ``J = [J_v; J_w]`` (``v_O`` at the base
    origin) a point ``P`` moves as ``v_O + omega x P``, so for a unit vector
    ``u``: ``u . (omega x P) = sum_abc u_a P_b eps_acb omega_c``, linear in the
    nine products ``u_a P_b``. ``M = [[I_3, 0], [0, T]]`` with ``T[3a + b, c]
    = eps_acb`` (the Levi-Civita symbol).
    """
    eps = np.zeros((3, 3, 3))
    for a, b, c in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        eps[a, b, c] = 1.0
        eps[a, c, b] = -1.0
    out = np.zeros((12, 6))
    out[:3, :3] = np.eye(3)
    out[3:, 3:] = eps.transpose(0, 2, 1).reshape(9, 3)
    return out


_POINT_RATE_MAP: Final = _point_rate_map()


_SE3_DOUBLES: Final = 12
"""An ``SE3`` in pinocchio's memory: the rotation (9 doubles, column-major),
then the translation (3), no padding."""
_DOUBLE: Final = 8


def placement_view(data: pin.Data) -> Matrix | None:
    """Frame placements ``data.oMf`` of pinocchio, all of them as one live array.

    pinocchio keeps the placements in one ``std::vector`` of ``SE3`` that it
    never reallocates, and eigenpy hands out each one's ``rotation`` and
    ``translation`` as views of that memory (they change in place on the next
    ``updateFramePlacements``). One (F, 12) view of the whole vector (row
    ``f``: frame ``f``'s rotation column by column, then its translation
    [m]; read, never written) lets a compiled kernel read every frame per
    cycle without a conversion per frame. The layout is checked, frame by frame,
    against the addresses eigenpy reports: a build that lays them out
    otherwise gets None (and the per-frame copies).

    Args:
        data: The pinocchio data whose ``oMf`` to view (kept alive by the
            caller as long as the view is used).

    Returns:
        The view, or None if the placements do not lie as described.
    """
    frames = data.oMf
    first = frames[0].rotation
    if first.dtype != np.float64 or not first.flags.f_contiguous:
        return None
    base = int(first.__array_interface__["data"][0])
    stride = _SE3_DOUBLES * _DOUBLE
    for f in range(len(frames)):
        rotation = frames[f].rotation
        translation = frames[f].translation
        if (
            int(rotation.__array_interface__["data"][0]) != base + f * stride
            or int(translation.__array_interface__["data"][0])
            != base + f * stride + 9 * _DOUBLE
            or not rotation.flags.f_contiguous
            or translation.strides != (_DOUBLE,)
        ):
            return None
    # Writeable only because numba's signatures take writeable arrays: the
    # kernels read it, nothing writes to it.
    view: Matrix = np.lib.stride_tricks.as_strided(
        first, shape=(len(frames), _SE3_DOUBLES), strides=(stride, _DOUBLE)
    )
    return view


class RobotModel:
    """Pinocchio kinematics and coal capsules of one arm, updated once per cycle.

    Build with :meth:`from_description`. Call :meth:`update` with the measured
    joint positions once per control cycle; every query then refers to that
    ``q`` until the next update. The ``generation`` counter increments on each
    update so that derived objects (a :class:`~controller.geometry.DistanceScene`)
    can tell whether they are stale.

    Frames: everything is in the robot base frame (DH frame 0, UR's "base",
    the frame of RTDE ``actual_TCP_pose``) unless a name says otherwise.
    """

    def __init__(
        self,
        description: RobotDescription,
        model: pin.Model,
        geometry_model: pin.GeometryModel,
        tcp_offset: Vector,
    ) -> None:
        """Wrap prebuilt pinocchio models; use :meth:`from_description` instead."""
        self._description = description
        self.model = model
        """The pinocchio model: one ``JointModelRZ`` per DH row."""
        self.data = model.createData()
        """The pinocchio data of :attr:`model`, filled by :meth:`update`."""
        self.geometry_model = geometry_model
        """One :class:`coal.Capsule` geometry object per description capsule."""
        self._geometry_data = pin.GeometryData(geometry_model)
        self._geometry_generation = -1
        self._tcp_offset = tcp_offset
        self._n: int = int(model.nv)
        self._tool_id: int = model.getFrameId(TOOL_FRAME)
        self._dh_ids: tuple[int, ...] = tuple(
            model.getFrameId(f"{_DH_FRAME_PREFIX}{k}") for k in range(1, self._n + 1)
        )
        capsules = description.capsules
        self._capsule_names = tuple(c.name for c in capsules)
        self._capsule_link = np.array([c.link for c in capsules], dtype=np.intp)
        self._capsule_radius = np.array([c.radius for c in capsules])
        # Every capsule endpoint in one product: the DH frames that carry
        # capsules, side by side as (4, 4L), times a block matrix (4L, 2m)
        # holding each capsule's homogeneous endpoints (p0 in column k, p1 in
        # column m + k) in the rows of its own frame.
        m = len(capsules)
        self._used_links = tuple(sorted({c.link for c in capsules}))
        self._ends_block = np.zeros((4 * len(self._used_links), 2 * m))
        for k, c in enumerate(capsules):
            row = 4 * self._used_links.index(c.link)
            self._ends_block[row : row + 3, k] = c.p0
            self._ends_block[row : row + 3, m + k] = c.p1
            self._ends_block[row + 3, [k, m + k]] = 1.0
        self._ends_block_t = np.ascontiguousarray(self._ends_block.T)
        # Capsules are rigid: their squared lengths are constants.
        axes = np.array([c.p1 for c in capsules]) - np.array([c.p0 for c in capsules])
        self._capsule_l2: Vector = np.einsum("kc,kc->k", axes, axes)
        point = self._capsule_l2 < _MIN_AXIS_LENGTH * _MIN_AXIS_LENGTH
        self._capsule_inv_l2 = np.where(
            point, 0.0, 1.0 / np.where(point, 1.0, self._capsule_l2)
        )
        self._identity4 = np.eye(4)
        # The DH frames that carry capsules (None: the base, frame 0).
        self._used_frame_ids: tuple[int | None, ...] = tuple(
            None if k == 0 else self._dh_ids[k - 1] for k in self._used_links
        )
        # The compiled path: each endpoint's frame (its row of data.oMf, -1
        # for the base) and its coordinates there, [p0; p1].
        self._placements = placement_view(self.data)
        # The tool's position and rotation, live in the same memory: the
        # TCP pose without a pinocchio object read per cycle.
        tool_row = None if self._placements is None else self._placements[self._tool_id]
        self._tool_view = (
            None if tool_row is None else (tool_row[9:], tool_row[:9].reshape(3, 3).T)
        )
        self._end_frame = np.array(
            [-1 if c.link == 0 else self._dh_ids[c.link - 1] for c in capsules] * 2,
            dtype=np.intp,
        )
        self._end_local = np.array(
            [c.p0 for c in capsules] + [c.p1 for c in capsules], dtype=np.float64
        ).reshape(2 * m, 3)
        self.q_min: Vector = np.array(description.q_min)
        """Lower joint position limits [rad], shape (n,)."""
        self.q_max: Vector = np.array(description.q_max)
        """Upper joint position limits [rad], shape (n,)."""
        self.qd_max: Vector = np.array(description.qd_max)
        """Joint speed limits [rad/s], shape (n,), symmetric."""
        self.generation = 0
        """Number of :meth:`update` calls so far."""
        self._q: Vector = np.full(self._n, np.nan)
        self._p_tcp: Vector = np.full(3, np.nan)
        self._r_tcp: Matrix = np.full((3, 3), np.nan)
        self._segments: CapsuleSegments | None = None
        self._segments_generation = -1
        self._rate_basis: Matrix = np.zeros((12, self._n))
        self._rate_basis_generation = -1
        self.link_masks: Matrix = (
            np.arange(self._n)[None, :] < np.arange(self._n + 1)[:, None]
        ).astype(np.float64)
        """Row ``k`` (``0..n``): 1 for the joints that move DH frame ``k``
        (``j < k``), else 0; shape (n + 1, n)."""

    # ------------------------------------------------------------ building
    @classmethod
    def from_description(
        cls, desc: RobotDescription, tcp_offset: npt.ArrayLike | None = None
    ) -> RobotModel:
        """Build the pinocchio and coal models of a robot description.

        Args:
            desc: The robot: standard-DH table, joint limits, capsules.
            tcp_offset: TCP pose in the flange frame ``[x, y, z, rx, ry, rz]``
                [m, rad] (UR ``set_tcp`` convention, rotation vector), shape
                (6,); ``None`` puts ``tool0`` on the flange.

        Returns:
            The model, not yet updated (call :meth:`update` before queries).

        Raises:
            ValueError: If ``tcp_offset`` is not a finite (6,) pose.
        """
        flange_to_tcp = _tcp_offset_se3(tcp_offset)
        model = pin.Model()
        model.name = desc.name
        model.addFrame(
            pin.Frame(BASE_FRAME, 0, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME)
        )
        dh_constants = [
            _dh_constant(desc.dh_a[i], desc.dh_d[i], desc.dh_alpha[i])
            for i in range(desc.dof)
        ]
        parent = 0
        for i in range(desc.dof):
            placement = pin.SE3.Identity() if i == 0 else dh_constants[i - 1]
            parent = model.addJoint(
                parent,
                pin.JointModelRZ(),
                placement,
                desc.joint_names[i],
                np.array([np.inf]),
                np.array([desc.qd_max[i]]),
                np.array([desc.q_min[i]]),
                np.array([desc.q_max[i]]),
            )
        for k in range(1, desc.dof + 1):
            model.addFrame(
                pin.Frame(
                    f"{_DH_FRAME_PREFIX}{k}",
                    k,
                    model.getFrameId(desc.joint_names[k - 1]),
                    dh_constants[k - 1],
                    pin.FrameType.OP_FRAME,
                )
            )
        model.addFrame(
            pin.Frame(
                TOOL_FRAME,
                desc.dof,
                model.getFrameId(f"{_DH_FRAME_PREFIX}{desc.dof}"),
                dh_constants[-1] * flange_to_tcp,
                pin.FrameType.OP_FRAME,
            )
        )
        geometry_model = pin.GeometryModel()
        for capsule in desc.capsules:
            p0 = np.array(capsule.p0)
            p1 = np.array(capsule.p1)
            axis = p1 - p0
            length = float(np.linalg.norm(axis))
            rotation = (
                _rotation_z_to(axis / length)
                if length > _MIN_AXIS_LENGTH
                else np.eye(3)
            )
            in_link = pin.SE3(rotation, 0.5 * (p0 + p1))
            if capsule.link == 0:
                joint, frame, placement = 0, model.getFrameId(BASE_FRAME), in_link
            else:
                joint = capsule.link
                frame = model.getFrameId(f"{_DH_FRAME_PREFIX}{capsule.link}")
                placement = dh_constants[capsule.link - 1] * in_link
            geometry_model.addGeometryObject(
                pin.GeometryObject(
                    capsule.name,
                    joint,
                    frame,
                    placement,
                    coal.Capsule(capsule.radius, length),
                )
            )
        offset = (
            np.zeros(_POSE_SIZE)
            if tcp_offset is None
            else np.array(tcp_offset, dtype=np.float64)
        )
        return cls(desc, model, geometry_model, offset)

    # ------------------------------------------------------------ properties
    @property
    def description(self) -> RobotDescription:
        """The robot description the model was built from."""
        return self._description

    @property
    def n(self) -> int:
        """Number of joints ``n`` (``model.nv``)."""
        return self._n

    @property
    def tcp_offset(self) -> Vector:
        """TCP pose in the flange frame [m, rad], shape (6,) (a copy)."""
        return self._tcp_offset.copy()

    @property
    def q(self) -> Vector:
        """Joint positions of the last :meth:`update` [rad], shape (n,) (a copy)."""
        return self._q.copy()

    @property
    def capsule_names(self) -> tuple[str, ...]:
        """Capsule names in description (and geometry-object) order."""
        return self._capsule_names

    @property
    def capsule_links(self) -> IndexArray:
        """DH frame index of each capsule, shape (m,) (a copy)."""
        return self._capsule_link.copy()

    @property
    def capsule_radii(self) -> Vector:
        """Capsule radii [m], shape (m,) (a copy)."""
        return self._capsule_radius.copy()

    @property
    def capsule_l2(self) -> Vector:
        """Squared capsule axis lengths ``|d_l|^2`` [m^2], shape (m,) (a copy)."""
        return self._capsule_l2.copy()

    @property
    def capsule_inv_l2(self) -> Vector:
        """``1 / |d_l|^2``, 0 for a sphere [1/m^2], shape (m,) (a copy)."""
        return self._capsule_inv_l2.copy()

    # ------------------------------------------------------------ per cycle
    def update(self, q: npt.ArrayLike) -> None:
        """Run the kinematics for joint positions ``q``: one FK pass per cycle.

        ``computeJointJacobians`` (which includes the FK pass), then
        ``updateFramePlacements``; the geometry placements only when asked
        for (:attr:`geometry_data`).

        Args:
            q: Joint positions [rad], shape (n,).

        Raises:
            ValueError: If ``q`` does not have shape (n,) or is not finite.
        """
        angles = np.array(q, dtype=np.float64)
        # math.isfinite on the n floats: a numpy call per cycle costs more.
        if angles.shape != (self._n,) or not all(map(math.isfinite, angles.tolist())):
            msg = f"q must be finite with shape ({self._n},), got {angles!r}"
            raise ValueError(msg)
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, angles)
        pin.updateFramePlacements(model, data)
        if self._tool_view is None:
            tool = data.oMf[self._tool_id]
            self._p_tcp = tool.translation.copy()
            self._r_tcp = tool.rotation.copy()
        else:
            # Reading data.oMf costs more than the kinematics (two pinocchio
            # objects and two copies, ~5 us): from the first update on, the
            # pose is the live view, copied out by tcp_position/tcp_rotation.
            self._p_tcp, self._r_tcp = self._tool_view
        self._q = angles
        self.generation += 1

    @property
    def geometry_data(self) -> pin.GeometryData:
        """Geometry placements (``oMg``) at the current ``q``.

        ``updateGeometryPlacements`` runs on the first read after an
        :meth:`update`, not in every cycle: only a capsule axis inside a box
        (coal's signed distance) needs them.
        """
        if self._geometry_generation != self.generation:
            pin.updateGeometryPlacements(
                self.model, self.data, self.geometry_model, self._geometry_data
            )
            self._geometry_generation = self.generation
        return self._geometry_data

    def tcp_position(self) -> Vector:
        """Position ``P`` of the TCP in the base frame [m], shape (3,) (a copy)."""
        return self._p_tcp.copy()

    def tcp_rotation(self) -> Matrix:
        """Rotation ``R = [i j k]`` of the TCP frame in the base frame, (3, 3).

        Columns are the TCP unit vectors ``i, j, k`` of the paper's eq. 8
        expressed in the base frame (a copy).
        """
        return self._r_tcp.copy()

    def tcp_transform(self) -> Matrix:
        """Homogeneous transform ``T_base_tcp`` (4, 4) (a copy)."""
        transform: Matrix = self.data.oMf[self._tool_id].homogeneous
        return transform

    def link_transform(self, link: int) -> Matrix:
        """Transform ``T_base_link`` (4, 4) of DH frame ``link`` (0 = base).

        Args:
            link: DH frame index, ``0..n`` (``n`` = flange).

        Returns:
            The transform of that DH frame in the base frame (a copy).

        Raises:
            ValueError: If ``link`` is outside ``0..n``.
        """
        self._check_link(link)
        if link == 0:
            return np.eye(4)
        transform: Matrix = self.data.oMf[self._dh_ids[link - 1]].homogeneous
        return transform

    def tcp_jacobian(self) -> Matrix:
        """Geometric Jacobian ``J`` of the TCP, shape (6, n) (eq. 1).

        ``LOCAL_WORLD_ALIGNED`` at the TCP: rows 0-2 (``J_p``) map ``qd`` to the
        TCP point's linear velocity [m/s], rows 3-5 (``J_r``) to the TCP's
        angular velocity [rad/s], both in the base frame. This equals the
        emulator's ``geometric_jacobian`` (RTDE ``actual_TCP_speed = J qd``).
        """
        jacobian: Matrix = pin.getFrameJacobian(
            self.model, self.data, self._tool_id, pin.LOCAL_WORLD_ALIGNED
        )
        return jacobian

    def point_jacobian(self, joint_or_link: int, point_in_base: Vector) -> Matrix:
        r"""Linear Jacobian ``J_0p`` (3, n) of a point rigidly attached to a link.

        This is the ``J_0p`` of the paper's eq. 3 for the point ``P_r``. From
        pinocchio's world-frame joint Jacobian ``data.J`` (spatial velocity
        ``[v_O; omega]`` with ``v_O`` at the base origin), the point velocity
        is ``v_P = v_O + omega x P``, so column ``j`` is
        ``J[:3, j] + J[3:, j] x P`` for the joints that move the link
        (``j < joint_or_link``) and zero for the others.

        Args:
            joint_or_link: DH frame index ``k`` in ``0..n`` the point moves
                with; equal to the pinocchio joint id (``0``: the fixed base,
                giving an all-zero Jacobian).
            point_in_base: The point's current position in the base frame
                [m], shape (3,).

        Returns:
            ``J_0p`` with ``J_0p @ qd`` the point's linear velocity in the
            base frame [m/s], shape (3, n).

        Raises:
            ValueError: If ``joint_or_link`` is outside ``0..n``.
        """
        k = self._check_link(joint_or_link)
        out = np.zeros((3, self._n))
        if k == 0:
            return out
        jac = self.data.J
        px, py, pz = np.asarray(point_in_base, dtype=np.float64).tolist()
        skew = np.array([[0.0, -pz, py], [pz, 0.0, -px], [-py, px, 0.0]])
        # v_P = v_O + omega x P = v_O - [P]x omega, for the joints up to k.
        out[:, :k] = jac[:3, :k] - skew @ jac[3:, :k]
        return out

    def point_rate_basis(self) -> Matrix:
        r"""``B = M J`` (12, n): ``[u, vec(u P^T)] @ B`` is ``u . J_P`` of a point.

        For a point ``P`` (base frame) on DH frame ``k`` and a direction
        ``u``, the row ``x = [u_x, u_y, u_z, u_x P_x, u_x P_y, ..., u_z P_z]``
        gives ``x @ B * link_masks[k] = u^T J_0p`` (:meth:`point_jacobian`),
        the rate of the distance along ``u`` [m/rad]: one matrix product for
        many points (``controller.self_collision.distance_gradient_rows``).
        Computed on the first call after an :meth:`update` and cached; do not
        modify.
        """
        if self._rate_basis_generation != self.generation:
            # The product's entries are J's, negated or zero: one compiled
            # pass copies them (kernels.rate_basis).
            native.rate_basis(self.data.J, self._rate_basis)
            self._rate_basis_generation = self.generation
        return self._rate_basis

    def capsule_segments(self) -> CapsuleSegments:
        """The capsules placed in the base frame at the current ``q``.

        Computed on the first call after an :meth:`update` and cached; the
        arrays must not be modified.

        Returns:
            Endpoints (m, 3) [m], segment vectors, radii (m,) [m] and DH frame
            indices (m,).
        """
        if self._segments is not None and self._segments_generation == self.generation:
            return self._segments
        if self._placements is not None:
            # One compiled pass over pinocchio's placements, read in place.
            m = self._capsule_radius.shape[0]
            ends = np.empty((2 * m, 3))
            d_l = np.empty((m, 3))
            native.capsule_ends(
                self._placements, self._end_frame, self._end_local, ends, d_l
            )
            self._segments = CapsuleSegments(
                ends,
                l2=self._capsule_l2,
                inv_l2=self._capsule_inv_l2,
                radius=self._capsule_radius,
                link=self._capsule_link,
                d_l=d_l,
            )
            self._segments_generation = self.generation
            return self._segments
        placements = self.data.oMf
        frames = [
            self._identity4 if i is None else placements[i].homogeneous
            for i in self._used_frame_ids
        ]
        # (2m, 4L) @ (4L, 3): row r is endpoint r in base coordinates (the
        # frames' homogeneous last rows are not needed).
        ends = self._ends_block_t @ np.concatenate(frames, axis=1)[:3].T
        self._segments = CapsuleSegments.build(
            ends,
            l2=self._capsule_l2,
            inv_l2=self._capsule_inv_l2,
            radius=self._capsule_radius,
            link=self._capsule_link,
        )
        self._segments_generation = self.generation
        return self._segments

    # ------------------------------------------------------------ internals
    def _check_link(self, link: int) -> int:
        if isinstance(link, bool) or not 0 <= int(link) <= self._n:
            msg = f"link must be a DH frame index in 0..{self._n}, got {link!r}"
            raise ValueError(msg)
        return int(link)
