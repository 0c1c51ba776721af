"""Reproduce the UR5e paper's Table 2: ideal simulation against the networked loop.

For each test case (1-3) and each mode (I-III) this runs the scenario twice:

* **ideal**: ``python -m controller --ideal``, the same control law integrated in
  one process with perfect velocity tracking, no network and no latency (the
  paper's "simulated");
* **networked**: the three processes through the emulator over RTDE and zenoh
  (the paper's "real", with our emulator standing in for the arm);

then compares the joint trajectories on the networked run's time base, as the
paper's Figs. 6, 11-13 and 18-20 do, and writes ``table2.md`` and
``table2.json`` beside the paper's own numbers.

Run: ``make paper`` (``python -m deploy.paper --out runs/paper``).
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np

from deploy.launcher import RunOptions, launch

__all__ = ["PAPER_TABLE2", "compare", "main"]

log = logging.getLogger(__name__)

CASES: Final = ("case1", "case2", "case3")
MODES: Final = ("I", "II", "III")
PAPER_TABLE2: Final = {
    "case1": {"max_q": 0.008, "max_qd": 0.008, "mean_q": 0.003, "mean_qd": 0.003},
    "case2": {"max_q": 0.13, "max_qd": 1.50, "mean_q": 0.02, "mean_qd": 0.10},
    "case3": {"max_q": 0.04, "max_qd": 0.08, "mean_q": 0.005, "mean_qd": 0.01},
}
"""Table 2 of the paper: max and average joint position [rad] and speed [rad/s]
errors between simulation and the real UR5e, per test case (all modes)."""


def _load(path: Path) -> dict[str, np.ndarray[Any, Any]]:
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def compare(
    ideal: dict[str, np.ndarray[Any, Any]], networked: dict[str, np.ndarray[Any, Any]]
) -> dict[str, Any]:
    """Max and mean |Δq|, |Δqd| over joints and time, on the networked time base.

    The ideal trajectory is interpolated linearly at the networked run's sample
    times within the common time span.
    """
    t_net = networked["t"]
    t_ideal = ideal["t"]
    span = (t_net >= t_ideal[0]) & (t_net <= t_ideal[-1])
    t = t_net[span]
    out: dict[str, Any] = {}
    for key, name in (("q", "q"), ("qd", "qd")):
        ref = np.column_stack(
            [
                np.interp(t, t_ideal, ideal[key][:, j])
                for j in range(ideal[key].shape[1])
            ]
        )
        err = np.abs(networked[key][span] - ref)
        out[f"max_{name}"] = float(err.max()) if err.size else float("nan")
        out[f"mean_{name}"] = float(err.mean()) if err.size else float("nan")
    out["samples"] = float(t.size)
    return out


def _ideal(case: str, mode: str, out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    cmd = [
        sys.executable,
        "-m",
        "controller",
        "--ideal",
        "--scenario",
        case,
        "--mode",
        mode,
        "--out",
        str(out),
        "--log-level",
        "WARNING",
    ]
    subprocess.run(cmd, check=True)
    return out / "cycles.npz"


def _markdown(results: dict[str, dict[str, dict[str, Any]]]) -> str:
    lines = [
        "# Table 2 reproduced: ideal simulation vs the networked loop",
        "",
        "Joint errors between the in-process ideal simulation and the networked run "
        "through the emulator (max and mean over joints and time; rad, rad/s). "
        "The paper's row is its Table 2 (simulation vs the real UR5e, all modes).",
        "",
        "| case | mode | max pos [rad] | max speed [rad/s] | mean pos [rad] "
        "| mean speed [rad/s] |",
        "|---|---|---|---|---|---|",
    ]
    for case in CASES:
        for mode in MODES:
            r = results.get(case, {}).get(mode)
            if r is None:
                continue
            lines.append(
                f"| {case} | {mode} | {r['max_q']:.2g} | {r['max_qd']:.2g} "
                f"| {r['mean_q']:.2g} | {r['mean_qd']:.2g} |"
            )
        p = PAPER_TABLE2[case]
        lines.append(
            f"| {case} | paper | {p['max_q']} | {p['max_qd']} | {p['mean_q']} "
            f"| {p['mean_qd']} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Run every case and mode; write table2.md and table2.json."""
    parser = argparse.ArgumentParser(
        prog="python -m deploy.paper", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--out", default="runs/paper", metavar="DIR")
    parser.add_argument("--cases", nargs="*", default=list(CASES))
    parser.add_argument("--modes", nargs="*", default=list(MODES))
    args = parser.parse_args(argv)
    logging.basicConfig(level="INFO", format="%(levelname)s %(message)s")
    root = Path(args.out)
    results: dict[str, dict[str, dict[str, Any]]] = {}
    for case in args.cases:
        for mode in args.modes:
            run_dir = root / f"{case}-{mode}"
            log.info("%s mode %s: ideal simulation", case, mode)
            ideal = _load(_ideal(case, mode, run_dir / "ideal"))
            log.info("%s mode %s: networked run", case, mode)
            summary = launch(
                RunOptions(scenario=case, mode=mode, out=str(run_dir / "networked")),
                status_stream=sys.stderr,
            )
            networked = _load(run_dir / "networked" / "cycles.npz")
            r = compare(ideal, networked)
            r["min_clearance_m"] = summary.get("min_clearance_m")
            r["goal_reached"] = bool(summary.get("goal_reached"))
            r["latency_p99_us"] = (summary.get("latency_us") or {}).get("p99")
            results.setdefault(case, {})[mode] = r
            log.info("%s mode %s: %s", case, mode, json.dumps(r))
    root.mkdir(parents=True, exist_ok=True)
    (root / "table2.json").write_text(
        json.dumps({"ours": results, "paper": PAPER_TABLE2}, indent=2) + "\n"
    )
    text = _markdown(results)
    (root / "table2.md").write_text(text)
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
