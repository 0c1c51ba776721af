"""The processes' real-time request (protocol.process.realtime), as granted.

These tests opt out of the real-time harness, so what the processes report is
their own doing, not inherited from the test.
"""

from __future__ import annotations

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
    assert granted["robot_emulator"] == {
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
        assert summary["scheduling"][process] == {
            "policy": "SCHED_OTHER",
            "priority": 0,
            "requested": 0,
            "reason": "",
        }
    assert "scheduling:" not in (tmp_path / "feed.log").read_text()
