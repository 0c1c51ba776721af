"""Shared helpers for the controller tests: independent references and scenarios.

Import as ``from tests.unit.controller.controller_cases import ...``. Nothing here
uses controller code to compute an expected value: the references are written
from the textbook formulas, and ground-truth clearances come from the
emulator's own kinematics (``robot_emulator.kinematics``), so that a bug in
the controller cannot hide behind shared code.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from functools import lru_cache
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from controller.geometry import DistanceScene
from controller.model import RobotModel
from controller.strategies.base import TaskReference
from protocol.process.config import Layer, build
from protocol.wire.obstacles import Obstacle, Shape
from protocol.world.robots import UR5E, RobotDescription
from robot_emulator.kinematics import capsule_segments_in_base
from tests.support.references import task_reference

Array = npt.NDArray[np.float64]
P = TypeVar("P")

DT = 0.002
HOME = np.array(UR5E.home_q)


@lru_cache(maxsize=1)
def _home_pose() -> tuple[Array, Array]:
    model = RobotModel.from_description(UR5E)
    model.update(HOME)
    return model.tcp_position(), model.tcp_rotation()


def home_pose() -> tuple[Array, Array]:
    """TCP position (3,) and rotation (3, 3) at the home configuration (copies)."""
    p, r = _home_pose()
    return p.copy(), r.copy()


def home_pose_of(description: RobotDescription) -> tuple[Array, Array]:
    """TCP position (3,) and rotation (3, 3) at a robot's ``home_q``."""
    model = RobotModel.from_description(description)
    model.update(np.array(description.home_q))
    return model.tcp_position(), model.tcp_rotation()


# ------------------------------------------------------------ references
def closest_on_segment(a: Array, b: Array, p: Array) -> tuple[float, Array]:
    """Textbook projection of ``p`` onto segment ``a``-``b``: (parameter, point)."""
    ab = b - a
    length2 = float(ab @ ab)
    if length2 == 0.0:
        return 0.0, a.copy()
    t = min(max(float((p - a) @ ab) / length2, 0.0), 1.0)
    return t, a + t * ab


def segment_segment_reference(
    p0: Array, p1: Array, q0: Array, q1: Array
) -> tuple[float, float, float]:
    """Closest distance of two segments by exhaustion: interior critical point
    of the 2x2 normal equations if inside the unit square, the four edge cases
    (each an endpoint projected on the other segment) and a ternary search
    along the first segment; the best of them.

    Returns:
        (s, t, distance).
    """
    d1 = p1 - p0
    d2 = q1 - q0
    candidates: list[tuple[float, float]] = []
    a = np.array([[d1 @ d1, -(d1 @ d2)], [-(d1 @ d2), d2 @ d2]])
    rhs = np.array([-(d1 @ (p0 - q0)), d2 @ (p0 - q0)])
    if abs(a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]) > 1e-14:
        s, t = np.linalg.solve(a, rhs)
        if 0.0 <= s <= 1.0 and 0.0 <= t <= 1.0:
            candidates.append((float(s), float(t)))
    for s_fixed in (0.0, 1.0):
        t, _ = closest_on_segment(q0, q1, p0 + s_fixed * d1)
        candidates.append((s_fixed, t))
    for t_fixed in (0.0, 1.0):
        s, _ = closest_on_segment(p0, p1, q0 + t_fixed * d2)
        candidates.append((s, t_fixed))

    # Near-parallel segments that cross leave the 2x2 solve too ill-conditioned
    # (or skipped) and the edge cases off by angle x offset (hypothesis found
    # 1.3e-8 at 2e-7 rad): a ternary search of the convex distance from the
    # point at s on the first segment to the second finds the minimum anyway.
    def gap(s: float) -> float:
        point = p0 + s * d1
        return float(np.linalg.norm(point - closest_on_segment(q0, q1, point)[1]))

    lo, hi = 0.0, 1.0
    for _ in range(100):
        m1, m2 = lo + (hi - lo) / 3.0, hi - (hi - lo) / 3.0
        lo, hi = (lo, m2) if gap(m1) <= gap(m2) else (m1, hi)
    s_min = 0.5 * (lo + hi)
    candidates.append((s_min, closest_on_segment(q0, q1, p0 + s_min * d1)[0]))
    best = min(
        candidates,
        key=lambda st: float(np.linalg.norm(p0 + st[0] * d1 - q0 - st[1] * d2)),
    )
    distance = float(np.linalg.norm(p0 + best[0] * d1 - q0 - best[1] * d2))
    return best[0], best[1], distance


def quaternion_matrix(quaternion: Sequence[float]) -> Array:
    """Rotation matrix of a unit quaternion ``(x, y, z, w)`` (textbook)."""
    x, y, z, w = quaternion
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def segment_box_distance(
    a: Array, b: Array, centre: Array, rotation: Array, half: Array
) -> float:
    """Distance of a segment to a solid box by dense sampling and refinement.

    The squared distance to a convex set is convex along the segment, so a
    golden-section search on the sampled bracket converges to the minimum.
    Returns 0 when the segment enters the box (no penetration depth).
    """

    def dist(t: float) -> float:
        local = rotation.T @ (a + t * (b - a) - centre)
        outside = np.maximum(np.abs(local) - half, 0.0)
        return float(np.linalg.norm(outside))

    ts = np.linspace(0.0, 1.0, 201)
    values = [dist(t) for t in ts]
    i = int(np.argmin(values))
    lo, hi = ts[max(i - 1, 0)], ts[min(i + 1, len(ts) - 1)]
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    for _ in range(80):
        m1 = hi - ratio * (hi - lo)
        m2 = lo + ratio * (hi - lo)
        if dist(m1) < dist(m2):
            hi = m2
        else:
            lo = m1
    return min(dist(0.5 * (lo + hi)), *values)


def ground_truth_clearance(
    q: Array, obstacles: Sequence[Obstacle], description: RobotDescription = UR5E
) -> float:
    """Smallest capsule-sphere surface distance, from the emulator's FK.

    Only spheres (the scenarios here use spheres); +inf without obstacles.
    """
    best = math.inf
    for a, b, radius in capsule_segments_in_base(description, q):
        for obstacle in obstacles:
            assert obstacle.shape == Shape.SPHERE
            centre = np.array(obstacle.position)
            _, point = closest_on_segment(a, b, centre)
            gap = float(np.linalg.norm(centre - point)) - radius - obstacle.size[0]
            best = min(best, gap)
    return best


# ------------------------------------------------------------ scenarios
def straight_line(
    start: Array, goal: Array, rotation: Array, duration_s: float
) -> Callable[[float], TaskReference]:
    """Quintic (minimum-jerk) straight line from ``start`` to ``goal``, then hold."""

    def reference(t: float) -> TaskReference:
        s = min(max(t / duration_s, 0.0), 1.0)
        shape = 10 * s**3 - 15 * s**4 + 6 * s**5
        rate = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration_s if t < duration_s else 0
        return task_reference(
            start + shape * (goal - start), rate * (goal - start), rotation
        )

    return reference


def hold(position: Array, rotation: Array) -> Callable[[float], TaskReference]:
    """Hold a pose."""
    reference = task_reference(position, np.zeros(3), rotation)
    return lambda t: reference


def moving_sphere(
    start: Array, velocity: Array, stop_s: float, radius: float = 0.05, ident: int = 1
) -> Callable[[float], tuple[Obstacle, ...]]:
    """A sphere moving at constant velocity until ``stop_s``, then at rest."""

    def obstacles(t: float) -> tuple[Obstacle, ...]:
        position = start + velocity * min(t, stop_s)
        return (
            sphere(
                position,
                radius,
                ident,
                velocity if t < stop_s else (0.0, 0.0, 0.0),
            ),
        )

    return obstacles


FAR_M = 10.0
"""Where :func:`only_pairs` moves the pairs it leaves out [m]: beyond every range."""


def only_pairs(scene: DistanceScene, keep: Sequence[int]) -> DistanceScene:
    """``scene`` with every pair but ``keep`` moved out of range (``d = 10 m``).

    For the tests that hold a strategy to one pair's equations: the pairs
    kept are the scene's own (points, normals, Jacobians, self pairs), the
    others only report a distance no strategy reacts to.
    """
    count, m = scene.obstacle_ids.shape[0], len(scene.model.capsule_names)
    moved = np.full(scene.d.shape, FAR_M)
    moved[list(keep)] = scene.d[list(keep)]
    return DistanceScene(
        scene.model,
        d=moved.reshape(count, m),
        d_o=(scene.d_o + moved - scene.d).reshape(count, m),
        x=scene.x.reshape(count, m),
        t=scene.t.reshape(count, m),
        q0=scene.reference_points,
        d2=scene.reference_axes,
        rho=scene._rho,
        obstacle_ids=scene.obstacle_ids,
        obstacle_velocity=scene.obstacle_velocity,
        obstacle_speed=scene.obstacle_speed,
        explicit=scene._explicit,
        own=scene._own,
    )


def sphere(
    position: Sequence[float] | Array,
    radius: float = 0.05,
    ident: int = 1,
    velocity: Sequence[float] | Array = (0.0, 0.0, 0.0),
) -> Obstacle:
    """A sphere obstacle."""
    return Obstacle(
        ident,
        Shape.SPHERE,
        (float(position[0]), float(position[1]), float(position[2])),
        size=(radius,),
        velocity=(float(velocity[0]), float(velocity[1]), float(velocity[2])),
    )


def rotation_angle(r_a: Array, r_b: Array) -> float:
    """Angle of ``r_a^T r_b`` [rad]."""
    cos = (float(np.trace(r_a.T @ r_b)) - 1.0) / 2.0
    return math.acos(min(1.0, max(-1.0, cos)))


def load_params(
    params_type: type[P], name: str, table: Mapping[str, object], *, text: bool = False
) -> P:
    """A strategy's parameters through the one loader, as its TOML table.

    Args:
        params_type: The strategy's ``Params`` dataclass.
        name: The strategy's name (errors name ``controller.strategy.<name>.<key>``).
        table: The keys of ``[controller.strategy.<name>]``.
        text: The values are command-line text (``--strategy-set``), not TOML's.
    """
    return build(
        params_type, f"controller.strategy.{name}", [Layer("test", table, text)]
    )
