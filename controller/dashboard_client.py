r"""A blocking client of UR's Dashboard Server (TCP 29999), for the bring-up checks.

One line out, one line back (docs/protocol.md, "Dashboard server"): the server
greets with ``Connected: Universal Robots Dashboard Server`` and answers every
command with one line ending in ``"\n"``. The controller uses it only before
the first motion command (:mod:`controller.bringup`): what the arm is, whether
it is in Remote Control, its robot mode, and, when asked to, ``power on`` and
``brake release``. Nothing here moves the arm.
"""

from __future__ import annotations

import socket
from typing import Final

from controller.errors import ControllerError

__all__ = ["DEFAULT_PORT", "DashboardClient", "DashboardError"]

DEFAULT_PORT: Final = 29999
_WELCOME: Final = "Connected: Universal Robots Dashboard Server"
_MAX_LINE: Final = 4096


class DashboardError(ControllerError):
    """The dashboard cannot be reached, or broke its one-line protocol."""


class DashboardClient:
    """One connection to a Dashboard Server.

    Args:
        host: The robot's address.
        port: The dashboard port (29999 on a real arm).
        timeout_s: Connect and per-reply timeout [s].

    Raises:
        DashboardError: No server there (with what to check), or it did not
            greet as UR's does.
    """

    def __init__(self, host: str, port: int = DEFAULT_PORT, timeout_s: float = 3.0):
        self.host = host
        self.port = port
        try:
            self._sock = socket.create_connection((host, port), timeout=timeout_s)
        except OSError as exc:
            raise DashboardError(
                f"cannot reach the dashboard server at {host}:{port} "
                f"({exc.strerror or exc}): is the robot on and the address right? "
                "(an emulator: its --dashboard-port; the controller's "
                "--dashboard-port)"
            ) from None
        self._file = self._sock.makefile("rw", encoding="utf-8", newline="\n")
        welcome = self._read_line()
        if not welcome.startswith(_WELCOME):
            self.close()
            raise DashboardError(
                f"{host}:{port} is not a UR dashboard server: it said {welcome!r}"
            )

    def _read_line(self) -> str:
        try:
            line = self._file.readline(_MAX_LINE)
        except OSError as exc:
            raise DashboardError(
                f"the dashboard server at {self.host}:{self.port} did not answer: {exc}"
            ) from None
        if not line.endswith("\n"):
            raise DashboardError(
                f"the dashboard server at {self.host}:{self.port} closed the connection"
            )
        return line.rstrip("\r\n")

    def query(self, command: str) -> str:
        """Send one command; its one-line reply, without the line end."""
        try:
            self._file.write(command + "\n")
            self._file.flush()
        except OSError as exc:
            raise DashboardError(
                f"cannot send {command!r} to the dashboard server: {exc}"
            ) from None
        return self._read_line()

    def close(self) -> None:
        """Say ``quit`` (best effort) and close."""
        try:
            self._file.write("quit\n")
            self._file.flush()
        except OSError:
            pass
        self._file.close()
        self._sock.close()

    def __enter__(self) -> DashboardClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
