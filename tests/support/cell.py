"""Emulator, feed and controller as three processes on loopback, for tests.

:class:`Cell` starts the emulator's companions around a running
:class:`tests.support.processes.EmulatorProcess`: a feed that never ends and a
controller driving case 2, and talks to the emulator's dashboard and RTDE.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from protocol.rtde import command_channel as cc
from tests.support.processes import REPO, EmulatorProcess, free_port
from tests.support.rtde_client import RtdeTestClient

__all__ = ["CASE2", "Cell", "Process"]

CASE2 = ("--scenario", "case2", "--set", "q0=0,-1.9,1.9,-1.57,-1.57,0")
"""The emulator at case 2's start pose, with its ground truth (a static sphere)."""


class Process:
    """``python ARGS`` with its stderr collected line by line (and into ``log``).

    Args:
        args: The interpreter's arguments (``-m module ...``).
        log: Where the stderr is written as well.
        prefix: A command to run the interpreter under, e.g. ``ip netns exec
            NS`` (a network namespace).
    """

    def __init__(
        self, args: Sequence[str], log: Path, *, prefix: Sequence[str] = ()
    ) -> None:
        self.lines: list[str] = []
        self._log = log
        self.proc = subprocess.Popen(
            [*prefix, sys.executable, *args],
            cwd=REPO,
            stderr=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        with open(self._log, "w", encoding="utf-8") as out:
            for line in self.proc.stderr:
                self.lines.append(line.rstrip("\n"))
                out.write(line)

    def wait_for(self, pattern: str, timeout_s: float = 20.0) -> str:
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in list(self.lines):
                if regex.search(line):
                    return line
            if self.proc.poll() is not None and not self._reader.is_alive():
                break
            time.sleep(0.02)
        raise AssertionError(f"no line matching {pattern!r}:\n{self.text()}")

    def text(self) -> str:
        return "\n".join(self.lines)

    def wait(self, timeout_s: float) -> int:
        code = self.proc.wait(timeout_s)
        self._reader.join(2.0)
        return code

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)


class Cell:
    """An emulator, a feed that never ends, and a controller driving case 2."""

    def __init__(self, tmp: Path, emulator: EmulatorProcess) -> None:
        self.tmp = tmp
        self.emu = emulator
        self.feed_port = free_port()
        self.feed = Process(
            [
                *("-m", "obstacle_feed", "--scenario", "case2", "--duration", "0"),
                *("--listen", f"tcp/127.0.0.1:{self.feed_port}"),
            ],
            tmp / "feed.log",
        )
        self.feed.wait_for("ready: publishing")
        self.controller: Process | None = None

    def start_controller(self, *extra: str) -> Process:
        emu = self.emu
        self.controller = Process(
            [
                *("-m", "controller", "--scenario", "case2", "--out", str(self.tmp)),
                *("--robot-host", emu.host, "--rtde-port", str(emu.port())),
                *("--script-port", str(emu.port("script"))),
                *("--dashboard-port", str(emu.port("dashboard"))),
                *("--feed-connect", f"tcp/127.0.0.1:{self.feed_port}"),
                *extra,
            ],
            self.tmp / "controller.log",
        )
        return self.controller

    def dashboard(self, *commands: str) -> list[str]:
        emu = self.emu
        with socket.create_connection((emu.host, emu.port("dashboard")), 5) as s:
            f = s.makefile("rw", newline="\n")
            f.readline()
            replies = []
            for command in commands:
                f.write(command + "\n")
                f.flush()
                replies.append(f.readline().rstrip("\n"))
            return replies

    def summary(self) -> dict[str, Any]:
        result: dict[str, Any] = json.loads(
            (self.tmp / "controller_summary.json").read_text()
        )
        return result

    def command_registers(self) -> tuple[int, list[float]]:
        """The command registers as the robot holds them: mode and velocities."""
        names = [cc.CMD_MODE_REGISTER, *cc.QD_REGISTERS]
        with RtdeTestClient(self.emu.host, self.emu.port()) as client:
            client.handshake()
            assert client.setup_outputs(names, 10.0).accepted
            assert client.start()
            values = client.receive()
        return int(values[names[0]]), [float(values[n]) for n in names[1:]]

    def close(self) -> None:
        if self.controller is not None:
            self.controller.stop()
        self.feed.stop()
