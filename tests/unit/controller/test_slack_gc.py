"""The garbage collector in the loop's slack time (controller.slack_gc)."""

from __future__ import annotations

import gc

import pytest

from controller.slack_gc import SlackCollector


class _Cycle:
    """A reference cycle: only the collector frees it."""

    def __init__(self) -> None:
        self.me = self


def test_inside_nothing_collects_unless_asked_and_the_state_comes_back() -> None:
    assert gc.isenabled()
    collector = SlackCollector(young=100, middle=3, oldest=2)
    with collector:
        assert not gc.isenabled()
        before = gc.get_count()[0]
        garbage = [_Cycle() for _ in range(2000)]
        del garbage
        # 2000 allocations and no automatic pass: the young count only grew.
        assert gc.get_count()[0] >= before + 2000
        collector.collect()
        assert gc.get_count()[0] < 100
        assert collector.passes == [1, 0, 0]
    assert gc.isenabled()


def test_older_generations_come_round_on_schedule() -> None:
    collector = SlackCollector(young=10, middle=3, oldest=2)
    with collector:
        for _ in range(12):
            _ = [_Cycle() for _ in range(20)]
            collector.collect()
    # Every 3rd young pass also takes the middle generation, every 2nd of
    # those the oldest.
    assert collector.passes == [12, 4, 2]
    assert collector.longest_us > 0.0
    assert collector.summary()["passes"] == [12, 4, 2]


def test_nothing_is_collected_below_the_threshold() -> None:
    collector = SlackCollector(young=10**9)
    with collector:
        collector.collect()
    assert collector.passes == [0, 0, 0]


def test_a_disabled_collector_stays_disabled() -> None:
    gc.disable()
    try:
        with SlackCollector():
            pass
        assert not gc.isenabled()
    finally:
        gc.enable()


def test_bad_thresholds_are_refused() -> None:
    with pytest.raises(ValueError, match=">= 1"):
        SlackCollector(young=0)
