"""The stall probe: accounting, and its schedule on a hand-stepped clock."""

from __future__ import annotations

import json
import threading

import pytest

from deploy import stallprobe
from deploy.stallprobe import LATENESS_EDGES_US, Probe


def test_record_bins_every_wakeup_and_keeps_only_stalls() -> None:
    probe = Probe(period_ns=1_000_000, threshold_ns=3_000_000)
    for lateness_us in (10, 60, 150, 2_999, 3_000, 25_000, 2_000_000):
        probe.record(lateness_us * 1000, wall_ns=lateness_us, mono_ns=-lateness_us)
    assert probe.wakeups == 7
    assert probe.stall_count == 3
    assert [s.lateness_us for s in probe.stalls] == [3_000, 25_000, 2_000_000]
    assert probe.stalls[1].wall_ns == 25_000
    assert probe.stalls[1].mono_ns == -25_000
    counts = dict(zip(LATENESS_EDGES_US, probe.counts, strict=True))
    assert counts[0] == 1  # 10 µs
    assert counts[50] == 1  # 60 µs
    assert counts[100] == 1  # 150 µs
    assert counts[2_000] == 1  # 2999 µs
    assert counts[3_000] == 1  # 3000 µs: bins are [lo, hi)
    assert counts[20_000] == 1
    assert counts[1_000_000] == 1  # the open last bin
    assert sum(probe.counts) == probe.wakeups
    assert probe.max_lateness_ns == 2_000_000_000


def test_record_clamps_negative_lateness() -> None:
    probe = Probe(period_ns=1_000_000, threshold_ns=1_000_000)
    assert probe.record(-5, 0, 0) is None
    assert probe.counts[0] == 1
    assert probe.max_lateness_ns == 0


def test_stall_list_is_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(stallprobe, "MAX_STALLS_KEPT", 3)
    probe = Probe(period_ns=1_000_000, threshold_ns=1)
    for i in range(5):
        probe.record(1000, i, i)
    assert probe.stall_count == 5
    assert len(probe.stalls) == 3
    out = probe.to_json(0, 0)
    assert out["stalls_dropped"] == 2


def test_invalid_period_is_refused() -> None:
    with pytest.raises(ValueError):
        Probe(period_ns=0, threshold_ns=1)


def test_to_json_is_json_ready() -> None:
    probe = Probe(period_ns=1_000_000, threshold_ns=2_000_000)
    probe.record(2_500_000, 11, 22)
    out = json.loads(json.dumps(probe.to_json(33, 44)))
    assert out["wakeups"] == 1
    assert out["stall_count"] == 1
    assert out["stalls"] == [{"wall_ns": 11, "mono_ns": 22, "lateness_us": 2500.0}]
    assert out["histogram"]["edges_us"] == list(LATENESS_EDGES_US)
    assert out["ended_wall_ns"] == 33
    assert out["mean_lateness_us"] == 2500.0


class SteppedClock:
    """A monotonic clock that moves only when slept on, by the time asked.

    ``stalls`` maps a sleep's index (from 1) to extra time that sleep
    oversleeps by [ns], as a machine stall would; ``stop_after`` sets ``stop``
    after that many sleeps.
    """

    def __init__(
        self,
        stalls: dict[int, int] | None = None,
        stop: threading.Event | None = None,
        stop_after: int | None = None,
    ) -> None:
        self.now_ns = 1_000_000_000
        self.sleeps = 0
        self.stalls = stalls or {}
        self.stop = stop
        self.stop_after = stop_after

    def monotonic_ns(self) -> int:
        return self.now_ns

    def wall_ns(self) -> int:
        return self.now_ns + 5_000_000_000_000

    def sleep(self, seconds: float) -> None:
        self.sleeps += 1
        self.now_ns += round(seconds * 1e9) + self.stalls.get(self.sleeps, 0)
        if self.stop is not None and self.sleeps == self.stop_after:
            self.stop.set()


def _run(probe: Probe, clock: SteppedClock, stop: threading.Event, **kw: float) -> None:
    stallprobe.run(
        probe,
        stop,
        monotonic_ns=clock.monotonic_ns,
        wall_ns=clock.wall_ns,
        sleep=clock.sleep,
        **kw,
    )


def test_run_wakes_on_every_deadline_of_an_undisturbed_machine() -> None:
    probe = Probe(period_ns=1_000_000, threshold_ns=3_000_000)
    _run(probe, SteppedClock(), threading.Event(), duration_s=0.1)
    assert probe.wakeups == 100
    assert probe.stall_count == 0
    assert probe.max_lateness_ns == 0
    assert probe.started_mono_ns == 1_000_000_000


def test_run_records_one_stall_and_reanchors_after_it() -> None:
    probe = Probe(period_ns=1_000_000, threshold_ns=20_000_000)
    clock = SteppedClock(stalls={50: 30_000_000})  # the 50th sleep is 30 ms late
    _run(probe, clock, threading.Event(), duration_s=0.4)
    assert probe.stall_count == 1
    (stall,) = probe.stalls
    assert stall.lateness_us == 30_000.0
    assert stall.mono_ns == 1_000_000_000 + 50 * 1_000_000 + 30_000_000
    assert stall.wall_ns == stall.mono_ns + 5_000_000_000_000
    # Re-anchored on the late wake-up: no catch-up burst of zero sleeps, so
    # the 30 ms the stall swallowed are 30 wake-ups fewer.
    assert probe.wakeups == 400 - 30
    assert clock.sleeps == probe.wakeups


def test_run_stops_on_the_event() -> None:
    stop = threading.Event()
    probe = Probe(period_ns=1_000_000, threshold_ns=3_000_000)
    _run(probe, SteppedClock(stop=stop, stop_after=25), stop)
    assert probe.wakeups == 25
