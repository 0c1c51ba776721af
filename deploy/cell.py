"""Run a cell of several arms: one feed, an emulator and a controller per arm.

``python -m deploy.cell [--cell two_arm_cell] [--strategy NAME] [--mode I]
[--out DIR]`` (``make cell``) runs every arm of a cell file
(:mod:`protocol.world.cell`) as a full closed loop on loopback and writes
``runs/cell/<stamp>/`` (``runs/cell/latest`` points at it): one directory per
arm (``<arm>/``: its controller's ``cycles.npz`` and ``controller_summary.json``,
its emulator's ``emulator_summary.json``, each process's log), the feed's log,
and the merged ``summary.json``.

Theory of operation
-------------------
Every process is started with ``python -m <package>`` (deploy imports none of
their insides), on free loopback ports, all with one shared start instant
(the start gate of :mod:`deploy.launcher`: every process waits for it on stdin,
and it is given once both controllers hold still) and the cell's name as zenoh
key cell.

* **One feed** runs the first arm's scenario: a cell's arm scenarios have no
  obstacles of their own (the cell loader refuses them), so the feed only
  gives both controllers the fresh, empty scenes their stale policy needs.
* **Per arm, an emulator** (ground truth from its own scenario, plus the
  other arms' true capsules: ``--cell-file``/``--arm``) and **a controller**
  (publishes its arm's capsules, avoids the others').
* **Zenoh topology**: every publisher listens on its own free loopback port
  and every subscriber connects to all the publishers it needs, so no
  message has to cross a third peer (docs/architecture.md, "Zenoh: what the
  code relies on"): the feed listens, each
  controller's arm link listens and connects to the other controllers'
  (and to the feed, through its feed session), each emulator's truth
  session listens and connects to the other emulators'. Multicast scouting
  is off everywhere.

The controllers end by themselves when the scenario is over; the launcher then
stops the emulators and the feed with SIGTERM and merges the summaries.
``--no-avoid`` runs the control experiment: the controllers still publish
their capsules but ignore the other arms (``avoid_arms = false``), so the
ground truth should see them collide.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Final

from deploy.launcher import (
    _ADDRESS,
    _Process,
    _start,
    _stop,
    _wait_ready,
    emulator_command,
    open_gate,
    start_view,
    write_endpoints,
)
from deploy.ports import spare_port
from deploy.rundir import link_latest, read_json, stamped_dir
from protocol.process.start_gate import FROM_STDIN
from protocol.world.cell import Cell
from protocol.world.scenario_file import CellError, load_cell

__all__ = ["CellOptions", "main", "run_cell"]

log = logging.getLogger(__name__)

ORDINARY_SCHEDULING: Final = ("--set", "rt_priority=0")
"""Every process of a cell runs under the ordinary scheduler, unless its
``--*-set rt_priority=N`` says otherwise. Five processes at 500 Hz on one small
PC ask for about all of its cores; under ``SCHED_FIFO`` they then hit the
kernel's real-time bandwidth limit (95 % of each second) and all stall at once
for the rest of the second, where the ordinary scheduler degrades smoothly
(docs/performance.md, "Real-time scheduling and the emulator's spin")."""
SETTLE_S: Final = 1.0
"""The controllers' ``settle_s``: control after the task ends [s]."""


@dataclass(frozen=True, slots=True)
class CellOptions:
    """What to run.

    Attributes:
        cell: Cell name or file.
        mode: Avoidance mode (I, II, III).
        strategy: Strategy name.
        avoid_arms: The controllers avoid the other arms (False: the control
            experiment).
        duration_s: Controller run length; None = scenario duration + settle.
        out: Run directory; None = ``<runs_root>/<stamp>``.
        runs_root: Where run directories and ``latest`` go.
        host: Loopback address of every process.
        controller_args: Extra flags for every controller (``--set k=v``).
        emulator_args: Extra flags for every emulator.
        view: Start the live view beside the cell, on ``view_port``.
        view_port: The view's page port (0: a free one).
    """

    cell: str = "two_arm_cell"
    mode: str = "I"
    strategy: str = "clik_repulsive"
    avoid_arms: bool = True
    duration_s: float | None = None
    out: str | None = None
    runs_root: str = "runs/cell"
    host: str = "127.0.0.1"
    controller_args: tuple[str, ...] = ()
    emulator_args: tuple[str, ...] = ()
    view: bool = False
    view_port: int = 8080


class _Status:
    """The controllers' status lines, prefixed with the arm's name."""

    def __init__(self, stream: IO[str], arm: str) -> None:
        self.stream = stream
        self.arm = arm

    def __call__(self, line: str) -> None:
        if "status:" in line:
            text = line.split("status:", 1)[1].strip()
        elif " WARNING " in line or " ERROR " in line:
            text = line.split(": ", 1)[-1]
        else:
            return
        self.stream.write(f"[{self.arm}] {text}\n")
        self.stream.flush()


def run_cell(
    options: CellOptions, *, status_stream: IO[str] = sys.stdout
) -> dict[str, Any]:
    """Run every arm of the cell; returns the merged summary.

    Raises:
        protocol.world.scenario_file.CellError: The cell cannot be loaded.
        RuntimeError: A process did not start.
    """
    cell = load_cell(options.cell)
    cell_arg = cell.source_path or options.cell
    run_dir = Path(options.out) if options.out else stamped_dir(options.runs_root)
    run_dir.mkdir(parents=True, exist_ok=True)
    host = options.host
    feed_endpoint = f"tcp/{host}:{spare_port(host)}"
    arm_endpoints = {a.name: f"tcp/{host}:{spare_port(host)}" for a in cell.arms}
    truth_endpoints = {a.name: f"tcp/{host}:{spare_port(host)}" for a in cell.arms}
    # Each controller's session listens here too (its debug stream), and the
    # emulators' truth sessions publish the true capsules: a view connects to
    # all of them (``swerve view --run`` reads endpoints.json).
    debug_endpoints = {a.name: f"tcp/{host}:{spare_port(host)}" for a in cell.arms}
    write_endpoints(
        run_dir,
        feed=feed_endpoint,
        debug=[*debug_endpoints.values(), *truth_endpoints.values()],
        cell=cell.name,
    )
    processes: list[_Process] = []
    controllers: dict[str, _Process] = {}
    summary: dict[str, Any] = {
        "cell": cell.name,
        "strategy": options.strategy,
        "mode": options.mode,
        "avoid_arms": options.avoid_arms,
    }
    exit_codes: dict[str, int] = {}
    try:
        common = ["--cell", cell.name, "--start-at-ns", FROM_STDIN]
        feed = _start(
            "feed",
            [
                "obstacle_feed",
                "--scenario",
                cell.arms[0].scenario_arg,
                "--listen",
                feed_endpoint,
                "--duration",
                "0",
                *common,
                *ORDINARY_SCHEDULING,
            ],
            run_dir / "feed.log",
            None,
        )
        processes.append(feed)
        emulators: dict[str, _Process] = {}
        for arm in cell.arms:
            arm_dir = run_dir / arm.name
            others = [truth_endpoints[p.name] for p in cell.peers(arm.name)]
            emulator = _start(
                f"emulator-{arm.name}",
                [
                    *emulator_command(
                        host=host,
                        scenario=arm.scenario_arg,
                        q0=arm.scenario.q0,
                        summary=arm_dir / "emulator_summary.json",
                    ),
                    "--cell",
                    cell.name,
                    "--cell-file",
                    cell_arg,
                    "--arm",
                    arm.name,
                    "--arm-listen",
                    truth_endpoints[arm.name],
                    *[x for e in others for x in ("--arm-connect", e)],
                    *ORDINARY_SCHEDULING,
                    *options.emulator_args,
                ],
                arm_dir / "emulator.log",
                None,
            )
            processes.append(emulator)
            emulators[arm.name] = emulator
        _wait_ready(feed)
        for arm in cell.arms:
            arm_dir = run_dir / arm.name
            ports = {
                m.group("name"): int(m.group("port"))
                for m in _ADDRESS.finditer(_wait_ready(emulators[arm.name]))
            }
            others = [arm_endpoints[p.name] for p in cell.peers(arm.name)]
            args = [
                "controller",
                "--robot-host",
                host,
                "--rtde-port",
                str(ports["rtde"]),
                "--script-port",
                str(ports["script"]),
                "--dashboard-port",
                str(ports["dashboard"]),
                "--scenario",
                arm.scenario_arg,
                "--mode",
                options.mode,
                "--strategy",
                options.strategy,
                "--feed-connect",
                feed_endpoint,
                "--cell-file",
                cell_arg,
                "--arm",
                arm.name,
                "--arm-listen",
                arm_endpoints[arm.name],
                *[x for e in others for x in ("--arm-connect", e)],
                "--out",
                str(arm_dir),
                "--set",
                f"settle_s={SETTLE_S}",
                "--set",
                f'debug_listen=["{debug_endpoints[arm.name]}"]',
                *common,
            ]
            if not options.avoid_arms:
                args += ["--set", "avoid_arms=false"]
            if options.duration_s is not None:
                args += ["--duration", str(options.duration_s)]
            controller = _start(
                f"controller-{arm.name}",
                [*args, *ORDINARY_SCHEDULING, *options.controller_args],
                arm_dir / "controller.log",
                _Status(status_stream, arm.name),
            )
            processes.append(controller)
            controllers[arm.name] = controller
        if options.view:
            processes.append(
                start_view(
                    [
                        feed_endpoint,
                        *debug_endpoints.values(),
                        *truth_endpoints.values(),
                    ],
                    run_dir,
                    host=host,
                    port=options.view_port,
                    status_stream=status_stream,
                    cell=cell.name,
                )
            )
        start_at_ns = open_gate(processes, list(controllers.values()))
        for name, controller in controllers.items():
            exit_codes[f"controller-{name}"] = controller.proc.wait()
        if time.time_ns() < start_at_ns:  # pragma: no cover (a controller failed)
            log.warning("a controller ended before the start")
    finally:
        for p in reversed(processes):
            if p.name not in exit_codes or p.proc.poll() is None:
                exit_codes[p.name] = _stop(p)
    summary["exit_codes"] = exit_codes
    summary.update(merge_cell(run_dir, cell))
    summary["run_dir"] = str(run_dir)
    with open(run_dir / "summary.json", "w", encoding="utf-8") as fh:
        json.dump(summary, fh, indent=2, sort_keys=True)
        fh.write("\n")
    if options.out is None:
        link_latest(run_dir, Path(options.runs_root))
    return summary


def merge_cell(run_dir: Path, cell: Cell) -> dict[str, Any]:
    """Per arm: ground truth (incl. arm-arm), goal, latency; and the cell's worst.

    Returns:
        ``arms`` (one entry per arm), ``min_arm_clearance_m`` (the least over
        the arms' emulators), ``arm_contacts`` (the most episodes any
        emulator counted: each sees the same contacts from its side),
        ``contacts`` (all contacts, any obstacle) and ``goals_reached``.
    """
    arms: dict[str, Any] = {}
    for arm in cell.arms:
        ctl = read_json(run_dir / arm.name / "controller_summary.json")
        emu = read_json(run_dir / arm.name / "emulator_summary.json")
        link = ctl.get("arm_link") or {}
        arms[arm.name] = {
            "goal_reached": ctl.get("goal_reached"),
            "final_position_error_m": ctl.get("final_position_error_m"),
            "stopped_by": ctl.get("stopped_by"),
            "stale_cycles": ctl.get("stale_cycles"),
            "stale_episodes": ctl.get("stale_episodes"),
            "blocked_s": ctl.get("blocked_s"),
            "blocked_episodes": ctl.get("blocked_episodes"),
            "stalled_s": ctl.get("stalled_s"),
            "stalled_episodes": ctl.get("stalled_episodes"),
            "task_outcome": ctl.get("task_outcome"),
            "deadline_misses": ctl.get("deadline_misses"),
            "compute_us": ctl.get("compute_us"),
            "min_distance_belief_m": ctl.get("min_distance_belief_m"),
            "peers": link.get("peers"),
            "latency_us": emu.get("control_latency_us"),
            "late_commands": emu.get("late_commands"),
            "watchdog_trips": emu.get("watchdog_trips"),
            "tick_overruns": emu.get("tick_overruns"),
            "min_clearance_m": emu.get("min_clearance_m"),
            "contacts": emu.get("contacts"),
            "min_arm_clearance_m": emu.get("min_arm_clearance_m"),
            "min_arm_clearance_s": emu.get("min_arm_clearance_s"),
            "arm_contacts": emu.get("arm_contacts"),
            "arm_contact_ticks": emu.get("arm_contact_ticks"),
            "first_arm_contact_s": emu.get("first_arm_contact_s"),
            "peer_truth": emu.get("peer_truth"),
            "protective_stop": emu.get("protective_stop"),
            "robot_at_rest_at_exit": emu.get("at_rest"),
            "version": ctl.get("version"),  # and the processes' effective config:
            "config": {**ctl.get("config", {}), **emu.get("config", {})},
        }
    values = [a["min_arm_clearance_m"] for a in arms.values()]
    finite = [v for v in values if isinstance(v, int | float)]
    return {
        "arms": arms,
        "min_arm_clearance_m": min(finite) if finite else None,
        "arm_contacts": max((a["arm_contacts"] or 0 for a in arms.values()), default=0),
        "contacts": max((a["contacts"] or 0 for a in arms.values()), default=0),
        "goals_reached": all(a["goal_reached"] is True for a in arms.values()),
    }


def _line(summary: dict[str, Any]) -> str:
    """A one-line verdict."""

    def mm(x: Any) -> str:
        return "-" if x is None else f"{x * 1e3:.1f} mm"

    parts = [
        f"min arm-arm clearance {mm(summary.get('min_arm_clearance_m'))}",
        f"arm contacts {summary.get('arm_contacts')}",
    ]
    for name, arm in summary.get("arms", {}).items():
        lat = arm.get("latency_us") or {}
        parts.append(
            f"{name}: goal {arm.get('goal_reached')}, latency p99 "
            f"{lat.get('p99', '-')} µs, stale {arm.get('stale_cycles')}"
        )
    return "; ".join(parts)


def main(argv: Sequence[str] | None = None) -> int:
    """Run a cell; 0 when every controller exited 0, 1 otherwise, 2 on bad usage."""
    p = argparse.ArgumentParser(
        prog="python -m deploy.cell",
        description="Run a cell of several arms (an emulator and a controller per "
        "arm, one obstacle feed) on loopback; write runs/cell/<stamp>/summary.json "
        "(per arm: ground-truth clearance incl. arm-arm, contacts, goal, latency).",
    )
    p.add_argument("--cell", default="two_arm_cell", metavar="NAME|FILE")
    p.add_argument("--mode", default="I", choices=["I", "II", "III"])
    p.add_argument("--strategy", default="clik_repulsive")
    p.add_argument(
        "--no-avoid",
        action="store_true",
        help="control experiment: the controllers ignore the other arms",
    )
    p.add_argument("--duration", type=float, help="controller run length [s]")
    p.add_argument("--out", metavar="DIR", help="run directory")
    p.add_argument("--runs-root", default="runs/cell", metavar="DIR")
    p.add_argument(
        "--controller-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="--set for every controller (repeatable)",
    )
    p.add_argument(
        "--emulator-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="--set for every emulator (repeatable)",
    )
    p.add_argument(
        "--view", action="store_true", help="serve the live 3D view beside the cell"
    )
    p.add_argument(
        "--view-port", type=int, default=8080, help="the view's page port (0: any)"
    )
    p.add_argument("--log-level", default="INFO")
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(levelname)s %(message)s")
    options = CellOptions(
        cell=args.cell,
        mode=args.mode,
        strategy=args.strategy,
        avoid_arms=not args.no_avoid,
        duration_s=args.duration,
        out=args.out,
        runs_root=args.runs_root,
        controller_args=tuple(x for kv in args.controller_set for x in ("--set", kv)),
        emulator_args=tuple(x for kv in args.emulator_set for x in ("--set", kv)),
        view=args.view,
        view_port=args.view_port,
    )
    try:
        summary = run_cell(options)
    except CellError as exc:
        log.error("%s", exc)
        return 2
    except RuntimeError as exc:
        log.error("%s", exc)
        return 1
    print(_line(summary))  # noqa: T201 (the verdict asked for)
    print(f"run directory: {summary['run_dir']}")  # noqa: T201
    codes = summary["exit_codes"]
    return 0 if all(codes[k] == 0 for k in codes if k.startswith("controller")) else 1


if __name__ == "__main__":
    raise SystemExit(main())
