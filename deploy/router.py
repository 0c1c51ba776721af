"""A zenoh router in Python: the hub of a cell spread over several machines.

``python -m deploy.router`` (``swerve router``) opens one zenoh session in
router mode and keeps it open until SIGINT or SIGTERM. The feed and the
controllers then run as zenoh *clients* that connect to it
(``deploy/zenoh/client.json5``): nothing needs to know where anything else
runs but the router's address, and no peer has to listen on a public
interface. It stands in for ``zenohd``, which is not on PyPI; a ``zenohd`` of
the same zenoh version takes the same ``deploy/zenoh/router.json5``.

It binds loopback unless told otherwise (``--listen``, with ``--allow-remote``
for another interface), with multicast scouting off: clients give its
endpoint explicitly (docs/reliability.md, "Across machines").
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Final

import zenoh

from protocol.process.config import configure_logging
from protocol.process.signals import StopEvent, stop_on_signals
from protocol.process.zenoh_settings import is_loopback_endpoint

__all__ = ["DEFAULT_CONFIG", "main", "router_config"]

log = logging.getLogger("deploy.router")

DEFAULT_CONFIG: Final = Path(__file__).resolve().parent / "zenoh" / "router.json5"
"""The shipped router settings."""


class RouterError(RuntimeError):
    """The router cannot start (a bad file, an endpoint refused or taken)."""


def router_config(file: Path, listen: Sequence[str]) -> zenoh.Config:
    """The router's settings: ``file``, its listen endpoints replaced by ``listen``.

    Raises:
        RouterError: The file does not load, is not a router's, or zenoh
            refuses an endpoint.
    """
    try:
        config = zenoh.Config.from_file(str(file))
    except (zenoh.ZError, OSError, ValueError) as exc:
        raise RouterError(f"cannot load {file}: {exc}") from None
    mode = json.loads(config.get_json("mode"))
    if mode != "router":
        raise RouterError(f"{file} sets mode {mode!r}; a router needs mode 'router'")
    if listen:
        try:
            config.insert_json5("listen/endpoints", json.dumps(list(listen)))
        except zenoh.ZError as exc:
            raise RouterError(f"zenoh refuses listen {list(listen)}: {exc}") from None
    return config


def _listen_of(config: zenoh.Config) -> list[str]:
    endpoints = json.loads(config.get_json("listen/endpoints"))
    if isinstance(endpoints, dict):
        endpoints = endpoints.get("router", [])
    return [str(e) for e in endpoints]


def main(argv: Sequence[str] | None = None) -> int:
    """Run the router; 0 after a stop signal, 1 if it cannot start, 2 bad usage."""
    p = argparse.ArgumentParser(
        prog="python -m deploy.router",
        description="A zenoh router for a cell across machines: the feed and the "
        "controllers connect to it as clients (deploy/zenoh/client.json5).",
        epilog="example (on the PC, reachable from the robot network):\n"
        "  python -m deploy.router --listen tcp/192.168.1.20:7447 --allow-remote",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--config",
        type=Path,
        default=DEFAULT_CONFIG,
        metavar="FILE",
        help="router json5 (default: deploy/zenoh/router.json5)",
    )
    p.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on, repeatable (default: the file's, loopback)",
    )
    p.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow non-loopback --listen endpoints (serves other machines)",
    )
    p.add_argument("--log-level", default="INFO", help="DEBUG, INFO, WARNING…")
    args = p.parse_args(argv)
    configure_logging(args.log_level)
    try:
        config = router_config(args.config, args.listen)
        listen = _listen_of(config)
        remote = [e for e in listen if not is_loopback_endpoint(e)]
        if remote and not args.allow_remote:
            log.error(
                "%s is not a loopback endpoint; add --allow-remote to serve other "
                "machines",
                ", ".join(remote),
            )
            return 2
        try:
            session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise RouterError(
                f"cannot open the router on {', '.join(listen)}: {exc} "
                "(another router on that port?)"
            ) from None
    except RouterError as exc:
        log.error("%s", exc)
        return 1
    with StopEvent() as stop, stop_on_signals(stop.set):
        log.info("ready: zenoh router listening on %s", ", ".join(listen))
        stop.wait()
    session.close()  # type: ignore[no-untyped-call]
    log.info("stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
