"""The stalled-arrival report: a creep or a limit cycle short of the goal is said."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from controller import app
from controller.policy import ArrivalMonitor, PolicyParams, task_outcome

DT = 0.002


def _run(
    error_at: Callable[[float], float],
    seconds: float,
    *,
    arrived: Callable[[float], bool] = lambda t: True,
    params: PolicyParams | None = None,
) -> tuple[ArrivalMonitor, list[tuple[float, str]]]:
    monitor = ArrivalMonitor(params or PolicyParams())
    changes = []
    for k in range(round(seconds / DT)):
        t = k * DT
        change = monitor.update(DT, error_at(t), arrived(t))
        if change is not None:
            changes.append((t, change))
    return monitor, changes


def test_a_converging_arm_is_never_stalled() -> None:
    # The slowest task gain of the strategies closes ~2x per second; 20 %
    # per 0.5 s is 0.45 per second.
    monitor, changes = _run(lambda t: 0.08 * math.exp(-0.7 * t), 6.0)
    assert changes == [] and monitor.episodes == 0


def test_a_creep_short_of_the_goal_is_reported_once_after_one_window() -> None:
    monitor, changes = _run(lambda t: 0.044 - 0.001 * t, 5.0)  # 1 mm/s
    assert [c for _, c in changes] == ["stalled"]
    assert changes[0][0] == pytest.approx(0.5, abs=0.06)  # one window
    assert monitor.stalled and monitor.episodes == 1
    assert monitor.stalled_s == pytest.approx(4.5, abs=0.07)


def test_a_limit_cycle_around_a_point_off_the_goal_is_one_stall() -> None:
    # It swings 25 mm either way (now and then closer than a window ago),
    # never nearer than 15 mm: one episode, not a stall per swing.
    monitor, changes = _run(
        lambda t: 0.04 + 0.025 * math.sin(2 * math.pi * 1.3 * t), 4.0
    )
    assert [c for _, c in changes] == ["stalled"]
    assert monitor.episodes == 1


def _run_path(
    position_at: Callable[[float], tuple[float, float, float]], seconds: float
) -> ArrivalMonitor:
    """The goal at the origin; the TCP's path given."""
    monitor = ArrivalMonitor(PolicyParams())
    for k in range(round(seconds / DT)):
        p = np.array(position_at(k * DT))
        monitor.update(DT, float(np.linalg.norm(p)), True, p)
    return monitor


def test_a_straight_approach_counts_its_path_as_progress() -> None:
    monitor = _run_path(lambda t: (0.08 * math.exp(-0.7 * t), 0.0, 0.0), 6.0)
    assert monitor.episodes == 0


def test_swinging_about_the_goal_is_not_closing_in() -> None:
    # Along x through 10-50 mm from the goal, twice a second: every half
    # second it is as close as before, having travelled 160 mm.
    monitor = _run_path(
        lambda t: (0.03 + 0.02 * math.sin(2 * math.pi * 2.0 * t), 0.0, 0.0), 3.0
    )
    assert monitor.stalled and monitor.episodes == 1


def test_a_reference_still_moving_is_not_judged() -> None:
    monitor, changes = _run(lambda t: 0.05, 4.0, arrived=lambda t: False)
    assert changes == [] and monitor.episodes == 0


def test_within_the_tolerance_there_is_nothing_left_to_do() -> None:
    _, changes = _run(lambda t: 0.004, 4.0)
    assert changes == []


def test_a_stall_ends_when_the_arm_closes_in_again() -> None:
    def error(t: float) -> float:  # stuck at 40 mm, then converging from 2 s
        return 0.04 if t < 2.0 else 0.04 * math.exp(-3.0 * (t - 2.0))

    monitor, changes = _run(error, 4.0)
    assert [c for _, c in changes] == ["stalled", "moving"]
    assert 2.0 < changes[1][0] < 2.2
    assert not monitor.stalled and monitor.episodes == 1


def test_the_reference_moving_again_ends_a_stall_and_restarts_the_window() -> None:
    monitor, changes = _run(lambda t: 0.04, 4.0, arrived=lambda t: not 2.0 <= t < 2.2)
    assert [c for _, c in changes] == ["stalled", "moving", "stalled"]
    assert changes[2][0] == pytest.approx(2.7, abs=0.06)
    assert monitor.episodes == 2


@pytest.mark.parametrize("bad", [-0.1, 1.0, math.nan])
def test_arrival_progress_must_be_a_fraction_below_one(bad: float) -> None:
    with pytest.raises(ValueError, match="arrival_progress"):
        PolicyParams(arrival_progress=bad)


def test_the_outcome_names_what_was_said_and_blocked_wins() -> None:
    assert task_outcome(True, 2, 1) == "reached"
    assert task_outcome(False, 1, 1) == "blocked"
    assert task_outcome(False, 0, 3) == "stalled"
    assert task_outcome(False, 0, 0) == "short"


def test_a_missed_goal_is_the_controllers_last_word(
    caplog: pytest.LogCaptureFixture,
) -> None:
    app._say_outcome({"task_outcome": "short", "final_position_error_m": 0.0097})
    assert "task not completed: the TCP ended 10 mm from the goal" in caplog.text
    assert "neither blocked nor stalled" in caplog.text
    caplog.clear()
    app._say_outcome({"task_outcome": "reached", "final_position_error_m": 0.001})
    assert caplog.text == ""


@pytest.mark.parametrize("bad", [0.0, -1.0, math.inf])
def test_the_arrival_window_must_be_positive(bad: float) -> None:
    with pytest.raises(ValueError, match="arrival_window_s"):
        PolicyParams(arrival_window_s=bad)
