"""Ports a launcher hands to the processes it starts (loopback).

A launcher that needs to tell a process where to listen (a zenoh endpoint,
whose session cannot report the port it got for ``:0``) has to pick the port
itself. Binding port 0, reading the port and closing the socket is the usual
trick, but the port it returns comes from the kernel's *ephemeral* range, the
same range every other ``bind(0)`` and every outgoing connection draws from:
a process started a moment later (the emulator binds its RTDE, dashboard and
script ports to 0) may be given the very same port first, and the process the
launcher meant it for fails with "Address already in use".

:func:`spare_port` picks below the ephemeral range instead, so the kernel
never hands the port to anyone else, and never returns a port twice in one
process (two runs of one comparison, started side by side, cannot collide).
Launchers in *different* processes draw at random from some twelve thousand
ports and check that the port is free, which makes a collision between two of
them unlikely (not impossible; the process then fails with a clear error).
"""

from __future__ import annotations

import random
import socket
import threading
from pathlib import Path
from typing import Final

__all__ = ["LOWEST_PORT", "ephemeral_low", "spare_port"]

LOWEST_PORT: Final = 20000
"""The lowest port :func:`spare_port` hands out (above the registered services
most machines run)."""
_RANGE_FILE: Final = Path("/proc/sys/net/ipv4/ip_local_port_range")
_LINUX_DEFAULT_EPHEMERAL_LOW: Final = 32768
_TRIES: Final = 200

_handed_out: set[int] = set()
_lock = threading.Lock()
_random = random.SystemRandom()


def ephemeral_low() -> int:
    """The first port of the kernel's ephemeral range (Linux's, or its default)."""
    try:
        low = int(_RANGE_FILE.read_text(encoding="ascii").split()[0])
    except (OSError, ValueError, IndexError):
        return _LINUX_DEFAULT_EPHEMERAL_LOW
    return low


def _is_free(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def spare_port(host: str = "127.0.0.1") -> int:
    """A free TCP port on ``host``, outside the ephemeral range, new to this process.

    Raises:
        RuntimeError: No free port below the ephemeral range after many tries
            (a machine whose ephemeral range starts at or below
            :data:`LOWEST_PORT`, or one that has used nearly all of them).
    """
    high = ephemeral_low()
    if high <= LOWEST_PORT:
        raise RuntimeError(
            f"the ephemeral port range starts at {high}, at or below {LOWEST_PORT}: "
            "no port is safe from the kernel's own choice"
        )
    with _lock:
        for _ in range(_TRIES):
            port = _random.randrange(LOWEST_PORT, high)
            if port not in _handed_out and _is_free(host, port):
                _handed_out.add(port)
                return port
    raise RuntimeError(f"no free port on {host} in [{LOWEST_PORT}, {high})")
