r"""Self collision: which capsule pairs of one arm can meet, and their distances.

Reference: A. Namiki, O. Alcalá, "Real-time Inverse Kinematics Computation
and Self-Collision Avoidance for a Master-Slave Robot" (slides, University of
Chiba / University of Monterrey; after the 2015 IEEE/SICE SII paper), slides
"Distance Calculation Modeling", "Collision Tree", "Sweep Sphere Line" and
"Jacobian for avoidance". Called "the slides" below.

The slides model arms and body as capsules, keep a *collision tree* of the
capsule pairs that are checked, and measure each pair with the swept-sphere
line (code names in brackets):

* ``C_1(s) = P_1 + s d_1``, ``d_1 = Q_1 - P_1`` and ``C_2(t) = P_2 + t d_2``,
  ``d_2 = Q_2 - P_2``, ``0 <= s, t <= 1``: the two capsule axes [``p0``,
  ``p1`` of :class:`~controller.model.CapsuleSegments`]; the closest ``s, t``
  are Ericson's clamped solution
  (:func:`controller.geometry.segment_segment_closest`) [``s``, ``t``].
* ``d = ||C_1 - C_2|| - R_1 - R_2`` [``d``; ``d_o = ||C_1 - C_2||``].
* ``u_0 = (C_1 - C_2) / ||C_1 - C_2||`` [``normal``: from capsule ``b`` to
  capsule ``a``, like the obstacle-to-robot normal of
  :class:`~controller.geometry.DistancePair`].
* ``J_avoid = -u^T J_c`` at the closest points only, with ``-u`` the unit
  vector *towards* the collision, i.e. ``-u = u_0``: ``J_avoid = u_0^T (J_a -
  J_b)`` is the gradient of ``d`` (``d_dot = J_avoid q_dot``), where ``J_a``
  and ``J_b`` are the linear point Jacobians (the paper's ``J_0p``) of
  ``C_1`` on its link and ``C_2`` on its link [:meth:`SelfDistanceScene.gradient_rows`,
  :func:`distance_gradient_rows`]. Since ``u_0 . (omega x u_0) = 0`` the
  axis points give the same normal rate as the surface witnesses.

Pair selection: :func:`select_pairs`
-------------------------------------
All ``m (m - 1) / 2`` capsule pairs of a
:class:`~protocol.world.robots.RobotDescription` are judged, in this order (the
first rule that applies decides; see :class:`Verdict`):

1. **Same link** (``SAME_LINK``): both capsules hang on the same DH frame; no
   joint changes their relative pose (fixed by the structure).
2. **Adjacent links** (``ADJACENT``): no capsule-carrying link lies between
   the two links in the chain (the links that carry capsules, sorted, are
   neighbours). With a capsule on every link that is "joined by one joint";
   on the UR5e frame 5 carries no capsule, so ``wrist_2`` (frame 4) and
   ``wrist_3`` (frame 6) are adjacent: they share the wrist-2/3 axis crossing.
3. **Sampling check** over ``samples`` configurations (the start ``home_q``
   and uniform draws, seeded, within each joint's range, restricted to one
   turn ``[-pi, pi]`` for joints with a range of a full turn or more: the
   geometry is ``2 pi``-periodic), distances computed in one vectorised pass:

   * ``ALWAYS_IN_CONTACT``: ``d <= contact_tol`` at every sample; the capsules
     overlap by construction (a shared housing), so their distance carries no
     information and no usable gradient.
   * ``INVARIANT``: ``max d - min d < invariance_tol`` over the samples; the
     distance does not change with any joint (e.g. a tube in a plane parallel
     to an axis it turns about), its gradient is zero everywhere: such a pair
     would make every constrained solve infeasible (a pair whose distance
     gradient is ~zero gives a constraint row of zeros with a positive bound).
   * ``NEVER_CLOSE`` (only if ``never_within`` is set): ``min d >
     never_within`` at every sample; the pair cannot meet within the joint
     ranges. Sampling can miss the closest configuration, so the margin must
     be generous: the default 0.10 m is about two capsule radii, and on the
     UR5e the excluded pairs stay above 0.16 m over the 2000 default samples.

4. Kept pairs (``KEPT``) are ordered ``(a, b)`` with ``a`` the capsule on the
   more distal link; the list is cached per description and settings.

Start-up check: :meth:`SelfCollision.for_model`
------------------------------------------------
At the start configuration (the first ``q`` the controller sees, or
``home_q``) every kept pair is measured once more and dropped, with its
report, if

* ``START_PENETRATING``: ``d <= 0`` (the capsule model says the arm is in
  self collision already; the slides' conclusion 2: "the initial position is
  also considered as collision position"); or
* ``START_NO_GRADIENT``: ``||C_1 - C_2|| < 1e-9`` m (axes cross: no
  direction), or ``||J_avoid|| < gradient_tol`` (no joint changes the
  distance here) while ``d <= start_within`` (0.05 m): close and unable to
  move apart. A zero gradient farther away is a stationary point (on the
  UR5e at the scenarios' ``q0``, ``wrist_3``/``forearm`` sits at its largest
  distance, 0.071 m); it is reported in the note and kept.

Reports also note parallel, overlapping axes (non-unique closest points) at
the start; those pairs are kept, their gradient is a valid one-sided one.

Per cycle: :meth:`SelfCollision.scene`
---------------------------------------
A :class:`SelfDistanceScene` at the model's current ``q``: arrays of every
kept pair (``d``, ``d_o``, ``s``, ``t``, axis points, normals), and, by
index, a :class:`~controller.geometry.DistancePair` in the shape strategies
already consume, so that a strategy treats a self pair exactly like an
obstacle pair:

* ``capsule``/``capsule_index``/``link``/``x``/``p_robot``: capsule ``a``
  and ``C_1``; ``p_obstacle``: the surface witness on capsule ``b``
  (``C_2 + R_2 u_0``); ``normal = u_0``;
* ``J_p = J_a(C_1) - J_b(C_2)``, the *relative* point Jacobian, so
  ``d_dot = normal . (J_p q_dot - obstacle_velocity)`` holds with
  ``obstacle_velocity = 0``;
* ``obstacle_id = self_obstacle_id(b) = -2 - b``: negative, so never a feed
  id (``>= 0``) nor :data:`controller.simulate.NO_OBSTACLE` (``-1``);
  :func:`self_partner` decodes it; ``obstacle_index = -1``.

Opting in (any strategy): build once per model, e.g.
``sc = SelfCollision.for_model(kin.model, q_start=kin.q)`` on the first step
(cache it by model identity), then each step
``pairs = [*scene, *sc.scene()]``; or, vectorised, read ``sc.scene().d`` and
ask :meth:`SelfDistanceScene.gradient_rows` for the pairs in range.

Cost: :meth:`SelfCollision.scene` shares the capsule segments with the
obstacle scene; :func:`select_pairs` runs once per description (cached).
Figures: docs/performance.md, "Costs of the parts".
Pure numpy; no coal, no I/O.
"""

from __future__ import annotations

import enum
import itertools
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Final, NamedTuple, overload

import numpy as np
import numpy.typing as npt

from controller.arrays import IndexArray, Matrix, Vector
from controller.geometry import (
    DistancePair,
    StaleSceneError,
    segment_parameters,
    segment_segment_closest,
)
from controller.model import RobotModel
from protocol.world.robots import RobotDescription

__all__ = [
    "SELF_OBSTACLE_ID_BASE",
    "PairConstants",
    "PairReport",
    "SelectionSettings",
    "SelfCollision",
    "SelfDistanceScene",
    "Verdict",
    "distance_gradient_rows",
    "select_pairs",
    "self_obstacle_id",
    "self_partner",
]

SELF_OBSTACLE_ID_BASE: Final = -2
"""``obstacle_id`` of a self pair is ``SELF_OBSTACLE_ID_BASE - b``."""
_TINY_DISTANCE: Final = 1e-9
"""Below this axis-to-axis distance [m] the direction ``u_0`` is undefined."""
_PARALLEL_SINE: Final = 1e-6
"""``|d_1 x d_2| / (|d_1| |d_2|)`` below which two axes count as parallel."""
_NOT_ALONG_X: Final = 0.9


class Verdict(enum.StrEnum):
    """Why a capsule pair is kept or left out (module docstring, rules 1-4)."""

    KEPT = "kept"
    SAME_LINK = "same link: fixed by the structure"
    ADJACENT = "adjacent links"
    ALWAYS_IN_CONTACT = "in contact at every sampled configuration"
    INVARIANT = "distance does not change with any joint (no gradient)"
    NEVER_CLOSE = "never within never_within at any sampled configuration"
    START_PENETRATING = "penetrating at the start configuration"
    START_NO_GRADIENT = "no usable gradient at the start configuration"


class PairReport(NamedTuple):
    """The verdict on one capsule pair.

    Attributes:
        a: Capsule index of the first capsule (the more distal one for
            pairs on different links).
        b: Capsule index of the second capsule.
        name_a: Name of capsule ``a``.
        name_b: Name of capsule ``b``.
        verdict: Kept, or why not.
        d_min: Smallest sampled surface distance [m] (``nan`` if the pair was
            decided before sampling); at the start check, the start distance.
        d_max: Largest sampled surface distance [m] (``nan`` likewise).
        note: Extra information (e.g. parallel axes at the start), or "".
    """

    a: int
    b: int
    name_a: str
    name_b: str
    verdict: Verdict
    d_min: float = math.nan
    d_max: float = math.nan
    note: str = ""

    @property
    def kept(self) -> bool:
        """Whether the pair is checked every cycle."""
        return self.verdict is Verdict.KEPT

    def describe(self) -> str:
        """One line for a log: ``"forearm/base: kept (d 0.012..0.700 m)"``."""
        span = (
            f" (d {self.d_min:.3f}..{self.d_max:.3f} m)"
            if math.isfinite(self.d_min) and math.isfinite(self.d_max)
            else ""
        )
        note = f"; {self.note}" if self.note else ""
        return f"{self.name_a}/{self.name_b}: {self.verdict.value}{span}{note}"


@dataclass(frozen=True, slots=True)
class SelectionSettings:
    """Parameters of the sampling check and the start-up check.

    Attributes:
        samples: Configurations sampled (including ``home_q``), >= 1.
        seed: Seed of the sampler (the selection is deterministic).
        contact_tol: ``d`` at or below which a sample counts as contact [m].
        invariance_tol: Sampled distance range below which a pair is
            ``INVARIANT`` [m].
        never_within: ``NEVER_CLOSE`` threshold [m]; ``None`` keeps every
            pair that passed the other rules.
        gradient_tol: ``||J_avoid||`` below which the start check drops a
            pair [m/rad] (if it is also within ``start_within``).
        start_within: Start distance up to which a zero gradient drops the
            pair [m]; farther, a zero gradient is a stationary point of a
            pair that is not close (e.g. at its largest distance), reported
            and kept.
    """

    samples: int = 2000
    seed: int = 0
    contact_tol: float = 1e-4
    invariance_tol: float = 1e-3
    never_within: float | None = 0.10
    gradient_tol: float = 1e-6
    start_within: float = 0.05

    def __post_init__(self) -> None:
        """Validate.

        Raises:
            ValueError: On a non-positive sample count or a bad tolerance.
        """
        if isinstance(self.samples, bool) or int(self.samples) < 1:
            msg = f"samples must be an int >= 1, got {self.samples!r}"
            raise ValueError(msg)
        for name in ("contact_tol", "invariance_tol", "gradient_tol", "start_within"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                msg = f"{name} must be finite and >= 0, got {value!r}"
                raise ValueError(msg)
        if self.never_within is not None and not math.isfinite(self.never_within):
            msg = f"never_within must be finite or None, got {self.never_within!r}"
            raise ValueError(msg)


def self_obstacle_id(capsule_b: int) -> int:
    """The ``obstacle_id`` a self pair carries for its second capsule ``b``."""
    return SELF_OBSTACLE_ID_BASE - int(capsule_b)


def self_partner(pair: DistancePair) -> int | None:
    """Capsule index ``b`` of a self pair, or ``None`` for an obstacle pair."""
    if pair.obstacle_id <= SELF_OBSTACLE_ID_BASE:
        return SELF_OBSTACLE_ID_BASE - pair.obstacle_id
    return None


# ------------------------------------------------------------ gradients
def distance_gradient_rows(
    model: RobotModel,
    link_a: IndexArray,
    p_a: Matrix,
    normal: Matrix,
    *,
    link_b: IndexArray | None = None,
    p_b: Matrix | None = None,
) -> Matrix:
    r"""``J_avoid = u_0^T (J_a(p_a) - J_b(p_b))`` for many pairs at once, (P, n).

    Row ``i`` is the gradient of pair ``i``'s distance: ``d_dot = row . q_dot``
    (without obstacle motion). With pinocchio's world Jacobian ``[J_v;
    J_w]`` (``v_O`` at the base origin), a point ``P`` on link ``k`` moves as
    ``J_v[:, j] + J_w[:, j] x P`` for joints ``j < k``, so ``u . J_P[:, j] =
    u . J_v[:, j] + u . (J_w[:, j] x P)``, linear in ``u`` and in the nine
    products ``u_a P_b``: one product of the (P, 12) rows ``[u, vec(u P^T)]``
    with :meth:`RobotModel.point_rate_basis` for all pairs (both sides of a
    self pair in the same product), no 3 x n point Jacobian per pair (the
    same numbers as :meth:`RobotModel.point_jacobian`, to rounding).

    Args:
        model: The model, updated to the current ``q``.
        link_a: DH frame of each pair's point ``p_a``, shape (P,).
        p_a: Points on the moving side (``C_1``, ``P_r``), base frame [m], (P, 3).
        normal: Unit normals ``u_0`` (pointing from ``b`` to ``a``), (P, 3).
        link_b: DH frame of each ``p_b`` (``None``: no second body, i.e. an
            obstacle), shape (P,).
        p_b: Points on the other capsule (``C_2``) [m], (P, 3).

    Returns:
        The rows [m/rad], shape (P, n).
    """
    basis = model.point_rate_basis()
    if link_b is None or p_b is None:
        rows: Matrix = _features(normal, p_a) @ basis
        rows *= model.link_masks[link_a]
        return rows
    count = p_a.shape[0]
    both: Matrix = (
        _features(np.concatenate((normal, normal)), np.concatenate((p_a, p_b))) @ basis
    )
    both *= model.link_masks[np.concatenate((link_a, link_b))]
    out: Matrix = both[:count] - both[count:]
    return out


def _features(u: Matrix, p: Matrix) -> Matrix:
    """``[u, vec(u p^T)]`` per row, (P, 12) (:meth:`RobotModel.point_rate_basis`)."""
    out: Matrix = np.concatenate(
        (u, (u[:, :, None] * p[:, None, :]).reshape(-1, 9)), axis=1
    )
    return out


def _perpendicular(axis: Vector) -> Vector:
    """A unit vector perpendicular to ``axis`` (``e_z`` for a zero axis)."""
    norm = float(np.linalg.norm(axis))
    if norm == 0.0:
        return np.array([0.0, 0.0, 1.0])
    helper = (
        np.array([1.0, 0.0, 0.0])
        if abs(float(axis[0])) < _NOT_ALONG_X * norm
        else np.array([0.0, 1.0, 0.0])
    )
    v = np.cross(axis, helper)
    out: Vector = v / np.linalg.norm(v)
    return out


class _Closest(NamedTuple):
    s: Matrix
    t: Matrix
    c1: Matrix
    c2: Matrix
    d_o: Matrix


def _closest(p0: Matrix, p1: Matrix, a: IndexArray, b: IndexArray) -> _Closest:
    """Swept-sphere-line closest points of pairs ``(a, b)``; leading dims kept."""
    pa0, pa1 = p0[..., a, :], p1[..., a, :]
    pb0, pb1 = p0[..., b, :], p1[..., b, :]
    s, t = segment_segment_closest(pa0, pa1, pb0, pb1)
    c1 = pa0 + s[..., None] * (pa1 - pa0)
    c2 = pb0 + t[..., None] * (pb1 - pb0)
    diff = c1 - c2
    d_o: Matrix = np.sqrt(np.einsum("...c,...c->...", diff, diff))
    return _Closest(s, t, c1, c2, d_o)


# ------------------------------------------------------------ selection
def _adjacent_links(links: Sequence[int]) -> set[tuple[int, int]]:
    """Pairs of capsule-carrying links with no capsule-carrying link between."""
    used = sorted(set(links))
    return {(used[i], used[i + 1]) for i in range(len(used) - 1)}


def _ordered(desc: RobotDescription, i: int, j: int) -> tuple[int, int]:
    """``(a, b)``: ``a`` on the more distal link (the later index on a tie)."""
    li, lj = desc.capsules[i].link, desc.capsules[j].link
    return (j, i) if (lj, j) > (li, i) else (i, j)


def _sample_configurations(
    desc: RobotDescription, settings: SelectionSettings
) -> Matrix:
    """``home_q`` and ``samples - 1`` uniform draws, shape (S, n)."""
    lo = np.array(desc.q_min, dtype=np.float64)
    hi = np.array(desc.q_max, dtype=np.float64)
    full = hi - lo >= 2.0 * math.pi
    lo = np.where(full, -math.pi, lo)
    hi = np.where(full, math.pi, hi)
    rng = np.random.default_rng(settings.seed)
    draws = rng.uniform(lo, hi, size=(int(settings.samples) - 1, desc.dof))
    home = np.array(desc.home_q, dtype=np.float64)[None, :]
    out: Matrix = np.concatenate([home, draws], axis=0)
    return out


def _sampled_ends(model: RobotModel, configurations: Matrix) -> tuple[Matrix, Matrix]:
    """Capsule endpoints at every configuration, (S, m, 3) each."""
    count = configurations.shape[0]
    m = len(model.capsule_names)
    p0 = np.empty((count, m, 3))
    p1 = np.empty((count, m, 3))
    for i in range(count):
        model.update(configurations[i])
        seg = model.capsule_segments()
        p0[i] = seg.p0
        p1[i] = seg.p1
    return p0, p1


@lru_cache(maxsize=16)
def select_pairs(
    desc: RobotDescription, settings: SelectionSettings | None = None
) -> tuple[PairReport, ...]:
    """Judge every capsule pair of a robot (module docstring, rules 1-4).

    Deterministic and cached per ``(desc, settings)``. Builds its own model,
    so no live model is touched.

    Args:
        desc: The robot description.
        settings: Sampling parameters; ``None`` for the defaults.

    Returns:
        One report per pair, in ``itertools.combinations`` order of the
        description's capsules.
    """
    settings = settings if settings is not None else SelectionSettings()
    capsules = desc.capsules
    adjacent = _adjacent_links([c.link for c in capsules])
    reports: list[PairReport | None] = []
    to_sample: list[tuple[int, int, int]] = []
    for i, j in itertools.combinations(range(len(capsules)), 2):
        a, b = _ordered(desc, i, j)
        la, lb = capsules[a].link, capsules[b].link
        names = (capsules[a].name, capsules[b].name)
        if la == lb:
            reports.append(PairReport(a, b, *names, Verdict.SAME_LINK))
        elif (min(la, lb), max(la, lb)) in adjacent:
            reports.append(PairReport(a, b, *names, Verdict.ADJACENT))
        else:
            to_sample.append((len(reports), a, b))
            reports.append(None)
    if to_sample:
        model = RobotModel.from_description(desc)
        p0, p1 = _sampled_ends(model, _sample_configurations(desc, settings))
        a_idx = np.array([a for _, a, _ in to_sample], dtype=np.intp)
        b_idx = np.array([b for _, _, b in to_sample], dtype=np.intp)
        radius = model.capsule_radii
        d = _closest(p0, p1, a_idx, b_idx).d_o - (radius[a_idx] + radius[b_idx])
        d_min, d_max = d.min(axis=0), d.max(axis=0)
        for column, (slot, a, b) in enumerate(to_sample):
            lo, hi = float(d_min[column]), float(d_max[column])
            if hi <= settings.contact_tol:
                verdict = Verdict.ALWAYS_IN_CONTACT
            elif hi - lo < settings.invariance_tol:
                verdict = Verdict.INVARIANT
            elif settings.never_within is not None and lo > settings.never_within:
                verdict = Verdict.NEVER_CLOSE
            else:
                verdict = Verdict.KEPT
            reports[slot] = PairReport(
                a, b, capsules[a].name, capsules[b].name, verdict, lo, hi
            )
    return tuple(r for r in reports if r is not None)


# ------------------------------------------------------------ the scene
_DOT_LEFT: Final = np.array([2, 2, 3])
_DOT_RIGHT: Final = np.array([3, 4, 4])
"""Blocks of ``[P_1; P_2; d_1; d_2; r]`` whose dot products Ericson needs."""


class PairConstants(NamedTuple):
    """What does not change with ``q`` for a list of capsule pairs ``(a, b)``.

    Attributes:
        a, b: Capsule indices, shape (P,).
        link_a, link_b: Their DH frames, shape (P,).
        select: (5P, 2m) with ``select @ [p0; p1]`` the stacked ``P_1``,
            ``P_2``, ``d_1 = Q_1 - P_1``, ``d_2 = Q_2 - P_2`` and ``r = P_1 -
            P_2`` of every pair.
        l2_a, l2_b: ``|d_1|^2``, ``|d_2|^2`` [m^2]; inv_l2_a, inv_l2_b their
            inverses (0 for a point) [1/m^2], shape (P,).
        radius_sum: ``R_1 + R_2`` [m]; radius_b: ``R_2`` [m], shape (P,).
        partner_ids: :func:`self_obstacle_id` of ``b``, shape (P,).
        packed_index: ``(a, b, link_a, link_b, partner_ids)`` per pair, (P, 5);
        packed_values: ``(l2_a, l2_b, inv_l2_a, inv_l2_b, radius_sum)`` per
            pair, (P, 5): the same numbers as two arrays, for the compiled
            layer cycle (``kernels.layer_cycle``), where each array crossing
            into compiled code costs about as much as a small product.
    """

    a: IndexArray
    b: IndexArray
    link_a: IndexArray
    link_b: IndexArray
    select: Matrix
    l2_a: Vector
    l2_b: Vector
    inv_l2_a: Vector
    inv_l2_b: Vector
    radius_sum: Vector
    radius_b: Vector
    partner_ids: IndexArray
    packed_index: IndexArray
    packed_values: Matrix

    @classmethod
    def build(cls, model: RobotModel, a: IndexArray, b: IndexArray) -> PairConstants:
        """The constants of the pairs ``(a[i], b[i])`` of ``model``'s capsules."""
        m = len(model.capsule_names)
        count = a.shape[0]
        rows = np.arange(count)
        select = np.zeros((5, count, 2 * m))
        select[0, rows, a] = 1.0
        select[1, rows, b] = 1.0
        select[2, rows, m + a] = 1.0
        select[2, rows, a] -= 1.0
        select[3, rows, m + b] = 1.0
        select[3, rows, b] -= 1.0
        select[4] = select[0] - select[1]
        l2, inv_l2 = model.capsule_l2, model.capsule_inv_l2
        radius = model.capsule_radii
        link_a, link_b = model.capsule_links[a], model.capsule_links[b]
        radius_sum = radius[a] + radius[b]
        partner_ids = np.array(
            [self_obstacle_id(int(i)) for i in b.tolist()], dtype=np.intp
        )
        return cls(
            a=a,
            b=b,
            link_a=link_a,
            link_b=link_b,
            select=select.reshape(5 * count, 2 * m),
            l2_a=l2[a],
            l2_b=l2[b],
            inv_l2_a=inv_l2[a],
            inv_l2_b=inv_l2[b],
            radius_sum=radius_sum,
            radius_b=radius[b],
            partner_ids=partner_ids,
            packed_index=np.stack([a, b, link_a, link_b, partner_ids], axis=1).astype(
                np.intp
            ),
            packed_values=np.stack(
                [l2[a], l2[b], inv_l2[a], inv_l2[b], radius_sum], axis=1
            ),
        )


class SelfDistanceScene(Sequence[DistancePair]):
    r"""Every kept self pair at one ``q``, as arrays; pairs on demand.

    Pair ``i`` is capsule ``a[i]`` against capsule ``b[i]``. Like
    :class:`~controller.geometry.DistanceScene`, indexing builds a
    :class:`~controller.geometry.DistancePair` (with ``J_p = J_a - J_b``),
    valid until the model's next update. The arrays must not be modified.

    Attributes:
        a: First capsule of each pair, shape (P,).
        b: Second capsule of each pair, shape (P,).
        link_a: DH frame of capsule ``a``, shape (P,).
        link_b: DH frame of capsule ``b``, shape (P,).
        d: Surface distances ``||C_1 - C_2|| - R_1 - R_2`` [m], shape (P,).
        d_o: Axis distances ``||C_1 - C_2||`` [m], shape (P,).
        s: ``C_1`` parameters on capsule ``a``, shape (P,).
        t: ``C_2`` parameters on capsule ``b``, shape (P,).
        p_a: ``C_1``, base frame [m], shape (P, 3).
        p_b: ``C_2``, base frame [m], shape (P, 3).
        normal: ``u_0`` from ``C_2`` to ``C_1`` (unit), shape (P, 3).
        model: The model the scene was computed with.
        generation: ``model.generation`` at computation.
    """

    def __init__(self, model: RobotModel, pairs: PairConstants) -> None:
        """Measure the pairs at the model's current ``q``.

        Use :meth:`SelfCollision.scene`.
        """
        self.model = model
        self.generation = model.generation
        self.a, self.b = pairs.a, pairs.b
        self.link_a, self.link_b = pairs.link_a, pairs.link_b
        count = pairs.a.shape[0]
        # [P_1; P_2; d_1; d_2; r] of every pair in one product (r = P_1 - P_2).
        v = (pairs.select @ model.capsule_segments().ends).reshape(5, count, 3)
        pa0, pb0, d1, d2 = v[:4]
        # b = d1.d2, c = d1.r, f = d2.r in one pass; |d1|^2, |d2|^2 and their
        # inverses are the rigid capsules' constants (Ericson's parameters).
        b, c, f = (v[_DOT_LEFT] * v[_DOT_RIGHT]).sum(axis=2)
        s, t = segment_parameters(
            pairs.l2_a, b, c, pairs.l2_b, f, inv_a=pairs.inv_l2_a, inv_e=pairs.inv_l2_b
        )
        s_col, t_col = s[:, None], t[:, None]
        c1 = pa0 + s_col * d1
        c2 = pb0 + t_col * d2
        diff = c1 - c2
        d_o: Vector = np.sqrt((diff * diff).sum(axis=1))
        if float(d_o.min(initial=math.inf)) < _TINY_DISTANCE:
            degenerate = d_o < _TINY_DISTANCE
            normal = diff / np.where(degenerate, 1.0, d_o)[:, None]
            for i in np.flatnonzero(degenerate).tolist():
                normal[i] = _perpendicular(d1[i])
        else:
            normal = diff / d_o[:, None]
        self.s: Vector = s
        self.t: Vector = t
        self.p_a: Matrix = c1
        self.p_b: Matrix = c2
        self.d_o = d_o
        self.d: Vector = d_o - pairs.radius_sum
        self.normal: Matrix = normal
        self._radius_b = pairs.radius_b
        self.partner_ids: IndexArray = pairs.partner_ids
        """:func:`self_obstacle_id` of each pair's capsule ``b``, shape (P,)."""

    def __len__(self) -> int:
        return int(self.d.shape[0])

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
        """Smallest self distance [m]; ``inf`` without pairs."""
        return float(self.d.min()) if self.d.size else math.inf

    def _check_fresh(self) -> None:
        if self.model.generation != self.generation:
            raise StaleSceneError(self.generation, self.model.generation)

    def gradient_rows(self, indices: npt.ArrayLike | None = None) -> Matrix:
        """``J_avoid = u_0^T (J_a - J_b)`` of the given pairs, shape (k, n).

        Args:
            indices: Pair indices (``None``: all pairs).

        Returns:
            One distance-gradient row per pair [m/rad].

        Raises:
            StaleSceneError: If the model moved on since the scene was built.
        """
        self._check_fresh()
        index = (
            np.arange(len(self), dtype=np.intp)
            if indices is None
            else np.asarray(indices, dtype=np.intp)
        )
        return distance_gradient_rows(
            self.model,
            self.link_a[index],
            self.p_a[index],
            self.normal[index],
            link_b=self.link_b[index],
            p_b=self.p_b[index],
        )

    def pair(self, index: int) -> DistancePair:
        """Pair ``index`` as a :class:`DistancePair` with ``J_p = J_a - J_b``.

        Args:
            index: Pair index (negative counts from the end).

        Returns:
            The pair (see the module docstring for the field mapping).

        Raises:
            IndexError: If ``index`` is out of range.
            StaleSceneError: If the model moved on since the scene was built.
        """
        count = len(self)
        i = index + count if index < 0 else index
        if not 0 <= i < count:
            msg = f"self pair index {index} out of range for {count} pairs"
            raise IndexError(msg)
        self._check_fresh()
        model = self.model
        a, b = int(self.a[i]), int(self.b[i])
        p_a, p_b, normal = self.p_a[i].copy(), self.p_b[i].copy(), self.normal[i].copy()
        j_rel = model.point_jacobian(int(self.link_a[i]), p_a) - model.point_jacobian(
            int(self.link_b[i]), p_b
        )
        return DistancePair(
            capsule=model.capsule_names[a],
            capsule_index=a,
            link=int(self.link_a[i]),
            obstacle_id=self_obstacle_id(b),
            obstacle_index=-1,
            d=float(self.d[i]),
            d_o=float(self.d_o[i]),
            x=float(self.s[i]),
            p_robot=p_a,
            p_obstacle=p_b + float(self._radius_b[i]) * normal,
            normal=normal,
            J_p=j_rel,
            obstacle_velocity=np.zeros(3),
            obstacle_speed=0.0,
        )


class SelfCollision:
    """The kept self pairs of one model, measured on demand each cycle.

    Build with :meth:`for_model`. Holds no state but the pair list.

    Attributes:
        model: The live model the scenes are computed from.
        reports: The verdict on every capsule pair (selection and start check).
    """

    def __init__(self, model: RobotModel, reports: Sequence[PairReport]) -> None:
        """Wrap a verdict list; use :meth:`for_model` instead."""
        self.model = model
        self.reports: tuple[PairReport, ...] = tuple(reports)
        kept = [r for r in self.reports if r.kept]
        self.a: IndexArray = np.array([r.a for r in kept], dtype=np.intp)
        self.b: IndexArray = np.array([r.b for r in kept], dtype=np.intp)
        self._pairs = PairConstants.build(model, self.a, self.b)

    @classmethod
    def for_model(
        cls,
        model: RobotModel,
        *,
        q_start: npt.ArrayLike | None = None,
        settings: SelectionSettings | None = None,
    ) -> SelfCollision:
        """Select the pairs of ``model``'s robot and run the start-up check.

        The check runs on a private model at ``q_start``; ``model`` itself is
        not updated (a scene already computed from it stays valid).

        Args:
            model: The live model.
            q_start: Start configuration [rad], shape (n,); ``None``: the
                description's ``home_q``.
            settings: Selection and check parameters; ``None``: defaults.

        Returns:
            The self-collision set; :attr:`reports` says what was dropped.
        """
        settings = settings if settings is not None else SelectionSettings()
        desc = model.description
        selected = select_pairs(desc, settings)
        q0 = np.array(desc.home_q if q_start is None else q_start, dtype=np.float64)
        probe = RobotModel.from_description(desc)
        probe.update(q0)
        kept = [r for r in selected if r.kept]
        if not kept:
            return cls(model, selected)
        scene = SelfCollision(probe, selected).scene()
        rows = scene.gradient_rows()
        seg = probe.capsule_segments()
        checked: dict[tuple[int, int], PairReport] = {}
        for i, report in enumerate(kept):
            d = float(scene.d[i])
            gradient = float(np.linalg.norm(rows[i]))
            note = _parallel_note(seg.d_l[report.a], seg.d_l[report.b], scene, i)
            if d <= 0.0:
                verdict = Verdict.START_PENETRATING
            elif float(scene.d_o[i]) < _TINY_DISTANCE or (
                gradient < settings.gradient_tol and d <= settings.start_within
            ):
                verdict = Verdict.START_NO_GRADIENT
            else:
                verdict = Verdict.KEPT
                if gradient < settings.gradient_tol:
                    stationary = "zero gradient at the start (stationary, far)"
                    note = f"{note}; {stationary}" if note else stationary
            if verdict is not Verdict.KEPT:
                start = f"d {d:.4f} m, |J_avoid| {gradient:.2e} at the start"
                note = f"{note}; {start}" if note else start
            checked[(report.a, report.b)] = report._replace(verdict=verdict, note=note)
        reports = [checked.get((r.a, r.b), r) for r in selected]
        return cls(model, reports)

    @property
    def constants(self) -> PairConstants:
        """The kept pairs' ``q``-independent arrays (for the compiled rows)."""
        return self._pairs

    @property
    def pair_names(self) -> tuple[tuple[str, str], ...]:
        """``(name_a, name_b)`` of every kept pair, in scene order."""
        return tuple((r.name_a, r.name_b) for r in self.reports if r.kept)

    @property
    def dropped(self) -> tuple[PairReport, ...]:
        """The pairs left out, with the reason."""
        return tuple(r for r in self.reports if not r.kept)

    def scene(self) -> SelfDistanceScene:
        """Every kept pair at the model's current ``q`` (call after ``update``)."""
        return SelfDistanceScene(self.model, self._pairs)


def _parallel_note(d1: Vector, d2: Vector, scene: SelfDistanceScene, i: int) -> str:
    """A note on parallel overlapping axes (closest points not unique), or ""."""
    n1, n2 = float(np.linalg.norm(d1)), float(np.linalg.norm(d2))
    if n1 == 0.0 or n2 == 0.0:
        return ""
    sine = float(np.linalg.norm(np.cross(d1, d2))) / (n1 * n2)
    interior = 0.0 < float(scene.s[i]) < 1.0 or 0.0 < float(scene.t[i]) < 1.0
    if sine < _PARALLEL_SINE and interior:
        return "parallel overlapping axes: closest points not unique"
    return ""
