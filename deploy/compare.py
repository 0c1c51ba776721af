"""Every avoidance strategy over one scenario set, networked, judged by ground truth.

``make compare`` (``python -m deploy.compare``) runs each registered strategy
(``python -m controller --list-strategies``) on each scenario of the set, in
each mode asked for, as a full closed loop through the emulator (RTDE) and the
feed (zenoh), and writes ``runs/compare/<timestamp>/`` (``runs/compare/latest``
points at it):

* ``compare.json``: one row per run (keys in :data:`ROW_KEYS`);
* ``compare.md``: the table, one block per scenario;
* ``clearance.png``, ``compute.png``, ``time_to_goal.png``: the same, drawn;
* ``<scenario>-<strategy>-<mode>/``: each run's own directory (summary.json,
  cycles.npz, logs).

Fairness: every strategy gets the same scenario file, the same start instant
protocol, the same emulator and feed settings and its own defaults; nothing is
tuned per scenario. The metrics come from the emulator's ground truth (never a
strategy's own belief) and the controller's per-cycle log:

* ``min_clearance_m``: smallest true capsule-obstacle distance over the run
  (negative: penetration); ``intrusion_m``: how far it went below the safety
  margin (``--margin``, 0.05 m), 0 if never;
* ``goal_reached`` (final TCP error < 5 mm, the controller's test) and
  ``time_to_goal_s``: the first time after which the TCP stays within the
  tolerance of the final reference;
* ``path_deviation_m`` {max, rms}: TCP against the task's reference while the
  task runs;
* ``peak_joint_speed``: max |q̇| measured [rad/s]; ``peak_jerk``: the 99th
  percentile of |d³q/dt³| from the measured speeds [rad/s³] (the maximum of a
  finite difference at 2 ms is one sample's noise);
* ``compute_us`` {p50, p99}: state received → command sent in the controller;
* ``cap_excess_rad_s``: the most any joint's measured speed went over the
  safety layer's separation-dependent speed cap at the *true* clearance, over
  the cycles within the cap's distance (negative: always under it, by that
  much; None: never that close). The law is the run's (``speed_cap_law`` in
  its summary), else the controller's defaults (:data:`DEFAULT_CAP_LAW`).
"""

from __future__ import annotations

import argparse
import io
import json
import logging
import math
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Final

import matplotlib

matplotlib.use("Agg")  # files only; no display needed
import matplotlib.pyplot as plt
import numpy as np

from deploy.cell import CellOptions, run_cell
from deploy.launcher import RunOptions, launch
from deploy.rundir import link_latest, stamped_dir
from protocol.process.stats import percentile
from protocol.world.robots import get_description
from protocol.world.scenario_file import ScenarioError, load_cell, load_scenario

__all__ = [
    "COMPARISON_SET",
    "ROW_KEYS",
    "RunSpec",
    "list_strategies",
    "main",
    "run_metrics",
    "time_to_goal",
]

log = logging.getLogger(__name__)

COMPARISON_SET: Final = (
    "case1",
    "case2",
    "case3",
    "blocked_path",
    "elbow_approach",
    "elbow_axis_approach",
    "fast_crossing",
    "self_collision",
    "pinch",
    "frozen_crossing",
    "iiwa_case2",
    "iiwa_case3",
    "iiwa_blocked_path",
    "iiwa_elbow_approach",
    "iiwa_fast_crossing",
    "iiwa_frozen_crossing",
    "cell:two_arm_cell",
)
"""The scenarios of the comparison, by shipped name (each names its robot);
``cell:NAME`` is a cell of several arms run by :mod:`deploy.cell`."""
CELL_PREFIX: Final = "cell:"
GOAL_TOLERANCE_M: Final = 0.005
"""As the controller's ``goal_reached`` [m]."""
DEFAULT_MARGIN_M: Final = 0.05
_MIN_SAMPLES: Final = 4
"""Fewer cycles than this (a run that died at once) give no trajectory metrics."""
ROW_KEYS: Final = (
    "strategy",
    "robot",
    "scenario",
    "mode",
    "safety",
    "rep",
    "min_clearance_m",
    "intrusion_m",
    "contacts",
    "min_self_clearance_m",
    "self_contacts",
    "goal_reached",
    "time_to_goal_s",
    "final_error_m",
    "path_deviation_m",
    "peak_joint_speed",
    "peak_jerk",
    "compute_us",
    "latency_us",
    "watchdog_trips",
    "stale_cycles",
    "blocked_s",
    "blocked_episodes",
    "stalled_episodes",
    "chatter_reversals_per_s",
    "peak_joint_speed_near",
    "cap_excess_rad_s",
    "exit_code",
    "run_dir",
    "commit",
)


DEFAULT_CAP_LAW: Final = {"d_safe": 0.02, "cap_min": 0.9, "cap_distance": 0.30}
"""The controller's default speed cap law, for runs whose summary does not carry
``speed_cap_law`` (runs from before 2026-12-21): ``cap_min`` [rad/s] at ``d <=
d_safe`` [m], linear up to the robot's fastest joint at ``cap_distance`` [m]
(docs/safety.md)."""

NEAR_M: Final = 0.15
"""``peak_joint_speed_near`` counts cycles whose clearance is under this [m]:
the safety layer's default influence distance."""


@dataclass(frozen=True, slots=True)
class RunSpec:
    """One cell of the comparison.

    Attributes:
        scenario: Scenario name (or ``cell:<name>``).
        strategy: Strategy name.
        mode: Avoidance mode.
        safety: The controller's safety layer on (False: the raw method).
        rep: Repetition, from 1 (the blocked-path outcomes are chaotic).
    """

    scenario: str
    strategy: str
    mode: str
    safety: bool = True
    rep: int = 1

    @property
    def label(self) -> str:
        """Directory name of the run."""
        raw = "" if self.safety else "-raw"
        return f"{self.scenario}-{self.strategy}-{self.mode}{raw}-r{self.rep}"

    @property
    def controller_args(self) -> tuple[str, ...]:
        """The controller flags the spec asks for."""
        return ("--safety", "on" if self.safety else "off")


def list_strategies() -> list[str]:
    """The controller's registered strategies.

    Asked from ``python -m controller --list-strategies``, not imported:
    deploy imports no process internals.
    """
    out = subprocess.run(
        [sys.executable, "-m", "controller", "--list-strategies"],
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    )
    return [line.strip() for line in out.stdout.splitlines() if line.strip()]


def time_to_goal(
    t: np.ndarray[Any, Any], error: np.ndarray[Any, Any], tolerance: float
) -> float | None:
    """First time after which ``error`` stays below ``tolerance`` [s]; None if never.

    Args:
        t: Sample times [s], shape (N,).
        error: Distance to the goal at each sample [m], shape (N,).
        tolerance: Goal tolerance [m].
    """
    if not error.size or not error[-1] < tolerance:
        return None
    outside = np.flatnonzero(~(error < tolerance))
    first = 0 if not outside.size else int(outside[-1]) + 1
    return float(t[first])


def cap_excess(
    qd: np.ndarray[Any, Any],
    clearance: np.ndarray[Any, Any],
    law: dict[str, float],
) -> float | None:
    """How far the fastest joint went over the speed cap at each clearance.

    Args:
        qd: Measured joint speeds [rad/s], (T, n).
        clearance: True robot-obstacle clearance of each cycle [m], (T,).
        law: ``d_safe``, ``cap_min``, ``cap_distance`` and ``cap_top``.

    Returns:
        ``max_t (max_i |qd_ti| - cap(clearance_t))`` [rad/s] over the cycles
        closer than ``cap_distance``; None if there are none.
    """
    d = np.nan_to_num(clearance, nan=np.inf)
    near = d < law["cap_distance"]
    if not near.any():
        return None
    ramp = np.clip(
        (d[near] - law["d_safe"]) / (law["cap_distance"] - law["d_safe"]), 0.0, 1.0
    )
    cap = law["cap_min"] + (law["cap_top"] - law["cap_min"]) * ramp
    return float((np.abs(qd[near]).max(axis=1) - cap).max())


def _cap_law(summary: dict[str, Any], robot: str | None) -> dict[str, float] | None:
    """The run's speed cap law, or the defaults with the robot's fastest joint."""
    law = summary.get("speed_cap_law")
    if isinstance(law, dict):
        return {k: float(v) for k, v in law.items()}
    if robot is None:
        return None
    try:
        top = max(get_description(robot).qd_max)
    except KeyError:
        return None
    return {**DEFAULT_CAP_LAW, "cap_top": float(top)}


def run_metrics(
    cycles: dict[str, np.ndarray[Any, Any]],
    summary: dict[str, Any],
    *,
    task_duration_s: float,
    margin_m: float = DEFAULT_MARGIN_M,
    robot: str | None = None,
) -> dict[str, Any]:
    """The comparison's metrics of one run (see the module docstring).

    Args:
        cycles: The controller's ``cycles.npz`` columns.
        summary: The launcher's merged ``summary.json``.
        task_duration_s: The scenario's duration: path deviation counts while
            the task runs [s].
        margin_m: Safety margin for ``intrusion_m`` [m].
        robot: The robot's name, for the default speed cap law.
    """
    t = cycles["t"]
    clearance = summary.get("min_clearance_m")
    out: dict[str, Any] = {
        "min_clearance_m": clearance,
        "intrusion_m": None
        if clearance is None
        else max(0.0, margin_m - float(clearance)),
        "contacts": summary.get("contacts"),
        "min_self_clearance_m": summary.get("min_self_clearance_m"),
        "self_contacts": summary.get("self_contacts"),
        "goal_reached": bool(summary.get("goal_reached")),
        "final_error_m": summary.get("final_position_error_m"),
        "compute_us": {
            k: (summary.get("compute_us") or {}).get(k) for k in ("p50", "p99")
        },
        "latency_us": {
            k: (summary.get("latency_us") or {}).get(k) for k in ("p50", "p99")
        },
        "watchdog_trips": summary.get("watchdog_trips"),
        "stale_cycles": summary.get("stale_cycles"),
        "blocked_s": summary.get("blocked_s"),
        "blocked_episodes": summary.get("blocked_episodes"),
        "stalled_episodes": summary.get("stalled_episodes"),
        "chatter_reversals_per_s": summary.get("chatter_reversals_per_s"),
    }
    if t.size < _MIN_SAMPLES:
        out.update(
            time_to_goal_s=None,
            path_deviation_m={"max": None, "rms": None},
            peak_joint_speed=None,
            peak_joint_speed_near=None,
            peak_jerk=None,
            cap_excess_rad_s=None,
        )
        return out
    tcp, ref = cycles["tcp"], cycles["tcp_ref"]
    goal_error = np.linalg.norm(tcp - ref[-1], axis=1)
    out["time_to_goal_s"] = time_to_goal(t, goal_error, GOAL_TOLERANCE_M)
    during = t <= task_duration_s
    deviation = np.linalg.norm(tcp[during] - ref[during], axis=1)
    out["path_deviation_m"] = {
        "max": float(deviation.max()) if deviation.size else None,
        "rms": float(np.sqrt(np.mean(deviation**2))) if deviation.size else None,
    }
    qd = cycles["qd"]
    out["peak_joint_speed"] = float(np.abs(qd).max())
    # Near an obstacle by the emulator's clearance (the truth), else the
    # controller's own distance where the truth is not known.
    near_by = cycles.get("clearance", cycles.get("d_min", np.full(t.size, np.inf)))
    near = np.nan_to_num(near_by, nan=np.inf) < NEAR_M
    out["peak_joint_speed_near"] = float(np.abs(qd[near]).max()) if near.any() else None
    law = _cap_law(summary, robot)
    out["cap_excess_rad_s"] = (
        None
        if law is None or "clearance" not in cycles
        else cap_excess(qd, cycles["clearance"], law)
    )
    dt = np.diff(t)
    ok = dt > 0
    if ok.sum() >= 3:  # noqa: PLR2004 (three samples for a second difference)
        qdd = np.diff(qd, axis=0)[ok] / dt[ok, None]
        jerk = np.diff(qdd, axis=0) / dt[ok][1:, None]
        out["peak_jerk"] = percentile(np.abs(jerk).max(axis=1).tolist(), 99)
    else:
        out["peak_jerk"] = None
    return out


def _load_cycles(path: Path) -> dict[str, np.ndarray[Any, Any]]:
    if not path.exists():
        return {"t": np.zeros(0)}
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def _worst(values: list[Any], pick: Any) -> Any:
    known = [v for v in values if v is not None]
    return pick(known) if known else None


def cell_metrics(
    run_dir: Path, summary: dict[str, Any], duration: float, margin_m: float
) -> dict[str, Any]:
    """The metrics of a cell run: each arm's, then the worst over the arms.

    Clearance (any obstacle, the other arms included), intrusion, jerk, speed,
    deviation, compute and latency take the worst arm; ``goal_reached`` needs
    every arm; ``time_to_goal_s`` is the last arm's (None if one never got
    there); contacts add up over the arms' emulators.
    """
    per_arm = []
    for name, arm in (summary.get("arms") or {}).items():
        arm_summary = {
            **arm,
            "goal_reached": arm.get("goal_reached"),
            "final_position_error_m": arm.get("final_position_error_m"),
        }
        cycles = _load_cycles(run_dir / name / "cycles.npz")
        per_arm.append(
            run_metrics(
                cycles,
                arm_summary,
                task_duration_s=duration,
                margin_m=margin_m,
                robot=_arm_robot(run_dir / name),
            )
        )
    if not per_arm:
        return run_metrics({"t": np.zeros(0)}, {}, task_duration_s=duration)
    ttg = [m["time_to_goal_s"] for m in per_arm]
    return {
        "min_clearance_m": _worst([m["min_clearance_m"] for m in per_arm], min),
        "intrusion_m": _worst([m["intrusion_m"] for m in per_arm], max),
        "contacts": sum(m["contacts"] or 0 for m in per_arm),
        "min_self_clearance_m": _worst(
            [m["min_self_clearance_m"] for m in per_arm], min
        ),
        "self_contacts": _worst([m["self_contacts"] for m in per_arm], sum),
        "goal_reached": all(m["goal_reached"] for m in per_arm),
        "final_error_m": _worst([m["final_error_m"] for m in per_arm], max),
        "time_to_goal_s": None if None in ttg else max(ttg),
        "path_deviation_m": {
            k: _worst([m["path_deviation_m"][k] for m in per_arm], max)
            for k in ("max", "rms")
        },
        "peak_joint_speed": _worst([m["peak_joint_speed"] for m in per_arm], max),
        "peak_jerk": _worst([m["peak_jerk"] for m in per_arm], max),
        "compute_us": {
            k: _worst([m["compute_us"][k] for m in per_arm], max)
            for k in ("p50", "p99")
        },
        "latency_us": {
            k: _worst([m["latency_us"][k] for m in per_arm], max)
            for k in ("p50", "p99")
        },
        "watchdog_trips": sum(m["watchdog_trips"] or 0 for m in per_arm),
        "stale_cycles": sum(m["stale_cycles"] or 0 for m in per_arm),
        "blocked_s": _worst([m["blocked_s"] for m in per_arm], max),
        "blocked_episodes": _worst([m["blocked_episodes"] for m in per_arm], sum),
        "stalled_episodes": _worst([m["stalled_episodes"] for m in per_arm], sum),
        "chatter_reversals_per_s": _worst(
            [m["chatter_reversals_per_s"] for m in per_arm], max
        ),
        "peak_joint_speed_near": _worst(
            [m["peak_joint_speed_near"] for m in per_arm], max
        ),
        "cap_excess_rad_s": _worst([m["cap_excess_rad_s"] for m in per_arm], max),
    }


def _arm_robot(arm_dir: Path) -> str | None:
    """The robot one arm of a cell ran (its controller summary's scenario file)."""
    try:
        summary = json.loads((arm_dir / "controller_summary.json").read_text("utf-8"))
        return load_scenario(summary["config"]["controller"]["scenario"]).robot
    except (OSError, ValueError, KeyError, TypeError, ScenarioError):
        return None


def _row(
    spec: RunSpec,
    robot: str,
    run_dir: Path,
    summary: dict[str, Any],
    *,
    duration: float,
    margin_m: float,
) -> dict[str, Any]:
    row: dict[str, Any] = {
        "strategy": spec.strategy,
        "robot": robot,
        "scenario": spec.scenario,
        "mode": spec.mode,
        "safety": spec.safety,
        "rep": spec.rep,
        "exit_code": summary.get("controller_exit_code"),
        "run_dir": str(run_dir),
    }
    if spec.scenario.startswith(CELL_PREFIX):
        row["exit_code"] = max(
            (summary.get("exit_codes") or {"?": None}).values(),
            key=lambda c: -1 if c is None else abs(c),
        )
        row.update(cell_metrics(run_dir, summary, duration, margin_m))
    else:
        cycles = _load_cycles(run_dir / "cycles.npz")
        row.update(
            run_metrics(
                cycles,
                summary,
                task_duration_s=duration,
                margin_m=margin_m,
                robot=robot,
            )
        )
    return {k: row.get(k) for k in ROW_KEYS}


def _fmt(value: Any, scale: float = 1.0, digits: int = 1) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value * scale:.{digits}f}"


def _reported(row: dict[str, Any]) -> bool:
    """Whether a run said, while it ran, that its task was blocked or stalled."""
    return bool(row.get("blocked_episodes")) or bool(row.get("stalled_episodes"))


def _overview(rows: Sequence[dict[str, Any]]) -> list[str]:
    """One line per strategy and layer setting, over every scenario, mode and rep.

    ``said only at the end``: runs that missed the goal without reporting
    the task blocked or its arrival stalled while they ran (the controller's
    last line still says so: ``task_outcome`` ``short``). ``q̇ over the speed
    cap``: the worst ``cap_excess_rad_s`` (negative: every run stayed under
    the cap by at least that much).
    """
    lines = [
        "| strategy | safety layer | runs | runs with contact | contacts "
        "| goal reached | missed: blocked or stalled (said while running) "
        "| missed: said only at the end "
        "| min clearance mm | peak q̇ near obstacle rad/s "
        "| q̇ over the speed cap rad/s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    keys = dict.fromkeys((r["strategy"], bool(r.get("safety", True))) for r in rows)
    for strategy, safety in keys:
        block = [
            r for r in rows
            if r["strategy"] == strategy and bool(r.get("safety", True)) is safety
        ]  # fmt: skip
        contacts = [
            int(r["contacts"] or 0) + int(r["self_contacts"] or 0) for r in block
        ]
        goals = sum(bool(r["goal_reached"]) for r in block)
        blocked = sum(not r["goal_reached"] and _reported(r) for r in block)
        silent = sum(not r["goal_reached"] and not _reported(r) for r in block)
        clearance = _worst([r["min_clearance_m"] for r in block], min)
        near = _worst([r.get("peak_joint_speed_near") for r in block], max)
        over = _worst([r.get("cap_excess_rad_s") for r in block], max)
        lines.append(
            f"| {strategy} | {'on' if safety else 'off'} | {len(block)} "
            f"| {sum(c > 0 for c in contacts)} | {sum(contacts)} "
            f"| {goals}/{len(block)} | {blocked} | {silent} "
            f"| {_fmt(clearance, 1e3)} | {_fmt(near, 1, 2)} | {_fmt(over, 1, 3)} |"
        )
    return lines


def _cell(block: Sequence[dict[str, Any]]) -> str:
    """One grid cell: the worst clearance [mm] and marks, over the runs given.

    ``✗`` at least one run touched (an obstacle, itself or the other arm),
    ``✓`` every run reached the goal, ``b`` a run that missed it reported the
    task blocked or stalled; several runs: ``goals/runs`` instead of ``✓``.
    """
    if not block:
        return ""
    clearance = _worst([r["min_clearance_m"] for r in block], min)
    touched = any(int(r["contacts"] or 0) + int(r["self_contacts"] or 0) for r in block)
    goals = sum(bool(r["goal_reached"]) for r in block)
    said = any(not r["goal_reached"] and _reported(r) for r in block)
    text = _fmt(clearance, 1e3, 0)
    if touched:
        text += " ✗"
    if len(block) == 1:
        text += " ✓" if goals else ""
    else:
        text += f" {goals}/{len(block)}"
    return text + (" b" if said else "")


def _grid(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Scenario by strategy, layer on / off side by side (every mode and rep).

    A cell reads ``on / off``: each the worst ground-truth clearance in mm
    (for ``self_collision`` too: the obstacle clearance; ``✗`` includes self
    contacts), then the marks of :func:`_cell`.
    """
    strategies = list(dict.fromkeys(r["strategy"] for r in rows))
    lines = [
        "| scenario (robot) | " + " | ".join(f"`{s}`" for s in strategies) + " |",
        "|---|" + "---|" * len(strategies),
    ]
    for scenario in dict.fromkeys(r["scenario"] for r in rows):
        block = [r for r in rows if r["scenario"] == scenario]
        cells = []
        for strategy in strategies:
            mine = [r for r in block if r["strategy"] == strategy]
            on = _cell([r for r in mine if bool(r.get("safety", True))])
            off = _cell([r for r in mine if not bool(r.get("safety", True))])
            cells.append(f"{on} / {off}" if off else on)
        name = scenario.removeprefix(CELL_PREFIX)
        lines.append(f"| {name} ({block[0]['robot']}) | " + " | ".join(cells) + " |")
    return lines


def write_markdown(
    rows: Sequence[dict[str, Any]], path: Path, planned: int | None = None
) -> None:
    """``compare.md``: the overview, the grid, then a table per scenario.

    ``planned``: the runs the comparison asked for, when the rows are only
    part of them (``--report-only`` on one stopped early): the page says so.
    """
    partial = (
        [f"Part of a comparison: {len(rows)} of its {planned} runs.", ""]
        if planned is not None and planned != len(rows)
        else []
    )
    lines = [
        "# Strategy comparison",
        "",
        *partial,
        "## Overview",
        "",
        *_overview(rows),
        "",
        "## Scenario by strategy (layer on / off)",
        "",
        *_grid(rows),
        "",
    ]
    for scenario in dict.fromkeys(r["scenario"] for r in rows):
        block = [r for r in rows if r["scenario"] == scenario]
        lines += [
            f"## {scenario} ({block[0]['robot']})",
            "",
            "| strategy | mode | layer | rep | min clearance mm | intrusion mm "
            "| contacts | self clearance mm / contacts | goal | blocked s "
            "| time to goal s | path dev max / rms mm | peak q̇ rad/s "
            "| chatter /s | jerk p99 rad/s³ | compute p50/p99 µs |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in block:
            dev = r["path_deviation_m"] or {}
            comp = r["compute_us"] or {}
            lines.append(
                f"| {r['strategy']} | {r['mode']} "
                f"| {'on' if r.get('safety', True) else 'off'} | {r.get('rep', 1)} "
                f"| {_fmt(r['min_clearance_m'], 1e3)} "
                f"| {_fmt(r['intrusion_m'], 1e3)} | {r['contacts']} "
                f"| {_fmt(r['min_self_clearance_m'], 1e3)} / {r['self_contacts']} "
                f"| {'yes' if r['goal_reached'] else 'no'} "
                f"| {_fmt(r.get('blocked_s'), 1, 1)} "
                f"| {_fmt(r['time_to_goal_s'], 1, 2)} "
                f"| {_fmt(dev.get('max'), 1e3)} / {_fmt(dev.get('rms'), 1e3)} "
                f"| {_fmt(r['peak_joint_speed'], 1, 2)} "
                f"| {_fmt(r.get('chatter_reversals_per_s'), 1, 1)} "
                f"| {_fmt(r['peak_jerk'], 1, 0)} "
                f"| {_fmt(comp.get('p50'), 1, 0)} / {_fmt(comp.get('p99'), 1, 0)} |"
            )
        lines.append("")
    path.write_text("\n".join(lines), encoding="utf-8")


def write_plots(
    rows: Sequence[dict[str, Any]], out: Path, margin_m: float = DEFAULT_MARGIN_M
) -> list[Path]:
    """Grouped bars per scenario, one bar per strategy (mode I if present)."""
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    strategies = list(dict.fromkeys(r["strategy"] for r in rows))
    written = []

    def value(scenario: str, strategy: str, key: str, sub: str | None) -> float:
        for r in rows:
            if r["scenario"] == scenario and r["strategy"] == strategy:
                v = r[key] if sub is None else (r[key] or {}).get(sub)
                return math.nan if v is None else float(v)
        return math.nan

    panels = (
        (
            "clearance.png",
            "min_clearance_m",
            None,
            1e3,
            "min ground-truth clearance [mm]",
        ),
        ("compute.png", "compute_us", "p99", 1.0, "compute p99 [µs]"),
        ("time_to_goal.png", "time_to_goal_s", None, 1.0, "time to goal [s]"),
    )
    width = 0.8 / max(1, len(strategies))
    x = np.arange(len(scenarios))
    for name, key, sub, scale, label in panels:
        fig, ax = plt.subplots(
            figsize=(max(8, 1.3 * len(scenarios)), 4.5), constrained_layout=True
        )
        for i, strategy in enumerate(strategies):
            ys = [value(s, strategy, key, sub) * scale for s in scenarios]
            ax.bar(
                x + (i - (len(strategies) - 1) / 2) * width, ys, width, label=strategy
            )
        if key == "min_clearance_m":
            ax.axhline(0.0, color="k", lw=0.8)
            ax.axhline(
                DEFAULT_MARGIN_M * 1e3, color="r", lw=0.8, ls="--", label="margin"
            )
        ax.set_xticks(x, scenarios, rotation=20, ha="right")
        ax.set(ylabel=label)
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=8, ncols=min(4, len(strategies) + 1))
        path = out / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


ROW_FILE: Final = "row.json"
"""Each finished run's row, in its run directory: what ``--resume`` keeps."""
_REPO: Final = Path(__file__).resolve().parents[1]
_EXPORT_DIGITS: Final = 6
"""Significant digits of the floats :func:`export_rows` writes."""

Planned = tuple[RunSpec, str, float]
"""A run of the comparison: its spec, robot name and task duration [s]."""
RunOne = Callable[[RunSpec, Path], dict[str, Any]]
"""Runs one spec into a directory and returns the run's summary."""


def plan(
    available: Sequence[tuple[str, str, float]],
    strategies: Sequence[str],
    modes: Sequence[str],
    settings: Sequence[bool],
    repeats: int,
) -> list[Planned]:
    """Every run of the comparison, in the order they are run.

    Repetition outermost, then mode: a comparison cut short (hours of
    runs) holds whole repetitions of whole modes. The layer on and off of a
    cell run back to back, so each pair meets the same machine load.

    Args:
        available: ``(scenario, robot, duration_s)`` of each scenario.
        strategies: Strategy names.
        modes: Avoidance modes.
        settings: Safety layer settings (True: on).
        repeats: Repetitions of each cell, >= 1.
    """
    return [
        (RunSpec(name, strategy, mode, safety, rep), robot, duration)
        for rep in range(1, repeats + 1)
        for mode in modes
        for name, robot, duration in available
        for strategy in strategies
        for safety in settings
    ]


def _write_json(path: Path, value: Any) -> None:
    """Write JSON through a temporary file, so a reader never sees half of it."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(value, fh, indent=2)
        fh.write("\n")
    tmp.replace(path)


def _finished_row(run_dir: Path) -> dict[str, Any] | None:
    """The row a finished run left, or None (never run, cut short, unreadable)."""
    try:
        row = json.loads((run_dir / ROW_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return row if isinstance(row, dict) else None


def _read_summary(run_dir: Path) -> dict[str, Any] | None:
    """A finished run's merged ``summary.json``, or None."""
    try:
        summary = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return summary if isinstance(summary, dict) else None


def code_revision(repo: Path = _REPO) -> str | None:
    """The git commit the code runs from: 12 hex digits.

    ``+dirty`` follows with local changes to tracked files; None outside a git
    checkout (a row then does not say which code ran it).
    """

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", "-C", str(repo), *args],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()

    try:
        head = git("rev-parse", "--short=12", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{head}+dirty" if dirty else head


def _rounded(value: Any, digits: int = _EXPORT_DIGITS) -> Any:
    """``value`` with every float to ``digits`` significant digits (nested)."""
    if isinstance(value, float):
        return float(f"{value:.{digits}g}") if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _rounded(v, digits) for k, v in value.items()}
    if isinstance(value, list):
        return [_rounded(v, digits) for v in value]
    return value


def export_rows(rows: Sequence[dict[str, Any]], path: Path) -> None:
    """Write ``rows`` as JSON lines, one run a line, for :func:`read_rows`.

    Floats keep :data:`_EXPORT_DIGITS` significant digits and ``run_dir`` (a
    path on the machine that ran it) is left out: a compact record of a
    comparison that a later one goes on from (``--seed``), or that a table in
    the docs is checked against.
    """
    with open(path, "w", encoding="utf-8") as fh:
        for row in rows:
            kept = {k: v for k, v in row.items() if k != "run_dir"}
            fh.write(json.dumps(_rounded(kept), separators=(",", ":")) + "\n")


def read_rows(path: Path) -> dict[str, dict[str, Any]]:
    """Rows of an earlier comparison by run label: ``compare.json`` or JSON lines.

    Raises:
        ValueError: The file holds something else (the line or entry said).
    """
    text = path.read_text(encoding="utf-8")
    stripped = text.lstrip()
    if stripped.startswith("["):
        entries = json.loads(text)
    else:
        entries = []
        for n, line in enumerate(text.splitlines(), 1):
            if line.strip():
                try:
                    entries.append(json.loads(line))
                except ValueError as exc:
                    raise ValueError(f"{path}:{n}: not JSON: {exc}") from None
    rows: dict[str, dict[str, Any]] = {}
    for n, row in enumerate(entries, 1):
        try:
            spec = RunSpec(
                str(row["scenario"]),
                str(row["strategy"]),
                str(row["mode"]),
                bool(row.get("safety", True)),
                int(row.get("rep", 1)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(
                f"{path}: row {n} is not a comparison row: {exc}"
            ) from None
        rows[spec.label] = row
    return rows


def run_all(
    specs: Sequence[Planned],
    out: Path,
    run_one: RunOne,
    *,
    margin_m: float = DEFAULT_MARGIN_M,
    resume: bool = False,
    report_only: bool = False,
    commit: str | None = None,
    seeded: dict[str, dict[str, Any]] | None = None,
    status_stream: IO[str] = sys.stdout,
) -> list[dict[str, Any]]:
    """Run the planned runs into ``out`` and return their rows, in plan order.

    Each run's row goes to ``<run>/row.json`` and ``out/compare.json`` is
    rewritten after every run, so a comparison stopped at any point (it takes
    hours) has every finished run on disk. With ``resume`` the runs that
    already have a row are not run again: their row is derived anew from the
    run's own files (``summary.json``, ``cycles.npz``), so metrics added since
    cover them too (the stored row where the summary is missing); a run
    directory without a row (a run cut short) is emptied and run again.

    Args:
        specs: The plan (:func:`plan`).
        out: The comparison's directory.
        run_one: Runs one spec (:func:`_launch_spec`; tests pass a fake).
        margin_m: The clearance margin of the metrics [m].
        resume: Keep the finished runs already in ``out``.
        report_only: Only the finished runs (as ``resume``), none run: their
            rows, for a report of a comparison stopped early.
        commit: The code the runs run (:func:`code_revision`), kept in each
            new row as ``commit``; a comparison resumed on other code says so.
        seeded: Rows of runs made elsewhere, by label (:func:`read_rows`): a
            planned run with one is not run (unless ``out`` holds it), its
            row is taken as it is.
        status_stream: Where the progress line goes.
    """
    rows: list[dict[str, Any]] = []
    ran = 0
    ran_s = 0.0
    for i, (spec, robot, duration) in enumerate(specs, 1):
        run_dir = out / spec.label
        kept = _finished_row(run_dir) if resume or report_only else None
        if kept is not None:
            summary = _read_summary(run_dir)
            if summary is not None:
                kept = {
                    **_row(
                        spec,
                        robot,
                        run_dir,
                        summary,
                        duration=duration,
                        margin_m=margin_m,
                    ),
                    "commit": kept.get("commit"),  # the code that ran it
                }
            rows.append(kept)
            continue
        if seeded is not None and spec.label in seeded:
            rows.append(seeded[spec.label])
            continue
        if report_only:
            continue
        if run_dir.exists():
            shutil.rmtree(run_dir)
        started = time.monotonic()
        try:
            summary = run_one(spec, run_dir)
        except (RuntimeError, OSError) as exc:
            summary = {"controller_exit_code": None, "error": str(exc)}
        row = _row(spec, robot, run_dir, summary, duration=duration, margin_m=margin_m)
        row["commit"] = commit
        run_dir.mkdir(parents=True, exist_ok=True)
        _write_json(run_dir / ROW_FILE, row)
        rows.append(row)
        _write_json(out / "compare.json", rows)
        took = time.monotonic() - started
        ran += 1
        ran_s += took
        left_s = ran_s / ran * (len(specs) - i)
        print(
            f"[{i}/{len(specs)}] {spec.label}: "
            f"clearance {_fmt(row['min_clearance_m'], 1e3)} mm, contacts "
            f"{row['contacts']}, goal {'yes' if row['goal_reached'] else 'no'}, "
            f"compute p99 {_fmt((row['compute_us'] or {}).get('p99'), 1, 0)} µs "
            f"({took:.0f} s, about {left_s / 60:.0f} min left)",
            file=status_stream,
            flush=True,
        )
    _write_json(out / "compare.json", rows)
    return rows


def _launch_spec(spec: RunSpec, run_dir: Path) -> dict[str, Any]:
    """One networked run of ``spec`` (a single arm or a cell), its summary."""
    if spec.scenario.startswith(CELL_PREFIX):
        return run_cell(
            CellOptions(
                cell=spec.scenario.removeprefix(CELL_PREFIX),
                mode=spec.mode,
                strategy=spec.strategy,
                out=str(run_dir),
                controller_args=spec.controller_args,
            ),
            status_stream=io.StringIO(),
        )
    return launch(
        RunOptions(
            scenario=spec.scenario,
            mode=spec.mode,
            strategy=spec.strategy,
            out=str(run_dir),
            plots=False,
            controller_args=spec.controller_args,
        ),
        status_stream=io.StringIO(),
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run the comparison; 0 when every run ran (whatever its outcome)."""
    p = argparse.ArgumentParser(
        prog="python -m deploy.compare",
        description="Run every avoidance strategy on the comparison scenarios "
        "(networked, through the emulator and the feed) and write compare.json, "
        "compare.md and plots.",
        epilog="examples:\n"
        "  python -m deploy.compare                         # everything, mode I\n"
        "  python -m deploy.compare --scenarios case2,case3 --strategies "
        "clik_repulsive\n"
        "  python -m deploy.compare --modes I,II,III --out /tmp/cmp\n"
        "  python -m deploy.compare --modes I,II,III --out /tmp/cmp --resume"
        "   # go on after a stop\n",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--scenarios", help="comma list (default: the comparison set)")
    p.add_argument("--strategies", help="comma list (default: every registered)")
    p.add_argument("--modes", default="I", help="comma list of I, II, III (I)")
    p.add_argument(
        "--safety",
        choices=("on", "off", "both"),
        default="both",
        help="the controllers' safety layer: on, off (the raw methods) or both "
        "side by side (default)",
    )
    p.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="runs of each cell (the blocked-path outcomes are chaotic; "
        "make compare uses 3)",
    )
    p.add_argument("--margin", type=float, default=DEFAULT_MARGIN_M, help="[m]")
    p.add_argument("--out", metavar="DIR", help="default runs/compare/<timestamp>")
    p.add_argument(
        "--resume",
        action="store_true",
        help="--out DIR holds part of this comparison (one stopped early): keep "
        "its finished runs, run the rest",
    )
    p.add_argument(
        "--report-only",
        action="store_true",
        help="--out DIR holds part of this comparison: write compare.md and the "
        "plots from its finished runs, run nothing",
    )
    p.add_argument(
        "--seed",
        action="append",
        default=[],
        metavar="FILE",
        help="rows of runs made before, elsewhere (a compare.json or an "
        "--export file; repeatable): those runs are not run again",
    )
    p.add_argument(
        "--export",
        metavar="FILE",
        help="also write the rows as JSON lines (compact, no machine paths)",
    )
    p.add_argument("--runs-root", default="runs/compare", metavar="DIR")
    p.add_argument("--log-level", default="WARNING")
    args = p.parse_args(argv)
    if (args.resume or args.report_only) and not args.out:
        p.error("--resume and --report-only need --out DIR, the comparison")
    if args.repeats < 1:
        p.error("--repeats must be >= 1")
    logging.basicConfig(level=args.log_level, format="%(levelname)s %(message)s")
    scenarios = args.scenarios.split(",") if args.scenarios else list(COMPARISON_SET)
    strategies = args.strategies.split(",") if args.strategies else list_strategies()
    modes = args.modes.split(",")
    out = Path(args.out) if args.out else stamped_dir(args.runs_root)
    out.mkdir(parents=True, exist_ok=True)
    available = []
    skipped = []
    for name in scenarios:
        try:
            if name.startswith(CELL_PREFIX):
                cell = load_cell(name.removeprefix(CELL_PREFIX))
                arms = [a.scenario for a in cell.arms]
                robot = "+".join(a.robot for a in arms)
                available.append((name, robot, max(a.duration_s for a in arms)))
                continue
            scenario = load_scenario(name)
        except ScenarioError as exc:  # CellError is one
            skipped.append({"scenario": name, "reason": str(exc)})
            print(f"skip {name}: {exc}")  # noqa: T201
            continue
        available.append((name, scenario.robot, scenario.duration_s))
    seeded: dict[str, dict[str, Any]] = {}
    for seed in args.seed:
        try:
            seeded.update(read_rows(Path(seed)))
        except (OSError, ValueError) as exc:
            p.error(f"--seed {seed}: {exc}")
    settings = {"on": (True,), "off": (False,), "both": (True, False)}[args.safety]
    specs = plan(available, strategies, modes, settings, args.repeats)
    rows = run_all(
        specs,
        out,
        _launch_spec,
        margin_m=args.margin,
        resume=args.resume,
        report_only=args.report_only,
        commit=code_revision(),
        seeded=seeded,
    )
    if args.export:
        export_rows(rows, Path(args.export))
    if skipped:
        with open(out / "skipped.json", "w", encoding="utf-8") as fh:
            json.dump(skipped, fh, indent=2)
    write_markdown(rows, out / "compare.md", planned=len(specs))
    if rows:
        write_plots(rows, out, args.margin)
    if args.out is None:
        link_latest(out, Path(args.runs_root))
    print(f"wrote {out / 'compare.md'}")  # noqa: T201
    return 0


if __name__ == "__main__":
    sys.exit(main())
