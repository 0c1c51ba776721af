"""Where the emulator's obstacle truth comes from: the scenario itself, or the feed.

Theory of operation
-------------------
The server asks its source once per control cycle, just before
:meth:`~robot_emulator.robot.Robot.tick`, for the obstacles true at that tick
(:meth:`ObstacleSource.poll`) and hands them to the robot, which measures the
clearance on the same snapshot as ``actual_q``. A source never blocks.

* :class:`ScenarioSource` evaluates the scenario on the emulator's **own cycle
  clock**: tick ``k`` is scenario time ``t = (k - start_tick) * dt``, the same
  clock as RTDE ``timestamp`` (an overrun's skipped cycles advance it too,
  :meth:`~robot_emulator.robot.Robot.catch_up`, so like ``timestamp`` it
  keeps pace with the wall clock). It
  needs nothing from the feed, so a feed that dies or freezes cannot hide a
  collision: the obstacles keep moving here whatever the feed publishes.
  Before the start (``t < 0``) the obstacles stand where they are at
  ``t = 0``, which is :meth:`Scenario.obstacles_at`'s own rule, and contacts
  there count (they are real); ``t`` is passed through unclamped, so the
  statistics report negative times for them.
* :class:`FeedSource` subscribes to the feed's scene key with a
  ``RingChannel(1)`` handler and calls ``try_recv()`` once per tick
  (never blocks, needs no thread, keeps only the newest scene).
  Each message is decoded by :func:`protocol.wire.obstacles.decode_scene`; a
  rejected one is counted and logged at most once a second and the previous
  scene stays in force. The age of the scene in force (``time.time_ns()``
  against the publisher's ``stamp_ns``) is tracked, because with the feed as
  its source the truth is only as fresh as the feed.

The start instant ``start_at_ns`` (wall clock, ``time.time_ns`` epoch) is
shared by every process of a run; :func:`start_tick_for` converts it once, just
before the loop starts, to the first tick whose wall time is at or after it.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Sequence
from typing import Any, Final, Protocol

import zenoh

from protocol.process.zenoh_settings import subscriber_settings
from protocol.wire.obstacles import Obstacle, Scene, decode_scene

__all__ = [
    "FeedSource",
    "ObstacleSource",
    "ScenarioLike",
    "ScenarioSource",
    "open_feed_session",
    "start_tick_for",
    "zenoh_feed_config",
]

log = logging.getLogger(__name__)

_LOG_INTERVAL_NS: Final = 1_000_000_000
"""At most one log line a second per kind of trouble [ns]."""
FEED_STALE_S: Final = 1.0
"""A feed scene older than this is logged as stale (once per episode) [s]."""


class ScenarioLike(Protocol):
    """What :class:`ScenarioSource` needs of a scenario."""

    def obstacles_at(self, t: float) -> Sequence[Obstacle]:
        """Every obstacle at scenario time ``t`` [s], base frame."""
        ...


class ObstacleSource(Protocol):
    """Where the obstacles of each tick come from."""

    kind: str
    """``"scenario"`` or ``"feed"`` (the summary's ``clearance_source``)."""
    start_tick: int | None
    """The tick at which scenario time is 0; None: not known yet (the start
    gate is waiting), scenario time stays 0."""

    def poll(self, tick: int) -> Sequence[Obstacle]:
        """The obstacles true at control cycle ``tick`` (never blocks)."""
        ...

    def time_s(self, tick: int) -> float:
        """Scenario time of ``tick`` on the emulator's cycle clock [s]."""
        ...

    def summary(self) -> dict[str, Any]:
        """Counters for the exit summary (JSON-ready)."""
        ...

    def close(self) -> None:
        """Release what the source holds (idempotent)."""
        ...


def start_tick_for(
    start_at_ns: int, now_wall_ns: int, period_ns: int, next_tick: int = 1
) -> int:
    """The first tick whose wall time is at or after ``start_at_ns``.

    Args:
        start_at_ns: The run's start instant, ``time.time_ns`` epoch [ns].
        now_wall_ns: ``time.time_ns()`` read now [ns].
        period_ns: The control period [ns].
        next_tick: The index of the next tick, which falls one period from
            now (the server's first deadline is ``now + period``).

    Returns:
        ``next_tick + ceil((start_at_ns - now - period) / period)``: tick
        ``next_tick + i`` runs at about ``now + (i + 1) * period``. May be
        below ``next_tick`` (even negative) when the start is past: the
        scenario is then joined in progress.
    """
    ahead = start_at_ns - now_wall_ns - period_ns
    return next_tick + -(-ahead // period_ns)


class ScenarioSource:
    """Obstacles from the scenario itself, on the emulator's cycle clock.

    Args:
        scenario: Anything with ``obstacles_at(t)`` (a
            :class:`protocol.world.scenario.Scenario`).
        start_tick: The tick at which scenario time is 0.
        dt: The control period [s].
    """

    kind = "scenario"

    def __init__(
        self, scenario: ScenarioLike, start_tick: int | None, dt: float
    ) -> None:
        self.scenario = scenario
        self.start_tick = start_tick
        self.dt = dt
        self.errors = 0
        self._last: Sequence[Obstacle] = ()
        self._last_log_tick: int | None = None
        self._log_every = max(1, round(1.0 / dt))

    def time_s(self, tick: int) -> float:
        """``(tick - start_tick) * dt`` [s]: negative before the start.

        0 while the start is not known.
        """
        start = self.start_tick
        return 0.0 if start is None else (tick - start) * self.dt

    def poll(self, tick: int) -> Sequence[Obstacle]:
        """``scenario.obstacles_at(t)`` for this tick.

        A scenario that raises is counted and logged at most once a second of
        cycles; the obstacles of the last good tick stay in force.
        """
        t = self.time_s(tick)
        try:
            self._last = self.scenario.obstacles_at(t)
        except Exception as exc:
            # A broken scenario must not stop the robot; it is counted.
            self.errors += 1
            if self._last_log_tick is None or tick - self._last_log_tick >= (
                self._log_every
            ):
                self._last_log_tick = tick
                log.error(
                    "scenario failed at t = %.3f s (%d errors so far): %s",
                    t,
                    self.errors,
                    exc,
                )
        return self._last

    def summary(self) -> dict[str, Any]:
        """``scenario_errors``."""
        return {"scenario_errors": self.errors}

    def close(self) -> None:
        """Nothing to release."""


# --------------------------------------------------------------------- feed
def zenoh_feed_config(connect: Sequence[str]) -> zenoh.Config:
    """The emulator's zenoh configuration: a peer that only connects.

    Peer mode, multicast scouting off, ``connect/endpoints`` exactly
    ``connect``, reconnection every 100 ms backing off to 500 ms, no listen
    endpoint (the emulator accepts no zenoh links), and ``scouting/delay`` 0
    so that opening the session does not wait 500 ms for peers (the
    subscription reaches the feed when the link comes up).

    Args:
        connect: Zenoh endpoints of the feed, e.g. ``tcp/127.0.0.1:7447``.

    Raises:
        zenoh.ZError: zenoh refuses a value (e.g. a malformed endpoint).
    """
    config = zenoh.Config()
    for key, value in subscriber_settings(connect).items():
        config.insert_json5(key, json.dumps(value))
    return config


def open_feed_session(connect: Sequence[str]) -> zenoh.Session:
    """Open the zenoh session to the feed (returns at once; links in background).

    Raises:
        zenoh.ZError: the configuration is refused or the session cannot open.
    """
    return zenoh.open(zenoh_feed_config(connect))


class FeedSource:
    """The newest scene of the obstacle feed, polled once per tick.

    Args:
        session: An open zenoh session (the caller closes it).
        key: The scene key, :func:`protocol.wire.keys.scene_key` of the cell.
        start_tick: The tick at which scenario time is 0 (for the times of the
            statistics only; the scenes are used as they arrive).
        dt: The control period [s].
        wall_clock: ``time.time_ns``; injectable for tests [ns].
        monotonic: ``time.monotonic_ns``; injectable for tests [ns].
    """

    kind = "feed"

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        *,
        start_tick: int | None = 1,
        dt: float = 0.002,
        wall_clock: Callable[[], int] = time.time_ns,
        monotonic: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.key = key
        self.start_tick = start_tick
        self.dt = dt
        self._wall = wall_clock
        self._mono = monotonic
        self._sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(1))
        self.scene: Scene | None = None
        self.received = 0
        self.rejected = 0
        self.age_max_s = 0.0
        """Oldest the scene in force got, once there was one [s]."""
        self._last_reject_log_ns: int | None = None
        self._stale = False
        self._closed = False

    def time_s(self, tick: int) -> float:
        """``(tick - start_tick) * dt`` [s] (0 while the start is not known)."""
        start = self.start_tick
        return 0.0 if start is None else (tick - start) * self.dt

    def poll(self, tick: int) -> Sequence[Obstacle]:
        """Take the newest scene if one arrived; the obstacles in force.

        Returns:
            The obstacles of the newest accepted scene, or none before the
            first one.
        """
        sample = self._sub.try_recv()
        if sample is not None:
            self._take(sample.payload.to_bytes())
        scene = self.scene
        if scene is None:
            return ()
        age_s = self.age_s()
        assert age_s is not None
        self.age_max_s = max(self.age_max_s, age_s)
        if age_s > FEED_STALE_S and not self._stale:
            self._stale = True
            log.warning(
                "obstacle feed stale: scene %d is %.1f s old; the clearance uses it",
                scene.seq,
                age_s,
            )
        return scene.obstacles

    def _take(self, data: bytes) -> None:
        try:
            scene = decode_scene(data)
        except Exception as exc:  # ObstacleSchemaError, or a decoder bug
            # Whatever a publisher sends must not stop the robot.
            self.rejected += 1
            now = self._mono()
            last = self._last_reject_log_ns
            if last is None or now - last >= _LOG_INTERVAL_NS:
                self._last_reject_log_ns = now
                log.warning(
                    "obstacle message rejected (%d so far): %s", self.rejected, exc
                )
            return
        self.received += 1
        if self.scene is None:
            log.info(
                "first obstacle scene from %r: %d obstacles",
                scene.source,
                len(scene.obstacles),
            )
        if self._stale:
            self._stale = False
            log.info("obstacle feed fresh again (scene %d)", scene.seq)
        self.scene = scene

    def age_s(self) -> float | None:
        """Age of the scene in force against the wall clock [s]; None if none.

        Publisher and emulator clocks are the same clock on one machine;
        across machines the age includes their offset (it is not negative).
        """
        if self.scene is None:
            return None
        return max(0.0, (self._wall() - self.scene.stamp_ns) * 1e-9)

    def summary(self) -> dict[str, Any]:
        """``feed_scenes_received``, ``feed_rejected`` and the scene ages [s]."""
        age = self.age_s()
        return {
            "feed_scenes_received": self.received,
            "feed_rejected": self.rejected,
            "feed_scene_age_s": None if age is None else round(age, 6),
            "feed_scene_age_max_s": (
                round(self.age_max_s, 6) if self.scene is not None else None
            ),
        }

    def close(self) -> None:
        """Undeclare the subscriber (idempotent)."""
        if not self._closed:
            self._closed = True
            self._sub.undeclare()  # type: ignore[no-untyped-call]
