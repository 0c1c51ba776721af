"""The script port (30003): URScript programs in, the emulated ones started.

A real controller compiles and runs whatever arrives; the emulator recognises
the two programs it emulates by name (:mod:`robot_emulator.programs`) and
starts its Python stand-in of each.
"""

from __future__ import annotations

import logging
import selectors
import socket
from typing import Final

from protocol.rtde.robot_status import RobotMode, SafetyMode
from robot_emulator.config import EmulatorConfig
from robot_emulator.ports.base import RECV_SIZE, Ready, ServerStats, close_socket
from robot_emulator.programs import (
    is_complete_program,
    parse_program_name,
    parse_register_offset,
)
from robot_emulator.programs.swerve import SwerveProgram
from robot_emulator.programs.ur_rtde import URRtdeProgram
from robot_emulator.robot import Robot

__all__ = ["MAX_SCRIPT_BYTES", "ScriptPort"]

_RUNNABLE: Final = frozenset({SafetyMode.NORMAL, SafetyMode.REDUCED})
"""Safety modes in which a program sent to the script port may start."""

log = logging.getLogger(__name__)

MAX_SCRIPT_BYTES: Final = 1 << 20
"""Longest program a client may send [bytes]."""


class _ScriptConn:
    def __init__(self, sock: socket.socket, peer: str) -> None:
        self.sock = sock
        self.peer = peer
        self.buf = bytearray()


class ScriptPort:
    """Takes programs on the server's selector and starts the emulated ones.

    Args:
        selector: The server's selector.
        config: The watchdog and stop settings of the swerve program.
        robot: The robot that runs the programs.
        stats: The server's counters.
    """

    def __init__(
        self,
        selector: selectors.BaseSelector,
        config: EmulatorConfig,
        robot: Robot,
        stats: ServerStats,
    ) -> None:
        self._sel = selector
        self._config = config
        self._robot = robot
        self._stats = stats

    def accept(self, sock: socket.socket, peer: str) -> None:
        """Register a new connection."""
        script = _ScriptConn(sock, peer)
        ready = Ready(
            "script",
            lambda _mask: self._on_ready(script),
            lambda: close_socket(self._sel, script.sock),
        )
        self._sel.register(sock, selectors.EVENT_READ, ready)
        log.info("script client connected from %s", peer)

    def _on_ready(self, script: _ScriptConn) -> None:
        try:
            data = script.sock.recv(RECV_SIZE)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            close_socket(self._sel, script.sock)
            return
        script.buf += data
        if len(script.buf) > MAX_SCRIPT_BYTES:
            log.warning(
                "script from %s over %d bytes; closing", script.peer, MAX_SCRIPT_BYTES
            )
            close_socket(self._sel, script.sock)
            return
        text = script.buf.decode("utf-8", errors="replace")
        if is_complete_program(text):
            script.buf.clear()
            self._stats.scripts_received += 1
            self._run_program(text, script.peer)

    def _run_program(self, text: str, peer: str) -> None:
        robot = self._robot
        name = parse_program_name(text)
        if not robot.remote_control:
            log.warning(
                "program %s from %s refused: the robot is in Local control "
                "(switch the pendant to Remote control)",
                name,
                peer,
            )
            return
        if robot.arm.protective_stop or robot.safety_mode not in _RUNNABLE:
            log.warning(
                "program %s from %s refused: safety mode %s",
                name,
                peer,
                robot.safety_mode.name,
            )
            return
        if robot.robot_mode is not RobotMode.RUNNING:
            log.warning(
                "program %s from %s refused: robot mode %s (power on and release "
                "the brakes on the dashboard first)",
                name,
                peer,
                robot.robot_mode.name,
            )
            return
        if name == URRtdeProgram.name:
            offset = parse_register_offset(text) or 0
            robot.start_program(URRtdeProgram(offset))
        elif name == SwerveProgram.name:
            robot.start_program(
                SwerveProgram(
                    self._config.watchdog_cycles, self._config.stop_deceleration
                )
            )
        else:
            log.warning(
                "program %r from %s is not emulated (only rtde_control and "
                "swerve_control are); ignored",
                name,
                peer,
            )
