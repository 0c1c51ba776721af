"""Start the project's processes for tests, on loopback, and read their readiness."""

from __future__ import annotations

import itertools
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from deploy.ports import spare_port

__all__ = ["EmulatorProcess", "free_port", "next_loopback_host"]

_READY = re.compile(r"ready: listening on (?P<list>.*)$")
_ADDRESS = re.compile(r"(?P<host>[\d.]+):(?P<port>\d+) \((?P<name>\w+)\)")
_hosts = itertools.count(10)
REPO = Path(__file__).resolve().parents[2]


def free_port() -> int:
    """A loopback TCP port nobody listens on, safe from other ``bind(0)`` calls."""
    return spare_port("127.0.0.1")


def next_loopback_host() -> str:
    """A fresh 127.0.0.x address, so tests on fixed ports (ur_rtde) stay apart."""
    n = next(_hosts)
    return f"127.0.{(n // 250) % 250}.{n % 250 + 2}"


class EmulatorProcess:
    """``python -m robot_emulator`` as a subprocess, ready when constructed.

    Args:
        args: Extra command-line arguments.
        host: Address to bind; ports are 0 (any free one) unless ``fixed_ports``.
        fixed_ports: Keep UR's standard ports (needed by ur_rtde, which cannot
            be told other ports); use a distinct ``host`` per test then.
        timeout_s: How long to wait for the ready line.
    """

    def __init__(
        self,
        args: Sequence[str] = (),
        *,
        host: str = "127.0.0.1",
        fixed_ports: bool = False,
        timeout_s: float = 15.0,
    ) -> None:
        self._tmp = tempfile.TemporaryDirectory(prefix="swerve-emu-")
        self.summary_path = Path(self._tmp.name) / "summary.json"
        cmd = [
            sys.executable,
            "-m",
            "robot_emulator",
            "--host",
            host,
            "--summary",
            str(self.summary_path),
        ]
        if not fixed_ports:
            cmd += ["--port", "0", "--dashboard-port", "0", "--script-port", "0"]
        cmd += list(args)
        self.host = host
        self.lines: list[str] = []
        self._ready = threading.Event()
        self.addresses: dict[str, tuple[str, int]] = {}
        self.proc = subprocess.Popen(
            cmd,
            cwd=REPO,
            stderr=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        if not self._ready.wait(timeout_s):
            self.kill()
            raise RuntimeError(
                "emulator did not become ready:\n" + "\n".join(self.lines[-30:])
            )

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line.rstrip("\n"))
            m = _READY.search(line)
            if m:
                for a in _ADDRESS.finditer(m.group("list")):
                    self.addresses[a.group("name")] = (
                        a.group("host"),
                        int(a.group("port")),
                    )
                self._ready.set()

    def port(self, name: str = "rtde") -> int:
        """The bound port called ``name``: rtde, dashboard, script or udp."""
        return self.addresses[name][1]

    def log_text(self) -> str:
        """Everything the process logged so far."""
        return "\n".join(self.lines)

    def wait_for_log(self, pattern: str, timeout_s: float = 5.0) -> str:
        """Wait until a log line matches ``pattern``; returns that line."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in list(self.lines):
                if regex.search(line):
                    return line
            time.sleep(0.01)
        raise AssertionError(f"no log line matching {pattern!r}:\n{self.log_text()}")

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM, wait, and return the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            code = self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise
        self._reader.join(2.0)
        return code

    def summary(self) -> dict[str, Any]:
        """The exit summary (after :meth:`stop`)."""
        with open(self.summary_path, encoding="utf-8") as fh:
            result: dict[str, Any] = json.load(fh)
        return result

    def kill(self) -> None:
        """SIGKILL (cleanup)."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5.0)

    def __enter__(self) -> EmulatorProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.kill()
        self._tmp.cleanup()
