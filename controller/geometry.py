r"""Robot-obstacle distance pairs: every capsule against every obstacle, once a cycle.

:func:`compute_scene` takes the :class:`~controller.model.RobotModel` (after
``model.update(q)``) and the obstacles of one
:class:`protocol.wire.obstacles.Scene`, and returns a :class:`DistanceScene`: the
distances, witness points and normals of all ``N x m`` pairs (``N``
obstacles, ``m`` capsules) as arrays, computed without any Jacobian. Indexing
the scene (``scene[i]``) builds one :class:`DistancePair` with the linear
Jacobian ``J_p`` of its robot point, so a strategy pays for Jacobians only of
the pairs it uses (the paper's method needs one: the critical pair). The scene
is a ``Sequence[DistancePair]`` and the one type strategies are handed; it
also carries the arm's own pairs (:attr:`DistanceScene.self_pairs`) when built
with a self pair set. :func:`compute_pairs` returns all pairs with their
Jacobians as a list.

The robot point ``P_r`` (paper §2)
----------------------------------
The paper measures the distance ``d_o`` from the obstacle centre ``P_o`` to
the link *segment* (its two control points), with ``P_r`` the point of the
segment closest to ``P_o``, and applies the repulsive velocity at ``P_r``
(eqs. 3-6). We keep ``P_r`` on the segment (the capsule's axis), as the paper
does: ``p_robot`` is that axis point, ``J_p`` its Jacobian. Since the capsule
surface witness is ``P_r - radius * normal`` and ``normal . (omega x normal) =
0``, the normal component of the velocity is the same at the axis point and
at the surface witness, so ``d(d)/dt = normal . (J_p qd - v_obstacle)`` holds
exactly with the axis point.

Distances are reported surface to surface: ``d = d_o - r_capsule -
r_obstacle`` (negative when penetrating); ``d_o`` (centre or axis to link
axis, the paper's quantity) is kept alongside.

Per obstacle shape
------------------
* **sphere**: the paper's formula exactly (Figure 1, eqs. 4-6), vectorised
  over all pairs with numpy. With
  ``d_l = p1 - p0``, ``d_p = P_o - p0``, ``d_d = P_o - p1``, ``cos(alpha)``
  the cosine between ``d_l`` and ``d_p`` and ``cos(beta)`` that between
  ``-d_l`` and ``d_d``:

  - (a) ``cos(beta) < 0``: ``d_o = |d_d|``, ``x = 1`` (eq. 4);
  - (b) ``cos(alpha) >= 0`` and ``cos(beta) >= 0``:
    ``d_o = |d_l x d_p| / |d_l|``, ``x = |d_p| cos(alpha) / |d_l|`` (eq. 5);
  - (c) ``cos(alpha) < 0``: ``d_o = |d_p|``, ``x = 0`` (eq. 6);

  and ``P_r = p0 + x d_l``. :func:`segment_point_distance` is the literal
  form (cross product in eq. 5); ``_sphere_pairs`` evaluates the same cases
  on all ``N x m`` pairs at once from ``d_l . d_p`` and ``|d_p|^2`` (one
  small matrix product, ``CapsuleSegments.point_matrix``, eq. 5's ``|d_l x
  d_p|^2`` by Lagrange's identity); a unit test holds the two together to
  1e-9 m. The hot path computes a sphere as a capsule of length 0 (below),
  which clamps the same projection: the unit tests hold it to
  ``_sphere_pairs``. Normals are taken from the vectors, not from ``d_o``,
  so they stay unit.
* **capsule**: closest points of two segments (the link axis and the
  obstacle axis), Ericson's clamped solution (:func:`segment_segment_closest`);
  ``P_o`` is then the closest point on the obstacle's axis and the distance
  is as for spheres. Spheres and capsules of a scene take one compiled pass
  (``controller.kernels.obstacle_pairs``, around ``segment_pairs``), held by
  the unit tests to the vectorised numpy forms ``_capsule_pairs`` and
  ``_sphere_pairs`` (docs/performance.md, "The hot path compiled").
* **box**: the exact closest points of each link axis to the oriented box
  (``controller.kernels.box_pairs``: the squared distance along the axis is
  convex and piecewise quadratic, each piece minimised in closed form);
  where an axis meets the box, ``coal.distance`` (GJK/EPA, signed distance)
  between the capsule and the box gives the penetration, and ``P_r`` is the
  capsule witness moved by one radius against the normal, onto the axis.

Only the ``(N, m)`` scalars (``d``, ``d_o``, ``x``) are computed eagerly; the
``(P, 3)`` arrays ``p_robot``, ``p_obstacle`` and ``normal`` are computed on
first access, and one pair's vectors when that pair is built.

``normal`` is the unit vector from the obstacle to the robot (the paper's
``d_hat_o``). When an obstacle's centre or axis passes exactly through a link
axis (``d_o = 0``) no direction is defined; the normal is then any unit vector
perpendicular to the link (documented fallback, never NaN).

Performance: see :class:`SceneBuilder`.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterator, Sequence
from typing import Final, NamedTuple, Protocol, overload

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from controller import native
from controller.arrays import BoolArray, IndexArray, Matrix, Vector
from controller.errors import ControllerError
from controller.kernel_codes import SHAPE_BOX, SHAPE_CAPSULE, SHAPE_SPHERE
from controller.model import CapsuleSegments, RobotModel
from protocol.wire.obstacles import Obstacle, Shape

__all__ = [
    "DistancePair",
    "DistanceScene",
    "SceneBuilder",
    "SegmentCase",
    "SelfPairSet",
    "SelfPairs",
    "StaleSceneError",
    "compute_pairs",
    "compute_scene",
    "segment_parameters",
    "segment_point_distance",
    "segment_segment_closest",
]

_TINY_LENGTH2: Final = 1e-24
"""A squared segment length below this [m^2] makes the segment a point."""
_TINY_DISTANCE: Final = 1e-12
"""Below this centre-to-axis distance [m] the normal is undefined."""
_NOT_ALONG_X: Final = 0.9
"""|x component| of a unit axis below which e_x serves to build a perpendicular."""
_TINY_DENOMINATOR: Final = 1e-30
"""Floor of ``a e - b^2`` [m^4], so parallel segments divide by a positive number."""
_BOX_CACHE_SIZE: Final = 256
"""Distinct box sizes kept as coal objects before the cache is reset."""
_NO_EXPLICIT: Final = (np.zeros(0, dtype=np.bool_), np.zeros((0, 3)))
_SHAPE_CODES: Final = {
    Shape.SPHERE: SHAPE_SPHERE,
    Shape.CAPSULE: SHAPE_CAPSULE,
    Shape.BOX: SHAPE_BOX,
}
"""Column 0 of the kernels' obstacle rows (``kernel_codes.TABLE_COLUMNS``)."""
_SIZE_PADDING: Final = ((), (0.0, 0.0), (0.0,), ())
"""Zeros that bring a size tuple of each length (1-3) to three fields."""


class SegmentCase(enum.IntEnum):
    """Where ``P_r`` lies on the link (Figure 1); values are the equation numbers."""

    A_DISTAL = 4
    """(a) ``cos(beta) < 0``: ``P_r`` at the distal extremity, ``x = 1``."""
    B_INTERIOR = 5
    """(b) ``d_o`` orthogonal to the link, ``0 <= x <= 1``."""
    C_PROXIMAL = 6
    """(c) ``cos(alpha) < 0``: ``P_r`` at the proximal extremity, ``x = 0``."""


class StaleSceneError(ControllerError):
    """A scene's pair was asked for after the model moved on.

    Attributes:
        scene_generation: ``model.generation`` when the scene was computed.
        model_generation: ``model.generation`` now.
    """

    def __init__(self, scene_generation: int, model_generation: int) -> None:
        super().__init__(
            f"distance scene of model update {scene_generation} used after "
            f"update {model_generation}: its Jacobians would be of another q"
        )
        self.scene_generation = scene_generation
        self.model_generation = model_generation


class DistancePair(NamedTuple):
    r"""One capsule of the robot against one obstacle, at the current ``q``.

    Attributes:
        capsule: Capsule name (e.g. ``"forearm"``).
        capsule_index: Capsule index in the description.
        link: DH frame index the capsule moves with (= pinocchio joint id).
        obstacle_id: The obstacle's ``id`` in the feed.
        obstacle_index: The obstacle's index in the scene's obstacle list.
        d: Surface-to-surface distance [m]; negative when penetrating.
        d_o: The paper's ``d_o`` (eqs. 4-6) [m]: from the obstacle centre
            (sphere) or closest axis point (capsule) to the link segment,
            ``d + r_capsule + r_obstacle``; for a box, from the box surface
            to the link segment, ``d + r_capsule``.
        x: Position of ``P_r`` along the link, ``P_r = p0 + x (p1 - p0)``,
            in [0, 1] (eqs. 4-6).
        p_robot: ``P_r``, the closest point on the link's axis segment, in the
            base frame [m], shape (3,).
        p_obstacle: Closest point on the obstacle's surface, base frame [m],
            shape (3,).
        normal: Unit vector from the obstacle to the robot, ``d_hat_o`` of
            eq. 7, base frame, shape (3,).
        J_p: ``J_0p`` (eq. 3): linear Jacobian of ``P_r`` moving with link
            ``link``, base frame [m/rad], shape (3, n).
        obstacle_velocity: Linear velocity of the obstacle, base frame [m/s],
            shape (3,).
        obstacle_speed: ``|obstacle_velocity|`` [m/s].
    """

    capsule: str
    capsule_index: int
    link: int
    obstacle_id: int
    obstacle_index: int
    d: float
    d_o: float
    x: float
    p_robot: Vector
    p_obstacle: Vector
    normal: Vector
    J_p: Matrix
    obstacle_velocity: Vector
    obstacle_speed: float


# ------------------------------------------------------------ primitives
def _dot(u: Matrix, v: Matrix) -> Matrix:
    """Row-wise dot product over the last axis, broadcasting."""
    out: Matrix = np.einsum("...c,...c->...", u, v)
    return out


def segment_point_distance(
    p0: Matrix, p1: Matrix, p_o: Matrix
) -> tuple[Vector, Vector, IndexArray]:
    r"""The paper's link-obstacle distance, Figure 1 and eqs. 4-6, literally.

    With ``d_l = p1 - p0``, ``d_p = p_o - p0``, ``d_d = p_o - p1``:
    ``cos(alpha) < 0`` iff ``d_l . d_p < 0`` and ``cos(beta) < 0`` iff
    ``(-d_l) . d_d < 0``, so the cases need no division. Case (a) is tested
    first (eq. 4), then (c) (eq. 6); the rest is (b) (eq. 5,
    ``d_o = |d_l x d_p| / |d_l|``, ``x = d_p cos(alpha) / d_l``). A
    segment of zero length is case (c).

    Args:
        p0: Proximal control points [m], shape (..., 3).
        p1: Distal control points [m], shape (..., 3), broadcastable with
            ``p0`` and ``p_o``.
        p_o: Obstacle centres ``P_o`` [m], shape (..., 3).

    Returns:
        ``x`` (...) in [0, 1] with ``P_r = p0 + x d_l``, ``d_o`` (...) [m],
        and the case (...) as :class:`SegmentCase` values (4, 5, 6).
    """
    d_l = np.asarray(p1, dtype=np.float64) - p0
    d_p = np.asarray(p_o, dtype=np.float64) - p0
    d_d = np.asarray(p_o, dtype=np.float64) - p1
    shape = np.broadcast_shapes(d_l.shape, d_p.shape)[:-1]
    l2 = np.broadcast_to(_dot(d_l, d_l), shape)
    point = l2 < _TINY_LENGTH2
    case_a = (_dot(d_l, d_d) > 0.0) & ~point  # cos(beta) < 0
    case_c = ((_dot(d_l, d_p) < 0.0) | point) & ~case_a  # cos(alpha) < 0
    case_b = ~(case_a | case_c)
    safe_l2 = np.where(point, 1.0, l2)
    x_b = _dot(d_l, d_p) / safe_l2  # = |d_p| cos(alpha) / |d_l|
    cross = np.stack(
        np.broadcast_arrays(
            d_l[..., 1] * d_p[..., 2] - d_l[..., 2] * d_p[..., 1],
            d_l[..., 2] * d_p[..., 0] - d_l[..., 0] * d_p[..., 2],
            d_l[..., 0] * d_p[..., 1] - d_l[..., 1] * d_p[..., 0],
        ),
        axis=-1,
    )
    d_o_a = np.sqrt(_dot(d_d, d_d))  # eq. 4
    d_o_b = np.sqrt(_dot(cross, cross) / safe_l2)  # eq. 5
    d_o_c = np.sqrt(_dot(d_p, d_p))  # eq. 6
    x = np.where(case_a, 1.0, np.where(case_c, 0.0, x_b))
    d_o = np.where(case_a, d_o_a, np.where(case_c, d_o_c, d_o_b))
    case = np.where(
        case_a,
        int(SegmentCase.A_DISTAL),
        np.where(case_b, int(SegmentCase.B_INTERIOR), int(SegmentCase.C_PROXIMAL)),
    ).astype(np.intp)
    return x, d_o, case


def _clamp01(value: Matrix) -> Matrix:
    out: Matrix = np.minimum(np.maximum(value, 0.0), 1.0)
    return out


def _closest_parameters(
    a: Matrix,
    b: Matrix,
    c: Matrix,
    e: Matrix,
    f: Matrix,
    *,
    inv_a: Matrix | None = None,
    inv_e: Matrix | None = None,
) -> tuple[Matrix, Matrix]:
    """Ericson's clamped segment-segment parameters from the dot products.

    For ``p(s) = p0 + s d1`` and ``q(t) = q0 + t d2`` with ``r = p0 - q0``:
    ``a = d1.d1``, ``b = d1.d2``, ``c = d1.r``, ``e = d2.d2``, ``f = d2.r``
    (broadcastable to one shape). Ericson clamps the unconstrained ``s0``,
    takes ``t = clamp((b s0 + f) / e)`` and, if ``t`` was clamped,
    ``s = clamp((b t - c) / a)``. The last step may run unconditionally: at
    the optimum of this convex problem over the unit square each coordinate
    minimises over its own interval (the box KKT conditions), so it returns
    ``s0`` whenever ``t`` was not clamped. That removes every branch. For
    parallel segments (``a e - b^2 = 0``) the division by a floored
    denominator just picks an end for ``s0``, which Ericson allows. A point
    segment has a zero ``a`` (or ``e``), whose inverse is taken as 0: the
    same three lines then give ``s = 0`` (or ``t = 0``) and the projection of
    the point onto the other segment. ``inv_a`` and ``inv_e`` may be passed
    precomputed (the links' constant ``1 / |d_l|^2``).
    """
    if inv_a is None:
        inv_a = np.where(a < _TINY_LENGTH2, 0.0, 1.0 / np.maximum(a, _TINY_LENGTH2))
    if inv_e is None:
        inv_e = np.where(e < _TINY_LENGTH2, 0.0, 1.0 / np.maximum(e, _TINY_LENGTH2))
    denom = np.maximum(a * e - b * b, _TINY_DENOMINATOR)
    s0 = _clamp01((b * f - c * e) / denom)
    t = _clamp01((b * s0 + f) * inv_e)
    s = _clamp01((b * t - c) * inv_a)
    return s, t


segment_parameters: Final = _closest_parameters
"""Public name of ``_closest_parameters`` (Ericson's ``s, t`` from the dot
products): for callers that keep ``|d1|^2`` and ``1 / |d1|^2`` of rigid
segments (:mod:`controller.self_collision`)."""


def segment_segment_closest(
    p0: Matrix, p1: Matrix, q0: Matrix, q1: Matrix
) -> tuple[Vector, Vector]:
    r"""Closest points of segments ``p0 + s (p1 - p0)`` and ``q0 + t (q1 - q0)``.

    Ericson, *Real-Time Collision Detection* (2005), §5.1.9: minimise
    ``|p(s) - q(t)|^2`` over the unit square by clamping the unconstrained
    ``s``, computing ``t`` for it and clamping, then recomputing ``s`` (see
    ``_closest_parameters`` for why that needs no branch). Point segments are
    handled. Broadcasts over leading dimensions.

    Args:
        p0: First segment's start [m], shape (..., 3).
        p1: First segment's end [m], shape (..., 3).
        q0: Second segment's start [m], shape (..., 3).
        q1: Second segment's end [m], shape (..., 3).

    Returns:
        ``s`` and ``t`` (...), each in [0, 1].
    """
    d1 = np.asarray(p1, dtype=np.float64) - p0
    d2 = np.asarray(q1, dtype=np.float64) - q0
    r = np.asarray(p0, dtype=np.float64) - q0
    s, t = _closest_parameters(
        _dot(d1, d1), _dot(d1, d2), _dot(d1, r), _dot(d2, d2), _dot(d2, r)
    )
    shape = np.broadcast_shapes(d1.shape, d2.shape, r.shape)[:-1]
    return np.broadcast_to(s, shape).copy(), np.broadcast_to(t, shape).copy()


def _perpendicular(axis: Vector) -> Vector:
    """A unit vector perpendicular to ``axis`` (3,) (``e_z`` if ``axis`` is zero)."""
    if not np.any(axis):
        return np.array([0.0, 0.0, 1.0])
    helper = (
        np.array([1.0, 0.0, 0.0])
        if abs(axis[0]) < _NOT_ALONG_X * float(np.linalg.norm(axis))
        else np.array([0.0, 1.0, 0.0])
    )
    v = np.cross(axis, helper)
    out: Vector = v / np.linalg.norm(v)
    return out


# ------------------------------------------------------------ the scene
class SelfPairs(Protocol):
    """The arm's own capsule pairs at one ``q``, as a scene carries them.

    :class:`controller.self_collision.SelfDistanceScene` is the one
    implementation; this module names only what the strategies read, so the
    distance layer does not depend on the self-collision one.
    """

    model: RobotModel
    d: Vector
    """Surface clearance of each pair [m], shape (S,)."""
    a: IndexArray
    """Capsule index of each pair's first capsule, shape (S,)."""
    b: IndexArray
    """Capsule index of each pair's second capsule, shape (S,)."""

    @property
    def d_min(self) -> float:
        """Smallest self clearance [m]; ``inf`` without pairs."""
        ...

    def gradient_rows(self, indices: npt.ArrayLike | None = None) -> Matrix:
        """Clearance gradients ``u^T (J_a - J_b)`` of the given pairs, (k, n)."""
        ...


class SelfPairSet(Protocol):
    """A selected set of self pairs, measured at the model's current ``q``."""

    def scene(self) -> SelfPairs:
        """Every pair of the set at the model's current ``q``."""
        ...


class DistanceScene(Sequence[DistancePair]):
    r"""Every (obstacle, capsule) pair at one ``q``, as arrays; pairs on demand.

    Pair ``i`` is obstacle ``i // m`` against capsule ``i % m`` (``m``
    capsules), so obstacle ``j``'s pairs are the slice ``[j*m, (j+1)*m)``.
    Indexing builds a :class:`DistancePair` and computes its Jacobian from
    the model, which is valid only until the model's next update
    (:class:`StaleSceneError` otherwise). The arrays must not be modified.

    Each obstacle is held as a swept sphere: reference segment
    ``q0 + t d2`` (a point for spheres, the axis for capsules) and radius
    ``rho``; then ``P_o = q0 + t d2`` is the obstacle point closest to the
    link and ``normal = (P_r - P_o) / |P_r - P_o|``. Box pairs store their
    normal and witness from coal instead.

    Attributes:
        d: Surface-to-surface distances [m], shape (P,).
        d_o: The paper's ``d_o`` [m], shape (P,) (see :class:`DistancePair`).
        x: Position of ``P_r`` along its link, in [0, 1], shape (P,).
        t: Position of ``P_o`` along the obstacle axis, in [0, 1], (P,).
        obstacle_ids: Feed ``id`` of each obstacle, shape (N,).
        obstacle_velocity: Obstacle velocities, base frame [m/s], shape (N, 3).
        obstacle_speed: Obstacle speeds [m/s], shape (N,).
        model: The model the scene was computed with.
        generation: ``model.generation`` at computation.

    The arm's own pairs come with it (:attr:`self_pairs`) when the scene was
    built with the arm's self pair set: the strategies that avoid
    self-collision read them here, measured once per cycle for all.
    """

    def __init__(
        self,
        model: RobotModel,
        *,
        d: Matrix,
        d_o: Matrix,
        x: Matrix,
        t: Matrix,
        q0: Matrix,
        d2: Matrix,
        rho: Vector,
        obstacle_ids: IndexArray,
        obstacle_velocity: Matrix,
        obstacle_speed: Vector | None = None,
        explicit: dict[int, tuple[Vector, Vector]] | None = None,
        own: SelfPairSet | None = None,
    ) -> None:
        """Wrap computed arrays; use :class:`SceneBuilder` instead.

        Args:
            model: The updated model.
            d: Surface distances [m], shape (N, m).
            d_o: The paper's ``d_o`` [m], shape (N, m).
            x: ``P_r`` parameters, shape (N, m).
            t: ``P_o`` parameters along ``d2``, shape (N, m).
            q0: Obstacle reference points [m], shape (N, 3).
            d2: Obstacle reference axes [m], shape (N, 3) (zero for points).
            rho: Obstacle radii about the reference segment [m], shape (N,).
            obstacle_ids: Feed ids, shape (N,).
            obstacle_velocity: Velocities [m/s], shape (N, 3).
            obstacle_speed: Their norms [m/s], shape (N,); computed if None.
            explicit: ``{pair index: (normal, p_obstacle)}`` for pairs whose
                vectors do not follow from the swept-sphere form (boxes).
            own: The arm's self pair set, measured at this ``q`` on the first
                read of :attr:`self_pairs` (None: the scene has none).
        """
        m = len(model.capsule_names)
        self.model = model
        self.generation = model.generation
        # An empty scene never needs the segments: skip placing them.
        self._segments = model.capsule_segments() if d.size else None
        self.d: Vector = d.reshape(-1)
        self.d_o: Vector = d_o.reshape(-1)
        self.x: Vector = x.reshape(-1)
        self.t: Vector = t.reshape(-1)
        self.obstacle_ids = obstacle_ids
        self.obstacle_velocity = obstacle_velocity
        self.obstacle_speed: Vector = (
            np.sqrt(_dot(obstacle_velocity, obstacle_velocity))
            if obstacle_speed is None
            else obstacle_speed
        )
        self._m = m
        self._q0 = q0
        self._d2 = d2
        self._rho = rho
        self._explicit = explicit or {}
        self._vectors: tuple[Matrix, Matrix, Matrix] | None = None
        self._own = own
        self._self_scene: SelfPairs | None = None

    @classmethod
    def empty(cls, model: RobotModel, own: SelfPairSet | None = None) -> DistanceScene:
        """A scene without obstacles (no pairs) at the model's current ``q``.

        Args:
            model: The updated model.
            own: The arm's self pair set (:attr:`self_pairs`), or None.
        """
        m = len(model.capsule_names)
        zeros = np.zeros((0, m))
        return cls(
            model,
            d=zeros,
            d_o=zeros,
            x=zeros,
            t=zeros,
            q0=np.zeros((0, 3)),
            d2=np.zeros((0, 3)),
            rho=np.zeros(0),
            obstacle_ids=np.zeros(0, dtype=np.intp),
            obstacle_velocity=np.zeros((0, 3)),
            own=own,
        )

    def __len__(self) -> int:
        return int(self.d.shape[0])

    @property
    def self_pairs(self) -> SelfPairs | None:
        """The arm's own capsule pairs at this scene's ``q``, or None.

        None when the scene was built without the arm's self pair set
        (:class:`SceneBuilder`'s ``self_collision``). Measured on the first
        read and kept: every reader of one cycle shares one measurement.

        Raises:
            StaleSceneError: If the model moved on before the first read.
        """
        if self._own is None:
            return None
        if self._self_scene is None:
            if self.model.generation != self.generation:
                raise StaleSceneError(self.generation, self.model.generation)
            self._self_scene = self._own.scene()
        return self._self_scene

    def pair_names(self, index: int) -> tuple[str, int]:
        """Capsule name and obstacle feed id of pair ``index``, without its Jacobian."""
        j, k = divmod(index, self._m)
        return self.model.capsule_names[k], int(self.obstacle_ids[j])

    def within(self, distance: float) -> list[int]:
        """Indices of the pairs closer than ``distance`` [m] (surface), ascending."""
        indices: list[int] = np.flatnonzero(self.d < distance).tolist()
        return indices

    @property
    def segments(self) -> CapsuleSegments:
        """The capsules at this scene's ``q``."""
        if self._segments is None:
            self._segments = self.model.capsule_segments()
        return self._segments

    @property
    def reference_points(self) -> Matrix:
        """Obstacle reference points ``q0`` [m], shape (N, 3) (do not modify)."""
        return self._q0

    @property
    def reference_axes(self) -> Matrix:
        """Obstacle reference axes ``d2`` [m], shape (N, 3), zero for points."""
        return self._d2

    def explicit_normals(self) -> tuple[BoolArray, Matrix]:
        """Pairs whose normal is not the swept-sphere one (boxes), as arrays.

        Returns:
            ``(mask, normals)`` of shapes (P,) and (P, 3), or (0,) and (0, 3)
            when the scene has none.
        """
        if not self._explicit:
            return _NO_EXPLICIT
        size = self.d.shape[0]
        mask = np.zeros(size, dtype=np.bool_)
        normals = np.zeros((size, 3))
        for i, (normal, _witness) in self._explicit.items():
            mask[i] = True
            normals[i] = normal
        return mask, normals

    @property
    def capsule_index(self) -> IndexArray:
        """Capsule index of each pair, shape (P,)."""
        return np.tile(np.arange(self._m, dtype=np.intp), self.obstacle_ids.shape[0])

    @property
    def obstacle_index(self) -> IndexArray:
        """Obstacle (list) index of each pair, shape (P,)."""
        return np.repeat(np.arange(self.obstacle_ids.shape[0], dtype=np.intp), self._m)

    @overload
    def __getitem__(self, index: int) -> DistancePair: ...

    @overload
    def __getitem__(self, index: slice) -> list[DistancePair]: ...

    def __getitem__(self, index: int | slice) -> DistancePair | list[DistancePair]:
        if isinstance(index, slice):
            return [self.pair(i) for i in range(*index.indices(len(self)))]
        return self.pair(index)

    def __iter__(self) -> Iterator[DistancePair]:
        for i in range(len(self)):
            yield self.pair(i)

    @property
    def d_min(self) -> float:
        """Smallest surface distance over all pairs [m]; ``inf`` if none."""
        return float(self.d.min()) if self.d.size else math.inf

    def argmin(self) -> int:
        """Index of the pair with the smallest surface distance.

        Raises:
            ValueError: If the scene has no pairs.
        """
        if not self.d.size:
            msg = "an empty scene has no closest pair"
            raise ValueError(msg)
        return int(np.argmin(self.d))

    # --------------------------------------------------------- vectors
    @property
    def p_robot(self) -> Matrix:
        """``P_r`` of every pair on its link axis, base frame [m], (P, 3)."""
        return self._all_vectors()[0]

    @property
    def p_obstacle(self) -> Matrix:
        """Obstacle surface witness of every pair, base frame [m], (P, 3)."""
        return self._all_vectors()[1]

    @property
    def normal(self) -> Matrix:
        """Unit obstacle-to-robot vector of every pair, base frame, (P, 3)."""
        return self._all_vectors()[2]

    def _all_vectors(self) -> tuple[Matrix, Matrix, Matrix]:
        if self._vectors is None:
            seg, m = self.segments, self._m
            count = self._q0.shape[0]
            x = self.x.reshape(count, m, 1)
            t = self.t.reshape(count, m, 1)
            p_r = seg.p0[None] + x * seg.d_l[None]
            p_o = self._q0[:, None, :] + t * self._d2[:, None, :]
            diff = p_r - p_o
            # Normalise by the vector's own length, not by d_o: near the axis
            # d_o from the dot-product form is only good to ~1e-8 m.
            length = np.sqrt(np.einsum("jkc,jkc->jk", diff, diff))[..., None]
            degenerate = length < _TINY_DISTANCE
            unit = diff / np.where(degenerate, 1.0, length)
            p_r = p_r.reshape(-1, 3)
            unit = unit.reshape(-1, 3)
            p_obs = (
                p_o + self._rho[:, None, None] * unit.reshape(count, m, 3)
            ).reshape(-1, 3)
            for i in np.flatnonzero(degenerate).tolist():
                unit[i] = _perpendicular(seg.d_l[i % m])
                p_obs[i] = p_o.reshape(-1, 3)[i] + self._rho[i // m] * unit[i]
            for i, (normal, witness) in self._explicit.items():
                unit[i] = normal
                p_obs[i] = witness
            self._vectors = (p_r, p_obs, unit)
        return self._vectors

    def points_and_normals(self, index: IndexArray) -> tuple[Matrix, Matrix]:
        """``P_r`` and the normal of the pairs ``index``, (k, 3) each.

        The same numbers as :attr:`p_robot` and :attr:`normal` at ``index``,
        computed for those pairs only unless the scene already holds every
        pair's vectors: a caller that selects a few pairs by distance pays
        for those few.

        Args:
            index: Pair indices, shape (k,).

        Returns:
            ``P_r`` on the link axes [m] and unit obstacle-to-robot normals,
            base frame, each (k, 3) (new arrays).
        """
        if self._vectors is not None:
            return self._vectors[0][index], self._vectors[2][index]
        seg, m = self.segments, self._m
        j, k = np.divmod(index, m)
        p_r = seg.p0[k] + self.x[index][:, None] * seg.d_l[k]
        t = self.t[index]
        # Spheres (and capsule pairs at an axis end) have t = 0: P_o = q0.
        p_o = self._q0[j] + t[:, None] * self._d2[j] if t.any() else self._q0[j]
        diff = p_r - p_o
        length = np.sqrt((diff * diff).sum(axis=1))
        if length.min() < _TINY_DISTANCE:
            degenerate = length < _TINY_DISTANCE
            unit = diff / np.where(degenerate, 1.0, length)[:, None]
            for row in np.flatnonzero(degenerate).tolist():
                unit[row] = _perpendicular(seg.d_l[int(k[row])])
        else:
            unit = diff / length[:, None]
        if self._explicit:
            for row, i in enumerate(index.tolist()):
                explicit = self._explicit.get(i)
                if explicit is not None:
                    unit[row] = explicit[0]
        return p_r, unit

    def _pair_vectors(self, i: int) -> tuple[Vector, Vector, Vector]:
        """``P_r``, obstacle witness and normal of pair ``i`` (3,) each."""
        if self._vectors is not None:
            p_r, p_obs, unit = self._vectors
            return p_r[i].copy(), p_obs[i].copy(), unit[i].copy()
        j, k = divmod(i, self._m)
        seg = self.segments
        # Scalar algebra: three-vectors are cheaper as floats than as arrays.
        x = float(self.x[i])
        sx, sy, sz = seg.p0[k].tolist()
        lx, ly, lz = seg.d_l[k].tolist()
        px, py, pz = sx + x * lx, sy + x * ly, sz + x * lz
        p_robot = np.array([px, py, pz])
        explicit = self._explicit.get(i)
        if explicit is not None:
            return p_robot, explicit[1].copy(), explicit[0].copy()
        t = float(self.t[i])
        qx, qy, qz = self._q0[j].tolist()
        ax, ay, az = self._d2[j].tolist()
        ox, oy, oz = qx + t * ax, qy + t * ay, qz + t * az
        dx, dy, dz = px - ox, py - oy, pz - oz
        length = math.sqrt(dx * dx + dy * dy + dz * dz)
        if length >= _TINY_DISTANCE:
            nx, ny, nz = dx / length, dy / length, dz / length
        else:
            nx, ny, nz = _perpendicular(seg.d_l[k]).tolist()
        rho = float(self._rho[j])
        return (
            p_robot,
            np.array([ox + rho * nx, oy + rho * ny, oz + rho * nz]),
            np.array([nx, ny, nz]),
        )

    def pair(self, index: int) -> DistancePair:
        """Build pair ``index`` with its Jacobian ``J_p`` (eq. 3).

        Args:
            index: Pair index in ``0..len(self) - 1`` (negative counts from
                the end).

        Returns:
            The pair, with arrays copied out of the scene.

        Raises:
            IndexError: If ``index`` is out of range.
            StaleSceneError: If the model was updated since the scene was
                computed.
        """
        count = len(self)
        i = index + count if index < 0 else index
        if not 0 <= i < count:
            msg = f"pair index {index} out of range for {count} pairs"
            raise IndexError(msg)
        if self.model.generation != self.generation:
            raise StaleSceneError(self.generation, self.model.generation)
        j, k = divmod(i, self._m)
        link = int(self.segments.link[k])
        p_robot, p_obstacle, normal = self._pair_vectors(i)
        return DistancePair(
            capsule=self.model.capsule_names[k],
            capsule_index=k,
            link=link,
            obstacle_id=int(self.obstacle_ids[j]),
            obstacle_index=j,
            d=float(self.d[i]),
            d_o=float(self.d_o[i]),
            x=float(self.x[i]),
            p_robot=p_robot,
            p_obstacle=p_obstacle,
            normal=normal,
            J_p=self.model.point_jacobian(link, p_robot),
            obstacle_velocity=self.obstacle_velocity[j].copy(),
            obstacle_speed=float(self.obstacle_speed[j]),
        )


# ------------------------------------------------------------ building
def _rotation(orientation: tuple[float, ...]) -> Matrix:
    """The rotation matrix (3, 3) of a unit quaternion ``(x, y, z, w)``."""
    qx, qy, qz, qw = orientation
    rotation: Matrix = pin.Quaternion(qw, qx, qy, qz).toRotationMatrix()
    return rotation


_Box = tuple[int, Vector, Matrix, Vector]
"""A box of the table: its row, centre [m] (3,), rotation box to base (3, 3), half
extents [m] (3,)."""


class _ObstacleTable(NamedTuple):
    """Per-obstacle arrays of one obstacle list (N obstacles, m capsules).

    Attributes:
        q0: Reference segment starts [m], (N, 3): the centre, or a capsule's
            axis start ``centre - half_length * axis``.
        d2: Reference segment vectors [m], (N, 3): zero, or a capsule's
            ``2 half_length axis``.
        velocity: Velocities [m/s], (N, 3).
        speed: Speeds [m/s], (N,).
        rho: Radii about the reference segment [m] (0 for boxes), (N,).
        radius_sum: ``r_capsule + rho`` per pair [m], (N, m).
        ids: Feed ids, (N,).
        boxes: Per box: its row, centre [m] (3,), rotation box to base (3, 3)
            and half extents [m] (3,).
        moving: Whether any obstacle has a velocity.
    """

    q0: Matrix
    d2: Matrix
    velocity: Matrix
    speed: Vector
    rho: Vector
    radius_sum: Matrix
    ids: IndexArray
    boxes: list[_Box]
    moving: bool


class SceneBuilder:
    r"""Computes :class:`DistanceScene` s for one model, reusing coal objects.

    Hold one per control loop (:class:`~controller.loop.ControlStep` does);
    :func:`compute_scene` makes a throwaway one.

    Reading the ``Obstacle`` dataclasses is most of a call with a fresh
    obstacle list; the same tuple again reuses the table (figures:
    docs/performance.md, "Costs of the parts").

    Args:
        model: The robot model whose capsules are measured.
        self_collision: The arm's self pair set, delivered in every scene
            (:attr:`DistanceScene.self_pairs`); None: scenes without.
    """

    def __init__(
        self, model: RobotModel, self_collision: SelfPairSet | None = None
    ) -> None:
        self.model = model
        self.self_collision = self_collision
        self._boxes: dict[tuple[float, ...], coal.Box] = {}
        self._request = coal.DistanceRequest()
        self._request.enable_signed_distance = True
        self._result = coal.DistanceResult()
        self._last_obstacles: tuple[Obstacle, ...] | None = None
        self._last_table: _ObstacleTable | None = None
        self._radii = model.capsule_radii

    def __call__(
        self, obstacles: Sequence[Obstacle], lead_s: float = 0.0
    ) -> DistanceScene:
        r"""Distances of every capsule to every obstacle, without Jacobians.

        Call after ``model.update(q)``. Spheres and capsules take one
        compiled pass (``controller.kernels.obstacle_pairs``: a sphere is an
        axis of length 0), each box one more (``controller.kernels.box_pairs``),
        and coal measures only a link axis inside a box.

        Args:
            obstacles: The obstacles in the base frame (protocol schema).
            lead_s: Measure the obstacles as they are this long after their
                poses [s], each moved on at its own velocity, ``p + v lead``
                (orientation and size kept): the data's age, so that the
                distances are those of now, not of when the feed saw them.

        Returns:
            The scene: ``len(obstacles) * m`` pairs, obstacle-major.
        """
        model = self.model
        count = len(obstacles)
        if count == 0:
            return DistanceScene.empty(model, self.self_collision)
        seg = model.capsule_segments()
        m = seg.p0.shape[0]
        table = self._table(obstacles)
        lead = lead_s if lead_s > 0.0 and table.moving else 0.0
        q0 = np.empty((count, 3))
        x = np.empty((count, m))
        t = np.empty((count, m))
        d_o = np.empty((count, m))
        d = np.empty((count, m))
        # The obstacles moved on by the lead, every pair's closest points and
        # the clearances d = d_o - (r_capsule + rho), in one compiled call.
        native.obstacle_pairs(
            seg.p0, seg.d_l, seg.l2, seg.inv_l2, table.q0, table.d2,
            table.velocity, lead, table.radius_sum, q0, x, t, d_o, d,
        )  # fmt: skip
        boxes = table.boxes
        if lead > 0.0:
            boxes = [
                (j, centre + lead * table.velocity[j], rotation, half)
                for j, centre, rotation, half in boxes
            ]
        explicit: dict[int, tuple[Vector, Vector]] = {}
        inside: list[tuple[_Box, list[int]]] = []
        for box in boxes:
            j, centre, rotation, half = box
            # Exact closest points, compiled (kernels.box_pairs); an axis
            # inside the box is measured by coal's signed distance below.
            normal = np.empty((m, 3))
            witness = np.empty((m, 3))
            axis_inside = np.zeros(m, dtype=np.bool_)
            if native.box_pairs(
                seg.p0, seg.d_l, centre, rotation, half, d_o[j], x[j], np.empty(m),
                normal, witness, axis_inside,
            ):  # fmt: skip
                inside.append((box, np.flatnonzero(axis_inside).tolist()))
            for k in range(m):
                explicit[j * m + k] = (normal[k], witness[k])
            # box_pairs measured this row's d_o: its clearances again.
            np.subtract(d_o[j], table.radius_sum[j], out=d[j])
        for box, links in inside:
            self._box_pairs(
                obstacles[box[0]], box, seg, links, d=d, d_o=d_o, x=x, out=explicit
            )
        return DistanceScene(
            model,
            d=d,
            d_o=d_o,
            x=x,
            t=t,
            q0=q0,
            d2=table.d2,
            rho=table.rho,
            obstacle_ids=table.ids,
            obstacle_velocity=table.velocity,
            obstacle_speed=table.speed,
            explicit=explicit,
            own=self.self_collision,
        )

    def _table(self, obstacles: Sequence[Obstacle]) -> _ObstacleTable:
        """Every per-obstacle number, in arrays.

        One pass over the dataclasses in plain Python copies each obstacle's
        fields into a row, and one compiled pass
        (``controller.kernels.obstacle_table``) turns the rows into the
        reference segments (start and vector), velocities, speeds, radii
        about the segment and ids. A box's segment is its centre (its pairs
        are measured apart, with its rotation and half extents). A tuple of
        frozen obstacles that is the very object of the previous call (the
        loop re-using a scene until the feed sends the next) is not read
        again.
        """
        if obstacles is self._last_obstacles and self._last_table is not None:
            return self._last_table
        # One flat row per obstacle (kernel_codes.TABLE_COLUMNS), then one
        # compiled pass: numpy calls cost more than the arithmetic on a few.
        rows = [
            (_SHAPE_CODES[o.shape], *o.position, *o.orientation, *o.velocity, o.id)
            + o.size
            + _SIZE_PADDING[len(o.size)]
            for o in obstacles
        ]
        count = len(rows)
        m = self._radii.shape[0]
        q0 = np.empty((count, 3))
        d2 = np.empty((count, 3))
        velocity = np.empty((count, 3))
        speed = np.empty(count)
        rho = np.empty(count)
        radius_sum = np.empty((count, m))
        ids = np.empty(count, dtype=np.intp)
        moving = native.obstacle_table(
            np.array(rows, dtype=np.float64), self._radii,
            q0, d2, velocity, speed, rho, radius_sum, ids,
        )  # fmt: skip
        boxes = [
            (
                j,
                np.array(o.position, dtype=np.float64),
                _rotation(o.orientation),
                np.array(o.size, dtype=np.float64),
            )
            for j, o in enumerate(obstacles)
            if o.shape is Shape.BOX
        ]
        table = _ObstacleTable(
            q0=q0,
            d2=d2,
            velocity=velocity,
            speed=speed,
            rho=rho,
            radius_sum=radius_sum,
            ids=ids,
            boxes=boxes,
            moving=bool(moving),
        )
        if isinstance(obstacles, tuple):
            self._last_obstacles = obstacles
            self._last_table = table
        return table

    def _box(self, half: tuple[float, ...]) -> coal.Box:
        shape = self._boxes.get(half)
        if shape is None:
            if len(self._boxes) >= _BOX_CACHE_SIZE:
                self._boxes.clear()
            shape = coal.Box(2.0 * half[0], 2.0 * half[1], 2.0 * half[2])
            self._boxes[half] = shape
        return shape

    def _box_pairs(
        self,
        obstacle: Obstacle,
        box: _Box,
        seg: CapsuleSegments,
        links: list[int],
        *,
        d: Matrix,
        d_o: Matrix,
        x: Matrix,
        out: dict[int, tuple[Vector, Vector]],
    ) -> None:
        """Pairs ``(j, k)`` (``k`` in ``links``) of a box by ``coal.distance``.

        ``box`` is the table's ``(j, centre, rotation, half)`` of ``obstacle``.
        For a capsule whose axis meets the box: coal's signed distance gives
        the penetration depth and its normal.
        """
        model = self.model
        geometry = model.geometry_model.geometryObjects
        placements = model.geometry_data.oMg
        request, result = self._request, self._result
        shape = self._box(tuple(obstacle.size))
        j, centre, rotation, _ = box
        placement = pin.SE3(rotation, centre)
        m = seg.p0.shape[0]
        p0 = seg.p0.tolist()
        d_l = seg.d_l.tolist()
        for k in links:
            result.clear()
            distance = coal.distance(
                geometry[k].geometry, placements[k], shape, placement, request, result
            )
            # coal's normal points from object 1 (the robot) to object 2.
            nx, ny, nz = result.normal.tolist()
            wx, wy, wz = result.getNearestPoint1().tolist()
            radius = float(seg.radius[k])
            # The capsule witness moved one radius inwards is on the axis.
            ax, ay, az = wx - radius * nx, wy - radius * ny, wz - radius * nz
            lx, ly, lz = d_l[k]
            sx, sy, sz = p0[k]
            l2 = lx * lx + ly * ly + lz * lz
            along = (
                ((ax - sx) * lx + (ay - sy) * ly + (az - sz) * lz) / l2 if l2 else 0.0
            )
            d[j, k] = distance
            d_o[j, k] = distance + radius
            x[j, k] = min(max(along, 0.0), 1.0)
            out[j * m + k] = (
                np.array([-nx, -ny, -nz]),
                np.array(result.getNearestPoint2(), dtype=np.float64),
            )


def _sphere_pairs(seg: CapsuleSegments, p_o_h: Matrix) -> tuple[Matrix, Matrix]:
    r"""Eqs. 4-6 for every (sphere centre, link) pair at once.

    One matrix product gives ``d_l . d_p`` and ``|d_p|^2`` for all pairs
    (``d_p = P_o - p0``). Clamping ``x = (d_l . d_p) / |d_l|^2`` to [0, 1] *is*
    the paper's case split: ``x < 0`` iff ``cos(alpha) < 0`` (case c, eq. 6,
    ``x = 0``), ``x > 1`` iff ``d_l . d_d > 0`` i.e. ``cos(beta) < 0`` (case
    a, eq. 4, ``x = 1``), otherwise case b (eq. 5). Then
    ``d_o^2 = |d_p - x d_l|^2 = |d_p|^2 - x (2 d_l . d_p - x |d_l|^2)``
    evaluates to ``|d_p|^2`` in case c, ``|d_d|^2`` in case a and
    ``|d_p|^2 - (d_l . d_p)^2 / |d_l|^2 = |d_l x d_p|^2 / |d_l|^2`` in case b
    (Lagrange's identity): eqs. 4-6 without a branch.

    Args:
        seg: The link segments (``point_matrix``, ``inv_l2``, ``l2``), (m, ...).
        p_o_h: Rows ``[P_o, 1, |P_o|^2]`` of the sphere centres, shape (N, 5).

    Returns:
        ``x`` and ``d_o`` [m], each (N, m).
    """
    m = seg.l2.shape[0]
    products = p_o_h @ seg.point_matrix
    l_dot_p = products[:, :m]  # d_l . d_p
    d_p2 = products[:, m:]  # |d_p|^2
    x = np.minimum(np.maximum(l_dot_p * seg.inv_l2, 0.0), 1.0)
    d_o2 = d_p2 - x * (2.0 * l_dot_p - x * seg.l2)
    d_o: Matrix = np.sqrt(np.maximum(d_o2, 0.0))
    return x, d_o


def _capsule_pairs(
    seg: CapsuleSegments, q0: Matrix, d2: Matrix
) -> tuple[Matrix, Matrix, Matrix]:
    r"""Segment-segment closest points for every (obstacle axis, link) pair.

    Args:
        seg: The link segments, (m, ...).
        q0: Obstacle axis starts [m], shape (N, 3).
        d2: Obstacle axis vectors [m], shape (N, 3).

    Returns:
        ``x`` (on the link), ``t`` (on the obstacle axis) and ``d_o`` [m], each
        (N, m).
    """
    p0, d1 = seg.p0, seg.d_l
    b = d2 @ d1.T  # d1 . d2
    c = seg.p0_dot_dl[None, :] - q0 @ d1.T  # d1 . (p0 - q0)
    e = _dot(d2, d2)[:, None]
    f = d2 @ p0.T - _dot(d2, q0)[:, None]  # d2 . (p0 - q0)
    s, t = _closest_parameters(seg.l2[None, :], b, c, e, f, inv_a=seg.inv_l2[None, :])
    diff = (
        p0[None, :, :]
        + s[..., None] * d1[None, :, :]
        - q0[:, None, :]
        - t[..., None] * d2[:, None, :]
    )
    d_o: Matrix = np.sqrt(np.einsum("jkc,jkc->jk", diff, diff))
    return s, t, d_o


def compute_scene(
    model: RobotModel,
    obstacles: Sequence[Obstacle],
    self_collision: SelfPairSet | None = None,
) -> DistanceScene:
    """Distances of every capsule to every obstacle (a one-off :class:`SceneBuilder`).

    Args:
        model: The robot model, updated to the current ``q``.
        obstacles: The obstacles in the base frame.
        self_collision: The arm's self pair set, for :attr:`DistanceScene.self_pairs`.

    Returns:
        The scene: ``len(obstacles) * m`` pairs, obstacle-major.
    """
    return SceneBuilder(model, self_collision)(obstacles)


def compute_pairs(
    model: RobotModel, obstacles: Sequence[Obstacle]
) -> list[DistancePair]:
    """All pairs with their Jacobians (convenience; one ``J_p`` per pair).

    Args:
        model: The robot model, updated to the current ``q``.
        obstacles: The obstacles in the base frame.

    Returns:
        ``len(obstacles) * m`` pairs, obstacle-major.
    """
    return list(compute_scene(model, obstacles))
