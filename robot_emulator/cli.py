"""Command line of the robot emulator: ``python -m robot_emulator``."""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from collections.abc import Sequence
from typing import Any

from protocol.process.config import (
    ConfigError,
    add_config_arguments,
    configure_logging,
)
from protocol.process.realtime import enter_realtime
from protocol.process.start_gate import StartGate, start_instant
from robot_emulator import app
from robot_emulator.config import BOOT_MODES, PROGRAMS, load_config, parse_version
from robot_emulator.errors import EmulatorError

__all__ = ["main"]

log = logging.getLogger("robot_emulator")

_EPILOG = """\
examples:
  python -m robot_emulator                       # UR5e on 127.0.0.1:30004, 500 Hz
  python -m robot_emulator --port 0              # any free port (logged)
  python -m robot_emulator --host 127.0.0.2      # a second robot beside the first
  python -m robot_emulator --controller-version 3.15.7.106331   # CB3, 125 Hz
  python -m robot_emulator --udp-port 30004      # RTDE over UDP as well
  python -m robot_emulator --program swerve_control --set watchdog_cycles=10
  python -m robot_emulator --robot iiwa7         # KUKA LBR iiwa 7 R800 (7 joints)

Ports: RTDE 30004/tcp, dashboard 29999/tcp, script (real-time interface)
30003/tcp, as on a real UR controller. The emulator runs URScript programs named
rtde_control (ur_rtde's) and swerve_control (ours) natively; see README.md.
"""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="robot-emulator",
        description="A protocol-faithful UR e-Series stand-in: RTDE, dashboard "
        "and script ports over loopback, 500 Hz joint state, speedj physics.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--host", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, help="RTDE port (default 30004; 0 = any)")
    p.add_argument("--dashboard-port", type=int, help="(default 29999; -1 = off)")
    p.add_argument("--script-port", type=int, help="(default 30003; -1 = off)")
    p.add_argument("--udp-port", type=int, help="serve RTDE over UDP too")
    p.add_argument(
        "--controller-version",
        metavar="X.Y.Z.B",
        help="reported software version (default 5.11.1.108318; 3.x = CB3 125 Hz)",
    )
    p.add_argument(
        "--robot",
        metavar="NAME",
        help="robot description, e.g. ur5e or iiwa7 (default: the scenario's, "
        "else ur5e)",
    )
    p.add_argument("--program", choices=PROGRAMS, help="program running at boot")
    p.add_argument(
        "--boot-mode",
        choices=BOOT_MODES,
        help="the arm after boot: running (default), idle (brakes on) or power_off",
    )
    p.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow a non-loopback --host (serves other machines)",
    )
    p.add_argument("--summary", metavar="FILE", help="write the exit summary JSON")
    p.add_argument(
        "--scenario",
        metavar="NAME|FILE",
        help="take the obstacles' ground truth from this scenario",
    )
    p.add_argument(
        "--start-at-ns",
        type=start_instant,
        metavar="NS",
        help="scenario start instant, time.time_ns() epoch (shared by the run); "
        "'stdin': read it as one line on stdin once ready (the launcher's gate)",
    )
    p.add_argument(
        "--feed-connect",
        action="append",
        metavar="ENDPOINT",
        help="zenoh endpoint of the obstacle feed, e.g. tcp/127.0.0.1:7447 "
        "(repeatable; used when no --scenario is given)",
    )
    p.add_argument("--cell", help="cell of the obstacle feed (default: default)")
    p.add_argument(
        "--cell-file",
        metavar="NAME|FILE",
        help="cell of several arms (two_arm_cell): with --arm, the others' true "
        "capsules join the ground truth",
    )
    p.add_argument("--arm", help="this emulator's arm in the cell")
    p.add_argument(
        "--arm-listen",
        action="append",
        metavar="ENDPOINT",
        help="zenoh endpoint the arm truth session listens on (repeatable)",
    )
    p.add_argument(
        "--arm-connect",
        action="append",
        metavar="ENDPOINT",
        help="another emulator's arm truth endpoint (repeatable)",
    )
    add_config_arguments(p, "spin_us=0")
    return p


def _start_gate(value: int | str | None) -> StartGate:
    """The ``--start-at-ns`` gate; ``stdin``: read on a daemon thread."""
    gate = StartGate.from_argument(value)
    if gate.waiting:
        threading.Thread(
            target=gate.read_from, args=(sys.stdin,), name="start-gate", daemon=True
        ).start()
    return gate


def main(argv: Sequence[str] | None = None) -> int:
    """Run the emulator; returns the process exit code (0 ok, 1 error, 2 usage)."""
    parser = _parser()
    args = parser.parse_args(argv)
    configure_logging(args.log_level)
    overrides: dict[str, Any] = {}
    for key in ("host", "port", "udp_port"):
        if getattr(args, key) is not None:
            overrides[key] = getattr(args, key)
    for key in ("dashboard_port", "script_port"):
        value = getattr(args, key)
        if value is not None:
            overrides[key] = None if value < 0 else value
    if args.controller_version:
        try:
            overrides["version"] = parse_version(args.controller_version)
        except ValueError as exc:
            parser.error(str(exc))
    if args.program:
        overrides["program"] = args.program
    if args.boot_mode:
        overrides["boot_mode"] = args.boot_mode
    if args.allow_remote:
        overrides["allow_remote"] = True
    if args.summary:
        overrides["summary_path"] = args.summary
    if isinstance(args.start_at_ns, int):
        overrides["start_at_ns"] = args.start_at_ns
    for key in ("robot", "scenario", "cell"):
        if getattr(args, key) is not None:
            overrides[key] = getattr(args, key)
    if args.feed_connect:
        overrides["feed_connect"] = tuple(args.feed_connect)
    for key in ("cell_file", "arm"):
        if getattr(args, key) is not None:
            overrides[key] = getattr(args, key)
    for key in ("arm_listen", "arm_connect"):
        if getattr(args, key):
            overrides[key] = tuple(getattr(args, key))
    try:
        config = load_config(args.config, overrides, sets=args.set)
    except ConfigError as exc:
        log.error("%s", exc)
        return 2
    try:
        app.run(
            config,
            scheduling=enter_realtime(config.rt_priority, log, config.cpus),
            gate=_start_gate(args.start_at_ns),
        )
    except (EmulatorError, ConfigError) as exc:
        log.error("%s", exc)
        return 1
    return 0
