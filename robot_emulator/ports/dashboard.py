"""The Dashboard Server port (29999): text lines in, replies out.

The dialogue itself is :class:`robot_emulator.dashboard.DashboardSession`;
this handler reads lines, queues replies and flushes them without blocking.
"""

from __future__ import annotations

import logging
import selectors
import socket
from typing import Final

from robot_emulator.dashboard import DashboardSession
from robot_emulator.dashboard_backend import RobotDashboardBackend
from robot_emulator.ports.base import RECV_SIZE, Ready, ServerStats, close_socket
from robot_emulator.robot import Robot

__all__ = ["MAX_DASHBOARD_LINE", "DashboardPort"]

log = logging.getLogger(__name__)

MAX_DASHBOARD_LINE: Final = 4096
"""Longest line a client may leave unfinished before it is closed [bytes]."""


class _DashboardConn:
    """One dashboard connection: lines in, replies out, never blocking."""

    def __init__(
        self,
        sock: socket.socket,
        session: DashboardSession,
        selector: selectors.BaseSelector,
    ) -> None:
        self.sock = sock
        self.session = session
        self.inbuf = bytearray()
        self.outbuf = bytearray()
        self._sel = selector
        self.ready = Ready("dashboard", self.on_ready, self.close)

    def close(self) -> None:
        close_socket(self._sel, self.sock)

    def on_ready(self, mask: int) -> None:
        if mask & selectors.EVENT_WRITE:
            self.flush()
        if not mask & selectors.EVENT_READ:
            return
        try:
            data = self.sock.recv(RECV_SIZE)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self.close()
            return
        self.inbuf += data
        while b"\n" in self.inbuf:
            line, _, rest = bytes(self.inbuf).partition(b"\n")
            self.inbuf = bytearray(rest)
            reply = self.session.handle_line(line.decode("utf-8", errors="replace"))
            self.queue(reply.encode())
            if self.session.closed:
                self.close()
                return
        if len(self.inbuf) > MAX_DASHBOARD_LINE:
            log.warning("dashboard line over %d bytes; closing", MAX_DASHBOARD_LINE)
            self.close()

    def queue(self, data: bytes) -> None:
        self.outbuf += data
        self.flush()

    def flush(self) -> None:
        try:
            sent = self.sock.send(self.outbuf)
        except BlockingIOError:
            sent = 0
        except OSError:
            self.close()
            return
        del self.outbuf[:sent]
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if self.outbuf else 0)
        self._sel.modify(self.sock, events, self.ready)


class DashboardPort:
    """Serves dashboard connections on the server's selector.

    Args:
        selector: The server's selector.
        robot: The robot the dashboard commands.
        stats: The server's counters.
    """

    def __init__(
        self, selector: selectors.BaseSelector, robot: Robot, stats: ServerStats
    ) -> None:
        self._sel = selector
        self._backend = RobotDashboardBackend(robot)
        self._stats = stats

    def accept(self, sock: socket.socket, peer: str) -> None:
        """Register a new connection and send the welcome line."""
        dash = _DashboardConn(sock, DashboardSession(self._backend), self._sel)
        self._stats.dashboard_connections += 1
        self._sel.register(sock, selectors.EVENT_READ, dash.ready)
        dash.queue(dash.session.welcome().encode())
        log.info("dashboard client connected from %s", peer)
