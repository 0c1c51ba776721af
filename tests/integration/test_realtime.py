"""The processes' real-time request (protocol.process.realtime), as granted.

These tests opt out of the real-time harness, so what the processes report is
their own doing, not inherited from the test.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from deploy.launcher import RunOptions, launch
from protocol.process.realtime import current_scheduling

pytestmark = [pytest.mark.timeout(90), pytest.mark.ordinary_scheduling]

_PROBE = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"


def _kernel_grants_realtime() -> bool:
    """Whether a child of this process may enter SCHED_FIFO (root, CAP_SYS_NICE)."""
    probe = subprocess.run([sys.executable, "-c", _PROBE], check=False)
    return probe.returncode == 0


def _run(tmp_path: Path, *extra: str) -> dict:  # type: ignore[type-arg]
    options = RunOptions(
        scenario="case2",
        duration_s=1.0,
        out=str(tmp_path),
        plots=False,
        controller_args=extra,
        emulator_args=extra,
        feed_args=extra,
    )
    summary = launch(options)
    assert summary["controller_exit_code"] == 0, (
        tmp_path / "controller.log"
    ).read_text()
    return summary


def test_each_process_runs_at_its_own_real_time_priority(tmp_path: Path) -> None:
    if not _kernel_grants_realtime():
        pytest.skip("the kernel refuses SCHED_FIFO here (not root, no CAP_SYS_NICE)")
    assert not current_scheduling().realtime, "the harness must be off here"
    summary = _run(tmp_path)
    granted = summary["scheduling"]
    assert _policy(granted["robot_emulator"]) == {
        "policy": "SCHED_FIFO",
        "priority": 80,
        "requested": 80,
        "reason": "",
    }
    assert granted["controller"]["policy"] == "SCHED_FIFO"
    assert granted["controller"]["priority"] == 70
    # The feed keeps the ordinary scheduler (its default rt_priority is 0) and
    # does not inherit the launcher's: it says nothing of scheduling.
    assert "scheduling:" not in (tmp_path / "feed.log").read_text()


def test_zero_leaves_every_process_under_the_ordinary_scheduler(
    tmp_path: Path,
) -> None:
    summary = _run(tmp_path, "--set", "rt_priority=0")
    for process in ("controller", "robot_emulator"):
        assert _policy(summary["scheduling"][process]) == {
            "policy": "SCHED_OTHER",
            "priority": 0,
            "requested": 0,
            "reason": "",
        }
        # Not pinned: every CPU this test may use.
        assert summary["scheduling"][process]["cpus"] == sorted(os.sched_getaffinity(0))
    assert "scheduling:" not in (tmp_path / "feed.log").read_text()


def test_pinned_processes_run_on_their_cpus_and_a_missing_cpu_is_refused(
    tmp_path: Path,
) -> None:
    # swerve run --pin: the emulator on one CPU, the controller on another.
    usable = sorted(os.sched_getaffinity(0))
    if len(usable) < 2:
        pytest.skip(f"pinning two processes apart needs two CPUs, this has {usable}")
    missing = max(usable) + 64
    options = RunOptions(
        scenario="case2",
        duration_s=1.0,
        out=str(tmp_path),
        plots=False,
        controller_args=("--set", "rt_priority=0", "--set", f"cpus={usable[1]}"),
        emulator_args=("--set", "rt_priority=0", "--set", f"cpus={usable[0]}"),
        feed_args=("--set", f"cpus={missing}"),
    )
    summary = launch(options)
    assert summary["controller_exit_code"] == 0
    granted = summary["scheduling"]
    assert granted["robot_emulator"]["cpus"] == [usable[0]]
    assert granted["controller"]["cpus"] == [usable[1]]
    assert granted["controller"]["cpus_requested"] == [usable[1]]
    assert granted["controller"]["cpu_reason"] == ""
    assert "cpus: pinned to" in (tmp_path / "controller.log").read_text()
    # A CPU the feed may not use: said in words, and the feed runs on.
    feed_log = (tmp_path / "feed.log").read_text()
    assert f"CPU {missing} is not available to this process" in feed_log
    assert summary["contacts"] == 0


def _policy(granted: dict[str, object]) -> dict[str, object]:
    return {k: granted[k] for k in ("policy", "priority", "requested", "reason")}
