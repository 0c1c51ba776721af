"""A cyclictest-like stall probe: how late does this machine wake a sleeper?

``python -m deploy.stallprobe --out FILE [--period-us 1000] [--threshold-us 3000]``

Theory of operation
-------------------
The probe sleeps to absolute deadlines ``d_k = d_0 + k * period`` on
``time.monotonic_ns`` (the clock every process on the host shares) and, on each
wake-up at ``w``, measures its lateness ``w - d_k``. It does no work, so any
lateness beyond the ordinary sleep overshoot (~50-100 µs for CPython on Linux)
is the machine's: a VM stall, a host preempting the vCPU, or other processes
holding both cores. A soak runs it beside the loop to tell those apart from the
program's own deadline misses (see :mod:`deploy.soak`).

Every wake-up later than the threshold is a *stall*: it is kept with its wall
clock (``time.time_ns``) and monotonic instants and its lateness, and printed
as a ``stall:`` line on stderr the moment it is seen (so a supervisor can count
them live). All wake-ups go into a fixed-bin histogram of lateness. After a
wake-up more than one period late the schedule is re-anchored on the present
(as the emulator does after a tick overrun): one stall is one record, not a
burst of catch-up wake-ups. On SIGTERM or SIGINT (or after ``--duration``) the
probe writes its JSON and exits 0.

It sleeps between wake-ups (never spins): about 1-3 % of a core at 1 kHz.
"""

from __future__ import annotations

import argparse
import bisect
import json
import logging
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from protocol.process.signals import StopEvent, StopFlag, stop_on_signals

__all__ = ["LATENESS_EDGES_US", "Probe", "Stall", "main", "run"]

log = logging.getLogger(__name__)

LATENESS_EDGES_US: Final = (
    0,
    50,
    100,
    200,
    500,
    1_000,
    2_000,
    3_000,
    5_000,
    10_000,
    20_000,
    50_000,
    100_000,
    1_000_000,
)
"""Bin edges of the lateness histogram [µs]; the last bin is open (≥ 1 s)."""
MAX_STALLS_KEPT: Final = 100_000
"""Stall records kept in memory (beyond it they are only counted): ~10 MB."""


@dataclass(frozen=True, slots=True)
class Stall:
    """One wake-up later than the threshold.

    Attributes:
        wall_ns: When the probe woke [ns, ``time.time_ns``].
        mono_ns: The same instant [ns, ``time.monotonic_ns``].
        lateness_us: Wake-up minus deadline [µs].
    """

    wall_ns: int
    mono_ns: int
    lateness_us: float


@dataclass(slots=True)
class Probe:
    """The probe's measurements, independent of any clock (fed by :func:`run`).

    Attributes:
        period_ns: Sleep period [ns].
        threshold_ns: A wake-up this late or later is a stall [ns].
    """

    period_ns: int
    threshold_ns: int
    wakeups: int = 0
    stall_count: int = 0
    max_lateness_ns: int = 0
    sum_lateness_ns: int = 0
    stalls: list[Stall] = field(default_factory=list)
    counts: list[int] = field(default_factory=lambda: [0] * len(LATENESS_EDGES_US))
    started_wall_ns: int = 0
    started_mono_ns: int = 0

    def __post_init__(self) -> None:
        if self.period_ns <= 0 or self.threshold_ns <= 0:
            raise ValueError("period and threshold must be > 0")

    def record(self, lateness_ns: int, wall_ns: int, mono_ns: int) -> Stall | None:
        """Account one wake-up; returns the stall if it was one."""
        lateness_ns = max(0, lateness_ns)  # a sleep never returns early; be safe
        self.wakeups += 1
        self.sum_lateness_ns += lateness_ns
        self.max_lateness_ns = max(self.max_lateness_ns, lateness_ns)
        lateness_us = lateness_ns / 1e3
        index = bisect.bisect_right(LATENESS_EDGES_US, lateness_us) - 1
        self.counts[index] += 1
        if lateness_ns < self.threshold_ns:
            return None
        self.stall_count += 1
        stall = Stall(wall_ns, mono_ns, lateness_us)
        if len(self.stalls) < MAX_STALLS_KEPT:
            self.stalls.append(stall)
        return stall

    def to_json(self, ended_wall_ns: int, ended_mono_ns: int) -> dict[str, Any]:
        """Everything measured, as a JSON-ready dict."""
        return {
            "period_us": self.period_ns / 1e3,
            "threshold_us": self.threshold_ns / 1e3,
            "started_wall_ns": self.started_wall_ns,
            "started_mono_ns": self.started_mono_ns,
            "ended_wall_ns": ended_wall_ns,
            "ended_mono_ns": ended_mono_ns,
            "wakeups": self.wakeups,
            "stall_count": self.stall_count,
            "stalls_dropped": self.stall_count - len(self.stalls),
            "max_lateness_us": self.max_lateness_ns / 1e3,
            "mean_lateness_us": (
                self.sum_lateness_ns / self.wakeups / 1e3 if self.wakeups else None
            ),
            "histogram": {
                "edges_us": list(LATENESS_EDGES_US),
                "counts": list(self.counts),
                "last_bin_open": True,
            },
            "stalls": [
                {
                    "wall_ns": s.wall_ns,
                    "mono_ns": s.mono_ns,
                    "lateness_us": s.lateness_us,
                }
                for s in self.stalls
            ],
        }


def run(
    probe: Probe,
    stop: StopFlag,
    *,
    duration_s: float | None = None,
    monotonic_ns: Callable[[], int] = time.monotonic_ns,
    wall_ns: Callable[[], int] = time.time_ns,
    sleep: Callable[[float], None] = time.sleep,
) -> None:
    """Sleep to absolute deadlines until ``stop`` is set (or ``duration_s`` passed).

    Args:
        probe: Accumulates the wake-ups.
        stop: Ends the loop at the next wake-up.
        duration_s: Stop after this long [s]; None = until ``stop``.
        monotonic_ns: The schedule's clock [ns] (injected by unit tests).
        wall_ns: The wall clock stamped on stalls [ns].
        sleep: Sleeps for a duration [s].
    """
    period = probe.period_ns
    probe.started_wall_ns = wall_ns()
    probe.started_mono_ns = start = monotonic_ns()
    end = None if duration_s is None else start + int(duration_s * 1e9)
    deadline = start + period
    while not stop.is_set():
        now = monotonic_ns()
        if now < deadline:
            sleep((deadline - now) / 1e9)
            now = monotonic_ns()
        stall = probe.record(now - deadline, wall_ns(), now)
        if stall is not None:
            # Printed at once: the soak counts stalls live from these lines.
            sys.stderr.write(
                f"stall: {stall.lateness_us / 1e3:.3f} ms late, "
                f"mono_ns={stall.mono_ns} wall_ns={stall.wall_ns}\n"
            )
            sys.stderr.flush()
        deadline += period
        if now >= deadline:
            deadline = now + period  # re-anchor: no catch-up burst after a stall
        if end is not None and now >= end:
            break


def main(argv: Sequence[str] | None = None) -> int:
    """Run the probe until SIGTERM/SIGINT; write the JSON; 0 on success."""
    p = argparse.ArgumentParser(
        prog="python -m deploy.stallprobe",
        description="Sleep to absolute 1 kHz deadlines and record every wake-up "
        "later than a threshold (a machine stall), with its wall-clock and "
        "monotonic instants; write them and a lateness histogram as JSON on "
        "SIGTERM/SIGINT.",
    )
    p.add_argument("--out", required=True, metavar="FILE", help="JSON to write")
    p.add_argument("--period-us", type=int, default=1000, help="sleep period [µs]")
    p.add_argument(
        "--threshold-us", type=int, default=3000, help="stall threshold [µs]"
    )
    p.add_argument(
        "--duration", type=float, default=None, help="stop after this long [s]"
    )
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    if args.period_us <= 0 or args.threshold_us <= 0:
        p.error("--period-us and --threshold-us must be > 0")
    probe = Probe(args.period_us * 1000, args.threshold_us * 1000)
    with StopEvent() as stop, stop_on_signals(stop.set):
        log.info(
            "ready: stall probe, period %d µs, threshold %d µs, writing %s",
            args.period_us,
            args.threshold_us,
            args.out,
        )
        run(probe, stop, duration_s=args.duration)
        # Still under the handlers: a second signal cannot cut the write short.
        result = probe.to_json(time.time_ns(), time.monotonic_ns())
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(out.name + ".tmp")
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(result, fh, indent=1)
            fh.write("\n")
        tmp.replace(out)  # whole file or none: the soak may read it at once
    log.info(
        "stopped: %d wake-ups, %d stalls, max lateness %.3f ms",
        probe.wakeups,
        probe.stall_count,
        probe.max_lateness_ns / 1e6,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
