"""The fault proxy's engine: one thread forwarding TCP or UDP through the model.

:class:`FaultProxy` does the sockets and keeps the clock; what happens to each
unit (delay, jitter, loss, stalls) is :mod:`deploy.faultproxy.model`'s answer;
:mod:`deploy.faultproxy.cli` is the command line around it.

Theory of operation
-------------------
One thread runs one loop: a ``select(2)`` based selector (``selectors.
SelectSelector``; epoll would round its timeout up to whole milliseconds)
waits for input or for the next release deadline, whichever is first.

* Every unit read (a TCP ``recv()`` chunk or a UDP datagram) is stamped with
  ``time.monotonic_ns()`` and handed to its direction's
  :class:`deploy.faultproxy.model.DirectionModel`, which returns an absolute release
  time or a drop. Units wait in one heap ordered by release time.
* Releases run on absolute deadlines: the loop sleeps in ``select`` until
  ``--spin-us`` (default 300 µs; select oversleeps ~100 µs p50, ~250 µs p99
  on this VM) before the next deadline, then polls (``select`` with a zero
  timeout, so input is still served) until it is due, as the emulator's cycle
  does. With no fault configured a unit is sent on at once: no spin.
* ``up`` is client -> target (the controller's commands), ``down`` is target
  -> client (the robot's states). Each direction of each TCP connection or UDP
  session has its own model and random stream (seeded from ``--seed``); the
  stall windows are times from the proxy's origin, so with the same settings
  both directions stall together, like a link outage. The origin is the
  proxy's start (the ``ready:`` line) or, with ``gated``, the run's start
  instant (:meth:`FaultProxy.start_faults_at`, from ``--start-at-ns``): then
  the faults are timed on the scenario's clock, whenever the processes got
  ready, and what passes before the instant passes untouched (the set-up).
* TCP: each accepted client gets its own upstream connection (blocking connect,
  1 s timeout; on loopback it is immediate), ``TCP_NODELAY`` on both, half
  closes are forwarded in order behind the data, a reset closes both sides.
  A direction that has more than 1 MiB waiting stops reading its source
  (TCP backpressure) until half of it has gone.
* UDP: one upstream socket per client address (at most 64), so the target
  sees one peer per client; replies go back from the listening socket.
* :meth:`FaultProxy.request_stop` (the CLI calls it on SIGTERM or SIGINT)
  ends the loop at once (a wakeup fd interrupts the select); units still
  waiting are discarded and counted; ``--summary`` gets the JSON.

The summary has, per direction: units forwarded, dropped (UDP loss),
retransmitted (TCP loss), delayed (planned added delay > 0), stalled (held by
a stall), stall windows started, bytes forwarded, the measured added delay
(receive -> send in the proxy) and the release error (send - planned release,
for delayed units: the timer's precision), each as p50/p99/max in µs.
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import logging
import random
import selectors
import socket
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Final

from deploy.faultproxy.model import (
    DirectionModel,
    FaultSettings,
    StallSchedule,
    Transport,
)
from protocol.process.stats import percentiles

__all__ = ["DIRECTIONS", "DirectionStats", "FaultProxy", "ProxyError"]

log = logging.getLogger("faultproxy")

DIRECTIONS: Final = ("up", "down")
"""``up``: client -> target; ``down``: target -> client."""
RECV_BYTES: Final = 65536
MAX_BACKLOG_BYTES: Final = 1 << 20
"""Bytes waiting in one TCP direction before the proxy stops reading its source."""
MAX_SAMPLES: Final = 2_000_000
"""Delay samples kept per direction (~70 min at 500 Hz); later ones are counted only."""
MAX_UDP_SESSIONS: Final = 64
CONNECT_TIMEOUT_S: Final = 1.0
DEFAULT_SPIN_US: Final = 300


class ProxyError(RuntimeError):
    """The proxy cannot start (bad address, port taken, target refused)."""


@dataclass
class DirectionStats:
    """Counts and delay samples of one direction, over all connections."""

    forwarded: int = 0
    dropped: int = 0
    retransmitted: int = 0
    delayed: int = 0
    stalled: int = 0
    bytes: int = 0
    send_errors: int = 0
    discarded_at_exit: int = 0
    before_faults: int = 0
    """Units that passed untouched before the faults' start instant (``gated``):
    counted in ``forwarded`` but kept out of the delay samples, which describe
    the faulted run only."""
    added_ns: array[int] = field(default_factory=lambda: array("q"))
    error_ns: array[int] = field(default_factory=lambda: array("q"))

    def record(
        self,
        arrival_ns: int,
        release_ns: int,
        sent_ns: int,
        size: int,
        *,
        sampled: bool = True,
    ) -> None:
        """One unit sent on at ``sent_ns`` (all absolute monotonic ns).

        ``sampled=False``: counted, but not a delay sample (passed before the
        faults started).
        """
        self.forwarded += 1
        self.bytes += size
        if not sampled:
            self.before_faults += 1
        elif len(self.added_ns) < MAX_SAMPLES:
            self.added_ns.append(sent_ns - arrival_ns)
            if release_ns > arrival_ns:
                self.error_ns.append(sent_ns - release_ns)

    def as_dict(self, stalls: int) -> dict[str, Any]:
        """JSON-ready; delays in µs."""
        return {
            "forwarded": self.forwarded,
            "dropped": self.dropped,
            "retransmitted": self.retransmitted,
            "delayed": self.delayed,
            "stalled": self.stalled,
            "stalls": stalls,
            "bytes": self.bytes,
            "send_errors": self.send_errors,
            "discarded_at_exit": self.discarded_at_exit,
            "before_faults": self.before_faults,
            "added_delay_us": _percentiles(self.added_ns),
            "release_error_us": _percentiles(self.error_ns),
        }


def _percentiles(samples_ns: array[int]) -> dict[str, float] | None:
    """p50, p99, max and mean [µs, 0.1 µs] and count of ns samples; None if none."""
    if not samples_ns:
        return None
    us = [ns / 1e3 for ns in samples_ns]
    p50, p99 = percentiles(us, (50, 99))
    return {
        "p50": round(p50, 1),
        "p99": round(p99, 1),
        "max": round(max(us), 1),
        "mean": round(sum(us) / len(us), 1),
        "n": len(us),
    }


# ------------------------------------------------------------------ flows
class _Flow:
    """One direction of one TCP connection or UDP session."""

    def __init__(
        self,
        direction: str,
        model: DirectionModel,
        stats: DirectionStats,
        sink: Callable[[bytes | None], None],
    ) -> None:
        self.direction = direction
        self.model = model
        self.active = model.settings.active
        self.stats = stats
        self.sink = sink
        self.waiting_bytes = 0
        self.closed = False


@dataclass(order=True)
class _Pending:
    release_abs_ns: int
    order: int
    flow: _Flow = field(compare=False)
    payload: bytes | None = field(compare=False)
    """None: the TCP half close, released behind the data."""
    arrival_abs_ns: int = field(compare=False)


class _Endpoint:
    """One TCP socket of a connection pair, with its unsent output."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.outbuf = bytearray()
        self.reading = True
        self.shut_pending = False
        self.shut_done = False
        self.eof = False
        self.events = 0


class _TcpPair:
    def __init__(self, client: _Endpoint, upstream: _Endpoint, peer: str) -> None:
        self.client = client
        self.upstream = upstream
        self.peer = peer
        self.flows: dict[str, _Flow] = {}
        self.closed = False


class _UdpSession:
    def __init__(self, client_addr: tuple[str, int], upstream: socket.socket) -> None:
        self.client_addr = client_addr
        self.upstream = upstream
        self.flows: dict[str, _Flow] = {}


# ------------------------------------------------------------------ proxy
class FaultProxy:
    """The proxy; :meth:`bind` then :meth:`serve_forever` (or :meth:`run`).

    Args:
        listen: Where clients connect (host, port); port 0 picks a free one.
        target: Where to forward (host, port).
        transport: TCP or UDP.
        settings: Faults by direction (``up``, ``down``).
        seed: Seed of every random stream.
        spin_us: Poll instead of sleeping this long before a release [µs].
        gated: No faults until :meth:`start_faults_at` gives the origin.
    """

    def __init__(
        self,
        listen: tuple[str, int],
        target: tuple[str, int],
        transport: Transport,
        settings: dict[str, FaultSettings],
        *,
        seed: int = 1,
        spin_us: int = DEFAULT_SPIN_US,
        gated: bool = False,
    ) -> None:
        self.listen_addr = listen
        self.target = target
        self.transport = transport
        self.settings = settings
        self.seed = seed
        self.spin_ns = spin_us * 1000
        self.stats = {d: DirectionStats() for d in DIRECTIONS}
        self.schedules = {d: StallSchedule(settings[d]) for d in DIRECTIONS}
        self.sel = selectors.SelectSelector()  # select(2): µs timeouts
        self.heap: list[_Pending] = []
        self._order = itertools.count()
        self._flow_index = itertools.count()
        self.listener: socket.socket | None = None
        self.sessions: dict[tuple[str, int], _UdpSession] = {}
        self.pairs: list[_TcpPair] = []
        self.connections = 0
        self.connect_failures = 0
        self.t0_ns = 0
        """The faults' origin [ns, monotonic]."""
        self.armed = not gated
        """Whether the origin is set (faults apply from ``t0_ns`` on)."""
        self.stopped_ns = 0
        self.stop_requested = False
        self._wake_r, self._wake_w = socket.socketpair()

    # ---------------------------------------------------------- setup
    def bind(self) -> tuple[str, int]:
        """Bind the listening socket; returns the bound address.

        Raises:
            ProxyError: the address is taken or cannot be bound.
        """
        kind = (
            socket.SOCK_DGRAM if self.transport is Transport.UDP else socket.SOCK_STREAM
        )
        sock = socket.socket(socket.AF_INET, kind)
        if kind == socket.SOCK_STREAM:
            # Lets a restart reuse a port in TIME_WAIT; a live listener still
            # makes bind fail with EADDRINUSE on Linux.
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(self.listen_addr)
            if kind == socket.SOCK_STREAM:
                sock.listen(16)
        except OSError as exc:
            sock.close()
            host, port = self.listen_addr
            raise ProxyError(
                f"cannot listen on {host}:{port} ({self.transport}): "
                f"{exc.strerror or exc}"
                + ("; the port is taken, choose another" if _in_use(exc) else "")
            ) from None
        sock.setblocking(False)
        self.listener = sock
        self.sel.register(sock, selectors.EVENT_READ, ("listen", None))
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self.sel.register(self._wake_r, selectors.EVENT_READ, ("wake", None))
        if self.armed:
            self.t0_ns = time.monotonic_ns()
        bound: tuple[str, int] = sock.getsockname()
        return bound

    def start_faults_at(self, t0_ns: int) -> None:
        """Set the faults' origin to ``t0_ns`` [ns, monotonic] (once; any thread).

        Units that arrive before it pass untouched; the stall and loss
        schedules count from it.
        """
        if self.armed:
            return
        self.t0_ns = t0_ns
        self.armed = True  # after t0_ns: the loop reads them in this order

    def _started(self, arrival_ns: int) -> bool:
        """Whether the faults apply to a unit arriving at ``arrival_ns``."""
        return self.armed and arrival_ns >= self.t0_ns

    def _faulty(self, flow: _Flow, arrival_ns: int) -> bool:
        """Whether ``flow``'s unit arriving at ``arrival_ns`` goes through its model."""
        return flow.active and self._started(arrival_ns)

    def request_stop(self) -> None:
        """Ask the loop to end (safe from a signal handler or another thread)."""
        self.stop_requested = True
        with contextlib.suppress(OSError):
            self._wake_w.send(b"\0")

    # ---------------------------------------------------------- loop
    def serve_forever(self) -> None:
        """Forward until :meth:`request_stop`."""
        assert self.listener is not None, "bind() first"
        heap = self.heap
        while not self.stop_requested:
            now = time.monotonic_ns()
            self._release_due(now)
            if heap:
                wait_ns = heap[0].release_abs_ns - now - self.spin_ns
                timeout: float | None = max(wait_ns, 0) / 1e9
            else:
                timeout = None
            for key, mask in self.sel.select(timeout):
                kind, obj = key.data
                if kind == "listen":
                    if self.transport is Transport.TCP:
                        self._accept()
                    else:
                        self._read_udp_client()
                elif kind == "wake":
                    self._drain_wake()
                elif kind == "udp":
                    self._read_udp_upstream(obj)
                else:
                    pair, end = obj
                    if mask & selectors.EVENT_WRITE:
                        self._flush(pair, end)
                    if mask & selectors.EVENT_READ and not pair.closed:
                        self._read_tcp(pair, end)
        self.stopped_ns = time.monotonic_ns()

    def _release_due(self, now: int) -> None:
        heap = self.heap
        while heap and heap[0].release_abs_ns <= now:
            item = heapq.heappop(heap)
            self._deliver(item, time.monotonic_ns())

    def _deliver(self, item: _Pending, now: int) -> None:
        flow = item.flow
        if flow.closed:
            return
        if item.payload is None:
            flow.sink(None)
            return
        flow.waiting_bytes -= len(item.payload)
        flow.stats.record(
            item.arrival_abs_ns, item.release_abs_ns, now, len(item.payload)
        )
        flow.sink(item.payload)

    def _admit(self, flow: _Flow, payload: bytes, arrival_ns: int) -> None:
        """Run one unit through the model: send now, queue, or drop."""
        if not self._faulty(flow, arrival_ns):
            # A direction without faults is sampled (the proxy's own cost);
            # one whose faults have not started yet is only counted.
            flow.stats.record(
                arrival_ns,
                arrival_ns,
                time.monotonic_ns(),
                len(payload),
                sampled=not flow.active or self._started(arrival_ns),
            )
            flow.sink(payload)
            return
        decision = flow.model.decide(arrival_ns - self.t0_ns)
        stats = flow.stats
        if decision.release_ns is None:
            stats.dropped += 1
            return
        release_abs = self.t0_ns + decision.release_ns
        stats.retransmitted += decision.retransmitted
        stats.stalled += decision.stalled
        stats.delayed += release_abs > arrival_ns
        if release_abs <= arrival_ns and not flow.waiting_bytes:
            # Due already and nothing of this flow queued ahead: no heap trip.
            stats.record(arrival_ns, release_abs, time.monotonic_ns(), len(payload))
            flow.sink(payload)
            return
        flow.waiting_bytes += len(payload)
        heapq.heappush(
            self.heap,
            _Pending(release_abs, next(self._order), flow, payload, arrival_ns),
        )

    def _new_flow(self, direction: str, sink: Callable[[bytes | None], None]) -> _Flow:
        index = next(self._flow_index) // 2
        rng = random.Random(f"{self.seed}/{index}/{direction}")
        model = DirectionModel(self.settings[direction], self.transport, rng)
        return _Flow(direction, model, self.stats[direction], sink)

    def _drain_wake(self) -> None:
        try:
            while self._wake_r.recv(4096):
                pass
        except OSError:
            pass

    # ---------------------------------------------------------- TCP
    def _accept(self) -> None:
        assert self.listener is not None
        try:
            client_sock, addr = self.listener.accept()
        except BlockingIOError:
            return
        peer = f"{addr[0]}:{addr[1]}"
        try:
            upstream_sock = socket.create_connection(
                self.target, timeout=CONNECT_TIMEOUT_S
            )
        except OSError as exc:
            self.connect_failures += 1
            log.error(
                "client %s: cannot connect to the target %s:%d: %s; closing it",
                peer,
                *self.target,
                exc,
            )
            client_sock.close()
            return
        for s in (client_sock, upstream_sock):
            s.setblocking(False)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.connections += 1
        pair = _TcpPair(_Endpoint(client_sock), _Endpoint(upstream_sock), peer)
        pair.flows["up"] = self._new_flow(
            "up", lambda d: self._send_tcp(pair, "upstream", d)
        )
        pair.flows["down"] = self._new_flow(
            "down", lambda d: self._send_tcp(pair, "client", d)
        )
        self.pairs.append(pair)
        self._update(pair, "client")
        self._update(pair, "upstream")
        log.info("client %s connected (connection %d)", peer, self.connections)

    @staticmethod
    def _ends(pair: _TcpPair, end: str) -> tuple[_Endpoint, _Endpoint, str]:
        """(this end, the other end, the direction of data read at this end)."""
        if end == "client":
            return pair.client, pair.upstream, "up"
        return pair.upstream, pair.client, "down"

    def _update(self, pair: _TcpPair, end: str) -> None:
        ep = pair.client if end == "client" else pair.upstream
        events = (selectors.EVENT_READ if ep.reading else 0) | (
            selectors.EVENT_WRITE if ep.outbuf else 0
        )
        if events == ep.events:
            return
        if ep.events == 0:
            self.sel.register(ep.sock, events, ("tcp", (pair, end)))
        elif events == 0:
            self.sel.unregister(ep.sock)
        else:
            self.sel.modify(ep.sock, events, ("tcp", (pair, end)))
        ep.events = events

    def _read_tcp(self, pair: _TcpPair, end: str) -> None:
        src, _dst, direction = self._ends(pair, end)
        try:
            data = src.sock.recv(RECV_BYTES)
        except BlockingIOError:
            return
        except OSError as exc:
            self._abort(pair, f"{end} side: {exc}")
            return
        arrival = time.monotonic_ns()
        flow = pair.flows[direction]
        if not data:  # half close: forward it behind the data still queued
            src.eof = True
            src.reading = False
            self._update(pair, end)
            release = max(self.t0_ns + flow.model.last_release_ns, arrival)
            if self._faulty(flow, arrival) and self.heap:
                heapq.heappush(
                    self.heap,
                    _Pending(release, next(self._order), flow, None, arrival),
                )
            else:
                flow.sink(None)
            return
        self._admit(flow, data, arrival)
        if flow.waiting_bytes > MAX_BACKLOG_BYTES and src.reading:
            src.reading = False  # backpressure: let the sender's TCP window fill
            self._update(pair, end)

    def _send_tcp(self, pair: _TcpPair, end: str, data: bytes | None) -> None:
        if pair.closed:
            return
        ep = pair.client if end == "client" else pair.upstream
        if data is None:
            ep.shut_pending = True
        else:
            ep.outbuf += data
        self._flush(pair, end)

    def _flush(self, pair: _TcpPair, end: str) -> None:
        ep = pair.client if end == "client" else pair.upstream
        if ep.outbuf:
            try:
                sent = ep.sock.send(ep.outbuf)
            except BlockingIOError:
                sent = 0
            except OSError as exc:
                self._abort(pair, f"sending to the {end} side: {exc}")
                return
            del ep.outbuf[:sent]
        if not ep.outbuf and ep.shut_pending and not ep.shut_done:
            ep.shut_done = True
            with contextlib.suppress(OSError):
                ep.sock.shutdown(socket.SHUT_WR)
        # The source of this direction may read again once the backlog halves.
        source = pair.upstream if end == "client" else pair.client
        flow = pair.flows["down" if end == "client" else "up"]
        if (
            not source.reading
            and not source.eof
            and flow.waiting_bytes + len(ep.outbuf) < MAX_BACKLOG_BYTES // 2
        ):
            source.reading = True
            self._update(pair, "upstream" if end == "client" else "client")
        self._update(pair, end)
        if pair.client.shut_done and pair.upstream.shut_done:
            self._close(pair, "closed by both sides")

    def _abort(self, pair: _TcpPair, reason: str) -> None:
        self._close(pair, reason)

    def _close(self, pair: _TcpPair, reason: str) -> None:
        if pair.closed:
            return
        pair.closed = True
        for flow in pair.flows.values():
            flow.closed = True
        for ep in (pair.client, pair.upstream):
            if ep.events:
                self.sel.unregister(ep.sock)
                ep.events = 0
            ep.sock.close()
        self.pairs.remove(pair)
        log.info("client %s: connection closed (%s)", pair.peer, reason)

    # ---------------------------------------------------------- UDP
    def _read_udp_client(self) -> None:
        assert self.listener is not None
        for _ in range(64):  # bounded, so releases keep their deadlines
            try:
                data, addr = self.listener.recvfrom(RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # e.g. ICMP unreachable from an old client
                log.debug("client socket: %s", exc)
                continue
            arrival = time.monotonic_ns()
            session = self.sessions.get(addr)
            if session is None:
                session = self._new_session(addr)
                if session is None:
                    continue
            self._admit(session.flows["up"], data, arrival)

    def _new_session(self, addr: tuple[str, int]) -> _UdpSession | None:
        if len(self.sessions) >= MAX_UDP_SESSIONS:
            log.warning("dropping a datagram from %s:%d: too many clients", *addr)
            return None
        upstream = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        upstream.connect(self.target)
        upstream.setblocking(False)
        session = _UdpSession(addr, upstream)
        up_stats = self.stats["up"]
        down_stats = self.stats["down"]
        listener = self.listener
        assert listener is not None

        def to_target(data: bytes | None) -> None:
            assert data is not None
            try:
                upstream.send(data)
            except OSError:
                up_stats.send_errors += 1

        def to_client(data: bytes | None) -> None:
            assert data is not None
            try:
                listener.sendto(data, addr)
            except OSError:
                down_stats.send_errors += 1

        session.flows["up"] = self._new_flow("up", to_target)
        session.flows["down"] = self._new_flow("down", to_client)
        self.sessions[addr] = session
        self.sel.register(upstream, selectors.EVENT_READ, ("udp", session))
        self.connections += 1
        log.info("client %s:%d: new UDP session", *addr)
        return session

    def _read_udp_upstream(self, session: _UdpSession) -> None:
        for _ in range(64):
            try:
                data = session.upstream.recv(RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable: the target is not there
                self.stats["up"].send_errors += 1
                continue
            self._admit(session.flows["down"], data, time.monotonic_ns())

    # ---------------------------------------------------------- end
    def close(self) -> None:
        """Close every socket; count what was still waiting."""
        for item in self.heap:
            if item.payload is not None and not item.flow.closed:
                item.flow.stats.discarded_at_exit += 1
        self.heap.clear()
        for pair in list(self.pairs):
            self._close(pair, "proxy stopping")
        for session in self.sessions.values():
            session.upstream.close()
        if self.listener is not None:
            self.listener.close()
        self._wake_r.close()
        self._wake_w.close()
        self.sel.close()

    def summary(self) -> dict[str, Any]:
        """What the proxy did, JSON-ready (counts, µs)."""
        end = self.stopped_ns or time.monotonic_ns()
        elapsed = max(0, end - self.t0_ns)
        return {
            "transport": str(self.transport),
            "listen": f"{self.listen_addr[0]}:{self.listen_addr[1]}",
            "target": f"{self.target[0]}:{self.target[1]}",
            "seed": self.seed,
            "spin_us": self.spin_ns // 1000,
            "duration_s": round(elapsed / 1e9, 3),
            "connections": self.connections,
            "connect_failures": self.connect_failures,
            "settings": {d: self.settings[d].as_dict() for d in DIRECTIONS},
            "directions": {
                d: self.stats[d].as_dict(self.schedules[d].started(elapsed))
                for d in DIRECTIONS
            },
        }


def _in_use(exc: OSError) -> bool:
    return isinstance(exc, OSError) and exc.errno == 98  # noqa: PLR2004 (EADDRINUSE)
