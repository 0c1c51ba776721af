"""The feed's configuration: defaults in code, then a TOML table, then flags.

Loading order, as in :mod:`robot_emulator.config`: the dataclass defaults, the
``[obstacle_feed]`` table of a deployment file (``deploy/config/*.toml``), the
``--set key=value`` items, then the named flags; one loader and one rule for
every value (:mod:`protocol.process.config`; reference: ``docs/configuration.md``).
Zenoh's own settings live in a json5 file (``zenoh_config``) or, by default, in
:mod:`obstacle_feed.zenoh_config`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from obstacle_feed.errors import ConfigError
from protocol.process.config import ConfigError as SharedConfigError
from protocol.process.config import load_config as load_layered
from protocol.process.realtime import MAX_PRIORITY, cpus_problem
from protocol.wire.keys import DEFAULT_CELL, scene_key
from protocol.world.scenario import FEED_RATE_MAX_HZ, FEED_RATE_MIN_HZ

__all__ = ["DEFAULT_LISTEN", "TABLE", "FeedConfig", "load_config"]

TABLE: Final = "obstacle_feed"
DEFAULT_LISTEN: Final = ("tcp/127.0.0.1:7447",)
"""Loopback only: other machines need an explicit ``listen`` (zenoh's 7447)."""
_ENDPOINT: Final = re.compile(r"^[a-z][a-z0-9-]*/\S+$")
_MIN_LEASE_S: Final = 0.1


@dataclass(frozen=True, slots=True)
class FeedConfig:
    """Everything the obstacle feed process needs.

    Attributes:
        scenario: Shipped scenario name or path of a scenario TOML file.
        rate_hz: Publishing rate [Hz] in [1, 500]; ``None`` takes the
            scenario's ``feed_rate_hz``.
        start_at_ns: Wall-clock instant of scenario time 0,
            ``time.time_ns()`` epoch [ns]; ``None`` is the moment the feed
            starts. A launcher passes the same value to every process.
        duration_s: Stop when the scenario clock reaches this [s]; 0 runs
            until a signal; ``None`` is the scenario's duration plus 1 s.
        listen: Zenoh endpoints to listen on; ``None`` is
            :data:`DEFAULT_LISTEN`, or the zenoh config file's when one is
            given.
        connect: Zenoh endpoints to connect to; ``None`` is none, or the zenoh
            config file's when one is given.
        cell: Key-expression cell (``swerve/<cell>/...``), see
            :mod:`protocol.wire.keys`.
        zenoh_config: A zenoh json5 file (``deploy/zenoh/peer.json5``) used
            instead of the embedded settings; ``listen`` and ``connect`` still
            override its endpoints.
        lowlatency: Zenoh's low-latency unicast transport (QoS off) with the
            embedded settings. Off by default: its stream to a subscriber
            died silently after process stalls, for a latency gain within the
            noise (docs/reliability.md, "Zenoh's low-latency transport is
            off").
        lease_s: Zenoh link lease with the embedded settings [s]: how soon
            peers notice a frozen feed.
        spin_us: Busy-wait before each deadline [µs]; 0 only sleeps.
        rt_priority: ``SCHED_FIFO`` priority of the whole process, 1-99
            (:mod:`protocol.process.realtime`); 0, the default, is the ordinary
            scheduler: a scene is stale only after ``stale_after_s`` (100 ms),
            fifty times the loop's deadline, and under ``SCHED_FIFO`` the
            feed's zenoh session once hung on close (docs/configuration.md,
            "Real-time scheduling"). Below the controller's if set.
        cpus: CPUs to pin the whole process to, zenoh's threads included
            (:mod:`protocol.process.realtime`); empty: where the kernel
            places it.
        status_interval_s: Period of the status log line [s]; 0 disables it.
        allow_remote: Permit listen endpoints that are not loopback (other
            machines may then publish or subscribe: use the access-controlled
            configs of ``deploy/zenoh``). Checked on the endpoints in force,
            the json5 file's included.
    """

    scenario: str = "case2"
    rate_hz: float | None = None
    start_at_ns: int | None = None
    duration_s: float | None = None
    listen: tuple[str, ...] | None = None
    connect: tuple[str, ...] | None = None
    cell: str = DEFAULT_CELL
    zenoh_config: str | None = None
    lowlatency: bool = False
    lease_s: float = 1.0
    spin_us: int = 0
    rt_priority: int = 0
    cpus: tuple[int, ...] = ()
    status_interval_s: float = 10.0
    allow_remote: bool = False

    def __post_init__(self) -> None:
        if not self.scenario:
            raise ConfigError(f"{TABLE}.scenario", "must not be empty")
        if self.rate_hz is not None and not (
            math.isfinite(self.rate_hz)
            and FEED_RATE_MIN_HZ <= self.rate_hz <= FEED_RATE_MAX_HZ
        ):
            raise ConfigError(
                f"{TABLE}.rate_hz",
                f"must be in [{FEED_RATE_MIN_HZ:g}, {FEED_RATE_MAX_HZ:g}] Hz, "
                f"got {self.rate_hz}",
            )
        if self.start_at_ns is not None and self.start_at_ns < 0:
            raise ConfigError(f"{TABLE}.start_at_ns", "must be >= 0")
        if self.duration_s is not None and not (
            math.isfinite(self.duration_s) and self.duration_s >= 0.0
        ):
            raise ConfigError(f"{TABLE}.duration_s", "must be >= 0 (0 = forever)")
        for key in ("listen", "connect"):
            endpoints = getattr(self, key)
            for endpoint in endpoints or ():
                if not isinstance(endpoint, str) or not _ENDPOINT.match(endpoint):
                    raise ConfigError(
                        f"{TABLE}.{key}",
                        f"not a zenoh endpoint <proto>/<address>: {endpoint!r}",
                    )
        if self.zenoh_config is None and not (self.resolved_listen or self.connect):
            raise ConfigError(
                f"{TABLE}.listen", "listen and connect are both empty: no link"
            )
        try:
            scene_key(self.cell)
        except ValueError as exc:
            raise ConfigError(f"{TABLE}.cell", str(exc)) from None
        if not (math.isfinite(self.lease_s) and self.lease_s >= _MIN_LEASE_S):
            raise ConfigError(f"{TABLE}.lease_s", f"must be >= {_MIN_LEASE_S} s")
        if self.spin_us < 0:
            raise ConfigError(f"{TABLE}.spin_us", "must be >= 0")
        if not 0 <= self.rt_priority <= MAX_PRIORITY:
            raise ConfigError(f"{TABLE}.rt_priority", f"must be 0-{MAX_PRIORITY}")
        if problem := cpus_problem(self.cpus):
            raise ConfigError(f"{TABLE}.cpus", problem)
        if not (math.isfinite(self.status_interval_s) and self.status_interval_s >= 0):
            raise ConfigError(f"{TABLE}.status_interval_s", "must be >= 0")

    @property
    def resolved_listen(self) -> tuple[str, ...]:
        """Listen endpoints with the embedded default applied (no zenoh file)."""
        return DEFAULT_LISTEN if self.listen is None else self.listen


def load_config(
    path: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
    *,
    sets: Sequence[tuple[str, str]] = (),
) -> FeedConfig:
    """Defaults, then ``[obstacle_feed]`` of the TOML file at ``path``, then overrides.

    Args:
        path: A deployment TOML file; only its ``[obstacle_feed]`` table is read.
        overrides: Typed values of the named flags.
        sets: ``--set`` items as ``(key, text)``, read by the text rule.

    Returns:
        The validated configuration.

    Raises:
        ConfigError: An unreadable file, an unknown key or an invalid value
            (names the dotted key).
    """
    try:
        return load_layered(FeedConfig, TABLE, path, overrides, sets=sets)
    except SharedConfigError as exc:
        where = f" ({exc.source})" if exc.source else ""
        raise ConfigError(exc.key, exc.reason + where) from None
