"""Benchmark of the controller: the step alone against the number of obstacles,
the safety layer, the whole cycle, and the networked loop over 60 s. Prints a
table and writes JSON.

Run: ``make bench`` (``python tests/bench/bench_controller.py --loop-seconds 60``).
Step: FK + Jacobians + all capsule-obstacle distances + the strategy, for
1, 8, 10, 50 and 100 spheres placed around the arm (the closest within the
influence radius, so the avoidance term is active). Layer: the cases of
:mod:`tests.bench.layer_cost` (4 and 16 pairs within the damper's reach, the
QP running every cycle). Cycle: :meth:`CyclePolicy.cycle` on the 8-sphere
scene, with the layer (obstacle and self rows, filter, guard) and without it
(``--safety off``: step and guard), so the difference is what the layer costs
in the loop. Loop: the three processes on loopback with the ``moving_crowd``
scenario, from the launcher's summary.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from controller.command_guard import CommandGuard
from controller.loop import ControlStep
from controller.model import RobotModel
from controller.policy import CyclePolicy
from controller.safety import SafetyLayer
from controller.strategies import REGISTRY, build_strategy
from deploy.launcher import RunOptions, launch
from protocol.wire.obstacles import Obstacle, Shape
from protocol.world.robots import UR5E
from tests.bench.layer_cost import CASES, case_label, format_case, time_layer
from tests.support.references import task_reference

COUNTS = (1, 8, 10, 50, 100)


def _obstacles(n: int, rng: np.random.Generator, near: np.ndarray) -> list[Obstacle]:
    out = []
    for i in range(n):
        offset = rng.normal(size=3)
        offset *= (0.12 if i == 0 else rng.uniform(0.2, 0.8)) / np.linalg.norm(offset)
        p = near + offset
        v = rng.normal(size=3) * 0.1
        out.append(
            Obstacle(
                i + 1,
                Shape.SPHERE,
                (p[0], p[1], p[2]),
                size=(0.05,),
                velocity=(v[0], v[1], v[2]),
            )
        )
    return out


def bench_step(calls: int, mode: str, strategy: str) -> dict[str, Any]:
    model = RobotModel.from_description(UR5E)
    step = ControlStep(model, build_strategy(strategy, mode=mode))
    q0 = np.array([0.0, -1.9, 1.9, -1.57, -1.57, 0.0])
    model.update(q0)
    p0 = model.tcp_position().copy()
    ref = task_reference(p0, np.array([0.0, 0.12, 0.0]), model.tcp_rotation().copy())
    rng = np.random.default_rng(1)
    out: dict[str, Any] = {}
    for n in COUNTS:
        obstacles = _obstacles(n, rng, p0)
        for _ in range(200):  # warm up
            step.compute(q0, obstacles, ref, 0.002)
        times = np.empty(calls)
        active = 0
        for k in range(calls):
            t0 = time.perf_counter_ns()
            result = step.compute(q0, obstacles, ref, 0.002)
            times[k] = time.perf_counter_ns() - t0
            active += result.a_v > 0
        out[str(n)] = {
            "p50_us": float(np.percentile(times, 50) / 1e3),
            "p99_us": float(np.percentile(times, 99) / 1e3),
            "max_us": float(times.max() / 1e3),
            "avoidance_active_fraction": active / calls,
        }
    return out


def bench_cycle(calls: int, mode: str, strategy: str) -> dict[str, Any]:
    """``CyclePolicy.cycle`` on 8 spheres, with and without the layer [us]."""
    q0 = np.array([0.0, -1.9, 1.9, -1.57, -1.57, 0.0])
    out: dict[str, Any] = {}
    for label, layer_on in (("layer_off", False), ("layer_on", True)):
        model = RobotModel.from_description(UR5E)
        dt = 0.002
        guard = CommandGuard(UR5E.qd_max, UR5E.qdd_max, dt)
        layer = (
            SafetyLayer(UR5E.qd_max, UR5E.qdd_max, UR5E.q_min, UR5E.q_max, dt)
            if layer_on
            else None
        )
        policy = CyclePolicy(
            ControlStep(model, build_strategy(strategy, mode=mode)), guard, layer
        )
        model.update(q0)
        policy.prepare()
        policy.reset(np.zeros(6))
        p0 = model.tcp_position().copy()
        ref = task_reference(p0, np.array([0.0, 0.12, 0.0]), model.tcp_rotation())
        obstacles = _obstacles(8, np.random.default_rng(1), p0)
        qd = np.zeros(6)
        times = np.empty(calls)
        for k in range(200 + calls):
            t0 = time.perf_counter_ns()
            decision = policy.cycle(q0, qd, obstacles, age_s=0.0, reference=ref, dt=dt)
            if k >= 200:
                times[k - 200] = time.perf_counter_ns() - t0
            qd = decision.qd
        out[label] = {
            "p50_us": float(np.percentile(times, 50) / 1e3),
            "p99_us": float(np.percentile(times, 99) / 1e3),
        }
    return out


def bench_loop(seconds: float, mode: str) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="swerve-bench-") as tmp:
        summary = launch(
            RunOptions(
                scenario="moving_crowd",
                mode=mode,
                duration_s=seconds,
                out=tmp,
                plots=False,
            ),
            status_stream=sys.stderr,
        )
    keys = (
        "loop_hz_mean",
        "period_us",
        "compute_us",
        "latency_us",
        "late_commands",
        "deadline_misses",
        "skipped_states",
        "robot_tick_overruns",
        "obstacle_age_us",
        "min_clearance_m",
        "contacts",
        "stale_cycles",
        "duration_s",
        "cycles",
    )
    return {k: summary.get(k) for k in keys}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=5000)
    parser.add_argument("--loop-seconds", type=float, default=60.0)
    parser.add_argument("--mode", default="I")
    parser.add_argument(
        "--strategies",
        default="clik_repulsive",
        help="comma list of strategies for the step timing, or 'all' (one run: "
        "compare them within it)",
    )
    parser.add_argument("--out", default="bench-results/controller.json")
    args = parser.parse_args()
    names = sorted(REGISTRY) if args.strategies == "all" else args.strategies.split(",")
    steps: dict[str, Any] = {}
    for name in names:
        print(
            f"controller step, {name}, {args.calls} calls per obstacle count, "
            f"mode {args.mode}"
        )
        steps[name] = bench_step(args.calls, args.mode, name)
        for n, r in steps[name].items():
            print(
                f"  {n:>3} obstacles: p50 {r['p50_us']:7.1f} µs  "
                f"p99 {r['p99_us']:7.1f} µs  max {r['max_us']:8.1f} µs"
            )
    step = steps[names[0]] if len(names) == 1 else steps
    print("safety layer, UR5e [µs] (filter | obstacle rows + filter):")
    layer: dict[str, Any] = {}
    for pairs, speed, closed_loop in CASES:
        r = time_layer(pairs, speed, closed_loop=closed_loop)
        layer[case_label(pairs, closed_loop)] = r
        print(format_case(pairs, closed_loop, r))
    print(f"whole cycle (CyclePolicy.cycle), {names[0]}, 8 spheres, q held [µs]:")
    cycle = bench_cycle(args.calls, args.mode, names[0])
    for label, r in cycle.items():
        print(f"  {label:9s}: p50 {r['p50_us']:7.1f}  p99 {r['p99_us']:7.1f}")
    loop: dict[str, Any] = {}
    if args.loop_seconds > 0:
        print(f"networked loop, moving_crowd, {args.loop_seconds:g} s ...", flush=True)
        loop = bench_loop(args.loop_seconds, args.mode)
        for k, v in loop.items():
            print(f"  {k}: {v}")
    result = {
        "step_vs_obstacles": step,
        "safety_layer": layer,
        "cycle": cycle,
        "loop": loop,
        "mode": args.mode,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
