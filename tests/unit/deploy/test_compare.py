"""The comparison: its metrics on synthetic per-cycle logs, its run order, resume."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from deploy.compare import (
    COMPARISON_SET,
    ROW_KEYS,
    RunSpec,
    cap_excess,
    cell_metrics,
    code_revision,
    export_rows,
    plan,
    read_rows,
    run_all,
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


def test_plan_runs_whole_repetitions_first_and_pairs_the_layer() -> None:
    specs = plan(
        [("case2", "ur5e", 5.0), ("pinch", "ur5e", 5.0)],
        ["a", "b"],
        ["I", "II"],
        (True, False),
        3,
    )
    assert len(specs) == 2 * 2 * 2 * 2 * 3
    assert len({s.label for s, _, _ in specs}) == len(specs)
    reps = [s.rep for s, _, _ in specs]
    assert reps == sorted(reps)  # a stop leaves whole repetitions
    first = [s for s, _, _ in specs if s.rep == 1]
    assert [s.mode for s in first] == sorted(s.mode for s in first)
    for on, off in zip(specs[::2], specs[1::2], strict=True):
        assert on[0].safety and not off[0].safety
        assert (on[0].scenario, on[0].strategy) == (off[0].scenario, off[0].strategy)


class _StoppedError(Exception):
    """The comparison stopped by hand (Ctrl-C) in the middle of a run."""


def test_run_all_writes_as_it_goes_and_resumes(tmp_path: Path) -> None:
    specs = plan([("case2", "ur5e", 5.0)], ["a", "b"], ["I"], (True, False), 1)
    calls: list[str] = []
    stop_in_last = [True]

    def run_one(spec: RunSpec, run_dir: Path) -> dict[str, Any]:
        calls.append(spec.label)
        run_dir.mkdir(parents=True, exist_ok=True)
        if spec.strategy == "b" and not spec.safety and stop_in_last:
            stop_in_last.clear()
            # The comparison is stopped during its last run: compare.json
            # already holds the three finished ones.
            done = json.loads((tmp_path / "compare.json").read_text("utf-8"))
            assert [r["strategy"] for r in done] == ["a", "a", "b"]
            (run_dir / "cycles.npz").write_bytes(b"half")
            raise _StoppedError
        return {"controller_exit_code": 0, "goal_reached": True}

    with pytest.raises(_StoppedError):
        run_all(specs, tmp_path, run_one, status_stream=io.StringIO())
    assert not (tmp_path / specs[3][0].label / "row.json").exists()

    calls.clear()
    status = io.StringIO()
    rows = run_all(specs, tmp_path, run_one, resume=True, status_stream=status)
    assert calls == [specs[3][0].label]  # only the one cut short runs again
    assert not (tmp_path / specs[3][0].label / "cycles.npz").exists()  # emptied
    assert [(r["strategy"], r["safety"]) for r in rows] == [
        ("a", True),
        ("a", False),
        ("b", True),
        ("b", False),
    ]
    assert json.loads((tmp_path / "compare.json").read_text("utf-8")) == rows
    assert "[4/4] case2-b-I-raw-r1" in status.getvalue()
    assert "min left" in status.getvalue()

    calls.clear()
    run_all(specs, tmp_path, run_one, status_stream=io.StringIO())
    assert len(calls) == 4  # without resume everything runs again


def test_run_all_counts_a_run_that_could_not_start(tmp_path: Path) -> None:
    specs = plan([("case2", "ur5e", 5.0)], ["a"], ["I"], (True,), 1)

    def run_one(spec: RunSpec, run_dir: Path) -> dict[str, Any]:
        raise OSError("port taken")

    (row,) = run_all(specs, tmp_path, run_one, status_stream=io.StringIO())
    assert row["exit_code"] is None and row["goal_reached"] is False
    assert (tmp_path / specs[0][0].label / "row.json").exists()


LAW = {"d_safe": 0.02, "cap_min": 0.9, "cap_distance": 0.30, "cap_top": math.pi}


def test_cap_excess_against_the_cap_at_the_true_clearance() -> None:
    clearance = np.array([0.5, 0.30, 0.16, 0.02, 0.01])
    cap_016 = 0.9 + (math.pi - 0.9) * 0.5  # halfway up the ramp
    qd = np.zeros((5, 2))
    qd[0] = [3.0, 0.0]  # beyond cap_distance: not counted
    qd[2] = [0.1, -(cap_016 + 0.01)]  # 0.01 over, the other sign
    qd[3] = [0.5, 0.0]  # 0.4 under the floor
    assert cap_excess(qd, clearance, LAW) == pytest.approx(0.01)
    qd[2] = [0.0, cap_016 - 0.2]
    assert cap_excess(qd, clearance, LAW) == pytest.approx(-0.2)
    assert cap_excess(qd, np.full(5, 0.4), LAW) is None  # never that close
    assert cap_excess(qd, np.full(5, np.nan), LAW) is None  # no truth


def test_run_metrics_take_the_runs_own_cap_law() -> None:
    t = np.arange(10) * DT
    cycles = {
        "t": t,
        "qd": np.full((10, 6), 1.0),
        "tcp": np.zeros((10, 3)),
        "tcp_ref": np.zeros((10, 3)),
        "clearance": np.full(10, 0.02),
    }
    own = run_metrics(cycles, {"speed_cap_law": {**LAW, "cap_min": 0.5}},
                      task_duration_s=1.0)  # fmt: skip
    assert own["cap_excess_rad_s"] == pytest.approx(0.5)
    default = run_metrics(cycles, {}, task_duration_s=1.0, robot="ur5e")
    assert default["cap_excess_rad_s"] == pytest.approx(0.1)  # floor 0.9
    assert run_metrics(cycles, {}, task_duration_s=1.0)["cap_excess_rad_s"] is None


def test_resume_derives_a_finished_row_anew_from_its_files(tmp_path: Path) -> None:
    specs = plan([("case2", "ur5e", 5.0)], ["a"], ["I"], (True,), 1)

    def run_one(spec: RunSpec, run_dir: Path) -> dict[str, Any]:
        run_dir.mkdir(parents=True, exist_ok=True)
        summary = {"controller_exit_code": 0, "goal_reached": False}
        (run_dir / "summary.json").write_text(json.dumps(summary), "utf-8")
        return summary

    (first,) = run_all(specs, tmp_path, run_one, status_stream=io.StringIO())
    assert first["goal_reached"] is False
    # The files say more than the stored row (a metric the row predates).
    run_dir = tmp_path / specs[0][0].label
    summary = {"controller_exit_code": 0, "goal_reached": True}
    (run_dir / "summary.json").write_text(json.dumps(summary), "utf-8")

    def never(spec: RunSpec, run_dir: Path) -> dict[str, Any]:
        raise AssertionError("a finished run ran again")

    (again,) = run_all(specs, tmp_path, never, resume=True, status_stream=io.StringIO())
    assert again["goal_reached"] is True


def test_report_only_reads_the_finished_runs_and_runs_none(tmp_path: Path) -> None:
    specs = plan([("case2", "ur5e", 5.0)], ["a", "b"], ["I"], (True,), 1)

    def run_one(spec: RunSpec, run_dir: Path) -> dict[str, Any]:
        run_dir.mkdir(parents=True, exist_ok=True)
        return {"controller_exit_code": 0, "goal_reached": True}

    run_all(specs[:1], tmp_path, run_one, status_stream=io.StringIO())
    (tmp_path / specs[1][0].label).mkdir()  # one cut short: left as it is

    def never(spec: RunSpec, run_dir: Path) -> dict[str, Any]:
        raise AssertionError("--report-only ran a run")

    rows = run_all(
        specs, tmp_path, never, report_only=True, status_stream=io.StringIO()
    )
    assert [r["strategy"] for r in rows] == ["a"]
    assert (tmp_path / specs[1][0].label).exists()
    write_markdown(rows, tmp_path / "compare.md", planned=len(specs))
    assert "1 of its 2 runs" in (tmp_path / "compare.md").read_text("utf-8")
    write_markdown(rows, tmp_path / "whole.md", planned=1)
    assert "Part of" not in (tmp_path / "whole.md").read_text("utf-8")


def test_rows_exported_seed_a_later_comparison(tmp_path: Path) -> None:
    specs = plan([("case2", "ur5e", 5.0)], ["a", "b"], ["I"], (True, False), 1)

    def run_one(spec: RunSpec, run_dir: Path) -> dict[str, Any]:
        return {"controller_exit_code": 0, "goal_reached": True}

    first = run_all(
        specs[:2], tmp_path / "one", run_one, commit="abc", status_stream=io.StringIO()
    )
    assert {r["commit"] for r in first} == {"abc"}
    export_rows(first, tmp_path / "rows.jsonl")
    lines = (tmp_path / "rows.jsonl").read_text("utf-8").splitlines()
    assert len(lines) == 2 and "run_dir" not in lines[0]
    seeded = read_rows(tmp_path / "rows.jsonl")
    assert sorted(seeded) == sorted(spec.label for spec, _, _ in specs[:2])
    assert read_rows(tmp_path / "one" / "compare.json").keys() == seeded.keys()

    ran: list[str] = []

    def count(spec: RunSpec, run_dir: Path) -> dict[str, Any]:
        ran.append(spec.label)
        return {"controller_exit_code": 0}

    rows = run_all(
        specs, tmp_path / "two", count, seeded=seeded, commit="def",
        status_stream=io.StringIO(),
    )  # fmt: skip
    assert ran == [spec.label for spec, _, _ in specs[2:]]  # the seeded ones not
    assert [r["commit"] for r in rows] == ["abc", "abc", "def", "def"]
    assert [r["strategy"] for r in rows] == ["a", "a", "b", "b"]


def test_rows_that_are_not_rows_are_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"scenario": "case2"}\n', "utf-8")
    with pytest.raises(ValueError, match="row 1 is not a comparison row"):
        read_rows(bad)
    bad.write_text('{"scenario": "case2"\n', "utf-8")
    with pytest.raises(ValueError, match=r"bad\.jsonl:1: not JSON"):
        read_rows(bad)


def test_the_code_revision_is_the_checkout_s(tmp_path: Path) -> None:
    here = code_revision()
    assert here is None or len(here.split("+")[0]) == 12
    assert code_revision(tmp_path) is None  # not a checkout


def test_the_committed_rows_are_rows_of_the_shipped_comparison() -> None:
    """docs/results/compare.jsonl: what the docs' tables were made from."""
    path = Path(__file__).resolve().parents[3] / "docs" / "results" / "compare.jsonl"
    rows = read_rows(path)
    assert rows, "no rows"
    for label, row in rows.items():
        assert row["scenario"] in COMPARISON_SET, label
        assert row["mode"] in ("I", "II", "III"), label
        assert 1 <= row["rep"] <= 3, label
        assert isinstance(row["commit"], str) and len(row["commit"]) >= 12, label
        assert "run_dir" not in row, label
        assert set(row) <= set(ROW_KEYS), label
