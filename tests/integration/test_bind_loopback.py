"""Every service binds loopback unless an explicit flag says otherwise.

The emulator (``--host``; its refusal is tested in test_emulator_rtde.py), the
feed (``--listen``) and the fault proxy (``--listen``, tested with the proxy)
refuse a non-loopback address with a clear error and exit code 2; with
``--allow-remote`` they bind it (the unspecified address here, so the test
sends nothing off this machine).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.processes import REPO, EmulatorProcess, free_port

pytestmark = pytest.mark.timeout(60)


def _run(args: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )


def test_emulator_binds_elsewhere_with_allow_remote() -> None:
    emu = EmulatorProcess(["--allow-remote"], host="0.0.0.0")
    try:
        assert emu.addresses["rtde"][0] == "0.0.0.0"
    finally:
        emu.stop()


def test_feed_refuses_a_non_loopback_listen_endpoint() -> None:
    endpoint = f"tcp/0.0.0.0:{free_port()}"
    r = _run(["obstacle_feed", "--listen", endpoint, "--duration", "0.1"])
    assert r.returncode == 2
    assert "not a loopback endpoint" in r.stderr
    assert "--allow-remote" in r.stderr


def test_feed_refuses_a_zenoh_file_listening_everywhere(tmp_path: Path) -> None:
    # The check is on the endpoints in force, so a json5 file cannot slip by.
    config = tmp_path / "open.json5"
    config.write_text(
        '{mode: "peer", listen: {endpoints: ["tcp/[::]:0"]},'
        " scouting: {multicast: {enabled: false}}}"
    )
    r = _run(["obstacle_feed", "--zenoh-config", str(config), "--duration", "0.1"])
    assert r.returncode == 2
    assert "tcp/[::]:0 is not a loopback endpoint" in r.stderr


def test_feed_listens_elsewhere_with_allow_remote() -> None:
    endpoint = f"tcp/0.0.0.0:{free_port()}"
    r = _run(
        [
            "obstacle_feed",
            "--allow-remote",
            "--listen",
            endpoint,
            "--duration",
            "0.3",
        ]
    )
    assert r.returncode == 0, r.stderr
    assert f"listening on {endpoint}" in r.stderr
