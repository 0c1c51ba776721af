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
scenario, from the launcher's summary. Live view: the same loop without and
with the viewer attached (rounds interleaved), and the change in compute p50.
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
    step = ControlStep(model, build_strategy(strategy, model, mode=mode))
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
            ControlStep(model, build_strategy(strategy, model, mode=mode)), guard, layer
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


def bench_loop(seconds: float, mode: str, *, view: bool = False) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="swerve-bench-") as tmp:
        summary = launch(
            RunOptions(
                scenario="moving_crowd",
                mode=mode,
                duration_s=seconds,
                out=tmp,
                plots=False,
                view=view,
                view_port=0,
            ),
            status_stream=sys.stderr,
        )
        drawn = Path(tmp) / "view_summary.json"
        view_frames = json.loads(drawn.read_text())["frames"] if drawn.exists() else 0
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
        "debug_stream",
    )
    return {**{k: summary.get(k) for k in keys}, "view_frames_drawn": view_frames}


def bench_view_cost(seconds: float, mode: str, rounds: int) -> dict[str, Any]:
    """The loop without and with a live view attached, rounds interleaved.

    The view is the viewer process subscribed to the controller's debug
    stream (20 Hz frames built after the send), without a browser: a browser
    rendering WebGL on the CPU competes for this machine's two cores, which
    is the browser's cost, not the stream's (docs/live-view.md).
    """
    runs: dict[str, list[dict[str, Any]]] = {"without": [], "with": []}
    for r in range(rounds):
        for label in ("without", "with") if r % 2 == 0 else ("with", "without"):
            print(f"  round {r + 1}, {label} a view, {seconds:g} s ...", flush=True)
            runs[label].append(bench_loop(seconds, mode, view=label == "with"))

    def figure(label: str, key: str, stat: str) -> float:
        return float(np.median([run[key][stat] for run in runs[label]]))

    table = {
        label: {
            "compute_p50_us": figure(label, "compute_us", "p50"),
            "compute_p99_us": figure(label, "compute_us", "p99"),
            "latency_p50_us": figure(label, "latency_us", "p50"),
            "latency_p99_us": figure(label, "latency_us", "p99"),
            "late_commands": float(
                np.median([run["late_commands"] for run in runs[label]])
            ),
        }
        for label in runs
    }
    frames = [run["debug_stream"] for run in runs["with"]]
    cost = table["with"]["compute_p50_us"] / table["without"]["compute_p50_us"] - 1.0
    return {
        "rounds": rounds,
        "seconds": seconds,
        "median_of_rounds": table,
        "compute_p50_change": cost,
        "debug_frames": [f["frames"] if f else 0 for f in frames],
        "debug_build_us_p50": [f["build_us_p50"] if f else None for f in frames],
        "runs": runs,
    }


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
    parser.add_argument(
        "--view-seconds",
        type=float,
        default=30.0,
        help="length of each loop run without and with a live view attached "
        "(0: skip that part)",
    )
    parser.add_argument("--view-rounds", type=int, default=2)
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
    view: dict[str, Any] = {}
    if args.view_seconds > 0:
        print(
            f"the live view's cost to the loop, moving_crowd, {args.view_rounds} "
            f"rounds of {args.view_seconds:g} s without and with a view:",
            flush=True,
        )
        view = bench_view_cost(args.view_seconds, args.mode, args.view_rounds)
        for label, row in view["median_of_rounds"].items():
            print(
                f"  {label:7s} a view: compute p50 {row['compute_p50_us']:6.0f} "
                f"p99 {row['compute_p99_us']:6.0f} µs, latency p50 "
                f"{row['latency_p50_us']:6.0f} p99 {row['latency_p99_us']:6.0f} µs, "
                f"late {row['late_commands']:.0f}"
            )
        print(
            f"  compute p50 change with a view: {view['compute_p50_change']:+.1%}; "
            f"frames {view['debug_frames']}, build p50 {view['debug_build_us_p50']} µs"
        )
    result = {
        "step_vs_obstacles": step,
        "safety_layer": layer,
        "cycle": cycle,
        "loop": loop,
        "live_view": view,
        "mode": args.mode,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
