"""The live view's process: subscribe on zenoh, draw on a viser page in the browser.

Theory of operation
-------------------
One zenoh session (a peer that listens nowhere, multicast scouting off) connects
to the endpoints it is given: the feed's, and each controller's ``debug_listen``
(a controller's frames do not travel through the feed: peers linked only
through a third peer hear nothing). Three subscribers, each a
``RingChannel`` polled without blocking:

* the feed's scene, :func:`protocol.wire.keys.scene_key` (newest only);
* every arm's debug frames, :func:`protocol.wire.keys.arm_debug_selector`
  (a small ring, so two arms' frames do not displace each other);
* every arm's true capsules, ``swerve/<cell>/arms/*/truth`` (cells only).

A loop at ``rate_hz`` (30 Hz by default) drains them, decodes and validates
each message (a bad one is logged once per kind, counted and dropped), and
updates the :class:`viewer.scene.ViewScene`; the status panel is refreshed
at 5 Hz. Nothing here runs in another process's loop: the controllers publish
at most 30 frames a second and only while this view is subscribed
(``controller.debug_stream``).

The page is served by viser on ``127.0.0.1:8080`` unless told otherwise; its
web client ships inside the viser wheel, so nothing is fetched at run time.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import viser
import zenoh

from protocol.process.signals import StopEvent
from protocol.process.zenoh_settings import subscriber_settings
from protocol.wire.debug import DebugSchemaError, decode_debug
from protocol.wire.keys import DEFAULT_CELL, arm_debug_selector, scene_key
from protocol.wire.obstacles import ObstacleSchemaError, decode_scene
from viewer.scene import ViewScene

__all__ = ["ViewError", "ViewStats", "serve"]

log = logging.getLogger("viewer")

_STATUS_PERIOD_S: Final = 0.2
_DEBUG_RING: Final = 16


class ViewError(RuntimeError):
    """The view cannot start (zenoh refused, the port is taken)."""


@dataclass
class ViewStats:
    """What the view received and drew."""

    scenes: int = 0
    frames: int = 0
    truth: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    url: str = ""

    def as_dict(self) -> dict[str, Any]:
        """For ``--summary``: the counts and the page's address."""
        return {
            "scenes": self.scenes,
            "frames": self.frames,
            "truth": self.truth,
            "rejected": dict(self.rejected),
            "url": self.url,
        }


def _session(connect: Sequence[str]) -> zenoh.Session:
    config = zenoh.Config()
    for key, value in subscriber_settings(connect).items():
        config.insert_json5(key, json.dumps(value))
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise ViewError(f"cannot open a zenoh session: {exc}") from None


def _server(host: str, port: int) -> viser.ViserServer:
    try:
        server = viser.ViserServer(host=host, port=port, verbose=False)
    except OSError as exc:
        raise ViewError(f"cannot serve the view on {host}:{port}: {exc}") from None
    if port and server.get_port() != port:
        # viser moves on to the next free port by itself; a page somewhere
        # else than asked for is an error here, said as one.
        server.stop()
        raise ViewError(
            f"cannot serve the view on {host}:{port}: the port is taken "
            "(--port another, or 0 for any free one)"
        )
    return server


def serve(
    connect: Sequence[str],
    *,
    stop: StopEvent,
    cell: str = DEFAULT_CELL,
    host: str = "127.0.0.1",
    port: int = 8080,
    rate_hz: float = 30.0,
) -> ViewStats:
    """Serve the live view until ``stop`` is set.

    Args:
        connect: Zenoh endpoints: the feed's and the controllers' debug
            endpoints.
        stop: Ends the loop (a signal handler sets it).
        cell: The cell's key chunk.
        host: Address the page is served on (loopback unless told).
        port: Its TCP port; a taken port is an error, not another port.
        rate_hz: Redraws per second at most.

    Raises:
        ViewError: zenoh refused the session or the port is taken.
    """
    stats = ViewStats()
    server = _server(host, port)
    stats.url = f"http://{host}:{server.get_port()}"
    session = _session(connect)
    try:
        view = ViewScene(server)
        subs = {
            "scene": session.declare_subscriber(
                scene_key(cell), zenoh.handlers.RingChannel(1)
            ),
            "debug": session.declare_subscriber(
                arm_debug_selector(cell), zenoh.handlers.RingChannel(_DEBUG_RING)
            ),
            "truth": session.declare_subscriber(
                f"swerve/{cell}/arms/*/truth", zenoh.handlers.RingChannel(_DEBUG_RING)
            ),
        }
        log.info(
            "ready: the live view on %s (cell %s, zenoh %s)",
            stats.url,
            cell,
            ", ".join(connect) or "no endpoints",
        )
        period = 1.0 / rate_hz
        next_status = 0.0
        while not stop.is_set():
            start = time.monotonic()
            _drain(subs, view, stats)
            if start >= next_status:
                next_status = start + _STATUS_PERIOD_S
                view.show_status()
            stop.wait(max(0.0, period - (time.monotonic() - start)))
    finally:
        session.close()  # type: ignore[no-untyped-call]
        server.stop()
    return stats


def _reject(stats: ViewStats, kind: str, reason: str) -> None:
    count = stats.rejected.get(kind, 0)
    if not count:
        log.warning("a %s message was rejected (counted, dropped): %s", kind, reason)
    stats.rejected[kind] = count + 1


def _drain(subs: dict[str, Any], view: ViewScene, stats: ViewStats) -> None:
    """Draw whatever arrived since the last pass."""
    sample = subs["scene"].try_recv()
    if sample is not None:
        try:
            view.show_obstacles(decode_scene(sample.payload.to_bytes()))
            stats.scenes += 1
        except ObstacleSchemaError as exc:
            _reject(stats, "scene", exc.reason)
    newest: dict[str, Any] = {}
    while (sample := subs["debug"].try_recv()) is not None:
        newest[str(sample.key_expr)] = sample  # only each arm's newest is drawn
    for sample in newest.values():
        try:
            view.show_frame(decode_debug(sample.payload.to_bytes()))
            stats.frames += 1
        except DebugSchemaError as exc:
            _reject(stats, "debug", exc.reason)
    truths: dict[str, Any] = {}
    while (sample := subs["truth"].try_recv()) is not None:
        truths[str(sample.key_expr)] = sample
    for key, sample in truths.items():
        try:
            view.show_truth(key.split("/")[-2], decode_scene(sample.payload.to_bytes()))
            stats.truth += 1
        except ObstacleSchemaError as exc:
            _reject(stats, "truth", exc.reason)
