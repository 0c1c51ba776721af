"""The soak's analysis: deadline misses, their attribution, latency histograms.

Pure functions of the controller's per-cycle log (``cycles.npz`` columns), the
stall probe's JSON and the controller thread's run-queue samples; the method
is in :mod:`deploy.soak` (Theory of operation, 3. and 4.).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from protocol.process.stats import percentiles

__all__ = [
    "CONTENTION_MS",
    "DEADLINE_US",
    "HISTOGRAM_EDGES_US",
    "PROBE_PERIOD_US",
    "WINDOW_MS",
    "analyse",
    "attribute",
    "cycle_instants_ns",
    "histogram",
    "miss_mask",
    "runqueue_wait_in",
]

FloatArray = npt.NDArray[np.float64]

DEADLINE_US: Final = 2000.0
"""Compute time over which a cycle is a deadline miss: one 500 Hz period [µs]."""

WINDOW_MS: Final = 5.0
"""A miss this close to a probe stall is the machine's [ms]."""

PROBE_PERIOD_US: Final = 1000

CONTENTION_MS: Final = 1.0
"""Run-queue wait of the controller's thread within a miss that makes it CPU
contention (another process had the CPU) rather than ours [ms]."""

CONTENTION_MARGIN_MS: Final = 1.0
"""Widening of a miss interval for the run-queue wait: the sampling period [ms]."""

MAX_MISSES_LISTED: Final = 50

HISTOGRAM_EDGES_US: Final = {
    "latency_us": (0, 100, 200, 300, 400, 500, 750, 1000, 1500, 2000, 3000, 5000,
                   10000, 20000, 50000),
    "compute_us": (0, 100, 200, 300, 400, 500, 750, 1000, 1500, 2000, 3000, 5000,
                   10000, 20000, 50000),
    "period_us": (0, 1000, 1500, 1900, 1950, 1990, 2010, 2050, 2100, 2500, 3000,
                  4000, 6000, 10000, 20000, 50000),
}  # fmt: skip
"""Bin edges per cycles.npz column [µs]; values at or over the last edge are
counted in ``above``."""


def histogram(values: FloatArray, edges: Sequence[float]) -> dict[str, Any]:
    """Fixed-bin histogram of the finite values, with exact p50/p99/p99.9/max.

    Returns:
        ``edges_us``, ``counts`` (one per bin ``[e_k, e_k+1)``), ``below``,
        ``above`` (under the first / at or over the last edge), ``n``, ``p50``,
        ``p99``, ``p999``, ``max`` (None when there are no finite values).
    """
    finite = values[np.isfinite(values)]
    edges_a = np.asarray(edges, dtype=np.float64)
    counts, _ = np.histogram(finite, bins=edges_a)
    # np.histogram closes the last bin; keep every bin half-open instead.
    last = int(np.count_nonzero(finite == edges_a[-1]))
    counts[-1] -= last
    out: dict[str, Any] = {
        "edges_us": [float(e) for e in edges],
        "counts": [int(c) for c in counts],
        "below": int(np.count_nonzero(finite < edges_a[0])),
        "above": int(np.count_nonzero(finite >= edges_a[-1])),
        "n": int(finite.size),
    }
    if finite.size:
        p50, p99, p999 = percentiles(finite.tolist(), (50, 99, 99.9))
        out.update(p50=float(p50), p99=float(p99), p999=float(p999))
        out["max"] = float(finite.max())
    else:
        out.update(p50=None, p99=None, p999=None, max=None)
    return out


def miss_mask(cycles: dict[str, FloatArray]) -> npt.NDArray[np.bool_]:
    """Deadline misses: compute over one period, or states skipped."""
    compute = np.nan_to_num(cycles["compute_us"], nan=0.0)
    skipped = np.nan_to_num(cycles["skipped"], nan=0.0)
    mask: npt.NDArray[np.bool_] = (compute > DEADLINE_US) | (skipped > 0)
    return mask


def cycle_instants_ns(
    cycles: dict[str, FloatArray], start_at_wall_ns: int, wall_minus_mono_ns: int
) -> tuple[FloatArray, str, str]:
    """The instant each cycle's state arrived [ns], its clock, and how it was found.

    Returns:
        ``(instants, clock, method)``: ``clock`` is ``"wall"`` (compare with the
        probe's ``wall_ns``) or ``"mono"`` (its ``mono_ns``). With a ``wall_s``
        column (the wall clock when the command went out) the arrival is
        ``wall_s - compute_us``; without one it is rebuilt from ``period_us``
        (module docstring, 4.).
    """
    compute = np.nan_to_num(cycles["compute_us"], nan=0.0)
    if (
        "wall_s" in cycles
        and cycles["wall_s"].size
        and np.isfinite(cycles["wall_s"]).all()
    ):
        return cycles["wall_s"] * 1e9 - compute * 1e3, "wall", "wall_s - compute_us"
    period = np.nan_to_num(cycles["period_us"], nan=0.0).copy()
    if period.size:
        period[0] = 0.0  # the first row's period is 0 by construction
    t0 = float(cycles["t"][0]) if cycles["t"].size else 0.0
    anchor = float(start_at_wall_ns - wall_minus_mono_ns) + t0 * 1e9
    instants = anchor + np.cumsum(period) * 1e3
    return instants, "mono", "start_at + t[0] + cumsum(period_us)"


def attribute(
    miss_start_ns: FloatArray,
    miss_end_ns: FloatArray,
    stall_start_ns: FloatArray,
    stall_end_ns: FloatArray,
    window_ns: float,
) -> npt.NDArray[np.bool_]:
    """True for each miss whose widened interval overlaps some stall interval.

    Intervals are closed; each miss ``[a, b]`` is widened to
    ``[a - window, b + window]``. O((misses + stalls) log stalls).
    """
    if stall_start_ns.size == 0 or miss_start_ns.size == 0:
        return np.zeros(miss_start_ns.shape, dtype=bool)
    order = np.argsort(stall_start_ns)
    starts = stall_start_ns[order]
    # The latest end among the stalls that start at or before each one.
    reach = np.maximum.accumulate(stall_end_ns[order])
    hi = miss_end_ns + window_ns
    lo = miss_start_ns - window_ns
    idx = np.searchsorted(starts, hi, side="right")  # stalls starting <= hi
    ok = idx > 0
    out = np.zeros(miss_start_ns.shape, dtype=bool)
    out[ok] = reach[idx[ok] - 1] >= lo[ok]
    return out


def runqueue_wait_in(
    start_ns: FloatArray,
    end_ns: FloatArray,
    sample_mono_ns: FloatArray,
    sample_wait_ns: FloatArray,
) -> FloatArray:
    """Run-queue wait accrued within each interval [ns], from cumulative samples.

    ``sample_wait_ns`` is the thread's cumulative wait, recorded whenever it
    changed (so it is constant between samples); the wait at ``x`` is that of
    the last sample at or before ``x`` (before the first: the first, a baseline).
    """
    if sample_mono_ns.size == 0:
        return np.zeros(start_ns.shape)
    cumulative = np.r_[sample_wait_ns[0], sample_wait_ns]

    def at(x: FloatArray) -> FloatArray:
        idx = np.searchsorted(sample_mono_ns, x, side="right")
        out: FloatArray = cumulative[idx]
        return out

    return at(end_ns) - at(start_ns)


def analyse(
    cycles: dict[str, FloatArray],
    probe: dict[str, Any],
    start_at_ns: int,
    wall_minus_mono_ns: int,
    *,
    window_ms: float = WINDOW_MS,
    runqueue: tuple[FloatArray, FloatArray] | None = None,
) -> dict[str, Any]:
    """Deadline misses (ours vs the machine's) and histograms of one run.

    ``runqueue`` is the controller thread's cumulative run-queue wait
    (monotonic instants [ns], waits [ns];
    :class:`deploy.soak.sampling.RunqueueSampler`): a miss the
    probe cannot explain, during which that thread waited ``CONTENTION_MS`` or
    more for a CPU, counts as CPU contention rather than ours.
    """
    n = int(cycles["t"].size)
    recv, clock, method = cycle_instants_ns(cycles, start_at_ns, wall_minus_mono_ns)
    key = f"{clock}_ns"  # compare the stalls on the cycles' own clock
    period = np.nan_to_num(cycles["period_us"], nan=0.0)
    compute = np.nan_to_num(cycles["compute_us"], nan=0.0)
    miss = miss_mask(cycles)
    stalls = probe.get("stalls", [])
    probe_period_ns = float(probe.get("period_us") or PROBE_PERIOD_US) * 1e3
    s_end = np.array([s[key] for s in stalls], dtype=np.float64)
    s_len = np.array([s["lateness_us"] for s in stalls], dtype=np.float64) * 1e3
    s_start = s_end - s_len - probe_period_ns
    m_start = (recv - period * 1e3)[miss]
    m_end = (recv + compute * 1e3)[miss]
    machine = attribute(m_start, m_end, s_start, s_end, window_ms * 1e6)
    waited = np.zeros(m_start.shape)
    if runqueue is not None:
        to_mono = float(wall_minus_mono_ns) if clock == "wall" else 0.0
        margin = CONTENTION_MARGIN_MS * 1e6
        waited = runqueue_wait_in(
            m_start - to_mono - margin, m_end - to_mono + margin, *runqueue
        )
    contention = ~machine & (waited >= CONTENTION_MS * 1e6)
    ours = ~machine & ~contention
    in_run = [s for s in stalls if recv[0] <= s[key] <= recv[-1] + 5e6] if n else []
    # Diagnostic: how far the robot's cycle clock fell behind the monotonic one.
    drift_ms = (
        float(((recv[-1] - recv[0]) / 1e9 - (cycles["t"][-1] - cycles["t"][0])) * 1e3)
        if n
        else None
    )
    ours_idx = np.flatnonzero(miss)[ours]
    listed = []
    for k, i in zip(range(MAX_MISSES_LISTED), ours_idx, strict=False):
        nearest = float(np.min(np.abs(s_end - recv[i]))) / 1e6 if s_end.size else None
        listed.append(
            {
                "t_s": float(cycles["t"][i]),
                "compute_us": float(compute[i]),
                "skipped": int(np.nan_to_num(cycles["skipped"][i])),
                "period_us": float(period[i]),
                "nearest_stall_ms": nearest,
                "runqueue_wait_us": float(waited[ours][k]) / 1e3,
            }
        )
    hist = {
        name: histogram(cycles[name][1:] if name == "period_us" else cycles[name], e)
        for name, e in HISTOGRAM_EDGES_US.items()
    }
    return {
        "cycles": n,
        "deadline_misses": {
            "total": int(miss.sum()),
            "ours": int(ours.sum()),
            "during_machine_stalls": int(machine.sum()),
            "during_cpu_contention": int(contention.sum()),
            "runqueue_sampled": runqueue is not None,
            "compute_over_2ms": int(np.count_nonzero(compute > DEADLINE_US)),
            "with_skipped_states": int(
                np.count_nonzero(np.nan_to_num(cycles["skipped"]) > 0)
            ),
            "window_ms": window_ms,
            "cycle_instants": method,
            "robot_clock_lag_ms": drift_ms,
            "ours_list": listed,
        },
        "histograms": hist,
        "stalls_in_run": in_run,
        "_instants": recv,
        "_clock": clock,
        "_miss": miss,
        "machine_section": machine,
        "_contention": contention,
    }
