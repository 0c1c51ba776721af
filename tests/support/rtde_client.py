"""A small blocking RTDE client over our own codec, for tests and benchmarks."""

from __future__ import annotations

import select
import socket
import time
from collections.abc import Sequence
from typing import Any

from protocol.rtde import (
    ConnectionClosed,
    ControlPackagePause,
    ControlPackageSetupInputs,
    ControlPackageSetupInputsReply,
    ControlPackageSetupOutputs,
    ControlPackageSetupOutputsReply,
    ControlPackageStart,
    ControlPackageStartReply,
    DataPackage,
    Event,
    GetURControlVersion,
    GetURControlVersionReply,
    Message,
    NeedData,
    RequestProtocolVersion,
    RequestProtocolVersionReply,
    Role,
    RTDEConnection,
    TextMessage,
    Value,
)

__all__ = ["RtdeTestClient"]


class RtdeTestClient:
    """Blocking RTDE client: connect, set up, stream, with timeouts.

    Args:
        host: Emulator address.
        port: RTDE port.
        udp: Use the emulator's UDP transport (one package per datagram).
        timeout_s: Socket timeout for each read.
    """

    def __init__(
        self, host: str, port: int, *, udp: bool = False, timeout_s: float = 3.0
    ) -> None:
        kind = socket.SOCK_DGRAM if udp else socket.SOCK_STREAM
        self.sock = socket.socket(socket.AF_INET, kind)
        self.sock.settimeout(timeout_s)
        self.sock.connect((host, port))
        if not udp:
            self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.udp = udp
        self.conn = RTDEConnection(Role.CLIENT)
        self.texts: list[TextMessage] = []
        self.closed = False

    # ------------------------------------------------------------ low level
    def send(self, message: Message) -> None:
        """Encode and send one message."""
        self.sock.sendall(self.conn.send(message))

    def send_raw(self, data: bytes) -> None:
        """Send bytes as they are (for hostile-input tests)."""
        self.sock.sendall(data)

    def next_event(self, *, skip_text: bool = True) -> Event:
        """The next event (text messages are collected and skipped by default)."""
        while True:
            event = self.conn.next_event()
            if isinstance(event, NeedData):
                data = self.sock.recv(65536)
                self.conn.receive_data(data)
                continue
            if isinstance(event, ConnectionClosed):
                self.closed = True
                return event
            if isinstance(event, TextMessage):
                self.texts.append(event)
                if skip_text:
                    continue
            return event

    def request(self, message: Message) -> Event:
        """Send a request and return the next non-text event (its reply)."""
        self.send(message)
        return self.next_event()

    # ------------------------------------------------------------ high level
    def handshake(self, version: int = 2) -> tuple[int, int, int, int]:
        """V then v; returns the controller version."""
        reply = self.request(RequestProtocolVersion(version))
        assert isinstance(reply, RequestProtocolVersionReply) and reply.accepted
        v = self.request(GetURControlVersion())
        assert isinstance(v, GetURControlVersionReply)
        return (v.major, v.minor, v.bugfix, v.build)

    def setup_outputs(
        self, names: Sequence[str], frequency: float | None = 500.0
    ) -> ControlPackageSetupOutputsReply:
        """O request; returns the reply."""
        if self.conn.protocol_version == 1:
            frequency = None
        reply = self.request(ControlPackageSetupOutputs(tuple(names), frequency))
        assert isinstance(reply, ControlPackageSetupOutputsReply)
        return reply

    def setup_inputs(self, names: Sequence[str]) -> ControlPackageSetupInputsReply:
        """I request; returns the reply."""
        reply = self.request(ControlPackageSetupInputs(tuple(names)))
        assert isinstance(reply, ControlPackageSetupInputsReply)
        return reply

    def start(self) -> bool:
        """S request; True if accepted (a data package may already follow)."""
        reply = self.request(ControlPackageStart())
        assert isinstance(reply, ControlPackageStartReply)
        return reply.accepted

    def pause(self) -> None:
        """P request."""
        self.request(ControlPackagePause())

    def receive(self) -> dict[str, Any]:
        """The next output data package, as a dict by name."""
        event = self.next_event()
        assert isinstance(event, DataPackage), f"expected data, got {event!r}"
        return event.as_dict()

    def drain(self) -> list[dict[str, Any]]:
        """Every output package already received or queued, without blocking.

        A client that was stalled (the VM's host steals its CPU) reads old
        packages one at a time; this catches up to the newest one.
        """
        out: list[dict[str, Any]] = []
        while True:
            event = self.conn.next_event()
            if isinstance(event, NeedData):
                if not select.select([self.sock], [], [], 0)[0]:
                    return out
                self.conn.receive_data(self.sock.recv(65536))
            elif isinstance(event, DataPackage):
                out.append(event.as_dict())
            elif isinstance(event, TextMessage):
                self.texts.append(event)
            else:
                raise AssertionError(f"expected data, got {event!r}")

    def send_inputs(self, recipe_id: int, values: Sequence[Value]) -> None:
        """One input data package."""
        self.send(DataPackage(recipe_id, tuple(values)))

    def receive_for(self, seconds: float) -> list[dict[str, Any]]:
        """All output packages received within ``seconds``."""
        out = []
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            out.append(self.receive())
        return out

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    def __enter__(self) -> RtdeTestClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
