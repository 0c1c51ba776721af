"""``python -m deploy.soak``: the soak's command line."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from typing import Any, Final

from deploy.soak.analysis import WINDOW_MS
from deploy.soak.run import PROBE_THRESHOLD_US, SoakOptions, run_soak

__all__ = ["main"]

MIN_DURATION_S: Final = 5.0


def _brief(s: dict[str, Any]) -> str:
    """The verdict and the headline figures, four lines for the terminal."""
    m, p, lat = s["deadline_misses"], s["probe"], s["latency_us"]
    r = lat["robot_side_per_cycle"]
    procs = "; ".join(
        f"{n} RSS {v['rss_kib_start']}→{v['rss_kib_end']} KiB, "
        f"fds {v['fds_start']}→{v['fds_end']}"
        for n, v in s["processes"].items()
    )
    clearance = s["min_clearance_m"]
    return (
        f"soak {s['soak_dir']}: {'PASS' if s['verdict']['pass'] else 'FAIL'} "
        f"{s['verdict']['reasons']}\n"
        f"  {s['cycles']} cycles, {s['loop_hz'] or 0:.1f} Hz; misses {m['total']} "
        f"(ours {m['ours']}, during machine stalls {m['during_machine_stalls']}, "
        f"during CPU contention {m['during_cpu_contention']}); "
        f"probe stalls {p['stalls']} (≥10 ms: {p['stalls_over_10ms']}, "
        f"max {p['max_stall_ms']:.1f} ms)\n"
        f"  robot-side latency p50/p99/max {r['p50']:.0f}/{r['p99']:.0f}/"
        f"{r['max']:.0f} µs; lost {s['lost_commands']}, reordered "
        f"{s['reordered_commands']} of {s['commands_received']}; contacts "
        f"{s['contacts']}, min clearance "
        f"{'-' if clearance is None else f'{clearance * 1e3:.1f} mm'}\n"
        f"  {procs}\n"
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run a soak; 0 when the verdict is pass, 1 when fail, 2 on error."""
    p = argparse.ArgumentParser(
        prog="python -m deploy.soak",
        description="Run the whole loop on a scenario with moving obstacles for a "
        "long time beside a stall probe; write runs/soak/<stamp>/summary.json "
        "(misses ours vs the machine's, latency histograms, RSS and fds per "
        "process, lost/reordered commands, ground-truth clearance, a verdict).",
    )
    p.add_argument("--duration", type=float, default=600.0, help="run length [s]")
    p.add_argument("--scenario", default="moving_crowd", metavar="NAME|FILE")
    p.add_argument("--mode", default="I", choices=["I", "II", "III"])
    p.add_argument("--transport", default="tcp", choices=["tcp", "udp"])
    p.add_argument("--out", metavar="DIR", help="soak dir (default runs/soak/<stamp>)")
    p.add_argument("--runs-root", default="runs/soak", metavar="DIR")
    p.add_argument("--sample-interval", type=float, default=10.0, help="[s]")
    p.add_argument("--window-ms", type=float, default=WINDOW_MS, help="[ms]")
    p.add_argument(
        "--probe-threshold-us", type=int, default=PROBE_THRESHOLD_US, help="[µs]"
    )
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--log-level", default="INFO")
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(levelname)s %(message)s")
    if args.duration < MIN_DURATION_S or args.sample_interval <= 0:
        p.error("--duration must be >= 5 s and --sample-interval > 0")
    options = SoakOptions(
        duration_s=args.duration,
        scenario=args.scenario,
        mode=args.mode,
        transport=args.transport,
        out=args.out,
        runs_root=args.runs_root,
        sample_interval_s=args.sample_interval,
        window_ms=args.window_ms,
        probe_threshold_us=args.probe_threshold_us,
        plots=not args.no_plots,
    )
    try:
        summary = run_soak(options)
    except (RuntimeError, ValueError, OSError) as exc:
        logging.error("%s", exc)
        return 2
    sys.stdout.write(_brief(summary))
    return 0 if summary["verdict"]["pass"] else 1
