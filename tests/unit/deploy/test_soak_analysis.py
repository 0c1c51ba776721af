"""The soak's analysis: histograms, misses, their attribution to stalls or CPUs."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest

from deploy.soak.analysis import (
    analyse,
    attribute,
    cycle_instants_ns,
    histogram,
    miss_mask,
    runqueue_wait_in,
)

MS = 1e6  # ns


def _cycles(n: int, **cols: Any) -> dict[str, Any]:
    base = {
        "t": np.arange(n) * 0.002,
        "period_us": np.r_[0.0, np.full(n - 1, 2000.0)],
        "compute_us": np.full(n, 400.0),
        "skipped": np.zeros(n),
        "latency_us": np.full(n, 300.0),
    }
    base.update({k: np.asarray(v, dtype=np.float64) for k, v in cols.items()})
    return base


# ---------------------------------------------------------------- histogram
def test_histogram_bins_are_half_open_with_under_and_overflow() -> None:
    h = histogram(np.array([-1.0, 0.0, 99.9, 100.0, 250.0, 300.0, 1e6, np.nan]),
                  (0, 100, 200, 300))  # fmt: skip
    assert h["counts"] == [2, 1, 1]
    assert h["below"] == 1
    assert h["above"] == 2  # 300 is not in [200, 300)
    assert h["n"] == 7
    assert h["max"] == 1e6
    assert h["edges_us"] == [0.0, 100.0, 200.0, 300.0]


def test_histogram_percentiles_are_exact() -> None:
    v = np.arange(1, 1001, dtype=np.float64)
    h = histogram(v, (0, 2000))
    assert h["p50"] == pytest.approx(500.5)
    assert h["p99"] == pytest.approx(990.01)
    assert h["max"] == 1000.0
    assert h["counts"] == [1000]


def test_histogram_of_nothing() -> None:
    h = histogram(np.array([np.nan]), (0, 1))
    assert h["n"] == 0
    assert h["p50"] is None
    assert h["max"] is None


# ---------------------------------------------------------------- misses
def test_miss_mask_is_compute_over_a_period_or_skipped_states() -> None:
    c = _cycles(5, compute_us=[400, 2000, 2000.1, np.nan, 100],
                skipped=[0, 0, 0, 0, 2])  # fmt: skip
    assert miss_mask(c).tolist() == [False, False, True, False, True]


# ---------------------------------------------------------------- instants
def test_instants_from_wall_s_are_arrivals_on_the_wall_clock() -> None:
    c = _cycles(3, wall_s=[100.0, 100.002, 100.004], compute_us=[500, 500, 1000])
    inst, clock, method = cycle_instants_ns(c, 0, 0)
    assert clock == "wall"
    assert "wall_s" in method
    assert inst == pytest.approx([100e9 - 5e5, 100.002e9 - 5e5, 100.004e9 - 1e6])


def test_instants_without_wall_s_are_rebuilt_from_the_periods() -> None:
    c = _cycles(
        4, period_us=[123.0, 2000, 3000, 1000], t=[0.0015, 0.0035, 0.0055, 0.0075]
    )
    start_at_wall, wall_minus_mono = 50_000_000_000, 40_000_000_000
    inst, clock, _ = cycle_instants_ns(c, start_at_wall, wall_minus_mono)
    assert clock == "mono"
    first = 10e9 + 1.5e6  # the start on the monotonic clock + t[0]
    assert inst == pytest.approx([first, first + 2e6, first + 5e6, first + 6e6])


def test_partial_wall_s_falls_back_to_the_periods() -> None:
    c = _cycles(2, wall_s=[1.0, np.nan])
    assert cycle_instants_ns(c, 0, 0)[1] == "mono"


# ---------------------------------------------------------------- attribution
def _attr(misses: Sequence[tuple[float, float]], stalls: Sequence[tuple[float, float]],
          window_ms: float = 5.0) -> list[bool]:  # fmt: skip
    m = np.array(misses, dtype=np.float64).reshape(-1, 2) * MS
    s = np.array(stalls, dtype=np.float64).reshape(-1, 2) * MS
    out = attribute(m[:, 0], m[:, 1], s[:, 0], s[:, 1], window_ms * MS)
    return [bool(x) for x in out]


def test_a_miss_within_the_window_of_a_stall_is_the_machines() -> None:
    stalls = [(100.0, 120.0)]
    assert _attr([(110, 111)], stalls) == [True]  # inside
    assert _attr([(124, 126)], stalls) == [True]  # 4 ms after its end
    assert _attr([(90, 95.5)], stalls) == [True]  # 4.5 ms before its start
    assert _attr([(125.5, 126)], stalls) == [False]  # 5.5 ms after
    assert _attr([(80, 94)], stalls) == [False]  # 6 ms before
    assert _attr([(125.5, 126)], stalls, window_ms=6) == [True]


def test_attribution_with_unsorted_and_nested_stalls() -> None:
    # A long stall that starts first and covers a short one inside it: the
    # prefix reach must keep the long one's end.
    stalls = [(500, 510), (0, 300), (50, 60)]
    misses = [(200, 201), (400, 401), (512, 513), (1000, 1001), (-20, -10)]
    assert _attr(misses, stalls) == [True, False, True, False, False]


def test_attribution_without_stalls_or_misses() -> None:
    assert _attr([(1, 2)], []) == [False]
    assert _attr([], [(1, 2)]) == []


def test_analyse_splits_misses_between_us_and_the_machine() -> None:
    n = 1000
    compute = np.full(n, 400.0)
    compute[[100, 500, 900]] = 2500.0  # three misses at ~0.2 s, 1.0 s, 1.8 s
    wall0 = 1_000_000_000_000
    wall_s = (wall0 + np.arange(n) * 2e6 + compute * 1e3) / 1e9
    c = _cycles(n, compute_us=compute, wall_s=wall_s)
    # A stall woken 2 ms after cycle 500 arrived, 10 ms late; none near 100 or 900.
    w500 = wall0 + 500 * 2e6
    probe = {
        "period_us": 1000.0,
        "stalls": [
            {"wall_ns": w500 + 2e6, "mono_ns": 0, "lateness_us": 10_000.0},
            {"wall_ns": wall0 + 1.5e9, "mono_ns": 0, "lateness_us": 1500.0},
        ],
    }
    a = analyse(c, probe, start_at_ns=wall0, wall_minus_mono_ns=0)
    m = a["deadline_misses"]
    assert m["total"] == 3
    assert m["during_machine_stalls"] == 1
    assert m["ours"] == 2
    assert [round(x["t_s"], 3) for x in m["ours_list"]] == [0.2, 1.8]
    assert len(a["stalls_in_run"]) == 2
    assert m["robot_clock_lag_ms"] == pytest.approx(0.0, abs=1e-3)
    assert a["histograms"]["compute_us"]["n"] == n
    assert a["histograms"]["period_us"]["n"] == n - 1  # row 0 has no period


# ---------------------------------------------------------------- run-queue wait
def test_runqueue_wait_within_intervals_from_change_only_samples() -> None:
    mono = np.array([10.0, 20.0, 30.0]) * MS
    wait = np.array([1.0, 4.0, 4.5]) * MS  # cumulative, changes only
    starts = np.array([0.0, 15.0, 25.0, 31.0, 5.0]) * MS
    ends = np.array([5.0, 25.0, 35.0, 40.0, 10.0]) * MS
    got = runqueue_wait_in(starts, ends, mono, wait) / MS
    assert got.tolist() == pytest.approx([0.0, 3.0, 0.5, 0.0, 0.0])
    empty = np.array([], dtype=np.float64)
    assert runqueue_wait_in(starts, ends, empty, empty).tolist() == [0.0] * 5


def test_analyse_counts_cpu_contention_apart_from_ours() -> None:
    n = 1000
    compute = np.full(n, 400.0)
    compute[[100, 900]] = 2500.0
    wall0 = 1_000_000_000_000
    wall_s = (wall0 + np.arange(n) * 2e6 + compute * 1e3) / 1e9
    c = _cycles(n, compute_us=compute, wall_s=wall_s)
    offset = 400_000_000_000  # wall - mono
    # The controller's thread waited 2 ms for a CPU during cycle 900 only.
    t900 = wall0 - offset + 900 * 2e6
    runqueue = (np.array([0.0, t900 + 1e6]), np.array([5e6, 7e6]))  # from a baseline
    a = analyse(c, {"stalls": []}, wall0, offset, runqueue=runqueue)
    m = a["deadline_misses"]
    assert (m["total"], m["ours"], m["during_cpu_contention"]) == (2, 1, 1)
    assert m["during_machine_stalls"] == 0
    assert m["ours_list"][0]["t_s"] == pytest.approx(0.2)
    assert m["ours_list"][0]["runqueue_wait_us"] == 0.0
