"""The safety layer's cost per cycle, shared by ``make bench`` and ``-m bench``.

UR5e at the scenarios' ``q0``; spheres around the arm, placed (seeded) until
exactly ``P`` capsule pairs lie within the damper's influence distance; the
strategy's command heads into them at 0.9 of the speed cap, so the QP runs
every cycle (no fast path). Closed loop: static spheres, the previous command
is the layer's last output (the dampers bind, the QP is feasible).
Infeasible: spheres closing at 0.5 m/s and the previous command heading in
(the slack QP). Timed per cycle: :meth:`SafetyLayer.filter` alone, and
:func:`rows_from_scene` plus ``filter`` (what the layer adds to a step whose
scene is already computed). Figures are medians and p99 of per-cycle wall
time [us]; the VM is noisy, so compare within one run.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from controller.geometry import DistanceScene, compute_scene
from controller.model import RobotModel
from controller.safety import SafetyLayer, rows_from_scene
from protocol.wire.obstacles import Obstacle, Shape
from protocol.world.robots import UR5E

CASES: tuple[tuple[int, float, bool], ...] = (
    (4, 0.0, True),
    (16, 0.0, True),
    (16, 0.5, False),
)
"""(pairs within ``d_i``, obstacle speed [m/s], closed loop) of each case."""

CYCLES = 3000
WARMUP = 200
DT = 0.002
Q0 = np.array([0.0, -1.9, 1.9, -1.57, -1.57, 0.0])


def layer_scene(
    model: RobotModel, layer: SafetyLayer, pairs: int, speed: float
) -> DistanceScene:
    """Spheres closing at ``speed``, until ``pairs`` pairs are within ``d_i``.

    The first sphere is within 3 cm of ``d_s`` (its damper binds).
    """
    model.update(Q0)
    seg = model.capsule_segments()
    rng = np.random.default_rng(pairs)
    obstacles: list[Obstacle] = []
    while True:
        k = int(rng.integers(len(seg.radius)))
        on_axis = seg.p0[k] + rng.uniform() * seg.d_l[k]
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        top = layer.d_safe + 0.03 if not obstacles else layer.d_influence
        gap = rng.uniform(layer.d_safe + 0.005, top)
        centre = on_axis + direction * (seg.radius[k] + 0.05 + gap)
        velocity = -speed * direction
        candidate = Obstacle(
            len(obstacles),
            Shape.SPHERE,
            (float(centre[0]), float(centre[1]), float(centre[2])),
            size=(0.05,),
            velocity=(float(velocity[0]), float(velocity[1]), float(velocity[2])),
        )
        scene = compute_scene(model, [*obstacles, candidate])
        count = int(np.count_nonzero(scene.d < layer.d_influence))
        if scene.d_min < layer.d_safe + 0.005 or count > pairs:
            continue
        obstacles.append(candidate)
        if count == pairs:
            return scene


def time_layer(pairs: int, speed: float, *, closed_loop: bool) -> dict[str, Any]:
    model = RobotModel.from_description(UR5E)
    layer = SafetyLayer(UR5E.qd_max, UR5E.qdd_max, UR5E.q_min, UR5E.q_max, DT)
    scene = layer_scene(model, layer, pairs, speed)
    rows = rows_from_scene(scene, layer.d_influence)
    # Toward the obstacles (minus the sum of the rows' gradients) at 0.9 of
    # the cap. Closed loop: the previous command is the layer's last output
    # (the arm pressing into the dampers, after a ramp in the warm-up);
    # otherwise it is the strategy's command, already heading in.
    push = -rows.gradient.sum(axis=0)
    cap = layer.speed_cap(scene.d_min)
    desired = push / np.abs(push).max() * 0.9 * cap
    previous = np.zeros(6) if closed_loop else desired.copy()
    filter_only = np.empty(CYCLES)
    with_rows = np.empty(CYCLES)
    infeasible = active = 0
    for k in range(CYCLES):
        start = time.perf_counter_ns()
        result = layer.filter(Q0, desired, previous, rows)
        filter_only[k] = time.perf_counter_ns() - start
        start = time.perf_counter_ns()
        layer.filter(Q0, desired, previous, rows_from_scene(scene, layer.d_influence))
        with_rows[k] = time.perf_counter_ns() - start
        if closed_loop:
            previous = result.qd
        if k >= WARMUP:
            infeasible += result.infeasible
            active += result.active
    timed = CYCLES - WARMUP
    a = filter_only[WARMUP:] / 1e3
    b = with_rows[WARMUP:] / 1e3
    return {
        "pairs_within_d_i": int(np.count_nonzero(rows.d < layer.d_influence)),
        "obstacle_speed_m_s": speed,
        "closed_loop": closed_loop,
        "active_mean": active / timed,
        "infeasible_fraction": infeasible / timed,
        "filter_p50_us": float(np.median(a)),
        "filter_p99_us": float(np.percentile(a, 99)),
        "rows_and_filter_p50_us": float(np.median(b)),
        "rows_and_filter_p99_us": float(np.percentile(b, 99)),
    }


def case_label(pairs: int, closed_loop: bool) -> str:
    """``"16_pairs_closed_loop"`` and the like (JSON keys)."""
    return f"{pairs}_pairs_{'closed_loop' if closed_loop else 'infeasible'}"


def format_case(pairs: int, closed_loop: bool, r: dict[str, Any]) -> str:
    """One table line of :func:`time_layer`'s result."""
    label = "closed loop" if closed_loop else "infeasible"
    return (
        f"  {pairs:2d} pairs, {label:11s} ({r['active_mean']:4.1f} active,"
        f" infeasible {r['infeasible_fraction']:4.0%}):"
        f" median {r['filter_p50_us']:6.1f}  p99 {r['filter_p99_us']:6.1f}"
        f"  | median {r['rows_and_filter_p50_us']:6.1f}"
        f"  p99 {r['rows_and_filter_p99_us']:6.1f}"
    )
