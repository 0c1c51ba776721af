"""A fault matrix of whole closed-loop runs through :mod:`deploy.faultproxy`.

``python -m deploy.faults [--scenario case2] [--transport tcp] [--out DIR]``
runs the scenario once per fault case through the launcher (emulator, feed,
controller, and the proxy between controller and emulator), collects what the
loop and the robot saw, and writes ``faults.json`` (one row per case),
``faults.md`` (a table) and ``faults.png`` (latency and safety events per
case) to ``runs/faults/<timestamp>/`` (``runs/faults/latest`` points at it).

The cases: baseline (direct, no proxy), the proxy with no faults, delay 1 ms,
delay 2 ms + jitter 1 ms, a 50 ms stall every 2 s, one stall of 300 ms (30
times the 10 ms watchdog) in both directions and in the commands' only (the
controller keeps receiving states, so ``cycles.npz`` shows the watchdog's
deceleration), and over UDP a direct baseline and 1 % / 10 %
loss. Delays and stalls apply to both directions, as netem on ``lo`` would:
the round trip grows by twice the delay. Stall times count from the
scenario's start (the launcher gives the proxy the start gate's instant), so
the 300 ms stall at 2 s falls mid-path in case 2, however long the processes
took to get ready.

The proxy's own added latency (every fault off) is a benchmark:
``python tests/bench/bench_faultproxy.py``.

Each row also gives the largest joint speed and acceleration measured from
``cycles.npz`` (consecutive states, robot clock) against the UR5e limits, the
load average when the run started (other work on this 2-core VM moves every
figure) and the proxy's own counts (forwarded, dropped, retransmitted,
stalled; added delay and release error p99).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Final

import numpy as np

from deploy.launcher import RunOptions, launch
from deploy.rundir import link_latest, read_json, stamped_dir
from protocol.world.robots import get_description

__all__ = [
    "FaultCase",
    "default_cases",
    "main",
    "motion_limits",
    "run_matrix",
]

log = logging.getLogger(__name__)

STALL_AT_S: Final = 2.0
"""When the one long stall starts [s of scenario time]: mid-path in case 2."""
UR5E: Final = get_description("ur5e")


@dataclass(frozen=True, slots=True)
class FaultCase:
    """One run of the matrix.

    Attributes:
        name: Row label.
        transport: ``tcp`` or ``udp``.
        proxy_args: Flags for the proxy; None = no proxy (direct).
    """

    name: str
    transport: str
    proxy_args: tuple[str, ...] | None


def default_cases(transport: str = "tcp") -> list[FaultCase]:
    """The matrix: ``transport`` for the delay and stall rows; loss is UDP."""
    stall_at = ("--stall-ms", "300", "--stall-at-s", str(STALL_AT_S))
    cases = [
        FaultCase("baseline (direct)", transport, None),
        FaultCase("proxy, no faults", transport, ()),
        FaultCase("delay 1 ms", transport, ("--delay-ms", "1")),
        FaultCase(
            "delay 2 ms + jitter 1 ms",
            transport,
            ("--delay-ms", "2", "--jitter-ms", "1"),
        ),
        FaultCase(
            "stall 50 ms every 2 s",
            transport,
            ("--stall-ms", "50", "--stall-every-s", "2"),
        ),
        FaultCase("stall 300 ms once", transport, stall_at),
        FaultCase(
            "stall 300 ms once, commands only",
            transport,
            tuple(f"up:{a}" if a[0].isdigit() else a for a in stall_at),
        ),
    ]
    if transport == "tcp":
        cases.append(FaultCase("udp baseline (direct)", "udp", None))
    # Loss from the first datagram on: the controller resends setup requests.
    cases += [
        FaultCase("udp loss 1 %", "udp", ("--loss", "0.01")),
        FaultCase("udp loss 10 %", "udp", ("--loss", "0.1")),
    ]
    return cases


def motion_limits(cycles_path: Path) -> dict[str, float | None]:
    """Largest measured joint speed [rad/s] and acceleration [rad/s²] of a run.

    From ``cycles.npz``: ``qd`` (measured) differenced between consecutive
    cycles over the robot-clock time ``t``; also the last cycle's speed.
    """
    if not cycles_path.exists():
        return {"qd_max": None, "qdd_max": None, "qd_last": None}
    with np.load(cycles_path) as data:
        t = data["t"]
        qd = data["qd"]
    if len(t) < 2:  # noqa: PLR2004
        return {"qd_max": None, "qdd_max": None, "qd_last": None}
    dt = np.diff(t)
    ok = dt > 0
    qdd = np.abs(np.diff(qd, axis=0))[ok] / dt[ok, None]
    return {
        "qd_max": float(np.abs(qd).max()),
        "qdd_max": float(qdd.max()) if qdd.size else None,
        "qd_last": float(np.abs(qd[-1]).max()),
    }


def _p(stats: Any, key: str) -> float | None:
    return None if not isinstance(stats, dict) else stats.get(key)


def _row(case: FaultCase, summary: dict[str, Any], run_dir: Path) -> dict[str, Any]:
    proxy = read_json(run_dir / "proxy_summary.json")
    directions = proxy.get("directions", {})
    row: dict[str, Any] = {
        "case": case.name,
        "transport": case.transport,
        "proxy_args": list(case.proxy_args) if case.proxy_args is not None else None,
        "run_dir": str(run_dir),
        "controller_exit_code": summary.get("controller_exit_code"),
        "proxy_exit_code": summary.get("proxy_exit_code"),
        "loop_hz": summary.get("loop_hz_mean"),
        "latency_p50_us": _p(summary.get("latency_us"), "p50"),
        "latency_p99_us": _p(summary.get("latency_us"), "p99"),
        "latency_max_us": _p(summary.get("latency_us"), "max"),
        "compute_p50_us": _p(summary.get("compute_us"), "p50"),
    }
    for key in (
        "late_commands",
        "lost_commands",
        "reordered_commands",
        "commands_received",
        "watchdog_trips",
        "rejected_commands",
        "stale_cycles",
        "skipped_states",
        "deadline_misses",
        "robot_tick_overruns",
        "min_clearance_m",
        "contacts",
        "goal_reached",
        "final_position_error_m",
        "robot_at_rest_at_exit",
        "protective_stop",
        "stopped_by",
    ):
        row[key] = summary.get(key)
    motion = motion_limits(run_dir / "cycles.npz")
    row.update(motion)
    qd, qdd = motion["qd_max"], motion["qdd_max"]
    row["within_limits"] = (
        None
        if qd is None or qdd is None
        else bool(
            qd <= max(UR5E.qd_max) * (1 + 1e-9)
            and qdd <= max(UR5E.qdd_max) * (1 + 1e-6)
        )
    )
    for d in ("up", "down"):
        s = directions.get(d, {})
        for key in ("forwarded", "dropped", "retransmitted", "stalled", "stalls"):
            row[f"proxy_{d}_{key}"] = s.get(key)
        row[f"proxy_{d}_added_p50_us"] = _p(s.get("added_delay_us"), "p50")
        row[f"proxy_{d}_added_p99_us"] = _p(s.get("added_delay_us"), "p99")
        row[f"proxy_{d}_release_error_p99_us"] = _p(s.get("release_error_us"), "p99")
    return row


def run_matrix(
    cases: Sequence[FaultCase],
    out: Path,
    *,
    scenario: str = "case2",
    mode: str = "I",
    status_stream: IO[str] = sys.stdout,
) -> list[dict[str, Any]]:
    """Run every case (one full closed-loop run each); returns the rows."""
    rows = []
    for i, case in enumerate(cases):
        run_dir = out / f"{i:02d}-{_slug(case.name)}"
        proxy_args = None
        if case.proxy_args is not None:
            proxy_args = (
                *case.proxy_args,
                "--summary",
                str(run_dir / "proxy_summary.json"),
            )
        options = RunOptions(
            scenario=scenario,
            mode=mode,
            transport=case.transport,
            out=str(run_dir),
            plots=False,
            proxy_args=proxy_args,
        )
        load = os.getloadavg()[0]
        started = time.monotonic()
        try:
            with open(os.devnull, "w") as discard:
                summary = launch(options, status_stream=discard)
        except (RuntimeError, OSError) as exc:  # a process did not start
            log.error("%s: %s", case.name, exc)
            summary = {"error": str(exc)}
        row = _row(case, summary, run_dir)
        row["load_avg_1min"] = round(load, 2)
        row["wall_s"] = round(time.monotonic() - started, 1)
        if "error" in summary:
            row["error"] = summary["error"]
        rows.append(row)
        status_stream.write(_status(i + 1, len(cases), row) + "\n")
        status_stream.flush()
    return rows


def _slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")


def _fmt(value: Any, spec: str = "") -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return format(value, spec)


def _status(i: int, n: int, row: dict[str, Any]) -> str:
    clearance = row["min_clearance_m"]
    return (
        f"[{i}/{n}] {row['case']}: {_fmt(row['loop_hz'], '.0f')} Hz, latency "
        f"p50/p99 {_fmt(row['latency_p50_us'], '.0f')}/"
        f"{_fmt(row['latency_p99_us'], '.0f')} µs, "
        f"late {_fmt(row['late_commands'])}, lost {_fmt(row['lost_commands'])}, "
        f"watchdog {_fmt(row['watchdog_trips'])}, contacts {_fmt(row['contacts'])}, "
        f"clearance {_fmt(None if clearance is None else clearance * 1e3, '.1f')} mm, "
        f"goal {_fmt(row['goal_reached'])}, "
        f"at rest {_fmt(row['robot_at_rest_at_exit'])}, "
        f"exit {_fmt(row['controller_exit_code'])} (load {row['load_avg_1min']})"
    )


_COLUMNS: Final = (
    ("case", "case", ""),
    ("transport", "transport", ""),
    ("loop Hz", "loop_hz", ".0f"),
    ("latency p50 [µs]", "latency_p50_us", ".0f"),
    ("latency p99 [µs]", "latency_p99_us", ".0f"),
    ("late", "late_commands", ""),
    ("lost", "lost_commands", ""),
    ("reordered", "reordered_commands", ""),
    ("watchdog trips", "watchdog_trips", ""),
    ("rejected", "rejected_commands", ""),
    ("stale cycles", "stale_cycles", ""),
    ("min clearance [mm]", "min_clearance_mm", ".1f"),
    ("contacts", "contacts", ""),
    ("goal", "goal_reached", ""),
    ("final error [mm]", "final_error_mm", ".2f"),
    ("at rest", "robot_at_rest_at_exit", ""),
    ("max qdd [rad/s²]", "qdd_max", ".1f"),
    ("within limits", "within_limits", ""),
    ("load", "load_avg_1min", ".2f"),
)


def write_table(rows: Sequence[dict[str, Any]], path: Path, title: str) -> None:
    """``faults.md``: one line per case, and the proxy's counts below."""
    lines = [f"# {title}", ""]
    lines.append("| " + " | ".join(c[0] for c in _COLUMNS) + " |")
    lines.append("|" + "---|" * len(_COLUMNS))
    for row in rows:
        view = dict(row)
        clearance = row.get("min_clearance_m")
        error = row.get("final_position_error_m")
        view["min_clearance_mm"] = None if clearance is None else clearance * 1e3
        view["final_error_mm"] = None if error is None else error * 1e3
        lines.append(
            "| " + " | ".join(_fmt(view.get(k), spec) for _, k, spec in _COLUMNS) + " |"
        )
    lines += [
        "",
        "Proxy counts per direction (up = commands, down = states): forwarded / "
        "dropped / retransmitted / stalled, added delay p99 and release error "
        "p99 [µs].",
        "",
        "| case | up | down | up added p99 | down added p99 | release error p99 |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        if row.get("proxy_args") is None:
            continue
        cells = []
        for d in ("up", "down"):
            cells.append(
                "/".join(
                    _fmt(row.get(f"proxy_{d}_{k}"))
                    for k in ("forwarded", "dropped", "retransmitted", "stalled")
                )
            )
        errors = [row.get(f"proxy_{d}_release_error_p99_us") for d in ("up", "down")]
        lines.append(
            f"| {row['case']} | {cells[0]} | {cells[1]} | "
            f"{_fmt(row.get('proxy_up_added_p99_us'), '.0f')} | "
            f"{_fmt(row.get('proxy_down_added_p99_us'), '.0f')} | "
            + " / ".join(_fmt(e, ".0f") for e in errors)
            + " |"
        )
    path.write_text("\n".join(lines) + "\n")


def plot_matrix(rows: Sequence[dict[str, Any]], path: Path, title: str) -> Path:
    """``faults.png``: robot-side latency p50/p99 per case, and safety events."""
    import matplotlib  # noqa: PLC0415 (only the matrix needs it)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    names = [r["case"] for r in rows]
    y = np.arange(len(rows))
    p50 = np.array([r.get("latency_p50_us") or np.nan for r in rows], dtype=float)
    p99 = np.array([r.get("latency_p99_us") or np.nan for r in rows], dtype=float)
    fig, (ax_l, ax_e) = plt.subplots(
        1, 2, figsize=(13, 0.55 * len(rows) + 2), constrained_layout=True
    )
    ax_l.barh(y + 0.2, p99 / 1e3, height=0.4, label="p99", color="tab:orange")
    ax_l.barh(y - 0.2, p50 / 1e3, height=0.4, label="p50", color="tab:blue")
    ax_l.set_xscale("log")
    ax_l.set_yticks(y, names)
    ax_l.invert_yaxis()
    ax_l.axvline(2.0, color="gray", lw=1, ls="--", label="one cycle (2 ms)")
    ax_l.axvline(10.0, color="red", lw=1, ls="--", label="watchdog (10 ms)")
    ax_l.set(xlabel="robot-side control latency [ms]", title="latency by fault")
    ax_l.grid(alpha=0.3, axis="x")
    ax_l.legend(loc="lower right", fontsize=8)
    series = (
        ("watchdog trips", "watchdog_trips"),
        ("lost commands / 10", "lost_commands"),
        ("late commands / 100", "late_commands"),
    )
    scale = {"watchdog_trips": 1.0, "lost_commands": 0.1, "late_commands": 0.01}
    for k, (label, key) in enumerate(series):
        values = [float(r.get(key) or 0) * scale[key] for r in rows]
        ax_e.barh(y + (k - 1) * 0.27, values, height=0.27, label=label)
    for i, r in enumerate(rows):
        ok = (
            r.get("contacts") == 0
            and r.get("goal_reached")
            and r.get("robot_at_rest_at_exit")
        )
        ax_e.annotate(
            "safe, goal" if ok else "CHECK",
            (0, i),
            xytext=(4, 0),
            textcoords="offset points",
            va="center",
            fontsize=8,
            color="green" if ok else "red",
        )
    ax_e.set_yticks(y, [""] * len(rows))
    ax_e.invert_yaxis()
    ax_e.set(xlabel="count (scaled)", title="degradation (contacts 0 = safe)")
    ax_e.grid(alpha=0.3, axis="x")
    ax_e.legend(loc="lower right", fontsize=8)
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ------------------------------------------------------------------ CLI
_EPILOG = """\
examples:
  python -m deploy.faults                        # case 2, TCP rows + UDP loss rows
  python -m deploy.faults --transport udp        # every row over UDP
  python -m deploy.faults --only delay --only stall

Writes runs/faults/<stamp>/faults.json, faults.md and faults.png (runs/faults/latest
points at the newest); each run's directory keeps its logs, cycles.npz and
proxy_summary.json. A run takes ~12 s; the default matrix ~2 min.
"""


def main(argv: Sequence[str] | None = None) -> int:
    """Run the fault matrix; 0 when every run was safe."""
    p = argparse.ArgumentParser(
        prog="python -m deploy.faults",
        description="Run a scenario under a matrix of network faults between "
        "controller and emulator, and tabulate how the loop degrades.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--scenario", default="case2", metavar="NAME|FILE")
    p.add_argument("--mode", default="I", choices=["I", "II", "III"])
    p.add_argument("--transport", default="tcp", choices=["tcp", "udp"])
    p.add_argument("--out", metavar="DIR", help="default runs/faults/<timestamp>")
    p.add_argument(
        "--only",
        action="append",
        default=[],
        metavar="TEXT",
        help="run only cases whose name contains TEXT (repeatable)",
    )
    p.add_argument("--log-level", default="WARNING")
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(levelname)s %(message)s")

    root = Path("runs") / "faults"
    out = Path(args.out) if args.out else stamped_dir(root)
    out.mkdir(parents=True, exist_ok=True)
    cases = [
        c
        for c in default_cases(args.transport)
        if not args.only or any(s in c.name for s in args.only)
    ]
    rows = run_matrix(cases, out, scenario=args.scenario, mode=args.mode)
    (out / "faults.json").write_text(json.dumps(rows, indent=2) + "\n")
    title = f"{args.scenario} mode {args.mode}: faults between controller and robot"
    write_table(rows, out / "faults.md", title)
    plot_matrix(rows, out / "faults.png", title)
    if not args.out:
        link_latest(out, root)
    print(f"wrote {out}/faults.json, faults.md, faults.png")  # noqa: T201
    safe = all(r.get("contacts") == 0 and r.get("robot_at_rest_at_exit") for r in rows)
    return 0 if safe else 1


if __name__ == "__main__":
    raise SystemExit(main())
