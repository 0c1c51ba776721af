"""Zenoh endpoint parsing and the loopback check every listener goes through."""

from __future__ import annotations

import pytest

from protocol.process.zenoh_settings import (
    endpoint_host,
    is_loopback_endpoint,
    subscriber_settings,
)


@pytest.mark.parametrize(
    ("endpoint", "host"),
    [
        ("tcp/127.0.0.1:7447", "127.0.0.1"),
        ("tls/127.0.0.2:7448", "127.0.0.2"),
        ("udp/[::1]:7447", "::1"),
        ("tcp/[::]:0", "::"),
        ("tcp/localhost:7447", "localhost"),
        ("tcp/127.0.0.1:7447?iface=lo", "127.0.0.1"),
        ("tcp/127.0.0.1:7447#rx_buffer_size=65536", "127.0.0.1"),
        ("tcp/example.org", "example.org"),
    ],
)
def test_endpoint_host(endpoint: str, host: str) -> None:
    assert endpoint_host(endpoint) == host


@pytest.mark.parametrize("bad", ["127.0.0.1:7447", "tcp/", ""])
def test_endpoint_host_rejects_non_endpoints(bad: str) -> None:
    with pytest.raises(ValueError, match="not a zenoh endpoint"):
        endpoint_host(bad)


@pytest.mark.parametrize(
    ("endpoint", "loopback"),
    [
        ("tcp/127.0.0.1:7447", True),
        ("tcp/127.3.2.1:7447", True),
        ("tls/[::1]:7447", True),
        ("tcp/localhost:7447", True),
        ("unixsock-stream//tmp/swerve.sock", True),
        ("tcp/0.0.0.0:7447", False),
        ("tcp/[::]:0", False),
        ("tcp/192.168.1.10:7447", False),
        ("tcp/robot-cell.local:7447", False),
        ("garbage", False),
    ],
)
def test_is_loopback_endpoint(endpoint: str, loopback: bool) -> None:
    assert is_loopback_endpoint(endpoint) is loopback


def test_subscribers_listen_nowhere() -> None:
    settings = subscriber_settings(["tcp/127.0.0.1:7447"])
    assert settings["listen/endpoints"] == []
    assert settings["scouting/multicast/enabled"] is False
