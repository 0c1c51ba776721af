"""Loopback helpers for fault-proxy tests and benchmarks: an echo server, a proxy.

:func:`start_proxy` runs ``python -m deploy.faultproxy`` in front of a target
(usually an :class:`EchoServer`) and yields its address once it is ready.
"""

from __future__ import annotations

import contextlib
import os
import re
import select
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Final

__all__ = ["EchoServer", "ping", "start_proxy"]

_READY: Final = re.compile(r"listening on (?P<host>[\d.]+):(?P<port>\d+)")


@contextlib.contextmanager
def start_proxy(
    target: tuple[str, int],
    transport: str,
    args: Sequence[str] = (),
    *,
    log_path: Path | None = None,
) -> Iterator[tuple[subprocess.Popen[str], tuple[str, int]]]:
    """Run ``python -m deploy.faultproxy`` on a free port; yields (process, address).

    Its stderr goes to ``log_path`` (default: a temporary file, removed after).
    Stops it with SIGTERM on exit and waits for it.

    Raises:
        RuntimeError: it exited or did not log ``ready:`` within 15 s.
    """
    temporary = log_path is None
    if log_path is None:
        fd, name = tempfile.mkstemp(prefix="faultproxy-", suffix=".log")
        os.close(fd)
        log_path = Path(name)
    with open(log_path, "w") as stderr:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "deploy.faultproxy",
                "--listen",
                "127.0.0.1:0",
                "--target",
                f"{target[0]}:{target[1]}",
                "--transport",
                transport,
                *args,
            ],
            stdout=subprocess.DEVNULL,
            stderr=stderr,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    try:
        yield proc, _wait_ready(proc, log_path)
    finally:
        if proc.poll() is None:
            proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        if temporary:
            log_path.unlink(missing_ok=True)


def _wait_ready(proc: subprocess.Popen[str], log_path: Path) -> tuple[str, int]:
    deadline = time.monotonic() + 15.0
    text = ""
    while time.monotonic() < deadline:
        text = log_path.read_text()
        for line in text.splitlines():
            if "ready:" in line and (m := _READY.search(line)):
                return m.group("host"), int(m.group("port"))
        if proc.poll() is not None:
            break
        time.sleep(0.02)
    raise RuntimeError(f"the fault proxy did not start:\n{text[-2000:]}")


class EchoServer:
    """A loopback echo server (TCP or UDP) on a thread, for measurements."""

    def __init__(self, transport: str) -> None:
        kind = socket.SOCK_DGRAM if transport == "udp" else socket.SOCK_STREAM
        self.transport = transport
        self.sock = socket.socket(socket.AF_INET, kind)
        self.sock.bind(("127.0.0.1", 0))
        if kind == socket.SOCK_STREAM:
            self.sock.listen(4)
        self.address: tuple[str, int] = self.sock.getsockname()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        conns: list[socket.socket] = []
        listener = self.sock
        while not self.stop.is_set():
            ready, _, _ = select.select([listener, *conns], [], [], 0.1)
            for s in ready:
                try:
                    if s is listener and self.transport == "tcp":
                        c, _ = listener.accept()
                        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                        conns.append(c)
                    elif s is listener:
                        data, addr = listener.recvfrom(65536)
                        listener.sendto(data, addr)
                    else:
                        data = s.recv(65536)
                        if data:
                            s.sendall(data)
                        else:
                            conns.remove(s)
                            s.close()
                except OSError:
                    if s in conns:
                        conns.remove(s)
                        s.close()
        for c in conns:
            c.close()

    def close(self) -> None:
        """Stop the thread and close the socket."""
        self.stop.set()
        self.thread.join(2.0)
        self.sock.close()


def ping(
    address: tuple[str, int], transport: str, count: int, rate_hz: float
) -> list[float]:
    """Round trips [µs] of ``count`` 100-byte pings at ``rate_hz`` (lost: nan)."""
    kind = socket.SOCK_DGRAM if transport == "udp" else socket.SOCK_STREAM
    rtts: list[float] = []
    with socket.socket(socket.AF_INET, kind) as s:
        s.settimeout(1.0)
        s.connect(address)
        if kind == socket.SOCK_STREAM:
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        period = round(1e9 / rate_hz)
        next_ns = time.monotonic_ns()
        for i in range(count):
            payload = i.to_bytes(4, "big") + bytes(96)
            t0 = time.monotonic_ns()
            s.sendall(payload)
            got = b""
            try:
                while len(got) < len(payload):
                    chunk = s.recv(65536)
                    if not chunk:
                        break
                    got += chunk
                rtts.append((time.monotonic_ns() - t0) / 1e3)
            except TimeoutError:
                rtts.append(float("nan"))
            next_ns += period
            time.sleep(max(0, next_ns - time.monotonic_ns()) / 1e9)
    return rtts
