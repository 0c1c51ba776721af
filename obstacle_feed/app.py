"""The feed process: load the scenario, publish its scenes on deadlines, summarise.

Theory of operation
-------------------
Two clocks, for two jobs:

* **Scenario time** is wall time: ``t = (time.time_ns() - start_at_ns) / 1e9``
  [s]. The launcher hands the same ``start_at_ns`` to every process, so the
  feed and the controller agree on ``t`` without talking; each scene carries
  ``t`` and the wall-clock ``stamp_ns`` it was sampled at.
* **Deadlines** are on ``time.monotonic_ns()``, which never jumps: tick ``k``
  is due at ``t0 + k * period_ns`` (absolute, so errors never accumulate into
  drift). The loop sleeps until the deadline (optionally the last ``spin_us``
  in a busy-wait), samples the scenario, publishes, and moves to the next
  deadline. When a tick finishes past the next deadline it is an **overrun**:
  counted, and the missed slots are skipped (no catch-up burst), staying on
  the same grid.

Like the emulator (and unlike an asyncio shell) the loop is
synchronous: zenoh's Python API is blocking and does its I/O on its own
threads, so an event loop would add nothing but latency. SIGINT and SIGTERM
are handled here, in one place, by setting the ``stop`` event the loop waits
on. On stop, the feed undeclares its token, queryable and publisher
(:meth:`obstacle_feed.publisher.ScenePublisher.close`).
"""

from __future__ import annotations

import contextlib
import faulthandler
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

from obstacle_feed.config import TABLE, FeedConfig
from obstacle_feed.errors import ConfigError
from obstacle_feed.publisher import ScenePublisher
from obstacle_feed.zenoh_config import build_zenoh_config, endpoints_of
from protocol.process.signals import StopEvent, StopFlag, stop_on_signals
from protocol.process.start_gate import StartGate
from protocol.process.zenoh_settings import is_loopback_endpoint
from protocol.wire.feed_description import FeedDescription, encode_description
from protocol.wire.obstacles import Scene, encode_scene
from protocol.world.scenario import Scenario
from protocol.world.scenario_file import load_scenario

__all__ = [
    "Clock",
    "Ticker",
    "make_scene",
    "resolve_duration_s",
    "run",
    "scenario_time_s",
]

log = logging.getLogger(__name__)

_NS_PER_S: Final = 1_000_000_000
_DURATION_MARGIN_S: Final = 1.0
"""The feed outlives its scenario by this much by default [s]."""


@dataclass(frozen=True, slots=True)
class Clock:
    """The clocks the loop reads, injectable for tests.

    Attributes:
        monotonic_ns: Deadline clock [ns] (``time.monotonic_ns``).
        wall_ns: Scenario and stamp clock [ns since the epoch]
            (``time.time_ns``).
    """

    monotonic_ns: Callable[[], int] = time.monotonic_ns
    wall_ns: Callable[[], int] = time.time_ns


def scenario_time_s(wall_ns: int, start_at_ns: int) -> float:
    """Scenario time at wall-clock instant ``wall_ns`` [s] (negative before start)."""
    return (wall_ns - start_at_ns) / 1e9


def resolve_duration_s(config: FeedConfig, scenario: Scenario) -> float:
    """Scenario time at which the feed stops [s]; 0 means never."""
    if config.duration_s is None:
        return scenario.duration_s + _DURATION_MARGIN_S
    return config.duration_s


def make_scene(scenario: Scenario, seq: int, wall_ns: int, start_at_ns: int) -> Scene:
    """The scene the feed publishes when sampled at ``wall_ns``.

    Args:
        scenario: What is played.
        seq: Sequence number of this scene.
        wall_ns: Sampling instant, ``time.time_ns()`` [ns]; becomes
            ``stamp_ns``.
        start_at_ns: Wall-clock instant of scenario time 0 [ns].

    Returns:
        The scene at scenario time ``t = (wall_ns - start_at_ns) / 1e9`` [s],
        every obstacle's pose and velocity in the base frame.
    """
    t = scenario_time_s(wall_ns, start_at_ns)
    return Scene(seq, wall_ns, t, scenario.obstacles_at(t), scenario.name)


class Ticker:
    """Absolute deadlines ``start_ns + k * period_ns`` with overrun accounting.

    Args:
        period_ns: Tick period [ns], > 0.
        start_ns: Deadline of the first tick, monotonic clock [ns].
    """

    def __init__(self, period_ns: int, start_ns: int) -> None:
        if period_ns <= 0:
            raise ValueError(f"period must be > 0 ns, got {period_ns}")
        self.period_ns = period_ns
        self.deadline_ns = start_ns
        self.overruns = 0
        self.skipped = 0

    def advance(self, now_ns: int) -> int:
        """Move to the next deadline after a tick that finished at ``now_ns``.

        Args:
            now_ns: Monotonic time at the end of the tick [ns].

        Returns:
            How many slots were skipped (0 unless the tick overran: finished at
            or past the next deadline, in which case the deadline moves to the
            first slot still ahead, on the same grid).
        """
        self.deadline_ns += self.period_ns
        if now_ns < self.deadline_ns:
            return 0
        missed = (now_ns - self.deadline_ns) // self.period_ns + 1
        self.deadline_ns += missed * self.period_ns
        self.overruns += 1
        self.skipped += missed
        return missed


@dataclass(slots=True)
class _Published:
    """The latest scene and counters, replaced whole (read from zenoh's thread)."""

    scene: Scene | None = None
    overruns: int = 0


def _wait_until(deadline_ns: int, stop: StopFlag, clock: Clock, spin_ns: int) -> None:
    """Sleep (then spin the last ``spin_ns``) until ``deadline_ns`` or ``stop``."""
    remaining = deadline_ns - clock.monotonic_ns() - spin_ns
    if remaining > 0 and stop.wait(remaining / _NS_PER_S):
        return
    if spin_ns:
        while clock.monotonic_ns() < deadline_ns and not stop.is_set():
            pass


SHUTDOWN_TIMEOUT_S: Final = 6.0
"""After SIGINT/SIGTERM the feed must be gone within this [s], or it dumps every
thread's stack to stderr and exits 1 (``faulthandler``, from its own C thread,
so even a thread stuck holding the GIL cannot stop it). The hang this caught was
the stop itself: a ``threading.Event`` set from the signal handler deadlocks
when the signal lands while the loop's ``wait`` holds the event's lock
(:mod:`protocol.process.signals`); the feed now stops on a
:class:`protocol.process.signals.StopEvent`. The deadline stays, for whatever
else may wedge a stop (zenoh's threads)."""


def _stop_within(stop: StopFlag) -> Callable[[], None]:
    """The signal action: arm the shutdown deadline, then set ``stop``."""

    def request() -> None:
        faulthandler.dump_traceback_later(SHUTDOWN_TIMEOUT_S, exit=True)
        stop.set()

    return request


def run(
    config: FeedConfig,
    *,
    stop: StopFlag | None = None,
    on_ready: Callable[[ScenePublisher], None] | None = None,
    clock: Clock | None = None,
    gate: StartGate | None = None,
) -> dict[str, Any]:
    """Publish the scenario until its duration is up or ``stop`` is set.

    Without ``stop``, SIGINT and SIGTERM set one (and are restored on return).

    Args:
        config: The feed's configuration.
        stop: Set it to stop the feed (a test or an embedding launcher).
        on_ready: Called once the session is open and declared.
        clock: Clocks to use (tests).
        gate: The run's start instant when it arrives later (``--start-at-ns
            stdin``): until then the feed publishes scenario time 0 (the
            obstacles' initial poses); a gate that closes without an instant
            leaves the feed on its own start, as without ``start_at_ns``.

    Returns:
        The summary: scenes published, overruns, skipped slots, achieved rate
        [Hz], duration [s], queries answered, CPU time of the process [s],
        and ``zenoh_closed``: False when closing the session wedged and was
        left behind (the caller should then exit without waiting on zenoh).

    Raises:
        protocol.world.scenario_file.ScenarioError: The scenario does not load.
        obstacle_feed.errors.FeedError: Zenoh cannot open (a listen endpoint
            is taken) or declare.
    """
    clock = clock or Clock()
    scenario = load_scenario(config.scenario)
    rate_hz = config.rate_hz if config.rate_hz is not None else scenario.feed_rate_hz
    period_ns = round(_NS_PER_S / rate_hz)
    duration_s = resolve_duration_s(config, scenario)
    own_start_ns = clock.wall_ns()
    gate = gate if gate is not None else StartGate(config.start_at_ns)

    def start_at(wall_ns: int) -> int:
        """Scenario time 0 [ns]: the shared instant, else ``wall_ns`` (time 0).

        ``wall_ns`` while the gate waits; the feed's own start without one.
        """
        shared = gate.start_at_ns
        if shared is not None:
            return shared
        return wall_ns if gate.waiting else own_start_ns

    start_at_ns = start_at(clock.wall_ns())
    zconfig = build_zenoh_config(config)
    listen = endpoints_of(zconfig, "listen")
    remote = [e for e in listen if not is_loopback_endpoint(e)]
    if remote and not config.allow_remote:
        raise ConfigError(
            f"{TABLE}.listen",
            f"{', '.join(remote)} is not a loopback endpoint; set allow_remote "
            "(--allow-remote) to serve other machines",
        )
    state = _Published()

    def describe() -> bytes:
        latest = state.scene
        return encode_description(
            FeedDescription(
                scenario=scenario.name,
                rate_hz=rate_hz,
                start_at_ns=start_at(clock.wall_ns()),
                duration_s=duration_s,
                overruns=state.overruns,
                scene=latest,
            )
        )

    spin_ns = config.spin_us * 1000
    status_ns = round(config.status_interval_s * _NS_PER_S)
    seq = 0
    first_ns = last_ns = 0
    cpu_start_s = time.process_time()
    ticker = Ticker(period_ns, clock.monotonic_ns())
    signals = contextlib.ExitStack()  # SIGINT/SIGTERM while no stop is given
    link = ScenePublisher(zconfig, config.cell, describe, listen)
    try:
        if stop is None:
            stop = signals.enter_context(StopEvent())
            signals.enter_context(stop_on_signals(_stop_within(stop)))
        log.info(
            "ready: publishing %s on %s at %g Hz, listening on %s",
            scenario.name,
            link.scene_key,
            rate_hz,
            ", ".join(listen) if listen else "(nothing)",
        )
        connect = endpoints_of(zconfig, "connect")
        log.info(
            "scenario %s: %d obstacles, duration %g s, feed stops at t = %s; %s%s",
            scenario.source_path or scenario.name,
            len(scenario.obstacles),
            scenario.duration_s,
            f"{duration_s:g} s" if duration_s > 0 else "never",
            "start gate: time 0 until the start instant arrives on stdin"
            if gate.waiting
            else f"start_at_ns {start_at_ns} "
            f"(t = {scenario_time_s(clock.wall_ns(), start_at_ns):.3f} s now)",
            f"; connecting to {', '.join(connect)}" if connect else "",
        )
        if on_ready is not None:
            on_ready(link)
        ticker.deadline_ns = clock.monotonic_ns()
        next_status_ns = ticker.deadline_ns + status_ns
        while not stop.is_set():
            _wait_until(ticker.deadline_ns, stop, clock, spin_ns)
            if stop.is_set():
                break
            wall_ns = clock.wall_ns()
            scene = make_scene(scenario, seq, wall_ns, start_at(wall_ns))
            t = scene.scenario_time_s
            if duration_s > 0 and t >= duration_s:
                if seq == 0:
                    log.warning("scenario time %.3f s is already past the end", t)
                break
            link.put(encode_scene(scene))
            state.scene = scene
            now_ns = clock.monotonic_ns()
            if seq == 0:
                first_ns = now_ns
            last_ns = now_ns
            seq += 1
            if ticker.advance(now_ns):
                state.overruns = ticker.overruns
            if status_ns and now_ns >= next_status_ns:
                next_status_ns += status_ns
                log.info(
                    "status: t = %.3f s, %d scenes, %d overruns, %s",
                    t,
                    seq,
                    ticker.overruns,
                    "subscribed" if link.matched else "no subscriber",
                )
    finally:
        closed = link.close()
        signals.close()
    elapsed_s = (last_ns - first_ns) / _NS_PER_S
    cpu_s = time.process_time() - cpu_start_s
    achieved = (seq - 1) / elapsed_s if seq > 1 and elapsed_s > 0 else 0.0
    result = {
        "scenario": scenario.name,
        "scenes": seq,
        "overruns": ticker.overruns,
        "skipped_slots": ticker.skipped,
        "rate_hz": rate_hz,
        "achieved_rate_hz": achieved,
        "elapsed_s": elapsed_s,
        "queries": link.queries,
        "cpu_s": cpu_s,
        "zenoh_closed": closed,
    }
    log.info(
        "summary: %d scenes published in %.3f s (%.2f Hz achieved, target %g Hz), "
        "%d overruns (%d slots skipped), %d describe queries answered, "
        "%.2f s CPU",
        seq,
        elapsed_s,
        achieved,
        rate_hz,
        result["overruns"],
        result["skipped_slots"],
        link.queries,
        cpu_s,
    )
    return result
