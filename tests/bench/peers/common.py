"""What every entry of the peer benchmark shares: arguments, timed loop, report.

Each entry is a process of its own (swerve's in the project's environment, the
peers' in theirs) that runs one round: ``warmup + steps`` steps of the
scenario from ``q0``, integrating ``q`` with its own command, and writes one
JSON file with the step times of the timed steps [ns], every ``q`` it visited
and its geometry checks; :mod:`bench_peers` judges them all alike.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tests.bench.peers.scenario import DT


@dataclass(frozen=True)
class EntryArgs:
    """One round's settings."""

    steps: int
    warmup: int
    self_pairs: bool
    out: Path


def parse_args(description: str) -> EntryArgs:
    """The command line every entry takes."""
    parser = argparse.ArgumentParser(description=description.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="timed steps")
    parser.add_argument("--warmup", type=int, default=100, help="untimed steps first")
    parser.add_argument(
        "--obstacles-only", action="store_true", help="no self-collision pairs"
    )
    parser.add_argument("--out", type=Path, required=True, help="JSON file to write")
    ns = parser.parse_args()
    return EntryArgs(ns.steps, ns.warmup, not ns.obstacles_only, ns.out)


def run_steps(
    args: EntryArgs,
    q0: np.ndarray,
    prepare: Callable[[float, np.ndarray], None],
    step: Callable[[np.ndarray], np.ndarray],
) -> tuple[list[int], list[list[float]]]:
    """Run the round; only ``step`` is timed.

    Args:
        args: The round's settings.
        q0: Start configuration [rad].
        prepare: ``(t, q)``: set the target and obstacle poses for time ``t`` [s].
        step: ``q -> qd``: everything the controller does with a new joint
            state [rad -> rad/s].

    Returns:
        Step times of the timed steps [ns] and every ``q`` visited [rad]
        (one per step, the state the step saw).
    """
    q = q0.copy()
    times: list[int] = []
    visited: list[list[float]] = []
    clock = time.perf_counter_ns
    for k in range(args.warmup + args.steps):
        prepare(k * DT, q)
        t0 = clock()
        qd = step(q)
        elapsed = clock() - t0
        if k >= args.warmup:
            times.append(elapsed)
        visited.append(q.tolist())
        q = q + np.asarray(qd, dtype=np.float64) * DT
    return times, visited


def report(args: EntryArgs, **fields: object) -> None:
    """Write the round's JSON."""
    args.out.write_text(json.dumps({"self_pairs": args.self_pairs, **fields}))
