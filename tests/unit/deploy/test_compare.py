"""The comparison's metrics, on synthetic per-cycle logs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from deploy.compare import (
    cell_metrics,
    run_metrics,
    time_to_goal,
    write_markdown,
    write_plots,
)

DT = 0.002


def test_time_to_goal_is_the_last_entry_into_the_tolerance() -> None:
    t = np.arange(6) * 1.0
    error = np.array([0.1, 0.004, 0.01, 0.004, 0.003, 0.001])
    assert time_to_goal(t, error, 0.005) == 3.0


def test_time_to_goal_none_when_it_ends_outside() -> None:
    t = np.arange(3) * 1.0
    assert time_to_goal(t, np.array([0.0, 0.0, 0.01]), 0.005) is None
    assert time_to_goal(t[:0], np.zeros(0), 0.005) is None


def test_time_to_goal_from_the_start() -> None:
    t = np.arange(3) * 1.0
    assert time_to_goal(t, np.zeros(3), 0.005) == 0.0


def _cycles(n: int = 500) -> dict[str, Any]:
    t = np.arange(n) * DT
    ref = np.column_stack([np.linspace(0.0, 0.6, n), np.zeros(n), np.zeros(n)])
    tcp = ref.copy()
    tcp[:, 1] = 0.01  # 10 mm off the path the whole time
    qd = np.zeros((n, 6))
    qd[:, 0] = 0.5 * np.sin(2 * np.pi * t)  # jerk = d2(qd)/dt2 = -0.5 (2 pi)^2 sin
    return {"t": t, "tcp": tcp, "tcp_ref": ref, "qd": qd}


def test_run_metrics_from_a_log() -> None:
    summary = {
        "min_clearance_m": 0.02,
        "contacts": 0,
        "goal_reached": False,
        "final_position_error_m": 0.01,
        "compute_us": {"p50": 100.0, "p99": 200.0, "max": 900.0},
    }
    m = run_metrics(_cycles(), summary, task_duration_s=10.0, margin_m=0.05)
    assert m["intrusion_m"] == pytest.approx(0.03)
    assert m["path_deviation_m"]["max"] == pytest.approx(0.01)
    assert m["path_deviation_m"]["rms"] == pytest.approx(0.01)
    assert m["time_to_goal_s"] is None  # 10 mm off the final point: never within 5
    assert m["peak_joint_speed"] == pytest.approx(0.5, rel=1e-3)
    assert m["peak_jerk"] == pytest.approx(0.5 * (2 * np.pi) ** 2, rel=0.02)
    assert m["compute_us"] == {"p50": 100.0, "p99": 200.0}
    assert m["latency_us"] == {"p50": None, "p99": None}


def test_run_metrics_of_a_dead_run() -> None:
    m = run_metrics({"t": np.zeros(0)}, {}, task_duration_s=5.0)
    assert m["min_clearance_m"] is None and m["intrusion_m"] is None
    assert m["time_to_goal_s"] is None and m["peak_jerk"] is None
    assert m["goal_reached"] is False


def test_markdown_and_plots_are_written(tmp_path: Path) -> None:
    row = {
        "strategy": "s",
        "robot": "ur5e",
        "scenario": "case2",
        "mode": "I",
        "min_clearance_m": 0.08,
        "intrusion_m": 0.0,
        "contacts": 0,
        "min_self_clearance_m": 0.03,
        "self_contacts": 0,
        "goal_reached": True,
        "time_to_goal_s": 4.5,
        "path_deviation_m": {"max": 0.1, "rms": 0.05},
        "peak_joint_speed": 1.2,
        "peak_jerk": 3000.0,
        "compute_us": {"p50": 100.0, "p99": 250.0},
        "safety": True,
        "rep": 1,
        "blocked_s": 0.0,
        "blocked_episodes": 0,
        "peak_joint_speed_near": 0.4,
    }
    raw = {**row, "safety": False, "goal_reached": False, "contacts": 2, "rep": 2}
    blocked = {**row, "goal_reached": False, "blocked_s": 1.5, "blocked_episodes": 1}
    stalled = {**row, "goal_reached": False, "stalled_episodes": 1, "rep": 3}
    write_markdown([row, raw, blocked, stalled], tmp_path / "compare.md")
    text = (tmp_path / "compare.md").read_text()
    # The overview: layer on (3 runs, one blocked and one stalled, both said
    # while running), layer off (a miss said only at the end, with contacts).
    assert "| s | on | 3 | 0 | 0 | 1/3 | 2 | 0 | 80.0 | 0.40 |" in text
    assert "| s | off | 1 | 1 | 2 | 0/1 | 0 | 1 | 80.0 | 0.40 |" in text
    assert "| s | I | on | 1 | 80.0 | 0.0 | 0 | 30.0 / 0 | yes | 0.0 | 4.50 |" in text
    assert "| s | I | on | 1 | 80.0 | 0.0 | 0 | 30.0 / 0 | no | 1.5 |" in text
    # The grid: layer on (two runs, one goal, one blocked) / off (touched).
    assert "| scenario (robot) | `s` |" in text
    assert "| case2 (ur5e) | 80 1/3 b / 80 ✗ |" in text
    paths = write_plots([row], tmp_path)
    assert [p.name for p in paths] == [
        "clearance.png",
        "compute.png",
        "time_to_goal.png",
    ]
    assert all(p.stat().st_size > 1000 for p in paths)


def test_cell_metrics_take_the_worst_arm(tmp_path: Path) -> None:
    for name in ("left", "right"):
        (tmp_path / name).mkdir()
        np.savez(tmp_path / name / "cycles.npz", **_cycles())
    summary = {
        "arms": {
            "left": {"min_clearance_m": 0.09, "contacts": 0, "goal_reached": True},
            "right": {"min_clearance_m": 0.02, "contacts": 1, "goal_reached": False},
        }
    }
    m = cell_metrics(tmp_path, summary, 10.0, 0.05)
    assert m["min_clearance_m"] == 0.02
    assert m["intrusion_m"] == pytest.approx(0.03)
    assert m["contacts"] == 1
    assert m["goal_reached"] is False
    assert m["path_deviation_m"]["max"] == pytest.approx(0.01)
