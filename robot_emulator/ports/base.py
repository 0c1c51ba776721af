"""What the port handlers share: the selector entry, the TCP port interface, counters.

The server (:mod:`robot_emulator.server`) owns one ``selectors`` selector and
one thread. Every socket registered in it carries a :class:`Ready` as its
data: who serves the socket when it is ready, and how to drop it if serving
raised, so the server dispatches without knowing what a socket is for. A TCP
port's handler implements :class:`TcpPort`: the server binds and accepts, the
handler registers and serves the connection.
"""

from __future__ import annotations

import contextlib
import selectors
import socket
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Final, Protocol

__all__ = ["RECV_SIZE", "Ready", "ServerStats", "TcpPort", "close_socket", "ignore"]

RECV_SIZE: Final = 65536
"""Bytes asked of one ``recv`` [bytes]."""


@dataclass(slots=True)
class ServerStats:
    """Counters the server and its ports keep for the summary."""

    ticks: int = 0
    overruns: int = 0
    missed_ticks: int = 0
    """Deadlines skipped by overruns."""
    tick_periods_ns: array[int] = field(default_factory=lambda: array("q"))
    tick_lateness_max_ns: int = 0
    rtde_connections: int = 0
    udp_sessions: int = 0
    dashboard_connections: int = 0
    scripts_received: int = 0
    packages_sent: int = 0
    bad_packages: int = 0
    closed_for_errors: int = 0
    closed_for_backlog: int = 0
    closed_for_stall: int = 0
    udp_send_drops: int = 0


def ignore() -> None:
    """A :attr:`Ready.drop` for sockets that outlive a failed event (listeners)."""


@dataclass(frozen=True, slots=True)
class Ready:
    """The selector's data for one socket: who serves it.

    Attributes:
        kind: What the socket is, for the log (``listen``, ``rtde``, ``udp``,
            ``dashboard``, ``script``).
        on_ready: Serves the socket; takes the selector's event mask.
        drop: Closes what ``on_ready`` served after it raised (a bug in one
            connection's handling must not stop the robot).
    """

    kind: str
    on_ready: Callable[[int], None]
    drop: Callable[[], None] = ignore


class TcpPort(Protocol):
    """A TCP port's handler: takes each connection the server accepts."""

    def accept(self, sock: socket.socket, peer: str) -> None:
        """Register and serve a new, non-blocking connection.

        Args:
            sock: The accepted socket, non-blocking.
            peer: ``host:port`` of the client, for the log.
        """


def close_socket(selector: selectors.BaseSelector, sock: socket.socket) -> None:
    """Unregister ``sock`` (if it is) and close it."""
    with contextlib.suppress(KeyError, ValueError):
        selector.unregister(sock)
    sock.close()
