"""Command line of the controller: ``python -m controller``."""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from collections.abc import Sequence
from typing import Final

from controller import app, ideal
from controller.bringup import ROBOT_KINDS
from controller.config import MODES, ON_ROBOT_STOP, ControllerConfig, load_config
from controller.errors import ControllerError
from controller.strategies import REGISTRY
from protocol.process.config import (
    ConfigError,
    add_config_arguments,
    configure_logging,
    setting,
)
from protocol.process.realtime import enter_realtime
from protocol.process.start_gate import StartGate, start_instant
from protocol.world.scenario_file import ScenarioError

__all__ = ["config_from_args", "main"]

log = logging.getLogger("controller")

_EPILOG = """\
examples:
  python -m controller --scenario case2 --mode I          # against 127.0.0.1
  python -m controller --robot-host 192.168.1.10 --scenario case3   # a real UR arm
  python -m controller --transport udp --udp-port 30004   # the emulator's UDP option
  python -m controller --set stale_after_s=0.05 --set command_acceleration=10
  python -m controller --strategy null_space --strategy-set k_ca=5
  python -m controller --config local.toml --set strategy.clik_repulsive.v_rep=1.5

The controller sends the swerve_control program to the robot's port 30003 if it
is not running, drives it one command per received state, and on exit (end of
the scenario, Ctrl-C, any error) brings the arm to rest before it disconnects.
When the robot stops by itself it stops commanding at once and says why, with
the remedy. Exit codes: 0 done, 1 error, 2 bad usage, 3 the robot stopped.
"""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="robot-controller",
        description="Reactive obstacle avoidance for a UR arm over RTDE: reads "
        "joint states at 500 Hz, obstacles over zenoh, sends joint velocities.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--robot-host", help="robot or emulator address (127.0.0.1)")
    p.add_argument("--rtde-port", type=int, help="RTDE TCP port (30004)")
    p.add_argument("--udp-port", type=int, help="emulator RTDE UDP port")
    p.add_argument("--script-port", type=int, help="URScript port (30003)")
    p.add_argument("--dashboard-port", type=int, help="Dashboard Server port (29999)")
    p.add_argument(
        "--robot-kind",
        choices=ROBOT_KINDS,
        help="emulator (default: swerve's, checked on its dashboard) or real "
        "(a UR arm or URSim: no ground truth read)",
    )
    p.add_argument("--transport", choices=["tcp", "udp"])
    p.add_argument("--scenario", metavar="NAME|FILE", help="case1, case2, case3, …")
    p.add_argument("--mode", choices=MODES, help="avoidance mode of the paper (I)")
    p.add_argument("--strategy", help="avoidance strategy (clik_repulsive)")
    p.add_argument(
        "--strategy-set",
        action="append",
        type=setting,
        default=[],
        metavar="KEY=VALUE",
        help="set a parameter of the active strategy, the value read as TOML, "
        "e.g. --strategy-set v_rep=1.5 (repeatable; = --set strategy.<name>.KEY)",
    )
    p.add_argument("--duration", type=float, help="run length [s]")
    p.add_argument(
        "--start-at-ns",
        type=start_instant,
        help="shared scenario start (time_ns), or 'stdin': hold still once "
        "connected and read it as one line on stdin (the launcher's start gate)",
    )
    p.add_argument(
        "--feed-connect",
        action="append",
        metavar="ENDPOINT",
        help="zenoh endpoint of the feed (tcp/127.0.0.1:7447; repeatable)",
    )
    p.add_argument("--cell", help="zenoh key cell (default)")
    p.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="zenoh json5 file instead of the embedded peer settings "
        "(deploy/zenoh/; --feed-connect still sets its endpoints)",
    )
    p.add_argument(
        "--cell-file",
        metavar="NAME|FILE",
        help="cell of several arms (two_arm_cell); with --arm, avoid the others",
    )
    p.add_argument("--arm", help="this controller's arm in the cell")
    p.add_argument(
        "--arm-listen",
        action="append",
        metavar="ENDPOINT",
        help="zenoh endpoint the arm link listens on (repeatable)",
    )
    p.add_argument(
        "--arm-connect",
        action="append",
        metavar="ENDPOINT",
        help="another arm's arm-link endpoint (repeatable)",
    )
    p.add_argument("--out", metavar="DIR", help="write cycles.npz and a summary here")
    p.add_argument(
        "--safety",
        choices=("on", "off"),
        help="the safety layer every command passes through (default on); "
        "off shows the strategy's raw method",
    )
    p.add_argument(
        "--on-robot-stop",
        choices=ON_ROBOT_STOP,
        help="when the robot stops by itself (protective, safeguard or emergency "
        "stop, power, program stopped or paused): exit with code 3 (default), "
        "or wait until it is ready and resume from rest",
    )
    p.add_argument(
        "--power-on",
        action="store_true",
        default=None,
        help="power the arm on and release its brakes (dashboard) if needed "
        "(default: refuse an arm that is not running)",
    )
    p.add_argument(
        "--move-to-start",
        action="store_true",
        default=None,
        help="move the arm to the scenario's start pose first, slowly and without "
        "avoiding obstacles (default: refuse an arm elsewhere)",
    )
    p.add_argument(
        "--replace-program",
        action="store_true",
        default=None,
        help="stop another program playing on the robot and upload "
        "swerve_control in its place (default: refuse)",
    )
    p.add_argument(
        "--list-strategies",
        action="store_true",
        help="print the registered strategy names, one per line, and exit",
    )
    p.add_argument(
        "--ideal",
        action="store_true",
        help="no robot: simulate the scenario in-process on a perfect arm",
    )
    add_config_arguments(p, "stale_after_s=0.05")
    return p


def config_from_args(args: argparse.Namespace) -> ControllerConfig:
    """The configuration the parsed command line asks for.

    Raises:
        ConfigError: Naming the key at fault and where it came from.
    """
    flags = {
        "robot_host": args.robot_host,
        "rtde_port": args.rtde_port,
        "udp_port": args.udp_port,
        "script_port": args.script_port,
        "transport": args.transport,
        "scenario": args.scenario,
        "mode": args.mode,
        "strategy": args.strategy,
        "duration_s": args.duration,
        "start_at_ns": args.start_at_ns if isinstance(args.start_at_ns, int) else None,
        "feed_connect": tuple(args.feed_connect) if args.feed_connect else None,
        "cell": args.cell,
        "zenoh_config": args.zenoh_config,
        "out_dir": args.out,
        "cell_file": args.cell_file,
        "arm": args.arm,
        "arm_listen": tuple(args.arm_listen) if args.arm_listen else None,
        "arm_connect": tuple(args.arm_connect) if args.arm_connect else None,
        "safety": None if args.safety is None else args.safety == "on",
        "on_robot_stop": args.on_robot_stop,
        "replace_program": args.replace_program,
        "dashboard_port": args.dashboard_port,
        "robot_kind": args.robot_kind,
        "power_on": args.power_on,
        "move_to_start": args.move_to_start,
    }
    overrides = {k: v for k, v in flags.items() if v is not None}
    return load_config(
        args.config, overrides, sets=args.set, strategy_sets=args.strategy_set
    )


EXIT_ROBOT_STOPPED: Final = 3
"""Exit code of a run the robot ended by stopping itself (controller.supervision)."""


def _start_gate(value: int | str | None) -> StartGate:
    """The ``--start-at-ns`` gate; ``stdin``: read on a daemon thread."""
    gate = StartGate.from_argument(value)
    if gate.waiting:
        threading.Thread(
            target=gate.read_from, args=(sys.stdin,), name="start-gate", daemon=True
        ).start()
    return gate


def main(argv: Sequence[str] | None = None) -> int:
    """Run the controller; returns the exit code.

    0 the run ended (scenario over, or a signal), 1 an error, 2 bad usage,
    :data:`EXIT_ROBOT_STOPPED` the robot stopped by itself (a safety stop,
    power, the program stopped or paused: the log says which, with the remedy).
    """
    parser = _parser()
    args = parser.parse_args(argv)
    if args.list_strategies:
        print("\n".join(sorted(REGISTRY)))  # noqa: T201 (the output asked for)
        return 0
    configure_logging(args.log_level)
    try:
        config = config_from_args(args)
    except ConfigError as exc:
        log.error("%s", exc)
        return 2
    try:
        if args.ideal:
            ideal.run_ideal(config)
            return 0
        summary = app.run(
            config,
            scheduling=enter_realtime(config.rt_priority, log, config.cpus),
            gate=_start_gate(args.start_at_ns),
        )
    except (ScenarioError, KeyError) as exc:
        log.error("%s", exc)
        return 2
    except ControllerError as exc:
        log.error("%s", exc)
        return 1
    stopped_by = summary["stopped_by"]
    if stopped_by.startswith(app.ROBOT_HALT):
        return EXIT_ROBOT_STOPPED
    return 0 if stopped_by in ("end of scenario", "signal") else 1
