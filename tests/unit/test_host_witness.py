"""The timing tests' witnesses of a host that took the time (tests/support/host.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.support.host import (
    HOST_STEAL_SHARE,
    ROBOT_MISSED_SHARE,
    StealMeter,
    host_kept_time,
)


def _stat(path: Path, busy: int, steal: int, guest: int = 0) -> None:
    # user nice system idle iowait irq softirq steal guest guest_nice
    path.write_text(
        f"cpu  {busy} 0 0 1000 0 0 0 {steal} {guest} 0\ncpu0 1 2 3 4 5 6 7 8 9 10\n",
        encoding="ascii",
    )


def test_the_share_is_the_stolen_part_of_the_ticks_in_between(tmp_path: Path) -> None:
    stat = tmp_path / "stat"
    _stat(stat, busy=100, steal=10)
    with StealMeter(stat) as meter:
        _stat(stat, busy=150, steal=40, guest=999)  # guest is inside user
        assert meter.share == pytest.approx(30 / 80)  # read now, before exit
        assert not meter.host_kept_time()
    _stat(stat, busy=10_000, steal=10_000)
    assert meter.share == pytest.approx(30 / 80)  # fixed at exit


def test_a_quiet_host_keeps_time_and_the_emulator_witness_still_counts(
    tmp_path: Path,
) -> None:
    stat = tmp_path / "stat"
    _stat(stat, busy=0, steal=0)
    with StealMeter(stat) as meter:
        _stat(stat, busy=1000, steal=50)  # 50 of 1050 ticks
    assert meter.share < HOST_STEAL_SHARE
    assert meter.host_kept_time()
    assert meter.host_kept_time({"robot_ticks": 950, "robot_missed_ticks": 50})
    assert not meter.host_kept_time({"robot_ticks": 900, "robot_missed_ticks": 100})


@pytest.mark.parametrize("content", ["", "intr 1 2 3\n", "cpu 1 2\n"])
def test_an_unreadable_statistics_file_reads_no_steal(
    tmp_path: Path, content: str
) -> None:
    stat = tmp_path / "stat"
    stat.write_text(content, encoding="ascii")
    with StealMeter(stat) as meter:
        pass
    assert meter.share == 0.0
    with StealMeter(tmp_path / "missing") as meter:
        pass
    assert meter.share == 0.0 and meter.host_kept_time()


def test_the_emulator_witness_reads_both_summaries() -> None:
    missed = int(ROBOT_MISSED_SHARE * 1000)
    assert host_kept_time({"robot_ticks": 1000 - missed, "robot_missed_ticks": missed})
    assert not host_kept_time({"ticks": 1000 - missed - 1, "missed_ticks": missed + 1})
    assert host_kept_time({"ticks": 5000, "missed_ticks": 0})


def test_the_real_statistics_file_gives_a_share_in_range() -> None:
    with StealMeter() as meter:
        sum(range(100_000))
    assert 0.0 <= meter.share <= 1.0
