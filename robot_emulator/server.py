"""The emulator's I/O loop: one thread, one selector, the port handlers wired in.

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
   one period late is an *overrun*: it is counted, the schedule is
   re-anchored instead of bursting to catch up (clients never see a burst),
   and the robot catches up on the cycles it missed without sending
   (:meth:`Robot.catch_up`): robot time, ``timestamp`` and the scenario's
   ground truth keep pace with the wall clock, as the obstacle feed's does.

Each port has its handler in :mod:`robot_emulator.ports` (RTDE on TCP and
UDP, dashboard, script); the server binds the ports, accepts connections and
hands them to their handler, and dispatches every ready socket to the
:class:`~robot_emulator.ports.base.Ready` it was registered with. Every
connection is isolated: the handlers close a misbehaving one (see
:mod:`robot_emulator.ports.rtde`), and an exception while serving one only
closes that one. No error in one connection stops the loop or delays another
client's data.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import selectors
import socket
import time
from collections.abc import Callable
from functools import partial
from typing import TYPE_CHECKING, Final

from robot_emulator.config import EmulatorConfig
from robot_emulator.errors import EmulatorError
from robot_emulator.ports.base import Ready, ServerStats, TcpPort
from robot_emulator.ports.dashboard import DashboardPort
from robot_emulator.ports.rtde import RtdePort
from robot_emulator.ports.script import ScriptPort
from robot_emulator.robot import Robot

if TYPE_CHECKING:
    from robot_emulator.obstacle_source import ObstacleSource

__all__ = ["EmulatorServer"]

log = logging.getLogger(__name__)

OVERRUN_LOG_INTERVAL_NS: Final = 1_000_000_000
_MAX_PERIOD_SAMPLES: Final = 2_000_000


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
        self._rtde = RtdePort(self._sel, config, robot, self.stats, clock)
        self._ports: dict[str, TcpPort] = {
            "rtde": self._rtde,
            "dashboard": DashboardPort(self._sel, robot, self.stats),
            "script": ScriptPort(self._sel, config, robot, self.stats),
        }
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
                accept = partial(self._accept, sock, self._ports[name])
                self._sel.register(sock, selectors.EVENT_READ, Ready("listen", accept))
            if c.udp_port is not None:
                self._udp = self._bind(socket.SOCK_DGRAM, c.host, c.udp_port, "udp")
                self._rtde.attach_udp(self._udp)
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
        self._rtde.close()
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
                self.robot.catch_up(missed)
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
            ready: Ready = key.data
            try:
                ready.on_ready(mask)
            except Exception:
                # A bug in one connection's handling must not stop the robot.
                log.exception("error serving %s connection; closing it", ready.kind)
                ready.drop()

    # ---------------------------------------------------------------- tick
    def _tick(self, now: int) -> None:
        robot = self.robot
        self.stats.ticks += 1
        source = self.obstacle_source
        if source is not None:
            tick = robot.tick_count + 1
            robot.set_obstacles(source.poll(tick), source.time_s(tick))
        robot.tick(now)
        if self._rtde.stream(now):
            robot.note_sent(self.clock())

    # ------------------------------------------------------------- accept
    def _accept(self, listener: socket.socket, port: TcpPort, _mask: int) -> None:
        try:
            sock, addr = listener.accept()
        except BlockingIOError:
            return
        sock.setblocking(False)
        port.accept(sock, f"{addr[0]}:{addr[1]}")
