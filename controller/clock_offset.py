"""The feed's wall clock as seen from here, so obstacle age needs no clock sync.

A scene carries ``stamp_ns``, the feed's ``time.time_ns()`` when it was
sampled. On one machine ``now - stamp_ns`` is its age. Across machines the two
wall clocks differ by an unknown offset (unsynchronised hosts: seconds), and
that difference would read as age: a feed whose clock is ahead looks fresher
than it is, one behind looks stale for ever.

:class:`ClockOffset` estimates the offset from the scenes themselves. Every
scene that arrives gives ``arrival_ns - stamp_ns = offset + delay``, where the
delay (network, zenoh, the 2 ms poll) is never negative; the smallest value
over a sliding window is the offset plus the fastest delivery. The age of the
scene in force is then ``now - stamp_ns - offset``: never negative, exact to
within the fastest delivery (0.1-2 ms here, against a stale threshold of
100 ms), and it still grows without bound when the feed goes silent or
freezes.

The window is :data:`WINDOW_S` (60 s): long enough that a delay which grows
for a minute shows as age, short enough that two free-running quartz clocks
(tens of ppm apart) drift by at most a few milliseconds within it. A delay
that stays high for longer than the window is taken for offset and no longer
shows; watch the feed's own latency figures for that. Pure: no clock reads.
"""

from __future__ import annotations

from collections import deque
from typing import Final

__all__ = ["BUCKET_S", "WINDOW_S", "ClockOffset"]

WINDOW_S: Final = 60.0
"""The sliding window of the minimum [s]."""
BUCKET_S: Final = 1.0
"""The window is kept as per-second minima [s]."""


class ClockOffset:
    """The sliding minimum of ``arrival - stamp`` [ns].

    Args:
        window_s: Window of the minimum [s], > 0.
        bucket_s: Resolution of the window [s], in (0, window_s].
    """

    def __init__(self, window_s: float = WINDOW_S, bucket_s: float = BUCKET_S) -> None:
        if not 0 < bucket_s <= window_s:
            raise ValueError(
                f"need 0 < bucket_s <= window_s, got {bucket_s}, {window_s}"
            )
        self._bucket_ns = round(bucket_s * 1e9)
        self._buckets = max(1, round(window_s / bucket_s))
        self._minima: deque[tuple[int, int]] = deque()  # (bucket index, minimum)
        self._offset: int | None = None

    @property
    def offset_ns(self) -> int | None:
        """The estimate: receiver minus sender clock, plus the fastest delay."""
        return self._offset

    def observe(self, stamp_ns: int, arrival_ns: int) -> None:
        """A message stamped ``stamp_ns`` (sender's clock) arrived at ``arrival_ns``."""
        sample = arrival_ns - stamp_ns
        index = arrival_ns // self._bucket_ns
        minima = self._minima
        if minima and minima[-1][0] == index:
            if sample < minima[-1][1]:
                minima[-1] = (index, sample)
        else:
            minima.append((index, sample))
        while minima and minima[0][0] <= index - self._buckets:
            minima.popleft()
        self._offset = min(m for _, m in minima)

    def reset(self) -> None:
        """Forget the estimate (another sender: another clock)."""
        self._minima.clear()
        self._offset = None
