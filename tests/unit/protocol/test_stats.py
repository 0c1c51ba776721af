"""protocol.process.stats: the one percentile, held against numpy.percentile."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocol.process.stats import percentile, percentiles, summarize

# Bounded so that differences of two values never overflow.
finite_floats = st.floats(
    min_value=-1e12, max_value=1e12, allow_nan=False, allow_infinity=False
)
samples = st.lists(finite_floats, min_size=1, max_size=200)
quantiles = st.floats(min_value=0.0, max_value=100.0)


@given(samples, quantiles)
def test_percentile_is_numpys_linear_default(values: list[float], q: float) -> None:
    expected = float(np.percentile(np.array(values), q))
    assert percentile(values, q) == pytest.approx(expected, rel=1e-12, abs=1e-9)


@given(samples, st.lists(quantiles, min_size=1, max_size=5))
def test_percentiles_match_numpy_for_several_qs_at_once(
    values: list[float], qs: list[float]
) -> None:
    expected = np.percentile(np.array(values), qs).tolist()
    assert percentiles(values, qs) == pytest.approx(expected, rel=1e-12, abs=1e-9)


@given(samples)
def test_ends_are_exactly_the_minimum_and_maximum(values: list[float]) -> None:
    assert percentile(values, 0) == min(values)
    assert percentile(values, 100) == max(values)


@given(samples, quantiles, quantiles)
def test_percentile_is_monotone_in_q(values: list[float], a: float, b: float) -> None:
    lo, hi = sorted((a, b))
    assert percentile(values, lo) <= percentile(values, hi)


def test_interpolates_between_closest_ranks() -> None:
    values = [4.0, 1.0, 3.0, 2.0]  # unsorted on purpose
    assert percentile(values, 50) == 2.5  # between the two middle values
    assert percentile(values, 25) == 1.75  # h = 0.75 between 1 and 2
    assert percentiles(range(1, 1001), (50, 99)) == pytest.approx([500.5, 990.01])


def test_refuses_no_values_and_out_of_range_q() -> None:
    with pytest.raises(ValueError, match="no values"):
        percentile([], 50)
    with pytest.raises(ValueError, match="outside"):
        percentile([1.0], 100.5)
    with pytest.raises(ValueError, match="outside"):
        percentile([1.0], -1)


def test_summarize_drops_non_finite_values_and_scales() -> None:
    values = [3000.0, math.nan, 1000.0, math.inf, 2000.0]
    assert summarize(values, 1e-3) == {
        "count": 3,
        "p50": pytest.approx(2.0),
        "p99": pytest.approx(2.98),
        "max": pytest.approx(3.0),
    }


def test_summarize_of_nothing_is_json_ready_nones() -> None:
    expected = {"count": 0, "p50": None, "p99": None, "max": None}
    assert summarize([]) == expected
    assert summarize([math.nan]) == expected


@given(samples)
def test_summarize_agrees_with_numpy(values: list[float]) -> None:
    s = summarize(values)
    p50, p99 = np.percentile(np.array(values), [50, 99])
    assert s["count"] == len(values)
    assert s["p50"] == pytest.approx(float(p50), rel=1e-12, abs=1e-9)
    assert s["p99"] == pytest.approx(float(p99), rel=1e-12, abs=1e-9)
    assert s["max"] == max(values)
