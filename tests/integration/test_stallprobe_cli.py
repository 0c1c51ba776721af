"""The stall probe's command line: ready line, JSON on SIGTERM, and that it sleeps."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(60)


def test_cli_prints_ready_writes_json_on_sigterm_and_sleeps(tmp_path: Path) -> None:
    out = tmp_path / "probe.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "deploy.stallprobe", "--out", str(out)],
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stderr is not None
    line = proc.stderr.readline()
    assert "ready:" in line
    time.sleep(1.5)
    proc.send_signal(signal.SIGTERM)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    proc.stderr.close()
    assert proc.returncode == 0
    data = json.loads(out.read_text())
    assert data["period_us"] == 1000.0
    assert data["threshold_us"] == 3000.0
    assert data["wakeups"] > 500
    assert sum(data["histogram"]["counts"]) == data["wakeups"]
    assert data["stall_count"] == len(data["stalls"]) + data["stalls_dropped"]
    # It sleeps: well under half a core over ~2 s including start-up.
    assert usage.ru_utime + usage.ru_stime < 1.0
