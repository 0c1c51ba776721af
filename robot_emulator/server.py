"""The emulator's I/O: RTDE (TCP and UDP), dashboard and script ports, one thread.

Theory of operation
-------------------
A real UR controller runs a hard real-time control cycle (2 ms on e-Series) and
serves its network interfaces around it. The emulator does the same in one
thread, so there are no locks and every data package of a tick is packed from
one consistent state:

1. Until ``spin_us`` before the next tick deadline (300 µs under the
   ordinary scheduler, 0 under ``SCHED_FIFO``), block in
   ``selectors.select`` and serve every socket that is ready: accept, read,
   decode, reply to setup requests, apply inputs, flush pending output.
2. Spin on the monotonic clock to the deadline (under the ordinary scheduler
   sleeping alone misses it by far more: docs/performance.md, "Timing a 500 Hz
   loop in Python"), poll the
   sockets once more without blocking so that input that arrived
   during the spin counts for this tick, then run :meth:`Robot.tick` and send
   each streaming client its data package if the tick falls on its decimation.
   Just before the tick, the obstacle source (scenario or feed, if any) is
   polled once without blocking for the obstacles of that tick, so the robot
   measures the ground-truth clearance on the same snapshot as ``actual_q``.
3. Deadlines are absolute (``t0 + k * period``). A tick that starts more than
   one period late is an *overrun*: it is counted, and the schedule is
   re-anchored instead of bursting to catch up, so ``timestamp`` remains the
   controller's cycle clock and clients never see a burst.

Every connection is isolated: a malformed package gets an RTDE text message (or
closes that connection when the stream itself is broken), a client that stops
reading is closed when its backlog passes ``max_backlog_bytes``, and a client
that stalls in mid-package is closed after ``stall_timeout_s``. No error in one
connection stops the loop or delays another client's data.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import selectors
import socket
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Final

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
from robot_emulator.dashboard import DashboardSession
from robot_emulator.dashboard_backend import RobotDashboardBackend
from robot_emulator.errors import EmulatorError
from robot_emulator.programs import (
    is_complete_program,
    parse_program_name,
    parse_register_offset,
)
from robot_emulator.programs.swerve import SwerveProgram
from robot_emulator.programs.ur_rtde import URRtdeProgram
from robot_emulator.robot import Robot, RobotMode

if TYPE_CHECKING:
    from robot_emulator.obstacle_source import ObstacleSource

__all__ = ["EmulatorServer", "ServerStats"]

log = logging.getLogger(__name__)

TEXT_SOURCE: Final = "swerve emulator"
RECV_SIZE: Final = 65536
MAX_RTDE_PACKAGE: Final = 8192
"""Largest package a client may send [bytes]: a 2048-byte name list plus header
and frequency, or the largest input data package such a list can describe."""
SEND_BUFFER_BYTES: Final = 128 * 1024
MAX_DASHBOARD_LINE: Final = 4096
MAX_SCRIPT_BYTES: Final = 1 << 20
OVERRUN_LOG_INTERVAL_NS: Final = 1_000_000_000
MAX_RECOVERABLE_ERRORS: Final = 100
"""Malformed packages tolerated on one connection before it is closed."""
MAX_DECIMATION: Final = 1 << 31
"""Largest output decimation [cycles] (about 50 days at 500 Hz)."""


@dataclass(slots=True)
class ServerStats:
    """Counters the server keeps for its summary."""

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


_MAX_PERIOD_SAMPLES: Final = 2_000_000


# ------------------------------------------------------------------ sessions
class _RtdeSession:
    """One RTDE peer, over a TCP connection or a UDP address."""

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


class _DashboardConn:
    def __init__(self, sock: socket.socket, session: DashboardSession) -> None:
        self.sock = sock
        self.session = session
        self.inbuf = bytearray()
        self.outbuf = bytearray()


class _ScriptConn:
    def __init__(self, sock: socket.socket, peer: str) -> None:
        self.sock = sock
        self.peer = peer
        self.buf = bytearray()


# -------------------------------------------------------------------- server
class EmulatorServer:
    """Serves the emulated robot on its network ports.

    Args:
        config: Addresses, rates and limits.
        robot: The robot state the server exposes and ticks.
        clock: Monotonic clock [ns]; injectable for tests.
        obstacle_source: Where each tick's obstacles come from (the caller
            opens and closes it); None: no obstacles.
    """

    def __init__(
        self,
        config: EmulatorConfig,
        robot: Robot,
        *,
        clock: Callable[[], int] = time.monotonic_ns,
        obstacle_source: ObstacleSource | None = None,
    ) -> None:
        self.config = config
        self.robot = robot
        self.clock = clock
        self.obstacle_source = obstacle_source
        self.stats = ServerStats()
        self.period_ns = round(robot.dt * 1e9)
        self.spin_ns = (config.spin_us or 0) * 1000  # resolved by app.run
        # select(2) takes a µs timeout; epoll and poll round up to whole ms,
        # which overshoots a 2 ms cycle (measured: 1.7 ms asked, 2.1 ms slept).
        self._sel: selectors.BaseSelector = selectors.SelectSelector()
        self._listeners: dict[str, socket.socket] = {}
        self._udp: socket.socket | None = None
        self._sessions: dict[int, _RtdeSession] = {}
        self._udp_sessions: dict[tuple[str, int], _RtdeSession] = {}
        self._next_sid = 1
        self._backend = RobotDashboardBackend(robot)
        self._pack_cache: dict[tuple[str, ...], bytes] = {}
        self._last_overrun_log = 0

    # ------------------------------------------------------------- binding
    def open(self) -> dict[str, tuple[str, int]]:
        """Bind every port; returns the bound address of each by name.

        Raises:
            EmulatorError: a port is taken or the address is not local.
        """
        c = self.config
        ports = {"rtde": c.port, "dashboard": c.dashboard_port, "script": c.script_port}
        try:
            for name, port in ports.items():
                if port is None:
                    continue
                sock = self._bind(socket.SOCK_STREAM, c.host, port, name)
                sock.listen(16)
                self._listeners[name] = sock
                self._sel.register(sock, selectors.EVENT_READ, ("listen", name))
            if c.udp_port is not None:
                self._udp = self._bind(socket.SOCK_DGRAM, c.host, c.udp_port, "udp")
                self._sel.register(self._udp, selectors.EVENT_READ, ("udp", None))
        except BaseException:
            self.close()
            raise
        return self.addresses()

    def addresses(self) -> dict[str, tuple[str, int]]:
        """Bound addresses by name: ``rtde``, ``dashboard``, ``script``, ``udp``."""
        out = {name: s.getsockname()[:2] for name, s in self._listeners.items()}
        if self._udp is not None:
            out["udp"] = self._udp.getsockname()[:2]
        return out

    @staticmethod
    def _bind(kind: int, host: str, port: int, name: str) -> socket.socket:
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        sock = socket.socket(family, kind)
        try:
            if kind == socket.SOCK_STREAM:
                # Restarts must not fail on TIME_WAIT; Linux still refuses a
                # second listener on the same port, so "port taken" is caught.
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((host, port))
        except OSError as exc:
            sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise EmulatorError(
                    f"{name} port {port} on {host} is already in use: another "
                    f"emulator or robot driver is running there (pick another "
                    f"port, or another 127.x.y.z address with --host)"
                ) from None
            raise EmulatorError(f"cannot bind {name} to {host}:{port}: {exc}") from None
        sock.setblocking(False)
        return sock

    def close(self) -> None:
        """Close every socket (idempotent)."""
        for session in list(self._sessions.values()):
            self._close_session(session, "server shutting down")
        for sock in [*self._listeners.values(), self._udp]:
            if sock is not None:
                with contextlib.suppress(KeyError, ValueError):
                    self._sel.unregister(sock)
                sock.close()
        self._listeners.clear()
        self._udp = None
        for key in list(self._sel.get_map().values()):
            key.fileobj.close()  # type: ignore[union-attr]
        self._sel.close()

    # ---------------------------------------------------------------- loop
    def serve(self, should_stop: Callable[[], bool]) -> None:
        """Run the control cycle until ``should_stop()`` is true."""
        period = self.period_ns
        deadline = self.clock() + period
        last_tick = 0
        stats = self.stats
        while not should_stop():
            self._serve_io_until(deadline - self.spin_ns)
            now = self.clock()
            while now < deadline:
                now = self.clock()
            self._poll(0.0)
            now = self.clock()
            lateness = now - deadline
            if lateness > period:
                missed = lateness // period
                stats.overruns += 1
                stats.missed_ticks += missed
                if now - self._last_overrun_log > OVERRUN_LOG_INTERVAL_NS:
                    # At most one line a second: a stalling VM must not flood.
                    self._last_overrun_log = now
                    log.warning(
                        "tick overrun: %.2f ms late, %d deadline(s) skipped "
                        "(%d overruns so far)",
                        lateness / 1e6,
                        missed,
                        stats.overruns,
                    )
                deadline += missed * period
            stats.tick_lateness_max_ns = max(stats.tick_lateness_max_ns, lateness)
            if last_tick and len(stats.tick_periods_ns) < _MAX_PERIOD_SAMPLES:
                stats.tick_periods_ns.append(now - last_tick)
            last_tick = now
            self._tick(now)
            deadline += period

    def _serve_io_until(self, until_ns: int) -> None:
        while True:
            remaining = until_ns - self.clock()
            if remaining <= 0:
                return
            self._poll(remaining / 1e9)

    def _poll(self, timeout: float) -> None:
        for key, mask in self._sel.select(timeout):
            kind, obj = key.data
            try:
                if kind == "listen":
                    self._accept(key.fileobj, obj)  # type: ignore[arg-type]
                elif kind == "rtde":
                    self._on_rtde(obj, mask)
                elif kind == "udp":
                    self._on_udp()
                elif kind == "dashboard":
                    self._on_dashboard(obj, mask)
                elif kind == "script":
                    self._on_script(obj)
            except Exception:
                # A bug in one connection's handling must not stop the robot.
                log.exception("error serving %s connection; closing it", kind)
                self._drop(obj)

    def _drop(self, obj: object) -> None:
        if isinstance(obj, _RtdeSession):
            self._close_session(obj, "internal error")
        elif isinstance(obj, _DashboardConn | _ScriptConn):
            self._close_sock(obj.sock)

    # ---------------------------------------------------------------- tick
    def _tick(self, now: int) -> None:
        robot = self.robot
        self.stats.ticks += 1
        source = self.obstacle_source
        if source is not None:
            tick = robot.tick_count + 1
            robot.set_obstacles(source.poll(tick), source.time_s(tick))
        robot.tick(now)
        self._pack_cache.clear()
        tick = robot.tick_count
        sent_any = False
        for session in list(self._sessions.values()) + list(
            self._udp_sessions.values()
        ):
            if session.streaming and (tick - session.phase) % session.decimation == 0:
                self._send_output(session)
                sent_any = True
            if (
                session.partial_since_ns is not None
                and now - session.partial_since_ns > self.config.stall_timeout_s * 1e9
            ):
                self.stats.closed_for_stall += 1
                self._close_session(
                    session,
                    f"stalled in mid-package for {self.config.stall_timeout_s} s",
                    notify=True,
                )
            if (
                session.addr is not None
                and now - session.last_rx_ns > self.config.udp_idle_timeout_s * 1e9
            ):
                self._close_session(session, "UDP peer idle")
        if sent_any:
            robot.note_sent(self.clock())

    def _send_output(self, session: _RtdeSession) -> None:
        recipe = session.conn.output_recipe
        assert recipe is not None
        payload = self._pack_cache.get(recipe.names)
        if payload is None:
            values = self.robot.values
            payload = recipe.pack([values[n] for n in recipe.names])
            self._pack_cache[recipe.names] = payload
        self._write(session, session.conn.encode_output(recipe, payload))
        self.stats.packages_sent += 1

    # ------------------------------------------------------------- accept
    def _accept(self, listener: socket.socket, name: str) -> None:
        try:
            sock, addr = listener.accept()
        except BlockingIOError:
            return
        sock.setblocking(False)
        peer = f"{addr[0]}:{addr[1]}"
        if name == "rtde":
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            # Bound what the kernel queues for a slow reader, so the backlog
            # check below notices it within about a second of stream.
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
            session = _RtdeSession(self._next_sid, peer, sock)
            self._next_sid += 1
            self._sessions[session.sid] = session
            self.stats.rtde_connections += 1
            self._sel.register(sock, selectors.EVENT_READ, ("rtde", session))
            log.info("rtde client %d connected from %s", session.sid, peer)
        elif name == "dashboard":
            dash = _DashboardConn(sock, DashboardSession(self._backend))
            self.stats.dashboard_connections += 1
            self._sel.register(sock, selectors.EVENT_READ, ("dashboard", dash))
            self._queue(dash, dash.session.welcome().encode())
            log.info("dashboard client connected from %s", peer)
        else:
            script = _ScriptConn(sock, peer)
            self._sel.register(sock, selectors.EVENT_READ, ("script", script))
            log.info("script client connected from %s", peer)

    # ---------------------------------------------------------------- RTDE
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

    def _on_udp(self) -> None:
        assert self._udp is not None
        for _ in range(64):  # bounded: do not starve the tick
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
                self.stats.udp_sessions += 1
                log.info("rtde UDP peer %d at %s", session.sid, session.peer)
            if data:
                self._feed(session, data)
                # One or more whole packages per datagram: a leftover is junk.
                if not session.closed and session.conn.buffered_bytes:
                    self._reject(session, "datagram ends inside a package", fatal=True)

    def _feed(self, session: _RtdeSession, data: bytes) -> None:
        now = self.clock()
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
        self.stats.bad_packages += 1
        session.errors += 1
        if session.errors > MAX_RECOVERABLE_ERRORS:
            fatal = True
            reason += f" (more than {MAX_RECOVERABLE_ERRORS} errors)"
        log.warning(
            "rtde client %d (%s): %s", session.sid, session.peer, _printable(reason)
        )
        if fatal:
            self.stats.closed_for_errors += 1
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
        robot = self.robot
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
        robot = self.robot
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

    # ---------------------------------------------------------- dashboard
    def _on_dashboard(self, dash: _DashboardConn, mask: int) -> None:
        if mask & selectors.EVENT_WRITE:
            self._flush_plain(dash)
        if not mask & selectors.EVENT_READ:
            return
        try:
            data = dash.sock.recv(RECV_SIZE)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._close_sock(dash.sock)
            return
        dash.inbuf += data
        while b"\n" in dash.inbuf:
            line, _, rest = bytes(dash.inbuf).partition(b"\n")
            dash.inbuf = bytearray(rest)
            reply = dash.session.handle_line(line.decode("utf-8", errors="replace"))
            self._queue(dash, reply.encode())
            if dash.session.closed:
                self._close_sock(dash.sock)
                return
        if len(dash.inbuf) > MAX_DASHBOARD_LINE:
            log.warning("dashboard line over %d bytes; closing", MAX_DASHBOARD_LINE)
            self._close_sock(dash.sock)

    def _queue(self, dash: _DashboardConn, data: bytes) -> None:
        dash.outbuf += data
        self._flush_plain(dash)

    def _flush_plain(self, dash: _DashboardConn) -> None:
        try:
            sent = dash.sock.send(dash.outbuf)
        except BlockingIOError:
            sent = 0
        except OSError:
            self._close_sock(dash.sock)
            return
        del dash.outbuf[:sent]
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if dash.outbuf else 0)
        self._sel.modify(dash.sock, events, ("dashboard", dash))

    # ------------------------------------------------------------- script
    def _on_script(self, script: _ScriptConn) -> None:
        try:
            data = script.sock.recv(RECV_SIZE)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._close_sock(script.sock)
            return
        script.buf += data
        if len(script.buf) > MAX_SCRIPT_BYTES:
            log.warning(
                "script from %s over %d bytes; closing", script.peer, MAX_SCRIPT_BYTES
            )
            self._close_sock(script.sock)
            return
        text = script.buf.decode("utf-8", errors="replace")
        if is_complete_program(text):
            script.buf.clear()
            self.stats.scripts_received += 1
            self._run_program(text, script.peer)

    def _run_program(self, text: str, peer: str) -> None:
        robot = self.robot
        name = parse_program_name(text)
        if robot.arm.protective_stop:
            log.warning("program %s from %s refused: protective stop", name, peer)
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
                    self.config.watchdog_cycles, self.config.stop_deceleration
                )
            )
        else:
            log.warning(
                "program %r from %s is not emulated (only rtde_control and "
                "swerve_control are); ignored",
                name,
                peer,
            )

    # ------------------------------------------------------------ writing
    def _write(self, session: _RtdeSession, data: bytes) -> None:
        if session.closed:
            return
        if session.addr is not None:
            assert self._udp is not None
            try:
                self._udp.sendto(data, session.addr)
            except (BlockingIOError, OSError):
                self.stats.udp_send_drops += 1
            return
        if session.outbuf:
            session.outbuf += data
            if len(session.outbuf) > self.config.max_backlog_bytes:
                self.stats.closed_for_backlog += 1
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
                ("rtde", session),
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
            self._sel.modify(session.sock, selectors.EVENT_READ, ("rtde", session))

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
        freed = self.robot.release_inputs(session.sid)
        log.info(
            "rtde client %d (%s) closed: %s%s",
            session.sid,
            session.peer,
            reason,
            f"; released {len(freed)} inputs" if freed else "",
        )
        if session.sock is not None:
            self._sessions.pop(session.sid, None)
            self._close_sock(session.sock)
        elif session.addr is not None:
            self._udp_sessions.pop(session.addr, None)

    def _close_sock(self, sock: socket.socket) -> None:
        with contextlib.suppress(KeyError, ValueError):
            self._sel.unregister(sock)
        sock.close()


def _printable(text: str, limit: int = 300) -> str:
    """Client-controlled text made safe for one log line.

    Control characters are escaped (a newline in a name or text message
    would forge a log line, e.g. a fake ``ready:``) and the length is capped.
    """
    clean = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text[:limit])
    return clean + ("..." if len(text) > limit else "")


def _names_too_long(names: tuple[str, ...]) -> bool:
    return len(",".join(names)) > MAX_VARIABLE_LIST_BYTES
