"""The RTDE port (30004), on TCP and on UDP: sessions, recipes, streaming.

Each client is a session around its own sans-I/O
:class:`protocol.rtde.RTDEConnection` (server role): bytes in, events out.
Setup requests are answered at once; input data packages are applied to the
robot as they arrive; :meth:`RtdePort.stream`, called by the server once per
tick, sends each streaming session its output package when the tick falls on
its decimation, and closes sessions that stalled or went idle.

Every session is isolated: a malformed package gets an RTDE text message (or
closes that session when the stream itself is broken), a client that stops
reading is closed when its backlog passes ``max_backlog_bytes``, and a client
that stalls in mid-package is closed after ``stall_timeout_s``.
"""

from __future__ import annotations

import contextlib
import logging
import selectors
import socket
from collections.abc import Callable
from typing import Final

from protocol.rtde import (
    MAX_VARIABLE_LIST_BYTES,
    NOT_FOUND,
    ConnectionClosed,
    ConnectionState,
    ControlPackagePause,
    ControlPackagePauseReply,
    ControlPackageSetupInputs,
    ControlPackageSetupInputsReply,
    ControlPackageSetupOutputs,
    ControlPackageSetupOutputsReply,
    ControlPackageStart,
    ControlPackageStartReply,
    DataPackage,
    GetURControlVersion,
    GetURControlVersionReply,
    LocalProtocolError,
    Message,
    MessageLevel,
    NeedData,
    RemoteProtocolError,
    RequestProtocolVersion,
    RequestProtocolVersionReply,
    Role,
    RTDEConnection,
    TextMessage,
)
from robot_emulator.config import EmulatorConfig
from robot_emulator.ports.base import RECV_SIZE, Ready, ServerStats, close_socket
from robot_emulator.robot import Robot

__all__ = ["MAX_RTDE_PACKAGE", "RtdePort"]

log = logging.getLogger(__name__)

TEXT_SOURCE: Final = "swerve emulator"
MAX_RTDE_PACKAGE: Final = 8192
"""Largest package a client may send [bytes]: a 2048-byte name list plus header
and frequency, or the largest input data package such a list can describe."""
SEND_BUFFER_BYTES: Final = 128 * 1024
MAX_RECOVERABLE_ERRORS: Final = 100
"""Malformed packages tolerated on one connection before it is closed."""
MAX_DECIMATION: Final = 1 << 31
"""Largest output decimation [cycles] (about 50 days at 500 Hz)."""
_UDP_DATAGRAMS_PER_EVENT: Final = 64
"""Datagrams read per readiness event: bounded, so the tick is not starved."""


class _RtdeSession:
    """One RTDE peer, over a TCP connection or a UDP address."""

    ready: Ready
    """The selector's entry of a TCP session (set by :meth:`RtdePort.accept`)."""

    def __init__(
        self,
        sid: int,
        peer: str,
        sock: socket.socket | None,
        addr: tuple[str, int] | None = None,
    ) -> None:
        self.sid = sid
        self.peer = peer
        self.sock = sock
        self.addr = addr
        self.conn = RTDEConnection(Role.SERVER, max_package_size=MAX_RTDE_PACKAGE)
        self.outbuf = bytearray()
        self.next_input_recipe = 1
        self.decimation = 1
        self.phase = 0
        self.partial_since_ns: int | None = None
        self.last_rx_ns = 0
        self.errors = 0
        self.closed = False

    @property
    def streaming(self) -> bool:
        return (
            self.conn.state is ConnectionState.STREAMING
            and self.conn.output_recipe is not None
        )


class RtdePort:
    """RTDE sessions over TCP connections and UDP peers, on the server's selector.

    Args:
        selector: The server's selector.
        config: Timeouts and limits.
        robot: The robot the sessions read and command.
        stats: The server's counters.
        clock: Monotonic clock [ns].
    """

    def __init__(
        self,
        selector: selectors.BaseSelector,
        config: EmulatorConfig,
        robot: Robot,
        stats: ServerStats,
        clock: Callable[[], int],
    ) -> None:
        self._sel = selector
        self._config = config
        self._robot = robot
        self._stats = stats
        self._clock = clock
        self._udp: socket.socket | None = None
        self._sessions: dict[int, _RtdeSession] = {}
        self._udp_sessions: dict[tuple[str, int], _RtdeSession] = {}
        self._next_sid = 1
        self._pack_cache: dict[tuple[str, ...], bytes] = {}

    # ------------------------------------------------------------ sockets
    def accept(self, sock: socket.socket, peer: str) -> None:
        """Register a new TCP connection as a session."""
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        # Bound what the kernel queues for a slow reader, so the backlog
        # check below notices it within about a second of stream.
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
        session = _RtdeSession(self._next_sid, peer, sock)
        session.ready = Ready(
            "rtde",
            lambda mask: self._on_rtde(session, mask),
            lambda: self._close_session(session, "internal error"),
        )
        self._next_sid += 1
        self._sessions[session.sid] = session
        self._stats.rtde_connections += 1
        self._sel.register(sock, selectors.EVENT_READ, session.ready)
        log.info("rtde client %d connected from %s", session.sid, peer)

    def attach_udp(self, sock: socket.socket) -> None:
        """Serve RTDE datagrams on the bound, non-blocking UDP socket ``sock``."""
        self._udp = sock
        self._sel.register(sock, selectors.EVENT_READ, Ready("udp", self._on_udp))

    def close(self) -> None:
        """Close every TCP session: the server is shutting down.

        The server closes the sockets, the UDP one included.
        """
        for session in list(self._sessions.values()):
            self._close_session(session, "server shutting down")

    # ------------------------------------------------------------ per tick
    def stream(self, now: int) -> bool:
        """Send this tick's output packages; close stalled and idle sessions.

        Args:
            now: The tick's time on the server's clock [ns].

        Returns:
            Whether any package was sent.
        """
        self._pack_cache.clear()
        tick = self._robot.tick_count
        sent_any = False
        for session in list(self._sessions.values()) + list(
            self._udp_sessions.values()
        ):
            if session.streaming and (tick - session.phase) % session.decimation == 0:
                self._send_output(session)
                sent_any = True
            if (
                session.partial_since_ns is not None
                and now - session.partial_since_ns > self._config.stall_timeout_s * 1e9
            ):
                self._stats.closed_for_stall += 1
                self._close_session(
                    session,
                    f"stalled in mid-package for {self._config.stall_timeout_s} s",
                    notify=True,
                )
            if (
                session.addr is not None
                and now - session.last_rx_ns > self._config.udp_idle_timeout_s * 1e9
            ):
                self._close_session(session, "UDP peer idle")
        return sent_any

    def _send_output(self, session: _RtdeSession) -> None:
        recipe = session.conn.output_recipe
        assert recipe is not None
        payload = self._pack_cache.get(recipe.names)
        if payload is None:
            values = self._robot.values
            payload = recipe.pack([values[n] for n in recipe.names])
            self._pack_cache[recipe.names] = payload
        self._write(session, session.conn.encode_output(recipe, payload))
        self._stats.packages_sent += 1

    def _on_rtde(self, session: _RtdeSession, mask: int) -> None:
        assert session.sock is not None
        if mask & selectors.EVENT_WRITE:
            self._flush(session)
        if not mask & selectors.EVENT_READ or session.closed:
            return
        try:
            data = session.sock.recv(RECV_SIZE)
        except BlockingIOError:
            return
        except OSError as exc:
            self._close_session(session, f"receive failed: {exc}")
            return
        self._feed(session, data)

    def _on_udp(self, _mask: int) -> None:
        assert self._udp is not None
        for _ in range(_UDP_DATAGRAMS_PER_EVENT):
            try:
                data, addr = self._udp.recvfrom(RECV_SIZE)
            except BlockingIOError:
                return
            except OSError as exc:
                log.warning("UDP receive failed: %s", exc)
                return
            session = self._udp_sessions.get(addr)
            if session is None:
                session = _RtdeSession(
                    self._next_sid, f"udp:{addr[0]}:{addr[1]}", None, addr
                )
                self._next_sid += 1
                self._udp_sessions[addr] = session
                self._stats.udp_sessions += 1
                log.info("rtde UDP peer %d at %s", session.sid, session.peer)
            if data:
                self._feed(session, data)
                # One or more whole packages per datagram: a leftover is junk.
                if not session.closed and session.conn.buffered_bytes:
                    self._reject(session, "datagram ends inside a package", fatal=True)

    def _feed(self, session: _RtdeSession, data: bytes) -> None:
        now = self._clock()
        session.last_rx_ns = now
        conn = session.conn
        try:
            conn.receive_data(data)
        except LocalProtocolError as exc:  # buffer full: the client floods us
            self._reject(session, exc.reason, fatal=True)
            return
        while not session.closed:
            try:
                event = conn.next_event()
            except RemoteProtocolError as exc:
                self._reject(session, exc.reason, fatal=not exc.recoverable)
                continue
            if isinstance(event, NeedData):
                break
            if isinstance(event, ConnectionClosed):
                self._close_session(session, "client closed the connection")
                return
            self._handle(session, event, now)
        if not session.closed:
            session.partial_since_ns = (
                (session.partial_since_ns or now) if conn.buffered_bytes else None
            )

    def _reject(self, session: _RtdeSession, reason: str, *, fatal: bool) -> None:
        self._stats.bad_packages += 1
        session.errors += 1
        if session.errors > MAX_RECOVERABLE_ERRORS:
            fatal = True
            reason += f" (more than {MAX_RECOVERABLE_ERRORS} errors)"
        log.warning(
            "rtde client %d (%s): %s", session.sid, session.peer, _printable(reason)
        )
        if fatal:
            self._stats.closed_for_errors += 1
            self._close_session(session, reason, notify=True)
        else:
            self._text(session, reason, MessageLevel.ERROR)

    def _text(self, session: _RtdeSession, text: str, level: MessageLevel) -> None:
        try:
            data = session.conn.send(TextMessage(text[:255], TEXT_SOURCE, level))
        except LocalProtocolError:
            return
        self._write(session, data)

    def _reply(self, session: _RtdeSession, message: Message) -> None:
        self._write(session, session.conn.send(message))

    def _handle(self, session: _RtdeSession, event: object, now: int) -> None:
        robot = self._robot
        match event:
            case DataPackage(_, values, names):
                robot.apply_inputs(names, values, now)
            case RequestProtocolVersion(version):
                self._reply(session, RequestProtocolVersionReply(version in (1, 2)))
            case GetURControlVersion():
                self._reply(session, GetURControlVersionReply(*robot.identity.version))
            case ControlPackageSetupOutputs(names, frequency):
                self._setup_outputs(session, names, frequency)
            case ControlPackageSetupInputs(names):
                rid = session.next_input_recipe
                # A refused recipe still uses up its id, so that clients which
                # hard-code ids (ur_rtde numbers 1..23) stay in step.
                session.next_input_recipe += 1
                if _names_too_long(names):
                    types = (NOT_FOUND,) * len(names)
                else:
                    types = robot.claim_inputs(session.sid, names)
                reply = ControlPackageSetupInputsReply(rid, types)
                if not reply.accepted:
                    log.warning(
                        "rtde client %d: input recipe refused: %s",
                        session.sid,
                        _printable(
                            ", ".join(
                                f"{n}={t}"
                                for n, t in zip(names, types, strict=True)
                                if t in ("NOT_FOUND", "IN_USE")
                            )
                        ),
                    )
                    reply = ControlPackageSetupInputsReply(0, types)
                self._reply(session, reply)
            case ControlPackageStart():
                recipe = session.conn.output_recipe
                self._reply(session, ControlPackageStartReply(recipe is not None))
                if recipe is not None:
                    session.phase = robot.tick_count + 1
                    log.info(
                        "rtde client %d streaming %d outputs every %d cycle(s)",
                        session.sid,
                        len(recipe.names),
                        session.decimation,
                    )
            case ControlPackagePause():
                self._reply(session, ControlPackagePauseReply(True))
            case TextMessage(text, source, level):
                log.info(
                    "rtde client %d says (%s, %s): %s",
                    session.sid,
                    _printable(source),
                    level.name,
                    _printable(text),
                )

    def _setup_outputs(
        self, session: _RtdeSession, names: tuple[str, ...], frequency: float | None
    ) -> None:
        robot = self._robot
        v1 = session.conn.protocol_version == 1
        types = (
            (NOT_FOUND,) * len(names)
            if _names_too_long(names)
            else robot.output_types(names)
        )
        problem = None
        if NOT_FOUND in types:
            problem = "unknown outputs: " + ", ".join(
                n for n, t in zip(names, types, strict=True) if t == NOT_FOUND
            )
        elif not names:
            problem = "empty output recipe"
        elif frequency is not None and not 0.0 < frequency <= robot.base_frequency:
            problem = (
                f"output frequency {frequency:g} Hz outside (0, "
                f"{robot.base_frequency:g}] Hz"
            )
        if problem is not None:
            log.warning(
                "rtde client %d: output recipe refused: %s",
                session.sid,
                _printable(problem),
            )
            self._reply(
                session, ControlPackageSetupOutputsReply(None if v1 else 0, types)
            )
            return
        self._reply(session, ControlPackageSetupOutputsReply(None if v1 else 1, types))
        hz = robot.base_frequency if frequency is None else frequency
        # Real controllers decimate their cycle by whole numbers (RTDE guide:
        # "the output rate will be according to floor(125 / frequency)"). A
        # tiny frequency (5e-324 Hz) makes the ratio inf, which int() refuses:
        # cap it, since such a client gets (next to) no package either way.
        ratio = min(robot.base_frequency / hz, MAX_DECIMATION)
        session.decimation = max(1, int(ratio + 1e-9))
        session.phase = robot.tick_count + 1

    def _write(self, session: _RtdeSession, data: bytes) -> None:
        if session.closed:
            return
        if session.addr is not None:
            assert self._udp is not None
            try:
                self._udp.sendto(data, session.addr)
            except (BlockingIOError, OSError):
                self._stats.udp_send_drops += 1
            return
        if session.outbuf:
            session.outbuf += data
            if len(session.outbuf) > self._config.max_backlog_bytes:
                self._stats.closed_for_backlog += 1
                self._close_session(
                    session,
                    f"not reading: {len(session.outbuf)} bytes backlog",
                )
            return
        assert session.sock is not None
        try:
            sent = session.sock.send(data)
        except BlockingIOError:
            sent = 0
        except OSError as exc:
            self._close_session(session, f"send failed: {exc}")
            return
        if sent < len(data):
            session.outbuf += data[sent:]
            self._sel.modify(
                session.sock,
                selectors.EVENT_READ | selectors.EVENT_WRITE,
                session.ready,
            )

    def _flush(self, session: _RtdeSession) -> None:
        assert session.sock is not None
        try:
            sent = session.sock.send(session.outbuf)
        except BlockingIOError:
            return
        except OSError as exc:
            self._close_session(session, f"send failed: {exc}")
            return
        del session.outbuf[:sent]
        if not session.outbuf:
            self._sel.modify(session.sock, selectors.EVENT_READ, session.ready)

    # ------------------------------------------------------------ closing
    def _close_session(
        self, session: _RtdeSession, reason: str, *, notify: bool = False
    ) -> None:
        if session.closed:
            return
        if notify:
            # Best effort: tell the client why, without blocking.
            self._text(session, reason, MessageLevel.EXCEPTION)
            if session.sock is not None and session.outbuf:
                with contextlib.suppress(OSError):
                    session.sock.send(session.outbuf)
        session.closed = True
        freed = self._robot.release_inputs(session.sid)
        log.info(
            "rtde client %d (%s) closed: %s%s",
            session.sid,
            session.peer,
            reason,
            f"; released {len(freed)} inputs" if freed else "",
        )
        if session.sock is not None:
            self._sessions.pop(session.sid, None)
            close_socket(self._sel, session.sock)
        elif session.addr is not None:
            self._udp_sessions.pop(session.addr, None)


def _printable(text: str, limit: int = 300) -> str:
    """Client-controlled text made safe for one log line.

    Control characters are escaped (a newline in a name or text message
    would forge a log line, e.g. a fake ``ready:``) and the length is capped.
    """
    clean = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text[:limit])
    return clean + ("..." if len(text) > limit else "")


def _names_too_long(names: tuple[str, ...]) -> bool:
    return len(",".join(names)) > MAX_VARIABLE_LIST_BYTES
