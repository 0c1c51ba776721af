"""The peer benchmark's own machinery, on swerve's entries (the peers need their venv).

``make bench-peers`` is a benchmark, not a test; this keeps its driver, the
swerve entry, the geometry check and the referee working between runs.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_swerve_entries_run_and_are_judged(tmp_path: Path) -> None:
    out = tmp_path / "peers.json"
    done = subprocess.run(
        [
            sys.executable,
            str(ROOT / "tests" / "bench" / "bench_peers.py"),
            "--rounds",
            "1",
            "--steps",
            "150",
            "--warmup",
            "10",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    entries = json.loads(out.read_text())["entries"]
    assert set(entries) == {
        "swerve",
        "swerve, obstacles only",
        "swerve, all self pairs",
    }
    assert entries["swerve"]["pairs"] == 27
    assert entries["swerve, obstacles only"]["pairs"] == 16
    assert entries["swerve, all self pairs"]["pairs"] == 30
    for row in entries.values():
        assert row["geometry_difference_m"] <= 1e-9
        assert row["p50_us"] > 0
        assert row["ratio_to_swerve_per_round"]
        # 0.16 s of the scenario: the arm tracks and keeps its distance.
        assert row["min_obstacle_distance_mm"] > 20.0
        assert row["tracking_max_mm"] < 150.0
    assert "x swerve" in done.stdout


def test_the_instruction_count_runs_its_cycles_and_needs_valgrind(
    tmp_path: Path,
) -> None:
    script = str(ROOT / "tests" / "bench" / "bench_instructions.py")
    # The counted child alone (what valgrind runs), a few cycles of each kind.
    for extra in ((), ("--account",)):
        done = subprocess.run(
            [sys.executable, script, "--inner", "--steps", "20", *extra],
            capture_output=True,
            text=True,
            check=False,
            timeout=120,
        )
        assert done.returncode == 0, done.stderr
    # Without valgrind on the PATH: a clear error, nothing written.
    done = subprocess.run(
        [sys.executable, script, "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
        env={"PATH": str(tmp_path)},
    )
    assert done.returncode == 2
    assert "valgrind not found" in done.stderr
    assert not (tmp_path / "instructions.json").exists()
