"""``python -m deploy`` (``swerve run``): the three processes on one scenario."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from collections.abc import Sequence
from typing import Final

from deploy.launcher import RunOptions, launch

__all__ = ["main"]

_EPILOG = """\
examples:
  python -m deploy                                  # case 2, mode I: the main job
  python -m deploy --scenario case3 --mode III
  python -m deploy --scenario my_cell.toml --transport udp --duration 20
  python -m deploy --controller-set stale_after_s=0.05 --out /tmp/run1
  python -m deploy --strategy null_space --strategy-set k_ca=8
  python -m deploy --view --duration 60             # with the live view on :8080

Writes <run>/summary.json, cycles.npz (per-cycle log), recording.mcap (the run
for Foxglove or PlotJuggler, docs/recording.md), joints.png, distance.png, path.png
and each process's log; runs/latest points at the newest run.
"""


EXIT_ROBOT_STOPPED: Final = 3
"""The controller's exit code when the robot stopped by itself; passed on."""


def main(argv: Sequence[str] | None = None) -> int:
    """Run one scenario end to end; 0 when it ran and stopped cleanly."""
    p = argparse.ArgumentParser(
        prog="python -m deploy",
        description="Start the robot emulator (the scenario's robot: UR5e or "
        "iiwa7), the obstacle feed and the avoidance controller on loopback for one "
        "scenario, show a status line, and write the run's summary, per-cycle log "
        "and plots.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--scenario", default="case2", metavar="NAME|FILE")
    p.add_argument("--mode", default="I", choices=["I", "II", "III"])
    p.add_argument("--strategy", default="clik_repulsive")
    p.add_argument("--transport", default="tcp", choices=["tcp", "udp"])
    p.add_argument("--duration", type=float, help="controller run length [s]")
    p.add_argument("--out", metavar="DIR", help="run directory (default runs/<stamp>)")
    p.add_argument("--runs-root", default="runs", metavar="DIR")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--config", metavar="FILE", help="deployment TOML for all three")
    for proc in ("controller", "emulator", "feed"):
        p.add_argument(
            f"--{proc}-set",
            action="append",
            default=[],
            metavar="KEY=VALUE",
            help=f"--set for the {proc} (repeatable)",
        )
    p.add_argument(
        "--strategy-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a parameter of the active strategy, for the controller (repeatable; "
        "the keys: docs/configuration.md)",
    )
    p.add_argument(
        "--safety",
        choices=("on", "off"),
        default="on",
        help="the controller's safety layer (default on); off runs the "
        "strategy's raw method",
    )
    p.add_argument(
        "--pin",
        action="store_true",
        help="pin the emulator and the controller to one CPU each (the first two "
        "this process may use); the feed stays where the kernel puts it",
    )
    p.add_argument(
        "--view",
        action="store_true",
        help="serve the live 3D view beside the run (open the printed address; "
        "`swerve view` attaches to a run started without it)",
    )
    p.add_argument(
        "--view-port", type=int, default=8080, help="the view's page port (0: any)"
    )
    p.add_argument("--log-level", default="INFO")
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(levelname)s %(message)s")

    def sets(items: list[str]) -> tuple[str, ...]:
        return tuple(x for item in items for x in ("--set", item))

    shared = ("--config", args.config) if args.config else ()
    pinned: dict[str, tuple[str, ...]] = {"emulator": (), "controller": ()}
    if args.pin:
        usable = sorted(os.sched_getaffinity(0))
        if len(usable) < 2:  # noqa: PLR2004 (one CPU each)
            logging.error("--pin needs two CPUs; this process may use %s", usable)
            return 2
        pinned = {
            "emulator": ("--set", f"cpus={usable[0]}"),
            "controller": ("--set", f"cpus={usable[1]}"),
        }
    options = RunOptions(
        scenario=args.scenario,
        mode=args.mode,
        strategy=args.strategy,
        transport=args.transport,
        duration_s=args.duration,
        out=args.out,
        runs_root=args.runs_root,
        controller_args=(
            *shared,
            "--safety",
            args.safety,
            *pinned["controller"],
            *sets(args.controller_set),
            *(x for item in args.strategy_set for x in ("--strategy-set", item)),
        ),
        emulator_args=(*shared, *pinned["emulator"], *sets(args.emulator_set)),
        feed_args=shared + sets(args.feed_set),
        plots=not args.no_plots,
        view=args.view,
        view_port=args.view_port,
    )
    try:
        summary = launch(options)
    except (RuntimeError, ValueError, OSError) as exc:
        logging.error("%s", exc)
        return 1
    keys = (
        "scenario",
        "mode",
        "loop_hz_mean",
        "latency_us",
        "late_commands",
        "deadline_misses",
        "min_clearance_m",
        "contacts",
        "goal_reached",
        "final_position_error_m",
        "stopped_by",
        "run_dir",
    )
    sys.stdout.write(json.dumps({k: summary.get(k) for k in keys}, indent=2) + "\n")
    if summary.get("controller_exit_code") == EXIT_ROBOT_STOPPED:
        return EXIT_ROBOT_STOPPED  # the robot stopped: the controller said why
    ok = all(
        summary.get(f"{n}_exit_code") == 0 for n in ("controller", "feed", "emulator")
    )
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
