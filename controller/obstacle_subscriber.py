"""The controller's obstacle input: the only zenoh code in the controller.

Theory of operation
-------------------
A zenoh subscriber with a ``RingChannel(1)`` handler keeps only the newest
sample; the control loop calls :meth:`ObstacleSubscriber.poll` once per cycle,
which never blocks (a plain callback runs on its own thread and contends for
the GIL with a busy loop; ``try_recv`` does not: docs/architecture.md, "Zenoh:
what the code relies on"). Each sample is
decoded and validated by :func:`protocol.wire.obstacles.decode_scene`; a rejected one
is counted and logged at most once a second and the previous scene stays in
force (its age keeps growing, so the stale policy still applies).

Scenes are ordered by their ``stamp_ns`` (the feed's wall clock), not by
``seq``: a scene no newer than the one in force is dropped and counted, while
a newer stamp with a lower ``seq`` is a restarted feed and is taken. When the
feed stays silent for long, the app calls :meth:`ObstacleSubscriber.recover`
(a new declaration, then a new session, alternating).

The age of the scene in force (:meth:`ObstacleSubscriber.age_ns`) does not
trust the feed's clock: the offset between its wall clock and ours is
estimated from the scenes' arrival (:mod:`controller.clock_offset`), so a feed
on another, unsynchronised host ages its scenes correctly; ``synchronized``
clocks (``obstacle_clock``) skip the estimate.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Sequence
from typing import Final

import zenoh

from controller.clock_offset import ClockOffset
from controller.errors import ControllerError
from protocol.process.zenoh_settings import subscriber_settings
from protocol.wire.keys import scene_key
from protocol.wire.obstacles import ObstacleSchemaError, Scene, decode_scene

__all__ = ["ObstacleSubscriber", "zenoh_config"]

log = logging.getLogger(__name__)

_LOG_INTERVAL_NS: Final = 1_000_000_000


def zenoh_config(
    connect: Sequence[str], file: str | None = None, listen: Sequence[str] = ()
) -> zenoh.Config:
    """The controller's zenoh configuration.

    Args:
        connect: Endpoints of the feed.
        file: A json5 file to start from instead of the embedded settings (a
            peer that only connects to the feed,
            :mod:`protocol.process.zenoh_settings`); its connect endpoints are
            replaced by ``connect`` when given.
        listen: Endpoints to listen on as well, for the live view
            (``debug_listen``); a taken port then fails the session's opening.

    Raises:
        ControllerError: The file cannot be loaded or zenoh refuses a value.
    """
    if file is None:
        config = zenoh.Config()
        settings = subscriber_settings(connect)
    else:
        try:
            config = zenoh.Config.from_file(file)
        except (zenoh.ZError, OSError, ValueError) as exc:
            raise ControllerError(f"cannot load zenoh config {file}: {exc}") from None
        settings = {"connect/endpoints": list(connect)} if connect else {}
    if listen:
        settings["listen/endpoints"] = list(listen)
        settings["listen/exit_on_failure"] = True
    for key, value in settings.items():
        try:
            config.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            raise ControllerError(f"zenoh refuses {key} = {value!r}: {exc}") from None
    return config


class ObstacleSubscriber:
    """The newest obstacle scene, polled once per cycle.

    Args:
        session: An open zenoh session.
        cell: The cell whose scenes to follow.
        reopen: Opens a fresh session for :meth:`recover` (None: never).
        estimate_offset: Estimate the feed's clock offset from the arrivals
            (:mod:`controller.clock_offset`); False trusts synchronised clocks.
        wall_ns: Our wall clock [ns] (injected by tests).
    """

    def __init__(
        self,
        session: zenoh.Session,
        cell: str = "default",
        *,
        reopen: Callable[[], zenoh.Session] | None = None,
        estimate_offset: bool = True,
        wall_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.key = scene_key(cell)
        self._reopen = reopen
        self._own_session: zenoh.Session | None = None
        self.reopens = 0
        self._sub = session.declare_subscriber(self.key, zenoh.handlers.RingChannel(1))
        self.scene: Scene | None = None
        self.received = 0
        self.rejected = 0
        self.out_of_order = 0
        self.restarts_seen = 0
        self.resubscribes = 0
        self._session = session
        self._last_log_ns = 0
        self._wall_ns = wall_ns
        self.clock = ClockOffset() if estimate_offset else None
        """The feed's clock offset estimate (None: clocks trusted)."""

    def poll(self) -> Scene | None:
        """Take the newest sample if one arrived; returns the scene in force."""
        sample = self._sub.try_recv()
        if sample is None:
            return self.scene
        try:
            scene = decode_scene(sample.payload.to_bytes())
        except ObstacleSchemaError as exc:
            self.rejected += 1
            now = time.monotonic_ns()
            if now - self._last_log_ns > _LOG_INTERVAL_NS:
                self._last_log_ns = now
                log.warning(
                    "obstacle message rejected (%d so far): %s", self.rejected, exc
                )
            return self.scene
        current = self.scene
        if (
            current is not None
            and scene.source == current.source
            and scene.stamp_ns <= current.stamp_ns
        ):
            self.out_of_order += 1  # an older (or repeated) scene: keep the newer
            return current
        restarted = False
        if current is not None and scene.seq < current.seq:
            # Newer stamp, lower seq: the feed restarted.
            restarted = True
            self.restarts_seen += 1
            log.info(
                "obstacle feed restarted (seq %d after %d)", scene.seq, current.seq
            )
        if self.clock is not None:
            if restarted or (current is not None and scene.source != current.source):
                self.clock.reset()  # perhaps on another host: another clock
            self.clock.observe(scene.stamp_ns, self._wall_ns())
        self.received += 1
        self.scene = scene
        return scene

    def age_ns(self, now_wall_ns: int) -> int | None:
        """Age of the scene in force at our wall-clock ``now_wall_ns`` [ns].

        ``now - stamp - offset`` with the estimated offset of the feed's clock
        (:mod:`controller.clock_offset`), else ``now - stamp``; None if no
        scene arrived yet.
        """
        if self.scene is None:
            return None
        offset = 0 if self.clock is None else self.clock.offset_ns or 0
        return now_wall_ns - self.scene.stamp_ns - offset

    def resubscribe(self) -> None:
        """Declare the subscriber afresh (after a long silence of the feed).

        Cheap, and the recovery step for a subscription that no longer matches
        the feed's publisher; the scene in force stays until a newer arrives.
        """
        self._sub.undeclare()  # type: ignore[no-untyped-call]
        self._sub = self._session.declare_subscriber(
            self.key, zenoh.handlers.RingChannel(1)
        )
        self.resubscribes += 1

    def recover(self) -> str:
        """One recovery step after a long silence of the feed; returns what it did.

        Alternates a fresh declaration (:meth:`resubscribe`) with, when a
        ``reopen`` factory was given, a new zenoh session: a transport that
        died silently (zenoh's low-latency one did, after process stalls;
        docs/reliability.md) takes a redeclaration nowhere, while a
        fresh session links anew. The first session stays with its owner.
        """
        if self._reopen is None or self.resubscribes <= self.reopens:
            self.resubscribe()
            return "declared the subscriber again"
        self._sub.undeclare()  # type: ignore[no-untyped-call]
        if self._own_session is not None:
            self._own_session.close()  # type: ignore[no-untyped-call]
        self._own_session = self._session = self._reopen()
        self._sub = self._session.declare_subscriber(
            self.key, zenoh.handlers.RingChannel(1)
        )
        self.reopens += 1
        return "opened a new zenoh session"

    def close(self) -> None:
        """Undeclare the subscriber (and close a session it opened itself)."""
        self._sub.undeclare()  # type: ignore[no-untyped-call]
        if self._own_session is not None:
            self._own_session.close()  # type: ignore[no-untyped-call]
            self._own_session = None
