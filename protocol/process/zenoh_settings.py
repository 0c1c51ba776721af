"""Zenoh session settings every swerve process shares, as plain data.

Each process turns these into a ``zenoh.Config`` with ``insert_json5(key,
json.dumps(value))`` (protocol itself imports no zenoh). What they fix
(docs/architecture.md, "Zenoh: what the code relies on"):

* ``mode: peer`` with explicit endpoints: the embedded default needs no router;
* ``scouting/multicast/enabled: false``: multicast scouting is on by default and
  would link any zenoh process on the LAN;
* ``connect/retry`` 100 ms doubling to 500 ms: the default backs off to 4 s,
  so a process started before its peer would wait seconds to link;
* ``connect/exit_on_failure: false``: a peer that is not up yet is retried, not
  fatal.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Mapping, Sequence
from typing import Any, Final

__all__ = [
    "CONNECT_RETRY",
    "PEER_SETTINGS",
    "endpoint_host",
    "is_loopback_endpoint",
    "subscriber_settings",
]

CONNECT_RETRY: Final[Mapping[str, int]] = {
    "period_init_ms": 100,
    "period_max_ms": 500,
    "period_increase_factor": 2,
}

PEER_SETTINGS: Final[Mapping[str, Any]] = {
    "mode": "peer",
    "scouting/multicast/enabled": False,
    "connect/exit_on_failure": False,
    "connect/retry": CONNECT_RETRY,
}
"""Key path → JSON value, common to the feed, the controller and the emulator."""


def subscriber_settings(connect: Sequence[str]) -> dict[str, Any]:
    """A peer that only connects to ``connect`` (the controller, the emulator).

    It listens nowhere, and ``scouting/delay: 0`` lets the session open at once
    instead of waiting 500 ms for peers (the subscription reaches the feed as
    soon as the link is up).
    """
    return {
        **PEER_SETTINGS,
        "scouting/delay": 0,
        "connect/endpoints": list(connect),
        "listen/endpoints": [],
    }


def endpoint_host(endpoint: str) -> str:
    """The host part of a zenoh locator (``tcp/127.0.0.1:7447`` → ``127.0.0.1``).

    Handles ``proto/host:port``, bracketed IPv6 (``tcp/[::1]:7447``) and the
    ``?``/``#`` metadata and config suffixes zenoh allows.

    Raises:
        ValueError: Not of the form ``proto/address``.
    """
    _, sep, address = endpoint.partition("/")
    if not sep or not address:
        msg = f"not a zenoh endpoint (proto/address): {endpoint!r}"
        raise ValueError(msg)
    address = address.split("?", 1)[0].split("#", 1)[0]
    if address.startswith("["):
        return address[1:].split("]", 1)[0]
    host, _, _port = address.rpartition(":")
    return host or address


def is_loopback_endpoint(endpoint: str) -> bool:
    """Whether a zenoh endpoint only reaches this machine.

    Loopback addresses (127.0.0.0/8, ::1) and ``localhost`` are; unspecified
    addresses (``0.0.0.0``, ``[::]``), other addresses and names are not. Unix
    sockets (``unixsock-stream/…``) are local by nature.
    """
    if endpoint.startswith("unixsock-stream/"):
        return True
    try:
        host = endpoint_host(endpoint)
    except ValueError:
        return False
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
