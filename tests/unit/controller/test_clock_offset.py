"""ClockOffset: the sliding minimum of arrival - stamp."""

from __future__ import annotations

import pytest

from controller.clock_offset import ClockOffset

S = 1_000_000_000
MS = 1_000_000


def test_the_offset_is_the_fastest_delivery_in_the_window() -> None:
    clock = ClockOffset(window_s=10.0, bucket_s=1.0)
    assert clock.offset_ns is None
    skew = 7 * S  # our clock ahead of the sender's
    for k, delay in enumerate((3 * MS, 1 * MS, 5 * MS, 2 * MS)):
        stamp = k * 100 * MS
        clock.observe(stamp, stamp + skew + delay)
    assert clock.offset_ns == skew + 1 * MS


def test_old_minima_leave_the_window() -> None:
    clock = ClockOffset(window_s=3.0, bucket_s=1.0)
    clock.observe(0, 1 * MS)  # fast, at t = 0
    for t in range(1, 3):
        clock.observe(t * S, t * S + 10 * MS)
    assert clock.offset_ns == 1 * MS
    clock.observe(3 * S, 3 * S + 10 * MS)  # t = 3: bucket 0 is out of the window
    assert clock.offset_ns == 10 * MS


def test_a_clock_behind_gives_a_negative_offset_and_reset_forgets() -> None:
    clock = ClockOffset()
    clock.observe(10 * S, 4 * S + 2 * MS)  # sender 6 s ahead of us
    assert clock.offset_ns == -6 * S + 2 * MS
    clock.reset()
    assert clock.offset_ns is None


def test_the_window_must_hold_a_bucket() -> None:
    with pytest.raises(ValueError, match="bucket_s <= window_s"):
        ClockOffset(window_s=1.0, bucket_s=2.0)
