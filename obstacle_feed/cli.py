"""Command line of the obstacle feed: ``python -m obstacle_feed``."""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
from collections.abc import Sequence

from obstacle_feed import app
from obstacle_feed.config import DEFAULT_LISTEN, load_config
from obstacle_feed.errors import ConfigError, FeedError
from protocol.process.config import add_config_arguments, configure_logging
from protocol.process.realtime import enter_realtime
from protocol.process.start_gate import StartGate, start_instant
from protocol.wire.keys import DEFAULT_CELL
from protocol.world.scenario_file import ScenarioError, list_scenarios

__all__ = ["main"]

log = logging.getLogger("obstacle_feed")

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_USAGE = 2

_EPILOG = """\
examples:
  python -m obstacle_feed --scenario case2          # the paper's case 2 at 100 Hz
  python -m obstacle_feed --scenario my.toml --rate 500 --duration 0   # forever
  python -m obstacle_feed --start-at-ns 1790000000000000000   # shared clock
  python -m obstacle_feed --listen tcp/127.0.0.1:7448 --cell bench
  python -m obstacle_feed --zenoh-config deploy/zenoh/peer.json5

Scenario time is t = (time.time_ns() - start_at_ns) / 1e9 s; a launcher passes
the same --start-at-ns to every process. Scenes go to swerve/<cell>/obstacles/
scene; the describe queryable and the liveliness token sit beside them.
Scenario file format: protocol/world/scenarios/FORMAT.md.
Exit codes: 0 stopped cleanly, 1 runtime error (endpoint taken), 2 bad usage
(bad flag, config or scenario).
"""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="obstacle-feed",
        description="Publish a scenario's virtual obstacles over zenoh, on the "
        "scenario clock shared with the controller.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--scenario",
        metavar="NAME|FILE",
        help=f"shipped name ({', '.join(list_scenarios())}) or a TOML path "
        "(default case2)",
    )
    p.add_argument(
        "--rate", type=float, metavar="HZ", help="1..500 Hz (default: the scenario's)"
    )
    p.add_argument(
        "--start-at-ns",
        type=start_instant,
        metavar="N",
        help="time.time_ns() of scenario time 0 (default: now); 'stdin': publish "
        "time 0 until it arrives as one line on stdin (the launcher's gate)",
    )
    p.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="stop at scenario time S (default: scenario duration + 1 s; 0 = never)",
    )
    p.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"zenoh endpoint to listen on, repeatable (default {DEFAULT_LISTEN[0]})",
    )
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="zenoh endpoint to connect to, repeatable",
    )
    p.add_argument("--cell", help=f"key-expression cell (default {DEFAULT_CELL})")
    p.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="zenoh json5 file instead of the embedded settings "
        "(--listen/--connect still override its endpoints)",
    )
    p.add_argument(
        "--allow-remote",
        action="store_true",
        default=None,
        help="allow non-loopback --listen endpoints (serves other machines)",
    )
    add_config_arguments(p, "rate_hz=200")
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
    """Run the feed; returns the exit code (0 ok, 1 runtime error, 2 bad usage)."""
    parser = _parser()
    args = parser.parse_args(argv)
    configure_logging(args.log_level)
    flags = {
        "scenario": args.scenario,
        "rate_hz": args.rate,
        "start_at_ns": args.start_at_ns if isinstance(args.start_at_ns, int) else None,
        "duration_s": args.duration,
        "cell": args.cell,
        "zenoh_config": args.zenoh_config,
        "listen": tuple(args.listen) if args.listen else None,
        "connect": tuple(args.connect) if args.connect else None,
        "allow_remote": args.allow_remote,
    }
    overrides = {k: v for k, v in flags.items() if v is not None}
    try:
        config = load_config(args.config, overrides, sets=args.set)
        enter_realtime(config.rt_priority, log, config.cpus)
        summary = app.run(config, gate=_start_gate(args.start_at_ns))
    except (ConfigError, ScenarioError) as exc:
        log.error("%s", exc)
        return EXIT_USAGE
    except FeedError as exc:
        log.error("%s", exc)
        return EXIT_ERROR
    if not summary["zenoh_closed"]:
        # A zenoh thread is stuck (logged with the stacks): interpreter
        # shutdown would wait on it; the scenes were all sent, so end here.
        logging.shutdown()
        os._exit(EXIT_OK)
    return EXIT_OK
