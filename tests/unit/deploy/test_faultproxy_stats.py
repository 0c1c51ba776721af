"""The fault proxy's per-direction counts and delay percentiles (no sockets)."""

from __future__ import annotations

import numpy as np
import pytest

from deploy.faultproxy.engine import DirectionStats


def test_added_delay_and_release_error_in_microseconds() -> None:
    stats = DirectionStats()
    arrival = 1_000_000_000
    added_ns = [150_000, 2_000_000, 2_500_000, 3_100_000]
    for i, added in enumerate(added_ns):
        planned = arrival + added - 100_000 * i  # release error 0, 100, 200, 300 µs
        stats.record(arrival, planned, arrival + added, size=100)
    out = stats.as_dict(stalls=2)
    assert (out["forwarded"], out["bytes"], out["stalls"]) == (4, 400, 2)
    delay = out["added_delay_us"]
    us = np.array(added_ns) / 1e3
    assert delay["p50"] == pytest.approx(round(float(np.percentile(us, 50)), 1))
    assert delay["p99"] == pytest.approx(round(float(np.percentile(us, 99)), 1))
    assert (delay["max"], delay["n"]) == (3100.0, 4)
    assert delay["mean"] == pytest.approx(round(float(us.mean()), 1))
    assert out["release_error_us"]["max"] == 300.0


def test_units_sent_at_once_have_no_release_error_and_nothing_is_none() -> None:
    stats = DirectionStats()
    assert stats.as_dict(0)["added_delay_us"] is None
    stats.record(10, 10, 25, size=1)  # due on arrival: not a delayed unit
    out = stats.as_dict(0)
    assert out["added_delay_us"]["n"] == 1
    assert out["release_error_us"] is None
