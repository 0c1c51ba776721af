"""The peer benchmark: swerve, pink and mink on one scenario, in one run.

Run: ``make bench-peers`` (it makes the peers' virtual environment with pinned
versions and passes ``--peer-python``). The scenario is in
:mod:`tests.bench.peers.scenario` and docs/performance.md ("Against pink and
mink"). Every entry is built from swerve's UR5e description (DH table and
capsules) and runs as a process of its own, one round at a time: ``rounds``
rounds of ``warmup + steps`` steps, the order of the entries rotated each
round, so that the machine's drift falls on every entry alike. BLAS
environment variables are left as they are for every entry.

Before timing, each entry's forward kinematics (5 configurations) and two pair
distances are held to swerve's to 1e-9. After it, every trajectory is judged
by one referee, here, with coal (not swerve's distance code): the flange's
tracking error against the target (RMS, max) and the least surface distance
to the obstacles and between the arm's own capsules (every pair not on one
link or adjacent links and not invariant). Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import coal
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
PEERS = Path(__file__).resolve().parent / "peers"
sys.path.insert(0, str(ROOT))

from controller.model import RobotModel
from controller.self_collision import SelectionSettings, select_pairs
from tests.bench.peers.scenario import (
    CHECK_CONFIGURATIONS,
    DT,
    POLE_BOTTOM,
    POLE_RADIUS,
    POLE_TOP,
    Q0,
    ROBOT,
    SPHERE_RADIUS,
    Scenario,
)

CHECK_TOL = 1e-9
"""Largest difference allowed between an entry's geometry and swerve's [m]."""


@dataclass(frozen=True)
class Entry:
    """One contestant: its label, interpreter and command line."""

    label: str
    python: str
    argv: tuple[str, ...]


def entries(peer_python: str | None, strategies: list[str]) -> list[Entry]:
    """swerve's entries (default, obstacles only, all self pairs), then the peers'."""
    here = sys.executable
    swerve = str(PEERS / "entry_swerve.py")
    out = [
        Entry("swerve", here, (swerve,)),
        Entry("swerve, obstacles only", here, (swerve, "--self-pairs", "none")),
        Entry("swerve, all self pairs", here, (swerve, "--self-pairs", "all")),
    ]
    out += [
        Entry(f"swerve {s}", here, (swerve, "--strategy", s))
        for s in strategies
        if s != "clik_repulsive"
    ]
    if peer_python is not None:
        for peer in ("mink", "pink"):
            script = str(PEERS / f"entry_{peer}.py")
            out.append(Entry(peer, peer_python, (script,)))
            out.append(
                Entry(
                    f"{peer}, obstacles only", peer_python, (script, "--obstacles-only")
                )
            )
    return out


class Referee:
    """Judges a trajectory with swerve's kinematics and coal's distances."""

    def __init__(self) -> None:
        self.model = RobotModel.from_description(ROBOT)
        self.scenario = Scenario.at_start()
        self.radii = [c.radius for c in ROBOT.capsules]
        reports = select_pairs(ROBOT, SelectionSettings(never_within=None))
        self.self_pairs = [(r.a, r.b) for r in reports if r.kept]
        self.pole = coal.Capsule(
            POLE_RADIUS, float(np.linalg.norm(POLE_TOP - POLE_BOTTOM))
        )
        self.pole_pose = coal.Transform3s(np.eye(3), (POLE_BOTTOM + POLE_TOP) / 2)
        self.sphere = coal.Sphere(SPHERE_RADIUS)

    @staticmethod
    def _capsule(p0: np.ndarray, p1: np.ndarray, r: float) -> tuple[Any, Any]:
        axis = p1 - p0
        length = float(np.linalg.norm(axis))
        z = axis / length
        helper = (
            np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        )
        x = np.cross(helper, z)
        x /= np.linalg.norm(x)
        rotation = np.column_stack([x, np.cross(z, x), z])
        return coal.Capsule(r, length), coal.Transform3s(rotation, (p0 + p1) / 2)

    @staticmethod
    def _distance(a: Any, ta: Any, b: Any, tb: Any) -> float:
        request, result = coal.DistanceRequest(), coal.DistanceResult()
        return float(coal.distance(a, ta, b, tb, request, result))

    def judge(self, qs: list[list[float]]) -> dict[str, float]:
        """Tracking error [mm] and least clearances [mm] over the trajectory."""
        errors = np.empty(len(qs))
        d_obstacle = math.inf
        d_self = math.inf
        for k, q in enumerate(qs):
            self.model.update(np.asarray(q))
            target, _ = self.scenario.target(k * DT)
            errors[k] = float(np.linalg.norm(self.model.tcp_position() - target))
            segments = self.model.capsule_segments()
            shapes = [
                self._capsule(segments.p0[i], segments.p1[i], r)
                for i, r in enumerate(self.radii)
            ]
            centre, _ = self.scenario.sphere(k * DT)
            sphere_pose = coal.Transform3s(np.eye(3), centre)
            for shape, pose in shapes:
                d_obstacle = min(
                    d_obstacle,
                    self._distance(shape, pose, self.sphere, sphere_pose),
                    self._distance(shape, pose, self.pole, self.pole_pose),
                )
            for a, b in self.self_pairs:
                d_self = min(d_self, self._distance(*shapes[a], *shapes[b]))
        return {
            "tracking_rms_mm": float(np.sqrt(np.mean(errors**2)) * 1e3),
            "tracking_max_mm": float(errors.max() * 1e3),
            "min_obstacle_distance_mm": d_obstacle * 1e3,
            "min_self_distance_mm": d_self * 1e3,
        }

    def reference_checks(self) -> dict[str, Any]:
        """swerve's flange positions and the two check distances (coal)."""
        tcps = []
        for q in CHECK_CONFIGURATIONS:
            self.model.update(q)
            tcps.append(self.model.tcp_position().tolist())
        self.model.update(Q0)
        segments = self.model.capsule_segments()
        names = [c.name for c in ROBOT.capsules]
        w, u = names.index("wrist_3"), names.index("upper_arm")
        centre, _ = self.scenario.sphere(0.0)
        wrist = self._capsule(segments.p0[w], segments.p1[w], self.radii[w])
        upper = self._capsule(segments.p0[u], segments.p1[u], self.radii[u])
        return {
            "tcp": tcps,
            "wrist_3_sphere": self._distance(
                *wrist, self.sphere, coal.Transform3s(np.eye(3), centre)
            ),
            "upper_arm_pole": self._distance(*upper, self.pole, self.pole_pose),
        }


def check_geometry(
    label: str, checks: dict[str, Any], reference: dict[str, Any]
) -> float:
    """The largest difference of an entry's geometry from swerve's [m].

    Raises:
        SystemExit: Above :data:`CHECK_TOL`.
    """
    worst = float(np.max(np.abs(np.array(checks["tcp"]) - np.array(reference["tcp"]))))
    for key in ("wrist_3_sphere", "upper_arm_pole"):
        worst = max(worst, abs(float(checks[key]) - float(reference[key])))
    if not worst <= CHECK_TOL:
        msg = (
            f"{label}: geometry differs from swerve's by {worst:.3g} m (> {CHECK_TOL})"
        )
        raise SystemExit(msg)
    return worst


def run_round(entry: Entry, steps: int, warmup: int, folder: Path) -> dict[str, Any]:
    """One round of one entry, as a process of its own."""
    out = folder / "round.json"
    command = [
        entry.python,
        *entry.argv,
        "--steps",
        str(steps),
        "--warmup",
        str(warmup),
        "--out",
        str(out),
    ]
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        msg = f"{entry.label} failed (exit {done.returncode}):\n{done.stderr[-3000:]}"
        raise SystemExit(msg)
    result: dict[str, Any] = json.loads(out.read_text())
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument(
        "--peer-python", help="interpreter of the peers' venv (none: swerve only)"
    )
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--warmup", type=int, default=100)
    parser.add_argument(
        "--strategies",
        default="clik_repulsive",
        help="comma list of swerve strategies to time besides the default",
    )
    parser.add_argument(
        "--out", type=Path, default=ROOT / "bench-results" / "peers.json"
    )
    args = parser.parse_args()
    contestants = entries(args.peer_python, args.strategies.split(","))
    referee = Referee()
    reference = referee.reference_checks()
    times: dict[str, list[np.ndarray]] = {e.label: [] for e in contestants}
    judged: dict[str, list[dict[str, float]]] = {e.label: [] for e in contestants}
    info: dict[str, dict[str, Any]] = {}
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="swerve-peers-") as tmp:
        for r in range(args.rounds):
            order = (
                contestants[r % len(contestants) :]
                + contestants[: r % len(contestants)]
            )
            for e in order:
                res = run_round(e, args.steps, args.warmup, Path(tmp))
                times[e.label].append(np.array(res["times_ns"], dtype=np.float64) / 1e3)
                judged[e.label].append(referee.judge(res["q"]))
                info[e.label] = {
                    "pairs": res["pairs"],
                    "versions": res["versions"],
                    "feed_forward": res["feed_forward"],
                    "geometry_difference_m": check_geometry(
                        e.label, res["checks"], reference
                    ),
                }
                p50 = float(np.median(times[e.label][-1]))
                print(
                    f"round {r + 1}/{args.rounds} {e.label:28s} p50 {p50:8.1f} µs "
                    f"({time.monotonic() - started:5.0f} s)",
                    file=sys.stderr,
                )
    base = times[contestants[0].label]
    rows: dict[str, Any] = {}
    for e in contestants:
        pooled = np.concatenate(times[e.label])
        round_p50 = [float(np.median(t)) for t in times[e.label]]
        ratio = [
            float(np.median(t) / np.median(b))
            for t, b in zip(times[e.label], base, strict=True)
        ]
        worst = {
            "tracking_rms_mm": max(j["tracking_rms_mm"] for j in judged[e.label]),
            "tracking_max_mm": max(j["tracking_max_mm"] for j in judged[e.label]),
            "min_obstacle_distance_mm": min(
                j["min_obstacle_distance_mm"] for j in judged[e.label]
            ),
            "min_self_distance_mm": min(
                j["min_self_distance_mm"] for j in judged[e.label]
            ),
        }
        rows[e.label] = {
            **info[e.label],
            "p50_us": float(np.percentile(pooled, 50)),
            "p99_us": float(np.percentile(pooled, 99)),
            "round_p50_us": round_p50,
            "ratio_to_swerve_per_round": ratio,
            "ratio_to_swerve_median": float(np.median(ratio)),
            **worst,
        }
    print(
        f"\npeer benchmark: UR5e, {args.rounds} rounds x {args.steps} steps "
        f"(+{args.warmup} warm-up), entries rotated each round; times per step [µs]"
    )
    header = (
        f"{'entry':28s} {'pairs':>5s} {'p50':>8s} {'p99':>8s} {'x swerve':>8s} "
        f"{'track rms':>9s} {'max':>6s} {'d_obst':>7s} {'d_self':>7s}  [mm]"
    )
    print(header)
    for label, row in rows.items():
        print(
            f"{label:28s} {row['pairs']:5d} {row['p50_us']:8.1f} {row['p99_us']:8.1f} "
            f"{row['ratio_to_swerve_median']:8.2f} {row['tracking_rms_mm']:9.1f} "
            f"{row['tracking_max_mm']:6.1f} {row['min_obstacle_distance_mm']:7.1f} "
            f"{row['min_self_distance_mm']:7.1f}"
        )
    print(
        "x swerve: the median over rounds of the entry's p50 over swerve's in the "
        "same round. d_obst, d_self: least surface distance to the obstacles, "
        "between the arm's own capsules (coal, one referee for all); the "
        "scenario's safety distance is 20 mm."
    )
    for label, row in rows.items():
        print(f"  {label}: {row['versions']}; feed-forward: {row['feed_forward']}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    document = {
        "scenario": "tests/bench/peers/scenario.py",
        "rounds": args.rounds,
        "steps": args.steps,
        "warmup": args.warmup,
        "entries": rows,
    }
    args.out.write_text(json.dumps(document, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
