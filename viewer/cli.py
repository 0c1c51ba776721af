"""Command line of the live view: ``python -m viewer`` (``swerve view``)."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Final

from protocol.process.config import configure_logging
from protocol.process.signals import StopEvent, stop_on_signals
from protocol.process.zenoh_settings import is_loopback_endpoint
from protocol.wire.keys import DEFAULT_CELL
from viewer.app import ViewError, serve

__all__ = ["ENDPOINTS_FILE", "main"]

log = logging.getLogger("viewer")

EXIT_OK: Final = 0
EXIT_ERROR: Final = 1
EXIT_USAGE: Final = 2
ENDPOINTS_FILE: Final = "endpoints.json"
"""What ``swerve run`` and ``swerve cell`` write into the run folder: the feed's
endpoint, the controllers' debug endpoints and the cell's name."""

_EPILOG = """\
examples:
  swerve run --view                       # a run with its view (opens on :8080)
  swerve view                             # attach to the newest run (runs/latest)
  swerve view --run runs/cell/latest      # attach to a running cell
  swerve view --connect tcp/127.0.0.1:7447 --connect tcp/127.0.0.1:7450

Open the printed address in a browser. The view shows each arm's link capsules
(the controller's belief; grey wireframes: an emulator's truth, in a cell),
the obstacles with their velocity and the safety (red) and influence (yellow)
shells, the pairs the safety layer is watching with their distances, the
planned (blue) and actual (green) TCP paths and a status panel.
Exit codes: 0 stopped by SIGINT/SIGTERM, 1 runtime error (port taken, zenoh),
2 bad usage (no endpoints, a non-loopback address without --allow-remote).
"""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="swerve view",
        description="Serve a live 3D view of a running swerve cell in the browser.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="zenoh endpoint to connect to: the feed's and each controller's "
        "debug_listen (repeatable; default: those of --run)",
    )
    p.add_argument(
        "--run",
        metavar="DIR",
        default="runs/latest",
        help=f"a run folder whose {ENDPOINTS_FILE} names the endpoints and the "
        "cell (default runs/latest)",
    )
    p.add_argument(
        "--cell", help=f"zenoh key cell (default: the run's, else {DEFAULT_CELL})"
    )
    p.add_argument("--host", default="127.0.0.1", help="serve the page here")
    p.add_argument("--port", type=int, default=8080, help="the page's TCP port")
    p.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow --host or an endpoint that is not a loopback address",
    )
    p.add_argument(
        "--rate", type=float, default=30.0, help="redraws per second at most"
    )
    p.add_argument(
        "--summary", metavar="FILE", help="write what was drawn (JSON) on exit"
    )
    p.add_argument("--log-level", default="INFO")
    return p


def _endpoints(run: str) -> tuple[list[str], str | None]:
    path = Path(run) / ENDPOINTS_FILE
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return [], None
    connect = [doc["feed"], *doc.get("debug", [])] if "feed" in doc else []
    return [str(e) for e in connect], doc.get("cell")


def main(argv: Sequence[str] | None = None) -> int:
    """Serve the view; returns the exit code (0 ok, 1 runtime error, 2 bad usage)."""
    args = _parser().parse_args(argv)
    configure_logging(args.log_level)
    connect, cell = list(args.connect), args.cell
    if not connect:
        connect, run_cell = _endpoints(args.run)
        cell = cell or run_cell
        if not connect:
            log.error(
                "no endpoints: give --connect, or --run a folder with %s "
                "(is a run going? `swerve run --view` starts one with its view)",
                ENDPOINTS_FILE,
            )
            return EXIT_USAGE
    if not args.allow_remote:
        remote = [e for e in connect if not is_loopback_endpoint(e)]
        if remote or not is_loopback_endpoint(f"tcp/{args.host}:0"):
            log.error(
                "not a loopback address: %s (pass --allow-remote to mean it)",
                ", ".join(remote) or args.host,
            )
            return EXIT_USAGE
    if not 0 < args.rate <= 60:  # noqa: PLR2004
        log.error("--rate must be in (0, 60] Hz")
        return EXIT_USAGE
    with StopEvent() as stop, stop_on_signals(stop.set):
        try:
            stats = serve(
                connect,
                stop=stop,
                cell=cell or DEFAULT_CELL,
                host=args.host,
                port=args.port,
                rate_hz=args.rate,
            )
        except ViewError as exc:
            log.error("%s", exc)
            return EXIT_ERROR
    log.info(
        "view stopped: %d frames, %d scenes drawn, rejected %s",
        stats.frames,
        stats.scenes,
        stats.rejected or "none",
    )
    if args.summary:
        Path(args.summary).write_text(json.dumps(stats.as_dict(), indent=2) + "\n")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
