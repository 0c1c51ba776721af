"""Instructions per control cycle, counted by valgrind: cost without the noise.

``make bench-instructions`` (``ARGS="--strategies clik_repulsive,orthogonal_qp"``).
On this 2-core VM a timing moves by +-30 % within minutes, so two variants of the
step can only be compared within one run. ``valgrind --tool=callgrind`` counts
the instructions the process executes instead, which do not depend on what
else the machine does: the same binary and inputs give the same count. It
does not see the cache misses and stalls that make a cycle in the networked
loop slower than the same step in a tight loop (docs/performance.md), so it
ranks changes to the code, not machines.

What is counted: the peer benchmark's scenario (``tests/bench/peers``: the
UR5e at 500 Hz, a moving sphere, a capsule pole, the default self pairs), one
``CyclePolicy.decide`` per step as the controller runs it before the send, and
separately ``decide`` followed by ``account`` (the bookkeeping after the send).
Each is run twice under callgrind, with ``--steps`` cycles and with none (the
same start-up, imports and warm-up), and the difference divided by
``--steps`` is the count per cycle. A run without valgrind comes first, so
that the bytecode caches a fresh tree writes on its first import are there for
both.

Prints a table and writes ``bench-results/instructions.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

_COLLECTED = re.compile(r"Collected : (\d+)")
_CHILD_ENV = {**os.environ, "PYTHONHASHSEED": "0"}
"""One string hash for every counted child: dict and set lookups then take the
same paths in every run (with random hashes two runs differed by 2.5 %)."""
_WARMUP = 50


def _inner(strategy: str, steps: int, prepared: int, *, account: bool) -> None:
    """The counted process: warm up, then ``steps`` cycles on precomputed inputs.

    Both runs of a pair build the inputs of ``prepared`` cycles (the counted
    run's), so that building them (the obstacle messages, validated: about a
    cycle's worth of instructions each) cancels out of the difference, and
    both collect once after the warm-up and then run with the garbage
    collector off, as the controller's loop does (it collects in the slack
    after the send). A full collection in one run of a pair and not in the
    other (the counted run's allocations crossing a threshold, or the
    interpreter's exit) is millions of instructions, thousands per counted
    cycle: with those, ``account`` (the same code on the same trajectory, to
    the bit) counted 123,000 instructions in one tree and 212,000 in another.
    """
    import gc  # noqa: PLC0415 (only in the counted child)

    import numpy as np  # noqa: PLC0415

    from controller.strategies.base import TaskReference  # noqa: PLC0415
    from protocol.wire.obstacles import Obstacle  # noqa: PLC0415
    from tests.bench.peers.entry_swerve import (  # noqa: PLC0415
        build_policy,
        inputs_at,
    )
    from tests.bench.peers.scenario import DT, Q0, Scenario  # noqa: PLC0415

    policy, _, _ = build_policy(strategy)
    scenario = Scenario.at_start()
    inputs = [inputs_at(scenario, k * DT) for k in range(_WARMUP + prepared)]
    q = Q0.copy()
    measured = np.zeros(Q0.shape)

    def run(
        cycles: list[tuple[TaskReference, tuple[Obstacle, ...]]], *, account: bool
    ) -> None:
        nonlocal q, measured
        for reference, obstacles in cycles:
            decision = policy.decide(
                q, measured, obstacles, age_s=0.0, reference=reference, dt=DT
            )
            if account:
                policy.account(decision)
            measured = decision.qd
            q = q + decision.qd * DT

    # Warm-up cycles always account, so both runs start from one state.
    run(inputs[:_WARMUP], account=True)
    gc.collect()
    gc.disable()
    run(inputs[_WARMUP : _WARMUP + steps], account=account)


def _count(
    strategy: str, steps: int, prepared: int, *, account: bool, valgrind: str
) -> int:
    """Instructions of one child process under callgrind."""
    with tempfile.TemporaryDirectory() as tmp:
        command = [
            valgrind,
            "--tool=callgrind",
            f"--callgrind-out-file={Path(tmp) / 'callgrind.out'}",
            sys.executable,
            __file__,
            "--inner",
            "--strategies",
            strategy,
            "--steps",
            str(steps),
            "--prepared",
            str(prepared),
            *(("--account",) if account else ()),
        ]
        done = subprocess.run(
            command,
            capture_output=True,
            text=True,
            check=False,
            timeout=1800,
            env=_CHILD_ENV,
        )
    found = _COLLECTED.search(done.stderr)
    if done.returncode != 0 or found is None:
        msg = f"callgrind run failed ({done.returncode}):\n{done.stderr[-2000:]}"
        raise RuntimeError(msg)
    return int(found.group(1))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument(
        "--strategies",
        default="clik_repulsive",
        help="comma list of swerve strategies (default: clik_repulsive)",
    )
    parser.add_argument("--steps", type=int, default=4000, help="cycles counted")
    parser.add_argument("--out", type=Path, default=Path("bench-results"))
    parser.add_argument("--inner", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--account", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--prepared", type=int, default=None, help=argparse.SUPPRESS)
    ns = parser.parse_args(argv)
    if ns.inner:
        prepared = ns.steps if ns.prepared is None else ns.prepared
        _inner(ns.strategies, ns.steps, prepared, account=ns.account)
        return 0
    from deploy.compare import code_revision  # noqa: PLC0415 (not in the child)

    valgrind = shutil.which("valgrind")
    if valgrind is None:
        print(
            "valgrind not found: install it (Debian: apt-get install valgrind)",
            file=sys.stderr,
        )
        return 2
    from controller import native  # noqa: PLC0415 (not in the child)

    if native.BACKEND != "native":
        # numba's JIT dispatch costs another number of instructions a call
        # than the ahead-of-time build the controller runs.
        print(f"counting numba's JIT kernels: {native.REASON}", file=sys.stderr)
    rows = []
    for strategy in ns.strategies.split(","):
        # Once without valgrind first: what the first import of a fresh tree
        # compiles (bytecode caches) would otherwise count in one run only.
        warm = [sys.executable, __file__, "--inner", "--strategies", strategy]
        subprocess.run([*warm, "--steps", "1"], check=True, timeout=600, env=_CHILD_ENV)
        row: dict[str, object] = {"strategy": strategy, "steps": ns.steps}
        for label, account in (("decide", False), ("decide_and_account", True)):
            print(f"counting {strategy} {label} ...", flush=True)
            base = _count(strategy, 0, ns.steps, account=account, valgrind=valgrind)
            total = _count(
                strategy, ns.steps, ns.steps, account=account, valgrind=valgrind
            )
            row[label] = round((total - base) / ns.steps)
        rows.append(row)
    print("\n| strategy | decide (instructions per cycle) | decide + account |")
    print("|---|---|---|")
    for row in rows:
        print(
            f"| {row['strategy']} | {row['decide']:,} | {row['decide_and_account']:,} |"
        )
    ns.out.mkdir(parents=True, exist_ok=True)
    path = ns.out / "instructions.json"
    path.write_text(
        json.dumps(
            {
                "rows": rows,
                "python": sys.version,
                "commit": code_revision(),
                "kernels": native.BACKEND,
            },
            indent=2,
        )
        + "\n",
        encoding="utf-8",
    )
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
