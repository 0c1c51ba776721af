"""The live view end to end: a real run with ``--view``, its frames, a real browser.

* A run with the view (``RunOptions(view=True)``): the controller publishes
  debug frames only while the view is subscribed, the view draws both the
  frames and the feed's scenes and rejects none, and ``endpoints.json`` names
  what ``swerve view`` attaches to.
* Headless Chromium (Debian's ``chromium``; ``.ci/run`` installs it, the test
  skips with the reason where it is missing) loads the page while the run
  goes on, and the screenshot shows the scene: the arm's capsules in their
  colour, the status panel, not a blank or an error page.
* The view's command line: no endpoints and a taken port are clear errors.
"""

from __future__ import annotations

import json
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image  # a dependency of viser's (imageio)

from deploy.launcher import RunOptions, RunProcesses, launch
from tests.support.processes import REPO, free_port

pytestmark = pytest.mark.timeout(240)

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
BLUE_OVER_RED = 20
"""The belief capsules are steel blue (viewer.scene), shaded from (70, 130, 180)
to (130, 180, 210) in the page, and as pale as (200, 220, 235) while the page
still fades in; nothing else on it is that blue. Calibrated on saved pages: an
arm fading in 4209 such pixels, arms in full colour 4258-15545, a page with
obstacles but no arm 0, a blank page 0 (at 40, the fading arm gave 3)."""
ARM_PIXELS = 1500
"""The least count that says an arm is in the 960 x 640 page."""


def _screenshot(url: str, out: Path, profile: Path) -> subprocess.CompletedProcess[str]:
    """A headless Chromium screenshot of ``url`` after 4 s of page time."""
    assert CHROMIUM is not None
    return subprocess.run(
        [
            CHROMIUM,
            "--headless",
            "--no-sandbox",  # CI runs as root
            # WebGL on the CPU: no GPU on these machines.
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            # This machine's network is closed: no background connections.
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            f"--user-data-dir={profile}",
            "--window-size=960,640",
            "--virtual-time-budget=4000",
            f"--screenshot={out}",
            url,
        ],
        capture_output=True,
        text=True,
        timeout=150,
        check=False,
    )


def _belief_pixels(png: Path) -> int:
    """Pixels of the belief capsules' steel blue, however lit (blue well above red)."""
    rgb = np.asarray(Image.open(png).convert("RGB"), dtype=np.int64)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return int(((b - r > BLUE_OVER_RED) & (b >= g)).sum())


def test_a_run_with_the_view_draws_it_and_a_browser_shows_it(tmp_path: Path) -> None:
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    shot = tmp_path / "view.png"
    browser: dict[str, object] = {}

    def while_running(processes: RunProcesses) -> None:
        time.sleep(3.0)  # frames flowing for a while
        if CHROMIUM is not None:
            result = _screenshot(url, shot, tmp_path / "chromium-profile")
            browser["returncode"] = result.returncode
            browser["stderr"] = result.stderr[-2000:]
        else:
            time.sleep(3.0)
        processes["controller"].send_signal(signal.SIGINT)  # done: end the run

    options = RunOptions(
        scenario="case2",
        mode="I",
        duration_s=120.0,
        out=str(tmp_path / "run"),
        plots=False,
        view=True,
        view_port=port,
    )
    summary = launch(options, while_running=while_running)
    run = tmp_path / "run"
    assert summary["controller_exit_code"] == 0
    assert summary["view_exit_code"] == 0
    endpoints = json.loads((run / "endpoints.json").read_text())
    assert endpoints["feed"].startswith("tcp/127.0.0.1:")
    assert [e.startswith("tcp/127.0.0.1:") for e in endpoints["debug"]] == [True]
    drawn = json.loads((run / "view_summary.json").read_text())
    assert drawn["rejected"] == {}
    assert drawn["frames"] >= 40
    assert drawn["scenes"] >= 40
    debug = summary["debug_stream"]
    assert debug["errors"] == 0
    assert debug["frames"] >= drawn["frames"]
    assert summary["contacts"] == 0
    if CHROMIUM is None:
        pytest.skip(
            "Debian's chromium is not installed (.ci/run installs it): "
            "the run and the view were checked, the browser was not"
        )
    assert browser["returncode"] == 0, browser["stderr"]
    assert shot.stat().st_size > 20_000, "a blank page"
    assert _belief_pixels(shot) > ARM_PIXELS, "no arm in the picture"


def _view(*args: str) -> subprocess.CompletedProcess[str]:
    """``python -m viewer ARGS`` as a user runs it (60 s at most)."""
    return subprocess.run(
        [sys.executable, "-m", "viewer", *args],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
        check=False,
    )


def test_the_view_without_endpoints_says_how_to_get_them(tmp_path: Path) -> None:
    result = _view("--run", str(tmp_path))
    assert result.returncode == 2
    assert "no endpoints" in result.stderr
    assert "--view" in result.stderr


def test_the_view_on_a_taken_port_is_a_clear_error() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = _view("--connect", f"tcp/127.0.0.1:{free_port()}", "--port", str(port))
    assert result.returncode == 1
    assert f"cannot serve the view on 127.0.0.1:{port}" in result.stderr


def test_the_view_refuses_a_remote_address_unless_told() -> None:
    result = _view("--connect", "tcp/10.1.2.3:7447")
    assert result.returncode == 2
    assert "not a loopback address: tcp/10.1.2.3:7447" in result.stderr
