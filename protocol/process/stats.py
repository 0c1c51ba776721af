"""The one percentile definition of every swerve summary (pure stdlib).

Every p50/p99 that swerve reports (the controller's compute and latency, the
emulator's control latency and tick periods, the soak's histograms, the fault
proxy's added delay, the comparison's jerk) comes from :func:`percentiles`,
so figures from different processes in one ``summary.json`` mean the same.

Definition: linear interpolation between closest ranks, numpy's default
(``numpy.percentile(values, q)``, method ``"linear"``; Hyndman and Fan's
definition 7). For ``n`` sorted values ``x[0] <= ... <= x[n-1]`` the ``q``-th
percentile sits at the fractional index ``h = (n - 1) * q / 100``:

    percentile = x[floor(h)] + (h - floor(h)) * (x[floor(h) + 1] - x[floor(h)])

so p0 is the minimum, p100 the maximum and p50 of an even count the mean of
the two middle values. Callers holding numpy arrays pass ``array.tolist()``;
one sort per summary is cheap enough for a 10-minute run's 300k cycles,
summarised once at its end.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Final

__all__ = ["SUMMARY_PERCENTILES", "percentile", "percentiles", "summarize"]

SUMMARY_PERCENTILES: Final = (50.0, 99.0)
"""The percentiles :func:`summarize` reports, as ``p50`` and ``p99``."""
_HALF: Final = 0.5


def _at(ordered: Sequence[float], q: float) -> float:
    """The ``q``-th percentile of non-empty ascending ``ordered`` (module docstring)."""
    if not 0.0 <= q <= 100.0:  # noqa: PLR2004 (percent)
        raise ValueError(f"percentile {q!r} is outside [0, 100]")
    h = (len(ordered) - 1) * (q / 100.0)
    lo = math.floor(h)
    frac = h - lo
    a = float(ordered[lo])
    if frac == 0.0:
        return a
    b = float(ordered[lo + 1])
    # Interpolate from the nearer end, as numpy does: exact at both ends and
    # monotone in q.
    return a + (b - a) * frac if frac < _HALF else b - (b - a) * (1.0 - frac)


def percentiles(values: Iterable[float], qs: Sequence[float]) -> list[float]:
    """Several percentiles of ``values`` with one sort.

    Args:
        values: The samples, any order, in any unit; NaN is not allowed (drop
            it first, as :func:`summarize` does).
        qs: Percentiles to compute, each in [0, 100].

    Returns:
        One value per entry of ``qs``, in the unit of ``values``.

    Raises:
        ValueError: ``values`` is empty or a ``q`` is outside [0, 100].
    """
    ordered = sorted(values)
    if not ordered:
        raise ValueError("no values: a percentile needs at least one")
    return [_at(ordered, q) for q in qs]


def percentile(values: Iterable[float], q: float) -> float:
    """The ``q``-th percentile of ``values`` (see :func:`percentiles`)."""
    return percentiles(values, (q,))[0]


def summarize(
    values: Iterable[float], scale: float = 1.0
) -> dict[str, float | int | None]:
    """Count, p50, p99 and max of the finite ``values`` times ``scale``.

    Non-finite values (NaN, ±inf: a cycle that measured nothing) are left
    out. With no finite value the count is 0 and the rest None, not NaN, so
    the summary stays valid JSON.

    Args:
        values: The samples, in any unit.
        scale: Factor to the reported unit (e.g. ``1e-3`` for ns to µs).

    Returns:
        ``{"count", "p50", "p99", "max"}``, the last three in the unit of
        ``values`` times ``scale``.
    """
    finite = [float(v) for v in values if math.isfinite(v)]
    if not finite:
        return {"count": 0, "p50": None, "p99": None, "max": None}
    finite.sort()
    p50, p99 = (_at(finite, q) * scale for q in SUMMARY_PERCENTILES)
    return {"count": len(finite), "p50": p50, "p99": p99, "max": finite[-1] * scale}
