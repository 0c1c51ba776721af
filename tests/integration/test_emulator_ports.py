"""The emulator server and its port handlers in-process, on loopback.

The server dispatches every ready socket to the handler it was registered
with; an exception while serving one connection closes that connection only,
and every other port and connection goes on being served.
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Iterator

import pytest

from protocol.world.robots import UR5E
from robot_emulator.config import EmulatorConfig
from robot_emulator.dashboard import WELCOME, DashboardSession
from robot_emulator.robot import Robot, RobotIdentity
from robot_emulator.server import EmulatorServer
from tests.support.rtde_client import RtdeTestClient

pytestmark = pytest.mark.timeout(30)

HOST = "127.0.0.1"


@pytest.fixture
def server() -> Iterator[EmulatorServer]:
    config = EmulatorConfig(host=HOST, port=0, dashboard_port=0, script_port=0)
    server = EmulatorServer(config, Robot(UR5E, RobotIdentity()))
    server.open()
    stop = threading.Event()
    thread = threading.Thread(target=server.serve, args=(stop.is_set,), daemon=True)
    thread.start()
    yield server
    stop.set()
    thread.join(5.0)
    server.close()


def _dashboard(server: EmulatorServer) -> socket.socket:
    sock = socket.create_connection(server.addresses()["dashboard"], timeout=5.0)
    assert sock.recv(4096).decode() == WELCOME
    return sock


def _ask(sock: socket.socket, line: str) -> str:
    sock.sendall(line.encode() + b"\n")
    return sock.recv(4096).decode()


def test_every_port_is_bound_and_served(server: EmulatorServer) -> None:
    addresses = server.addresses()
    assert set(addresses) == {"rtde", "dashboard", "script"}
    assert all(host == HOST and port > 0 for host, port in addresses.values())
    with _dashboard(server) as dash:
        assert _ask(dash, "robotmode") == "Robotmode: RUNNING\n"
    with RtdeTestClient(*addresses["rtde"]) as client:
        assert client.handshake() == (5, 11, 1, 108318)
    assert server.stats.rtde_connections == 1
    assert server.stats.dashboard_connections == 1


def test_an_exception_serving_one_connection_closes_that_one_only(
    server: EmulatorServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    handle_line = DashboardSession.handle_line

    def buggy(session: DashboardSession, line: str) -> str:
        if line == "boom":
            raise RuntimeError("a bug in the dashboard")
        return handle_line(session, line)

    monkeypatch.setattr(DashboardSession, "handle_line", buggy)
    with _dashboard(server) as victim, _dashboard(server) as bystander:
        victim.sendall(b"boom\n")
        assert victim.recv(4096) == b""  # closed by the server
        assert _ask(bystander, "robotmode") == "Robotmode: RUNNING\n"
    with RtdeTestClient(*server.addresses()["rtde"]) as client:
        client.handshake()
        assert client.setup_outputs(["timestamp"], 500.0).accepted
        assert client.start()
        first = client.receive()["timestamp"]
        assert client.receive()["timestamp"] == pytest.approx(first + 0.002)
