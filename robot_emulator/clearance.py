r"""Ground-truth clearance: the true distance between the arm and the obstacles.

The emulator plays the physical world as well as the robot controller, so it
knows where the arm really is (its own kinematics, not the controller's model)
and, from a scenario or the feed, where the obstacles are. Every control cycle
:meth:`ClearanceMonitor.update` computes the minimum surface-to-surface
distance between the arm's capsules and every obstacle, and accumulates what a
test or a run summary judges a controller by: the minimum clearance over the
run, the ticks in contact, the contact episodes and when the first began.

Pure: numpy only, no sockets, clocks or threads; times are handed in.

Geometry (all in the robot base frame, metres)
----------------------------------------------
An arm capsule is a segment ``p0 -> p1`` swept by a sphere of radius ``r``;
an obstacle is a sphere (a point swept by its radius), a capsule (a segment of
length ``2 * half_length`` along its local z, swept by its radius) or a box
(half extents along its local axes). The *clearance* of a pair is the signed
distance between the two cores minus the radii:

* sphere: ``|c - closest(seg, c)| - r - r_obstacle``, with the closest point
  ``p0 + t (p1 - p0)``, ``t = clip(((c - p0) . d) / (d . d), 0, 1)``;
* capsule: ``|seg_1 - seg_2| - r - r_obstacle``, the segment-segment closest
  distance by Ericson's clamped parametric solution (*Real-Time Collision
  Detection*, 2005, sect. 5.1.9), vectorised over all pairs;
* box: ``min_t sdf_box(p0 + t d) - r``, with the exact box signed distance
  ``sdf(x) = |max(|x| - h, 0)| + min(max_i(|x_i| - h_i), 0)`` in box
  coordinates. Outside the box the squared distance along the segment,
  ``g(t)``, is convex and C1 with a piecewise linear derivative whose pieces
  end where the segment crosses a face plane ``x_i = +-h_i``; bracketing the
  sign change of ``g'`` between the sorted crossings and interpolating gives
  the minimiser exactly. A segment that meets the box gets the depth of its
  deepest point, ``min_t max_i(|x_i| - h_i)``, which is piecewise linear and
  so minimal at an end, an axis crossing, a face crossing or a kink
  ``|x_i| - h_i = |x_j| - h_j`` (all evaluated). No iteration, no tolerance.

A value <= 0 is a *contact*; a negative value is a penetration. When separated
every formula is the exact Euclidean distance between the shapes. When they
overlap it is the sphere-swept signed distance (the cores' separation, or for a
box the depth of the deepest core point, minus the radii), which is negative
exactly when the shapes overlap but may be smaller in magnitude than the
minimum translation that separates them (e.g. two crossing capsule axes give
``-(r + r_obstacle)``).

Cost: a fixed number of numpy calls per shape class, whatever the number of
obstacles (numpy's per-call overhead, not arithmetic, is what it costs), plus
a Python loop converting a new obstacle sequence (skipped when the caller
hands in the same sequence object as last cycle; box orientations and sizes
are cached, as obstacles translate but never turn). The caller's
:meth:`Kinematics.capsule_segments_in_base` is skipped, like everything else,
when there are no obstacles. Figures and the bench test that measures them:
docs/performance.md, "Costs of the parts".
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final, NamedTuple

import numpy as np
import numpy.typing as npt

from protocol.wire.obstacles import Obstacle, Shape
from protocol.world.robots import RobotDescription

__all__ = [
    "NO_OBSTACLES",
    "NO_OBSTACLES_REGISTER_M",
    "Clearance",
    "ClearanceMonitor",
    "ClearanceStats",
    "SegmentArrays",
    "capsule_clearances",
    "segment_box_signed_distances",
    "segment_point_distances",
    "segment_segment_distances",
]

log = logging.getLogger(__name__)

Array = npt.NDArray[np.float64]
"""A float64 array; shapes are given where it is used."""

SegmentArrays = tuple[Array, Array, Array]
"""Capsules as arrays: ``p0`` (n, 3), ``p1`` (n, 3) [m], radii (n,) [m]."""

_TINY: Final = 1e-300
"""Guard for divisions by squared lengths that may be exactly zero [m^2]."""
_BOX_CACHE_SIZE: Final = 256
"""Distinct box sets (orientations and sizes) whose arrays are kept."""
_TOUCH: Final = 1e-12
"""A segment this close to a box [m] may meet it: its depth is computed."""

# Kinks of max_i(|x_i| - h_i) inside a box: axis pairs (i, j), sign pairs.
_PAIRS: Final = np.array(
    [
        (i, j, si, sj)
        for i, j in ((0, 1), (0, 2), (1, 2))
        for si in (-1.0, 1.0)
        for sj in (-1.0, 1.0)
    ]
)
_PAIR_I: Final = _PAIRS[:, 0].astype(np.intp)
_PAIR_J: Final = _PAIRS[:, 1].astype(np.intp)
_PAIR_SI: Final = _PAIRS[:, 2][:, None]
_PAIR_SJ: Final = _PAIRS[:, 3][:, None]


# ----------------------------------------------------------------- kernels
# The kernels take the arm's per-cycle quantities precomputed once
# (``d1 = p1 - p0``, ``a = d1.d1`` (n, 1), ``p0d1 = p0.d1`` (n, 1)) and the
# obstacles' per-scene ones, and use matrix products for the pairwise dot
# products: numpy's per-call overhead, not arithmetic, is the
# cost, so every line below is one or two calls over all pairs at once.


class _Arm(NamedTuple):
    """The arm's per-cycle terms, computed once for every obstacle.

    ``p0`` and ``d1 = p1 - p0`` (n, 3) [m], ``a = max(d1.d1, tiny)`` (n, 1)
    [m^2], ``p0d1 = p0.d1`` (n, 1) [m^2].
    """

    p0: Array
    d1: Array
    a: Array
    p0d1: Array


def _arm_terms(p0: Array, p1: Array) -> _Arm:
    """The :class:`_Arm` terms of segments ``p0 -> p1`` (n, 3) [m]."""
    d1 = p1 - p0
    a = np.maximum(np.einsum("ki,ki->k", d1, d1), _TINY)[:, None]
    p0d1 = np.einsum("ki,ki->k", p0, d1)[:, None]
    return _Arm(p0, d1, a, p0d1)


class _Segments(NamedTuple):
    """Obstacle segments' terms, computed once per scene.

    ``q0`` and ``d2 = q1 - q0`` (m, 3) [m], ``e = max(d2.d2, tiny)`` (1, m)
    [m^2], ``q0d2 = q0.d2`` (1, m) [m^2].
    """

    q0: Array
    d2: Array
    e: Array
    q0d2: Array


def _segment_terms(q0: Array, d2: Array) -> _Segments:
    """The :class:`_Segments` terms of segments ``q0 -> q0 + d2`` (m, 3) [m]."""
    e = np.maximum(np.einsum("mi,mi->m", d2, d2), _TINY)[None, :]
    q0d2 = np.einsum("mi,mi->m", q0, d2)[None, :]
    return _Segments(q0, d2, e, q0d2)


def _segment_point(arm: _Arm, c: Array) -> Array:
    """``|c_j - (p0_k + t d1_k)|``, ``t = clip((c_j - p0_k).d1_k / a_k)``; (n, m)."""
    p0, d1, a, p0d1 = arm
    t = _clip01((d1 @ c.T - p0d1) / a)
    diff = c[None, :, :] - p0[:, None, :] - t[:, :, None] * d1[:, None, :]
    out: Array = np.sqrt(np.einsum("kmi,kmi->km", diff, diff))
    return out


def _segment_segment(arm: _Arm, seg: _Segments) -> Array:
    """Closest distance of every segment pair, Ericson's clamped solution; (n, m).

    With ``r = p0 - q0``, ``b = d1.d2``, ``c = d1.r``, ``f = d2.r``:
    ``s = clip((b f - c e) / (a e - b^2))``, ``t = clip((b s + f) / e)``,
    ``s = clip((b t - c) / a)``. The last step is Ericson's recomputation of
    ``s`` when ``t`` was clamped and leaves ``s`` unchanged otherwise, so it is
    applied to all pairs without a branch. For (near-)parallel pairs the
    first ``s`` is any value in [0, 1] and the two projections that follow
    still reach the minimum; a point (``e = 0``, a sphere) gives ``t = 0`` and
    the point's projection on the first segment.
    """
    p0, d1, a, p0d1 = arm
    q0, d2, e, q0d2 = seg
    b = d1 @ d2.T
    c = p0d1 - d1 @ q0.T
    f = p0 @ d2.T - q0d2
    s = _clip01((b * f - c * e) / np.maximum(a * e - b * b, _TINY))
    t = _clip01((b * s + f) / e)
    s = _clip01((b * t - c) / a)
    diff = (
        (p0[:, None, :] - q0[None, :, :])
        + s[:, :, None] * d1[:, None, :]
        - t[:, :, None] * d2[None, :, :]
    )
    out: Array = np.sqrt(np.einsum("kmi,kmi->km", diff, diff))
    return out


def _segment_box(arm: _Arm, rt_stack: Array, rt_centres: Array, h: Array) -> Array:
    """Signed distance from every segment to every box (segment core); (n, m).

    In box coordinates the segment is ``x(t) = u0 + t du`` and its squared
    distance to the box ``g(t) = sum_i e_i(t)^2``, ``e = x - clip(x, -h, h)``,
    is convex and C1 with ``g'(t) / 2 = sum_i du_i e_i(t)`` piecewise linear
    between the face crossings ``t = (+-h_i - u0_i) / du_i``. Sorting those
    (with 0 and 1) and counting where ``g'`` is negative brackets the
    minimiser ``t*`` in one linear piece, where the zero of ``g'`` is exact
    linear interpolation. Pairs at distance 0 (the segment meets the box) get
    the depth of the segment's deepest point from :func:`_box_depth`.

    Args:
        arm: The segments (base frame).
        rt_stack: The boxes' ``R_base_box^T`` stacked (3 m, 3).
        rt_centres: ``R_base_box^T c`` per box (m, 3) [m].
        h: Half extents laid out per pair (3, n * m) [m], box ``j`` of pair
            ``k * m + j``.
    """
    p0, d1 = arm.p0, arm.d1
    n, m = len(p0), len(rt_centres)
    pairs = n * m
    u0 = ((p0 @ rt_stack.T).reshape(n, m, 3) - rt_centres).reshape(pairs, 3).T
    du = (d1 @ rt_stack.T).reshape(pairs, 3).T  # (3, N)
    inv = 1.0 / np.where(du == 0.0, np.inf, du)  # 0: never crosses that face
    t = np.empty((8, pairs))
    t[0] = 0.0
    t[1] = 1.0
    np.multiply(h - u0, inv, out=t[2:5])
    np.multiply(-h - u0, inv, out=t[5:8])
    np.clip(t, 0.0, 1.0, out=t)
    t.sort(axis=0)
    x = u0[:, None, :] + du[:, None, :] * t  # (3, 8, N)
    hb = h[:, None, :]
    slope = ((x - np.minimum(np.maximum(x, -hb), hb)) * du[:, None, :]).sum(0)
    below = (slope < 0.0).sum(0)  # g' < 0 on t[:below]
    # Bracket [t[k-1], t[k]]. With below = 0 (g' >= 0 from t = 0) or 8
    # (g' < 0 up to t = 1) the interpolation lands at or beyond the bracket's
    # outer end (0 or 1; a flat g' divides by _TINY), so one clip covers both.
    k = np.minimum(np.maximum(below, 1), 7)
    ia = (k - 1) * pairs + np.arange(pairs)
    ib = ia + pairs
    flat_t = t.ravel()
    flat_g = slope.ravel()
    ta, tb, ga, gb = flat_t[ia], flat_t[ib], flat_g[ia], flat_g[ib]
    star = _clip01(ta - ga * (tb - ta) / np.maximum(gb - ga, _TINY))
    xs = u0 + star * du
    ex = xs - np.minimum(np.maximum(xs, -h), h)
    dist: Array = np.sqrt((ex * ex).sum(0))
    touching = dist <= _TOUCH
    if touching.any():
        depth = _box_depth(u0[:, touching], du[:, touching], h[:, touching])
        dist[touching] = np.where(depth <= 0.0, depth, dist[touching])
    return dist.reshape(n, m)


def _box_depth(u0: Array, du: Array, h: Array) -> Array:
    """``min_t max_i(|x_i(t)| - h_i)`` over [0, 1], (3, M) inputs; (M,) [m].

    Inside the box the signed distance is that maximum, piecewise linear in
    ``t``, so its minimum is at an end, an axis crossing ``x_i = 0``, a face
    crossing, or a kink ``s_i x_i - h_i = s_j x_j - h_j``. Candidates outside
    the box give values > 0 and lose whenever the segment meets the box.
    """
    safe = np.where(du == 0.0, 1.0, du)
    ok = du != 0.0
    cands = [np.zeros((1, u0.shape[1])), np.ones((1, u0.shape[1]))]
    cands += [np.where(ok, (v - u0) / safe, 0.0) for v in (h, -h, 0.0 * h)]
    num = h[_PAIR_I] - h[_PAIR_J] - _PAIR_SI * u0[_PAIR_I] + _PAIR_SJ * u0[_PAIR_J]
    den = _PAIR_SI * du[_PAIR_I] - _PAIR_SJ * du[_PAIR_J]
    den_ok = den != 0.0
    cands.append(np.where(den_ok, num / np.where(den_ok, den, 1.0), 0.0))
    t = np.clip(np.concatenate(cands), 0.0, 1.0)  # (K, M)
    x = u0[:, None, :] + du[:, None, :] * t
    out: Array = (np.abs(x) - h[:, None, :]).max(axis=0).min(axis=0)
    return out


def _clip01(x: Array) -> Array:
    out: Array = np.minimum(np.maximum(x, 0.0), 1.0)
    return out


# ------------------------------------------------------------ public geometry
def segment_point_distances(p0: Array, p1: Array, points: Array) -> Array:
    """Distances from each segment to each point (cores only, no radii).

    Args:
        p0: Segment start points (n, 3) [m].
        p1: Segment end points (n, 3) [m]; ``p1 == p0`` is a point.
        points: Points (m, 3) [m], same frame.

    Returns:
        ``D`` (n, m): ``D[k, j]`` is the distance from segment ``k`` to point
        ``j`` [m].
    """
    return _segment_point(_arm_terms(p0, p1), np.asarray(points, dtype=np.float64))


def segment_segment_distances(p0: Array, p1: Array, q0: Array, q1: Array) -> Array:
    """Closest distances between every pair of segments (cores only).

    Args:
        p0: First segments' start points (n, 3) [m].
        p1: First segments' end points (n, 3) [m].
        q0: Second segments' start points (m, 3) [m].
        q1: Second segments' end points (m, 3) [m]; ``q1 == q0`` is a point.

    Returns:
        ``D`` (n, m) [m].
    """
    return _segment_segment(_arm_terms(p0, p1), _segment_terms(q0, q1 - q0))


def segment_box_signed_distances(
    p0: Array,
    p1: Array,
    centres: Array,
    rotations: Array,
    half_extents: Array,
) -> Array:
    """Signed distance from every segment to every box (segment core, no radius).

    Args:
        p0: Segment start points (n, 3) [m], base frame.
        p1: Segment end points (n, 3) [m], base frame.
        centres: Box centres (m, 3) [m], base frame.
        rotations: Box orientations ``R_base_box`` (m, 3, 3); column ``i`` is
            the box's axis ``i`` in the base frame.
        half_extents: Half extents ``h`` (m, 3) [m] along the box axes.

    Returns:
        ``D`` (n, m) [m]: > 0 the distance, <= 0 minus the depth of the
        segment's deepest point inside the box.
    """
    rt = np.transpose(rotations, (0, 2, 1))
    h = _pair_layout(half_extents, len(p0))
    rt_centres = np.einsum("jil,jl->ji", rt, centres)
    return _segment_box(_arm_terms(p0, p1), rt.reshape(-1, 3), rt_centres, h)


def _pair_layout(half_extents: Array, n: int) -> Array:
    """Half extents (m, 3) laid out as (3, n * m) for :func:`_segment_box`."""
    m = len(half_extents)
    return np.ascontiguousarray(
        np.broadcast_to(half_extents.T[:, None, :], (3, n, m)).reshape(3, n * m)
    )


def _rotation_transposed(quaternion: Sequence[float]) -> list[list[float]]:
    """Rows of ``R_base_obstacle^T`` (the obstacle's axes in the base frame).

    Args:
        quaternion: Unit quaternion ``(x, y, z, w)`` of the obstacle frame.

    Returns:
        Three rows ``[x_axis, y_axis, z_axis]``, each (3,) in the base frame.
    """
    x, y, z, w = quaternion
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w)],
        [2 * (x * y - z * w), 1 - 2 * (x * x + z * z), 2 * (y * z + x * w)],
        [2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)],
    ]


class _ObstacleArrays:
    """One obstacle sequence as kernel inputs (base frame, metres).

    Spheres and capsules form one group of segments (a sphere is a segment of
    length 0), boxes another; ``order`` maps the concatenated columns
    ``[segments..., boxes...]`` back to the input order.
    """

    __slots__ = (
        "box_h",
        "box_rt",
        "box_rtc",
        "ids",
        "order",
        "points",
        "r",
        "segments",
    )

    def __init__(
        self,
        obstacles: Sequence[Obstacle],
        n_capsules: int,
        box_cache: dict[Any, tuple[Array, Array]],
    ) -> None:
        seg_cols: list[int] = []
        # One row per sphere or capsule: q0 (3), d2 = q1 - q0 (3), radius.
        seg_rows: list[tuple[float, ...]] = []
        box_cols: list[int] = []
        box_c: list[tuple[float, float, float]] = []
        box_shape: list[tuple[tuple[float, ...], tuple[float, ...]]] = []
        points_only = True
        for col, o in enumerate(obstacles):
            shape = o.shape
            if shape is Shape.SPHERE:
                seg_cols.append(col)
                seg_rows.append((*o.position, 0.0, 0.0, 0.0, o.size[0]))
            elif shape is Shape.CAPSULE:
                x, y, z, w = o.orientation
                radius, half = o.size
                # The capsule's axis is its local z, column 2 of R.
                ax = half * 2 * (x * z + y * w)
                ay = half * 2 * (y * z - x * w)
                az = half * (1 - 2 * (x * x + y * y))
                px, py, pz = o.position
                seg_cols.append(col)
                seg_rows.append(
                    (px - ax, py - ay, pz - az, 2 * ax, 2 * ay, 2 * az, radius)
                )
                points_only = False
            else:
                box_cols.append(col)
                box_c.append(o.position)
                box_shape.append((o.orientation, o.size))
        self.ids = tuple(o.id for o in obstacles)
        self.points: Array | None = None
        """Sphere centres (m, 3) [m] when every segment obstacle is a sphere."""
        self.segments: _Segments | None = None
        self.r = np.zeros((1, 0))
        """Radii of the segment obstacles (1, m) [m]."""
        self.box_rt: Array | None = None
        self.box_rtc = self.box_h = self.r
        if seg_cols:
            table = np.array(seg_rows, dtype=np.float64)
            q0 = np.ascontiguousarray(table[:, :3])
            self.r = table[None, :, 6]
            if points_only:
                self.points = q0
            else:
                self.segments = _segment_terms(q0, table[:, 3:6])
        if box_cols:
            # Boxes translate but keep orientation and size (scenarios never
            # turn them), so those arrays are reused while they stay equal.
            key = tuple(box_shape)
            cached = box_cache.get(key)
            if cached is None:
                if len(box_cache) >= _BOX_CACHE_SIZE:
                    box_cache.clear()
                rows = [r for q, _ in box_shape for r in _rotation_transposed(q)]
                sizes = np.array([h for _, h in box_shape], dtype=np.float64)
                cached = (
                    np.array(rows, dtype=np.float64),  # (3 mb, 3)
                    _pair_layout(sizes, n_capsules),
                )
                box_cache[key] = cached
            self.box_rt, self.box_h = cached
            centres = np.array(box_c, dtype=np.float64)
            self.box_rtc = np.einsum(
                "jil,jl->ji", self.box_rt.reshape(-1, 3, 3), centres
            )
        columns = seg_cols + box_cols
        self.order: npt.NDArray[np.intp] | None = None
        if seg_cols and box_cols and columns != sorted(columns):
            self.order = np.argsort(np.array(columns, dtype=np.intp))

    def clearances(self, p0: Array, p1: Array, radii: Array) -> Array:
        """Clearance (n, m) of the capsules ``p0``/``p1``/``radii`` [m]."""
        arm = _arm_terms(p0, p1)
        r_arm = radii[:, None]
        parts = []
        if self.points is not None:
            parts.append(_segment_point(arm, self.points) - r_arm - self.r)
        elif self.segments is not None:
            parts.append(_segment_segment(arm, self.segments) - r_arm - self.r)
        if self.box_rt is not None:
            core = _segment_box(arm, self.box_rt, self.box_rtc, self.box_h)
            parts.append(core - r_arm)
        table = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)
        if self.order is not None:
            table = table[:, self.order]
        return table


def capsule_clearances(segments: SegmentArrays, obstacles: Sequence[Obstacle]) -> Array:
    """Clearance of every capsule against every obstacle.

    Args:
        segments: The capsules ``(p0 (n, 3), p1 (n, 3), radii (n,))`` [m],
            in the obstacles' frame (the robot base frame).
        obstacles: The obstacles, any shapes, in that frame; at least one.

    Returns:
        ``C`` (n, len(obstacles)) [m]: surface-to-surface signed distance,
        negative when overlapping (see the module docstring).
    """
    p0, p1, radii = segments
    return _ObstacleArrays(obstacles, len(p0), {}).clearances(p0, p1, radii)


# ------------------------------------------------------------------ monitor
@dataclass(frozen=True, slots=True)
class Clearance:
    """The clearance of one control cycle.

    Attributes:
        min_distance_m: Least surface-to-surface distance between any capsule
            and any obstacle [m]; negative is a penetration; ``inf`` with no
            obstacles.
        capsule: Index (description order) of the capsule of that pair, or
            None with no obstacles.
        capsule_name: Its name, or None.
        obstacle_id: ``Obstacle.id`` of that pair, or None.
        obstacle_ids: Every obstacle's id, in the order given.
        obstacle_min_m: Per obstacle (same order), its least distance to any
            capsule [m].
        contact: ``min_distance_m <= 0``.
        contact_started: This cycle begins a contact episode.
    """

    min_distance_m: float
    capsule: int | None
    capsule_name: str | None
    obstacle_id: int | None
    obstacle_ids: tuple[int, ...]
    obstacle_min_m: tuple[float, ...]
    contact: bool
    contact_started: bool = False


NO_OBSTACLES: Final = Clearance(math.inf, None, None, None, (), (), False)
"""The clearance of a cycle without obstacles."""
NO_OBSTACLES_REGISTER_M: Final = 1e9
"""``CLEARANCE_REGISTER`` without obstacles: +inf as the protocol encodes it [m]."""


@dataclass(slots=True)
class ClearanceStats:
    """What the monitor accumulated over a run.

    Attributes:
        ticks: Cycles evaluated.
        ticks_with_obstacles: Cycles with at least one obstacle.
        min_distance_m: Least clearance over the run [m]; ``inf`` if there was
            never an obstacle.
        min_time_s: When it occurred, on the caller's clock [s].
        min_capsule: Capsule name of that pair.
        min_obstacle_id: Obstacle id of that pair.
        contact_ticks: Cycles with clearance <= 0.
        contacts: Contact episodes (maximal runs of contact cycles).
        first_contact_s: Start of the first episode, caller's clock [s].
        episode_min_m: Least clearance of the current (or last) episode [m].
    """

    ticks: int = 0
    ticks_with_obstacles: int = 0
    min_distance_m: float = math.inf
    min_time_s: float | None = None
    min_capsule: str | None = None
    min_obstacle_id: int | None = None
    contact_ticks: int = 0
    contacts: int = 0
    first_contact_s: float | None = None
    episode_min_m: float = math.inf


class ClearanceMonitor:
    """Computes the clearance every cycle and accumulates run statistics.

    Theory of operation: :meth:`update` is called once per control cycle with
    the arm's capsules at that cycle's ``actual_q`` and the obstacles true at
    that cycle. It never raises on geometry (the obstacles were validated when
    they were built). A contact episode starts on the first cycle with
    clearance <= 0 after one above 0 (or none at all), logs one WARNING line,
    and ends, with an INFO line, on the first cycle above 0 again.

    Args:
        description: The arm: capsule names and count.
    """

    def __init__(self, description: RobotDescription) -> None:
        self.names = tuple(c.name for c in description.capsules)
        self.stats = ClearanceStats()
        self.in_contact = False
        self._episode_start_s = 0.0
        self._n_capsules = len(description.capsules)
        self._cached_obstacles: Sequence[Obstacle] | None = None
        self._cached_arrays: _ObstacleArrays | None = None
        self._box_cache: dict[Any, tuple[Array, Array]] = {}

    def update(
        self,
        capsule_segments: Sequence[tuple[Array, Array, float]],
        obstacles: Sequence[Obstacle],
        t_s: float = 0.0,
    ) -> Clearance:
        """The clearance this cycle; accumulates the run statistics.

        Args:
            capsule_segments: The arm's capsules in the base frame, in
                description order: a sequence of ``(p0 (3,), p1 (3,), radius)``
                [m] as :meth:`Kinematics.capsule_segments_in_base` returns.
                Not read when there are no obstacles.
            obstacles: The obstacles this cycle, base frame. The same sequence
                object as last cycle reuses its conversion to arrays.
            t_s: This cycle's time on the caller's clock [s] (for the
                statistics and the log lines).

        Returns:
            The clearance of this cycle.
        """
        stats = self.stats
        stats.ticks += 1
        if not obstacles:
            if self.in_contact:
                self._end_episode(t_s)
            return NO_OBSTACLES
        if obstacles is self._cached_obstacles and self._cached_arrays is not None:
            arrays = self._cached_arrays
        else:
            arrays = _ObstacleArrays(obstacles, self._n_capsules, self._box_cache)
            self._cached_obstacles = obstacles
            self._cached_arrays = arrays
        table = arrays.clearances(*_as_arrays(capsule_segments))
        flat = int(table.argmin())
        k, j = divmod(flat, table.shape[1])
        distance = float(table[k, j])
        per_obstacle = table.min(axis=0)
        contact = distance <= 0.0
        stats.ticks_with_obstacles += 1
        name = self.names[k] if k < len(self.names) else f"#{k}"
        oid = arrays.ids[j]
        if distance < stats.min_distance_m:
            stats.min_distance_m = distance
            stats.min_time_s = t_s
            stats.min_capsule = name
            stats.min_obstacle_id = oid
        started = False
        if contact:
            stats.contact_ticks += 1
            if not self.in_contact:
                started = True
                self.in_contact = True
                self._episode_start_s = t_s
                stats.contacts += 1
                stats.episode_min_m = distance
                if stats.first_contact_s is None:
                    stats.first_contact_s = t_s
                log.warning(
                    "contact: capsule %s with obstacle %d, penetration %.1f mm "
                    "(t = %.3f s, episode %d)",
                    name,
                    oid,
                    abs(distance) * 1e3,
                    t_s,
                    stats.contacts,
                )
            stats.episode_min_m = min(stats.episode_min_m, distance)
        elif self.in_contact:
            self._end_episode(t_s)
        return Clearance(
            distance,
            k,
            name,
            oid,
            arrays.ids,
            tuple(per_obstacle.tolist()),
            contact,
            started,
        )

    def _end_episode(self, t_s: float) -> None:
        self.in_contact = False
        log.info(
            "contact ended after %.3f s, deepest penetration %.1f mm",
            t_s - self._episode_start_s,
            -self.stats.episode_min_m * 1e3,
        )


def _as_arrays(segments: Sequence[tuple[Array, Array, float]]) -> SegmentArrays:
    """``(p0 (n, 3), p1 (n, 3), radii (n,))`` from ``(p0, p1, radius)`` tuples."""
    return (
        np.array([s[0] for s in segments], dtype=np.float64),
        np.array([s[1] for s in segments], dtype=np.float64),
        np.array([s[2] for s in segments], dtype=np.float64),
    )
