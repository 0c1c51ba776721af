"""``python -m deploy.faultproxy``: the fault proxy's command line.

``python -m deploy.faultproxy --listen 127.0.0.1:PORT --target 127.0.0.1:PORT``
sits between a client (the controller) and a target (the emulator or a robot)
where the kernel offers no netem (see ``--help``). The launcher starts it when
``RunOptions.proxy_args`` is set.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import logging
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, Final

from deploy.faultproxy.engine import DEFAULT_SPIN_US, DIRECTIONS, FaultProxy, ProxyError
from deploy.faultproxy.model import DEFAULT_RTO_MS, FaultSettings, Transport
from protocol.process.signals import stop_on_signals
from protocol.process.start_gate import StartGate, start_instant

__all__ = ["build_parser", "main", "parse_address", "settings_from"]

log = logging.getLogger("faultproxy")

LOG_FORMAT: Final = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def parse_address(text: str, *, what: str, allow_remote: bool) -> tuple[str, int]:
    """``HOST:PORT`` to an IPv4 (host, port); loopback only unless ``allow_remote``.

    Raises:
        ProxyError: malformed, not IPv4, or not loopback.
    """
    host, sep, port_text = text.rpartition(":")
    if not sep or not host or not port_text.isdigit() or int(port_text) > 65535:  # noqa: PLR2004
        raise ProxyError(f"{what} {text!r}: expected HOST:PORT, e.g. 127.0.0.1:30004")
    try:
        resolved = socket.getaddrinfo(host, None, socket.AF_INET)[0][4][0]
    except (OSError, IndexError):
        raise ProxyError(f"{what} {text!r}: cannot resolve {host!r} (IPv4)") from None
    if not ipaddress.ip_address(resolved).is_loopback and not allow_remote:
        raise ProxyError(
            f"{what} {text!r} is not a loopback address: the fault proxy is for "
            "loopback test rigs (pass --allow-remote to proxy other machines)"
        )
    return str(resolved), int(port_text)


def _directed(kind: Callable[[str], float]) -> Callable[[str], tuple[str, float]]:
    """An argparse type for ``[up:|down:|both:]VALUE``."""

    def parse(text: str) -> tuple[str, float]:
        direction, sep, value = text.rpartition(":")
        direction = direction if sep else "both"
        if direction not in ("up", "down", "both"):
            raise argparse.ArgumentTypeError(
                f"direction {direction!r}: expected up, down or both"
            )
        try:
            return direction, kind(value)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"{text!r}: {exc}") from None

    parse.__name__ = kind.__name__  # argparse names the type in its errors
    return parse


def _probability(text: str) -> float:
    """``0.01`` or ``1%``."""
    value = float(text[:-1]) / 100 if text.endswith("%") else float(text)
    if not 0.0 <= value <= 1.0:
        raise ValueError("a probability is in [0, 1] (or 0-100 %)")
    return value


def _number(text: str) -> float:
    value = float(text)
    if value < 0:
        raise ValueError("must be >= 0")
    return value


_EPILOG = """\
directions:
  up   = client -> target (the controller's commands to the robot)
  down = target -> client (the robot's states to the controller)
  Every fault option takes VALUE (both directions) or up:VALUE / down:VALUE;
  later options win, --stall-at-s accumulates.

semantics (deploy/faultproxy/model.py):
  TCP keeps order: a chunk is never released before the previous one, and a
  "lost" chunk is retransmitted after --rto-ms (everything behind it waits).
  UDP datagrams are delayed independently (jitter reorders them) or dropped.
  A stall freezes a direction: what falls due inside it leaves at its end.
  Stall and loss times count from the proxy's ready: line, or with
  --start-at-ns from the run's start instant (the scenario's t = 0; what
  passes before it, the set-up, passes untouched).

examples:
  # 2 ms +- 1 ms each way in front of an emulator's RTDE port
  python -m deploy.faultproxy --listen 127.0.0.1:40004 --target 127.0.0.1:30004 \\
      --delay-ms 2 --jitter-ms 1
  # UDP, 10 % loss on the commands only, setup spared, summary to a file
  python -m deploy.faultproxy --transport udp --listen 127.0.0.1:40005 \\
      --target 127.0.0.1:30005 --loss up:10% --lossless-first 50 --summary s.json
  # a 50 ms outage every 2 s, and one of 300 ms at 5 s
  python -m deploy.faultproxy --listen 127.0.0.1:40004 --target 127.0.0.1:30004 \\
      --stall-ms 50 --stall-every-s 2
  python -m deploy.faultproxy --listen 127.0.0.1:40004 --target 127.0.0.1:30004 \\
      --stall-ms 300 --stall-at-s 5
  # through the launcher: RunOptions(proxy_args=("--delay-ms", "1"))
  # a fault matrix of whole runs: python -m deploy.faults

Logs "ready: ..." on stderr once listening; exits 0 on SIGTERM/SIGINT, 1 when
it cannot start (address not loopback, port taken), 2 on bad usage.
"""


def build_parser() -> argparse.ArgumentParser:
    """The command line (see ``--help``)."""
    p = argparse.ArgumentParser(
        prog="python -m deploy.faultproxy",
        description="Forward TCP or UDP between a client and a target on loopback, "
        "adding delay, jitter, loss and stalls (netem-like, in user space).",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--listen",
        required=True,
        metavar="HOST:PORT",
        help="where clients connect (port 0: a free one)",
    )
    p.add_argument(
        "--target", required=True, metavar="HOST:PORT", help="where to forward"
    )
    p.add_argument("--transport", choices=["tcp", "udp"], default="tcp")
    number = _directed(_number)
    p.add_argument(
        "--delay-ms",
        type=number,
        action="append",
        default=[],
        metavar="[DIR:]MS",
        help="constant added delay [ms]",
    )
    p.add_argument(
        "--jitter-ms",
        type=number,
        action="append",
        default=[],
        metavar="[DIR:]MS",
        help="uniform jitter +- MS around the delay [ms]",
    )
    p.add_argument(
        "--loss",
        type=_directed(_probability),
        action="append",
        default=[],
        metavar="[DIR:]P",
        help="loss probability, 0.01 or 1%% (TCP: retransmission after --rto-ms)",
    )
    p.add_argument(
        "--stall-every-s",
        type=number,
        action="append",
        default=[],
        metavar="[DIR:]S",
        help="a stall every S seconds (first at S)",
    )
    p.add_argument(
        "--stall-ms",
        type=number,
        action="append",
        default=[],
        metavar="[DIR:]MS",
        help="length of each stall [ms]",
    )
    p.add_argument(
        "--stall-at-s",
        type=number,
        action="append",
        default=[],
        metavar="[DIR:]S",
        help="one stall starting S seconds after the origin (repeatable)",
    )
    p.add_argument(
        "--start-at-ns",
        type=start_instant,
        metavar="NS|stdin",
        help="the faults' origin: this wall-clock instant [ns since the epoch], or "
        "'stdin' to read it from the first line of stdin (the launcher's start "
        "gate); default: when ready",
    )
    p.add_argument(
        "--rto-ms",
        type=float,
        default=DEFAULT_RTO_MS,
        metavar="MS",
        help="TCP retransmission hold for a lost chunk "
        f"(default {DEFAULT_RTO_MS:g}, Linux's minimum RTO)",
    )
    p.add_argument(
        "--lossless-first",
        type=int,
        default=0,
        metavar="N",
        help="never lose the first N units of a direction "
        "(the controller's UDP setup does not retransmit)",
    )
    p.add_argument(
        "--seed", type=int, default=1, help="seed of the random streams (default 1)"
    )
    p.add_argument(
        "--spin-us",
        type=int,
        default=DEFAULT_SPIN_US,
        metavar="US",
        help="poll instead of sleeping this long before a release "
        f"(default {DEFAULT_SPIN_US})",
    )
    p.add_argument("--summary", metavar="FILE", help="write the exit summary as JSON")
    p.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow non-loopback listen/target addresses",
    )
    p.add_argument(
        "--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"]
    )
    return p


def settings_from(args: argparse.Namespace) -> dict[str, FaultSettings]:
    """Per-direction settings from the parsed options.

    Raises:
        ValueError: an invalid combination (e.g. a stall longer than its period).
    """
    fields: dict[str, dict[str, Any]] = {d: {} for d in DIRECTIONS}
    for name in ("delay_ms", "jitter_ms", "loss", "stall_every_s", "stall_ms"):
        for direction, value in getattr(args, name):
            for d in DIRECTIONS if direction == "both" else (direction,):
                fields[d][name] = value
    for direction, value in args.stall_at_s:
        for d in DIRECTIONS if direction == "both" else (direction,):
            fields[d]["stall_at_s"] = (*fields[d].get("stall_at_s", ()), value)
    base = FaultSettings(rto_ms=args.rto_ms, lossless_first=args.lossless_first)
    return {d: replace(base, **fields[d]) for d in DIRECTIONS}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the proxy until SIGTERM/SIGINT; see ``--help``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level, format=LOG_FORMAT, stream=sys.stderr)
    try:
        settings = settings_from(args)
    except ValueError as exc:
        parser.error(str(exc))
    try:
        listen = parse_address(
            args.listen, what="--listen", allow_remote=args.allow_remote
        )
        target = parse_address(
            args.target, what="--target", allow_remote=args.allow_remote
        )
        if target[1] == 0:
            raise ProxyError("--target needs a port other than 0")
        proxy = FaultProxy(
            listen,
            target,
            Transport(args.transport),
            settings,
            seed=args.seed,
            spin_us=args.spin_us,
            gated=args.start_at_ns is not None,
        )
        host, port = proxy.bind()
    except ProxyError as exc:
        log.error("%s", exc)
        return 1
    log.info(
        "ready: listening on %s:%d (%s) -> %s:%d; faults up: %s; down: %s",
        host,
        port,
        args.transport,
        *target,
        settings["up"].describe(),
        settings["down"].describe(),
    )
    if args.start_at_ns is not None:
        _start_gate(args.start_at_ns, proxy)
    # Under the handlers until the summary is written: a second signal only
    # asks again to stop, it cannot cut the summary short.
    with stop_on_signals(proxy.request_stop):
        try:
            proxy.serve_forever()
        finally:
            proxy.close()
            _report(proxy.summary(), args.summary)
    return 0


def _start_gate(value: int | str, proxy: FaultProxy) -> None:
    """Set the faults' origin at the start instant (read from stdin if asked)."""

    def start(start_at_ns: int) -> None:
        # the wall-clock instant on the monotonic clock the proxy stamps with
        proxy.start_faults_at(time.monotonic_ns() + start_at_ns - time.time_ns())
        log.info("faults timed from the start instant %d", start_at_ns)

    gate = StartGate.from_argument(value)
    gate.on_start(start)
    if gate.waiting:
        threading.Thread(
            target=gate.read_from, args=(sys.stdin,), name="start-gate", daemon=True
        ).start()


def _report(summary: dict[str, Any], path: str | None) -> None:
    """Log each direction's counts; write the JSON ``summary`` to ``path`` if given."""
    for d in DIRECTIONS:
        s = summary["directions"][d]
        delay = s["added_delay_us"] or {}
        log.info(
            "%s: %d forwarded (%d B), %d dropped, %d retransmitted, %d delayed, "
            "%d stalled in %d stalls, added delay p50 %s / p99 %s µs",
            d,
            s["forwarded"],
            s["bytes"],
            s["dropped"],
            s["retransmitted"],
            s["delayed"],
            s["stalled"],
            s["stalls"],
            delay.get("p50", "-"),
            delay.get("p99", "-"),
        )
    if path is not None:
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
