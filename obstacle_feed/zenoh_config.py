"""The feed's zenoh configuration, built explicitly in code or read from json5.

The embedded settings (:data:`EMBEDDED_SETTINGS`) need no router and no
discovery: a peer that listens on loopback and links only where it is told.
``deploy/zenoh/peer.json5`` writes the same settings down for deployments
(a unit test holds the two equal); ``--zenoh-config FILE`` loads such a file
with :meth:`zenoh.Config.from_file` instead, and ``listen``/``connect`` from
the feed's own config still override its endpoints.

What mattered (docs/architecture.md, "Zenoh: what the code relies on", and the
feed's tests):

* ``scouting/multicast/enabled: false``: multicast scouting is on by default
  and would link any zenoh process on the LAN; endpoints are explicit here.
* ``listen/endpoints``: a peer listens on every interface (``tcp/[::]:0``) by
  default; the feed listens on loopback ``tcp/127.0.0.1:7447`` unless told.
* ``listen/exit_on_failure: true``: a taken port fails ``zenoh.open`` (so the
  feed can say "another feed running?") rather than running unreachable.
* ``connect/retry`` 100 ms doubling to 500 ms: the default backs off to 4 s, so
  a feed started before its peer would wait seconds to link.
* ``transport/link/tx/lease: 1000`` ms (default 10 s): peers notice a frozen
  feed (liveliness token gone) within about a second; a killed one is seen at
  once, as its TCP link closes.
* ``transport/unicast/lowlatency: true`` with ``qos/enabled: false``
  (``lowlatency`` option): the low-latency transport, off by default (its
  gain is within the noise: docs/performance.md, "Zenoh on loopback"). It
  links with peers on the default transport too, and liveliness tokens and
  queries work over it; the integration tests run both ways.
* ``scouting/gossip/enabled`` is left at zenoh's default (on, one hop): two
  peers with explicit endpoints do not need it, but it lets several processes
  that all connect to the feed find each other's listeners.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any, Final

import zenoh

from obstacle_feed.config import TABLE, FeedConfig
from obstacle_feed.errors import ConfigError
from protocol.process.zenoh_settings import PEER_SETTINGS

__all__ = [
    "EMBEDDED_SETTINGS",
    "LOWLATENCY_SETTINGS",
    "build_zenoh_config",
    "endpoints_of",
]

EMBEDDED_SETTINGS: Final[Mapping[str, Any]] = {
    **PEER_SETTINGS,
    "scouting/gossip/enabled": True,
    "listen/exit_on_failure": True,
}
"""Zenoh settings of the feed without a json5 file (key path → JSON value)."""

LOWLATENCY_SETTINGS: Final[Mapping[str, Any]] = {
    "transport/unicast/lowlatency": True,
    "transport/unicast/qos/enabled": False,
}
"""Added when :attr:`FeedConfig.lowlatency` is set."""

_LEASE_KEY: Final = "transport/link/tx/lease"
_MS_PER_S: Final = 1000.0


def _insert(zconfig: zenoh.Config, key: str, value: Any, config_key: str) -> None:
    try:
        zconfig.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise ConfigError(
            config_key, f"zenoh refuses {key} = {value!r}: {exc}"
        ) from None


def build_zenoh_config(config: FeedConfig) -> zenoh.Config:
    """The zenoh configuration the feed opens its session with.

    Args:
        config: The feed's configuration.

    Returns:
        The embedded settings (plus :data:`LOWLATENCY_SETTINGS` and the lease
        as configured) and endpoints, or the json5 file's settings with the
        endpoints overridden where ``config`` sets them.

    Raises:
        ConfigError: The json5 file cannot be read, or zenoh refuses a value
            (e.g. a malformed endpoint).
    """
    if config.zenoh_config is not None:
        try:
            zconfig = zenoh.Config.from_file(config.zenoh_config)
        except (zenoh.ZError, OSError, ValueError) as exc:
            raise ConfigError(
                f"{TABLE}.zenoh_config", f"cannot load {config.zenoh_config}: {exc}"
            ) from None
        listen = config.listen
        connect = config.connect
    else:
        zconfig = zenoh.Config()
        settings = dict(EMBEDDED_SETTINGS)
        if config.lowlatency:
            settings.update(LOWLATENCY_SETTINGS)
        settings[_LEASE_KEY] = round(config.lease_s * _MS_PER_S)
        for key, value in settings.items():
            _insert(zconfig, key, value, TABLE)
        listen = config.resolved_listen
        connect = config.connect or ()
    if listen is not None:
        _insert(zconfig, "listen/endpoints", list(listen), f"{TABLE}.listen")
    if connect is not None:
        _insert(zconfig, "connect/endpoints", list(connect), f"{TABLE}.connect")
    return zconfig


def _json(zconfig: zenoh.Config, key: str) -> Any:
    value = zconfig.get_json(key)
    return json.loads(value) if isinstance(value, str) else value


def endpoints_of(zconfig: zenoh.Config, which: str = "listen") -> list[str]:
    """The ``listen`` or ``connect`` endpoints a configuration will use.

    Args:
        zconfig: A zenoh configuration.
        which: ``"listen"`` or ``"connect"``.

    Returns:
        The endpoints for the configured mode (zenoh allows a per-mode map).
    """
    endpoints = _json(zconfig, f"{which}/endpoints")
    if isinstance(endpoints, Mapping):
        mode = _json(zconfig, "mode") or "peer"
        endpoints = endpoints.get(mode, [])
    if not isinstance(endpoints, Sequence) or isinstance(endpoints, str):
        return []
    return [str(e) for e in endpoints]
