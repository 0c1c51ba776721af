"""The soak's summary sections and its verdict.

Each ``*_section`` turns what the soak measured (the sampler's rows, the
probe's JSON) into a ``summary.json`` section; :func:`verdict` judges the
whole summary (:mod:`deploy.soak`, Verdict).
"""

from __future__ import annotations

import os
from typing import Any, Final

import numpy as np

__all__ = [
    "FD_GROWTH_LIMIT",
    "RSS_GROWTH_LIMIT_KIB",
    "STALE_SHARE_LIMIT",
    "machine_section",
    "probe_section",
    "processes_section",
    "verdict",
]

RSS_GROWTH_LIMIT_KIB: Final = 16 * 1024
"""Allowed RSS growth per process between the start and end samples [KiB].

What the processes are expected to grow by in 10 min: the emulator keeps two
``array('q')`` of 8 B per tick (tick periods, control latencies: ~4.7 MiB at
500 Hz), the probe its stall list (~100 B each), the controller nothing (its
cycle log is preallocated and filled at start). 16 MiB leaves room for the
allocator's steps and still catches a leak of a few hundred bytes per cycle.
"""

STALE_SHARE_LIMIT: Final = 0.01
"""Share of cycles the stale policy may hold the arm (a VM stall of 50 ms makes
~25 stale cycles; a feed lost for good makes most of the run stale)."""

FD_GROWTH_LIMIT: Final = 0
"""Allowed growth of open file descriptors between start and end samples."""

MAX_STALLS_LISTED: Final = 200

MID_STALL_US: Final = 3_000
"""The stall probe's own default threshold [µs]."""

LONG_STALL_US: Final = 10_000
"""A stall this long is the machine's (docs/performance.md, "Machine stalls") [µs]."""

MIN_SLOPE_SAMPLES: Final = 3
"""Samples needed for an RSS slope."""


def _seconds(ns: int | None) -> float | None:
    return None if ns is None else round(ns / 1e9, 3)


def _growth(start: int | None, end: int | None) -> int | None:
    return None if start is None or end is None else end - start


def verdict(summary: dict[str, Any]) -> tuple[bool, list[str]]:
    """Pass/fail of a soak summary, and the reasons it failed."""
    reasons: list[str] = []
    for key in ("lost_commands", "reordered_commands", "contacts"):
        value = summary.get(key)
        if value is None:
            reasons.append(f"{key} not reported")
        elif value != 0:
            reasons.append(f"{key} = {value} (must be 0)")
    for name, p in summary.get("processes", {}).items():
        fd = p.get("fd_growth")
        if fd is None:
            reasons.append(f"{name}: fds not sampled at start and end")
        elif fd > FD_GROWTH_LIMIT:
            reasons.append(f"{name}: open fds grew by {fd}")
        rss = p.get("rss_growth_kib")
        if rss is not None and rss > RSS_GROWTH_LIMIT_KIB:
            reasons.append(
                f"{name}: RSS grew by {rss} KiB (limit {RSS_GROWTH_LIMIT_KIB})"
            )
    for name, code in summary.get("exit_codes", {}).items():
        if code != 0:
            reasons.append(f"{name} exited with {code}")
    cycles = summary.get("cycles") or 0
    if not cycles:
        reasons.append("no control cycles")
    stale = summary.get("stale_cycles") or 0
    if cycles and stale > STALE_SHARE_LIMIT * cycles:
        reasons.append(
            f"obstacle data stale in {stale} of {cycles} cycles "
            f"(limit {STALE_SHARE_LIMIT:.0%})"
        )
    ours = (summary.get("deadline_misses") or {}).get("ours")
    if ours is None:
        reasons.append("deadline misses not analysed")
    elif ours:
        # A miss in a machine stall or while the controller waited for a core
        # is the host's; one without either is the controller's own.
        reasons.append(f"{ours} deadline misses of our own (must be 0)")
    if summary.get("interrupted"):
        reasons.append("interrupted")
    return not reasons, reasons


def processes_section(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """Per process: RSS and fds at launch, start and end, growth, RSS slope, CPU."""

    def pick(label: str) -> dict[str, Any] | None:
        rows = [s for s in samples if s["label"] == label]
        return rows[-1] if rows else None

    start = pick("start")
    end = pick("end")
    if end is None and len(samples) > 1:
        end = samples[-1]  # the controller ended early: the last sample taken
    out: dict[str, Any] = {}
    names = [
        n for n, v in (samples[0] if samples else {}).items() if isinstance(v, dict)
    ]
    for name in names:
        s = (start or {}).get(name, {})
        e = (end or {}).get(name, {})
        launch_row = samples[0].get(name, {})
        rss = [r[name]["rss_kib"] for r in samples if r["label"] != "launch"]
        rss_t = [r["t_s"] for r in samples if r["label"] != "launch"]
        slope = None
        pairs = [(t, v) for t, v in zip(rss_t, rss, strict=True) if v is not None]
        if len(pairs) >= MIN_SLOPE_SAMPLES:
            tt, vv = np.array(pairs).T
            slope = float(np.polyfit(tt / 60.0, vv, 1)[0])
        out[name] = {
            "rss_kib_launch": launch_row.get("rss_kib"),
            "rss_kib_start": s.get("rss_kib"),
            "rss_kib_end": e.get("rss_kib"),
            "rss_growth_kib": _growth(s.get("rss_kib"), e.get("rss_kib")),
            "rss_slope_kib_per_min": slope,
            "fds_start": s.get("fds"),
            "fds_end": e.get("fds"),
            "fd_growth": _growth(s.get("fds"), e.get("fds")),
            "cpu_s": _seconds(_growth(s.get("cpu_ns"), e.get("cpu_ns"))),
            "runqueue_wait_s": _seconds(
                _growth(s.get("runqueue_wait_ns"), e.get("runqueue_wait_ns"))
            ),
        }
    return out


def machine_section(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """CPU contention between the start and end samples (PSI, load average)."""
    start = next((r for r in samples if r["label"] == "start"), None)
    end = next((r for r in reversed(samples) if r["label"] == "end"), None)
    pressure = None
    if start is not None and end is not None:
        p0, p1 = start["cpu_pressure_some_us"], end["cpu_pressure_some_us"]
        dt_us = (end["t_s"] - start["t_s"]) * 1e6
        if p0 is not None and p1 is not None and dt_us > 0:
            pressure = round(100.0 * (p1 - p0) / dt_us, 2)
    loads = [r["loadavg_1min"] for r in samples if r.get("loadavg_1min") is not None]
    return {
        "cpu_pressure_some_pct": pressure,
        "cpu_pressure_note": "share of the time at least one task waited for a "
        "CPU (/proc/pressure/cpu), start to end sample",
        "loadavg_1min_max": max(loads) if loads else None,
        "cpus": os.cpu_count(),
    }


def probe_section(probe: dict[str, Any], stalls_in_run: list[dict[str, Any]]) -> Any:
    """The probe's counts, its stalls by length and the longest ones listed."""
    stalls = probe.get("stalls", [])
    lateness = np.array([s["lateness_us"] for s in stalls], dtype=np.float64)
    return {
        "period_us": probe.get("period_us"),
        "threshold_us": probe.get("threshold_us"),
        "wakeups": probe.get("wakeups"),
        "stalls": probe.get("stall_count"),
        "stalls_over_3ms": int(np.count_nonzero(lateness >= MID_STALL_US)),
        "stalls_over_10ms": int(np.count_nonzero(lateness >= LONG_STALL_US)),
        "stalls_during_scenario": len(stalls_in_run),
        "max_stall_ms": (probe.get("max_lateness_us") or 0.0) / 1e3,
        "mean_lateness_us": probe.get("mean_lateness_us"),
        "lateness_histogram": probe.get("histogram"),
        "stalls_list": sorted(stalls, key=lambda s: -s["lateness_us"])[
            :MAX_STALLS_LISTED
        ],
        "stalls_list_note": f"the {MAX_STALLS_LISTED} longest, longest first",
    }
