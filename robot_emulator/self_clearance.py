"""Ground truth for self collision: the arm's own capsules against each other.

Theory of operation
-------------------
The emulator is "the robot", so it decides on its own which of its capsule
pairs can meet (the controller makes its own choice, independently, in
``controller/self_collision.py``; a test can hold the two against each other):

* **Bodies.** A capsule belongs to the body of its ``link``. Only bodies that
  carry capsules count, in kinematic order; two capsules on the same body, or
  on neighbouring bodies of that list, are joined by a joint and touch by
  construction (the UR5e's wrist 2 and wrist 3 are neighbours: the frame
  between them has no capsule). Those pairs are excluded.
* **Fixed by the structure.** A pair whose distance is the same in every
  configuration (no joint between them moves one relative to the other, e.g.
  the base and the upper arm's shoulder end, 3 mm apart on the UR5e) can never
  close: excluded, found by sampling ``SAMPLES`` random configurations within
  the joint ranges (distance spread below ``FIXED_SPREAD_M``).
* **Always overlapping.** A pair that overlaps in every sampled configuration
  is the capsule model's own overlap around a short link (the iiwa's link 5
  and flange capsules, by about 50 mm around link 6), not a collision the arm
  could avoid: excluded too.

Every tick :meth:`SelfClearanceMonitor.update` measures the remaining pairs,
surface to surface (negative: overlap), with the same segment-segment routine
as the obstacle clearance, and keeps run statistics and contact episodes like
:class:`~robot_emulator.clearance.ClearanceMonitor`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np

from protocol.world.robots import RobotDescription
from robot_emulator.clearance import Array, segment_segment_distances
from robot_emulator.kinematics import Segment, capsule_segments_in_base

__all__ = [
    "SelfClearanceMonitor",
    "SelfClearanceStats",
    "pairwise_segment_distances",
    "self_collision_pairs",
]

log = logging.getLogger(__name__)

SAMPLES: Final = 64
"""Random configurations for the fixed-by-structure test."""
FIXED_SPREAD_M: Final = 1e-6
"""A pair whose distance varies less than this over the samples is fixed [m]."""
_SEED: Final = 20261214
_TINY: Final = 1e-18


def self_collision_pairs(description: RobotDescription) -> tuple[tuple[int, int], ...]:
    """Capsule index pairs ``(i, j)``, ``i < j``, that can actually meet.

    Args:
        description: The robot.

    Returns:
        The pairs, in index order (see the module docstring for the rule).
    """
    capsules = description.capsules
    bodies = sorted({c.link for c in capsules})
    rank = {link: r for r, link in enumerate(bodies)}
    candidates = [
        (i, j)
        for i in range(len(capsules))
        for j in range(i + 1, len(capsules))
        if abs(rank[capsules[i].link] - rank[capsules[j].link]) > 1
    ]
    if not candidates:
        return ()
    rng = np.random.default_rng(_SEED)
    lo = np.array(description.q_min, dtype=np.float64)
    hi = np.array(description.q_max, dtype=np.float64)
    samples = rng.uniform(lo, hi, size=(SAMPLES, description.dof))
    a = np.array([i for i, _ in candidates])
    b = np.array([j for _, j in candidates])
    distances = np.empty((SAMPLES, len(candidates)))
    for k, q in enumerate(samples):
        p0, p1, radii = _arrays(capsule_segments_in_base(description, q))
        axis = segment_segment_distances(p0, p1, p0, p1)[a, b]
        distances[k] = axis - radii[a] - radii[b]
    spread = distances.max(axis=0) - distances.min(axis=0)
    always_touching = distances.max(axis=0) <= 0.0
    return tuple(
        p
        for p, s, touching in zip(candidates, spread, always_touching, strict=True)
        if s > FIXED_SPREAD_M and not touching
    )


def pairwise_segment_distances(p0: Array, p1: Array, q0: Array, q1: Array) -> Array:
    """Closest distance of segment ``k`` of one set to segment ``k`` of the other.

    Ericson's clamped solution (as :func:`~robot_emulator.clearance.
    segment_segment_distances`, which computes every pair), row by row: shape
    (k,) from (k, 3) inputs [m]. Segments of zero length are points.
    """
    d1 = p1 - p0
    d2 = q1 - q0
    r = p0 - q0
    a = np.einsum("ki,ki->k", d1, d1)
    e = np.einsum("ki,ki->k", d2, d2)
    b = np.einsum("ki,ki->k", d1, d2)
    c = np.einsum("ki,ki->k", d1, r)
    f = np.einsum("ki,ki->k", d2, r)
    a_safe = np.maximum(a, _TINY)
    e_safe = np.maximum(e, _TINY)
    s = np.clip((b * f - c * e) / np.maximum(a * e - b * b, _TINY), 0.0, 1.0)
    t = np.clip((b * s + f) / e_safe, 0.0, 1.0)
    s = np.clip((b * t - c) / a_safe, 0.0, 1.0)
    diff = r + s[:, None] * d1 - t[:, None] * d2
    out: Array = np.sqrt(np.einsum("ki,ki->k", diff, diff))
    return out


def _arrays(segments: Sequence[Segment]) -> tuple[Array, Array, Array]:
    return (
        np.array([s[0] for s in segments], dtype=np.float64),
        np.array([s[1] for s in segments], dtype=np.float64),
        np.array([s[2] for s in segments], dtype=np.float64),
    )


@dataclass(slots=True)
class SelfClearanceStats:
    """Run statistics of the self clearance.

    Attributes:
        ticks: Cycles evaluated.
        min_distance_m: Least surface distance of any pair over the run [m]
            (``inf`` without pairs).
        min_pair: Capsule names of that pair.
        min_time_s: When it occurred, on the caller's clock [s].
        contact_ticks: Cycles with a pair at distance <= 0.
        contacts: Contact episodes.
        first_contact_s: Start of the first episode [s].
    """

    ticks: int = 0
    min_distance_m: float = math.inf
    min_pair: tuple[str, str] | None = None
    min_time_s: float | None = None
    contact_ticks: int = 0
    contacts: int = 0
    first_contact_s: float | None = None


class SelfClearanceMonitor:
    """The arm's least self distance every cycle, with run statistics.

    Args:
        description: The robot (its capsules and joint ranges).
    """

    def __init__(self, description: RobotDescription) -> None:
        self.pairs = self_collision_pairs(description)
        self.names = tuple(c.name for c in description.capsules)
        self._a = np.array([i for i, _ in self.pairs], dtype=np.intp)
        self._b = np.array([j for _, j in self.pairs], dtype=np.intp)
        self.stats = SelfClearanceStats()
        self.in_contact = False

    def update(self, segments: Sequence[Segment], t_s: float = 0.0) -> float:
        """The least self distance this cycle [m] (``inf`` without pairs).

        Args:
            segments: The capsules in the base frame, description order.
            t_s: This cycle's time on the caller's clock [s].
        """
        stats = self.stats
        stats.ticks += 1
        if not self.pairs:
            return math.inf
        p0, p1, radii = _arrays(segments)
        a, b = self._a, self._b
        d = pairwise_segment_distances(p0[a], p1[a], p0[b], p1[b]) - radii[a] - radii[b]
        k = int(d.argmin())
        distance = float(d[k])
        pair = (self.names[self.pairs[k][0]], self.names[self.pairs[k][1]])
        if distance < stats.min_distance_m:
            stats.min_distance_m = distance
            stats.min_pair = pair
            stats.min_time_s = t_s
        if distance <= 0.0:
            stats.contact_ticks += 1
            if not self.in_contact:
                self.in_contact = True
                stats.contacts += 1
                if stats.first_contact_s is None:
                    stats.first_contact_s = t_s
                log.warning(
                    "self contact: %s with %s, overlap %.1f mm (t = %.3f s)",
                    *pair,
                    -distance * 1e3,
                    t_s,
                )
        elif self.in_contact:
            self.in_contact = False
            log.info("self contact ended (t = %.3f s)", t_s)
        return distance
