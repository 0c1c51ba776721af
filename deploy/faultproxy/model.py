"""What the fault proxy does to each chunk or datagram: the pure part.

No sockets and no clock reads: :class:`DirectionModel` is given each arrival
time and a seeded :class:`random.Random`, and answers with a release time or a
drop. :mod:`deploy.faultproxy.engine` does the I/O and keeps the clock.

Semantics (one model per direction of one connection or UDP session; all times
are integers in nanoseconds from the proxy's origin, settings in ms, s, or a
probability):

* **Delay and jitter.** Each unit gets ``delay_ms + U(-jitter_ms, +jitter_ms)``
  (uniform, as netem's default distribution), clamped at zero, so with
  ``jitter_ms > delay_ms`` the mean delay is above ``delay_ms``.
* **UDP** (``Transport.UDP``): datagrams are independent. Each one is dropped
  with probability ``loss`` or released at its own time, so jitter larger than
  the inter-arrival time reorders them, as on a real network.
* **TCP** (``Transport.TCP``): a chunk is one ``recv()`` of the byte stream.
  Order is preserved: a chunk is never released before the previous one
  (``release = max(own time, previous release)``), so jitter bunches chunks
  instead of reordering them and the mean added delay is above ``delay_ms``.
  TCP never loses bytes: ``loss`` is the probability that a chunk's segment is
  lost and retransmitted by the kernel, modelled as a hold of ``rto_ms``
  (default 200 ms, Linux's minimum RTO) on top of the delay; everything behind
  it waits too (head-of-line blocking). Fast retransmit would recover sooner
  when more segments follow: set ``rto_ms`` lower to model it.
* **Stalls.** The direction is frozen for ``stall_ms`` every ``stall_every_s``
  (first at ``stall_every_s``) and at each of ``stall_at_s``: nothing is
  released inside a stall window; whatever falls due inside it is released
  when the window ends (UDP datagrams too: a stall delays, it does not drop).
* ``lossless_first``: the first N units of a direction are never dropped or
  retransmitted (delays and stalls still apply). The controller's RTDE setup
  over UDP sends each request once, so this lets a lossy run get past setup.

Both directions may share one :class:`StallSchedule` timing (same settings and
origin), which is what a link outage looks like.
"""

from __future__ import annotations

import bisect
import dataclasses
import enum
import math
import random
from dataclasses import dataclass
from typing import Final

__all__ = [
    "DEFAULT_RTO_MS",
    "Decision",
    "DirectionModel",
    "FaultSettings",
    "StallSchedule",
    "Transport",
]

DEFAULT_RTO_MS: Final = 200.0
"""Linux's minimum retransmission timeout (``TCP_RTO_MIN``) [ms]."""
_NS_PER_MS: Final = 1_000_000
_NS_PER_S: Final = 1_000_000_000


class Transport(enum.StrEnum):
    """What the proxy carries: a byte stream or datagrams."""

    TCP = "tcp"
    UDP = "udp"


@dataclass(frozen=True, slots=True)
class FaultSettings:
    """The faults of one direction.

    Attributes:
        delay_ms: Constant added delay [ms].
        jitter_ms: Half-width of the uniform jitter around ``delay_ms`` [ms].
        loss: Probability in [0, 1] that a unit is lost (UDP: dropped; TCP:
            retransmitted after ``rto_ms``).
        stall_every_s: Period of recurring stalls [s]; 0 = none.
        stall_ms: Length of each stall [ms]; 0 = no stalls at all.
        stall_at_s: Extra one-off stalls starting at these times [s from the
            origin].
        rto_ms: TCP retransmission hold for a lost chunk [ms].
        lossless_first: Units at the start never lost.
    """

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0
    stall_every_s: float = 0.0
    stall_ms: float = 0.0
    stall_at_s: tuple[float, ...] = ()
    rto_ms: float = DEFAULT_RTO_MS
    lossless_first: int = 0

    def __post_init__(self) -> None:
        for name in ("delay_ms", "jitter_ms", "stall_every_s", "stall_ms", "rto_ms"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if not (0.0 <= self.loss <= 1.0):
            raise ValueError(f"loss must be a probability in [0, 1], got {self.loss}")
        if any(not (math.isfinite(t) and t >= 0.0) for t in self.stall_at_s):
            raise ValueError(f"stall_at_s must be finite and >= 0: {self.stall_at_s}")
        if self.stall_every_s and self.stall_ms >= self.stall_every_s * 1e3:
            raise ValueError(
                f"stall_ms ({self.stall_ms}) must be shorter than stall_every_s "
                f"({self.stall_every_s} s): that would be a permanent outage"
            )
        if self.lossless_first < 0:
            raise ValueError(f"lossless_first must be >= 0, got {self.lossless_first}")

    @property
    def active(self) -> bool:
        """Whether any fault is configured (else the proxy forwards at once)."""
        return bool(self.delay_ms or self.jitter_ms or self.loss or self.has_stalls)

    @property
    def has_stalls(self) -> bool:
        """Whether any stall window exists."""
        return self.stall_ms > 0.0 and (
            self.stall_every_s > 0.0 or bool(self.stall_at_s)
        )

    def describe(self) -> str:
        """A short human-readable summary, e.g. ``delay 2+-1 ms, loss 1 %``."""
        parts = []
        if self.delay_ms or self.jitter_ms:
            jitter = f"+-{self.jitter_ms:g}" if self.jitter_ms else ""
            parts.append(f"delay {self.delay_ms:g}{jitter} ms")
        if self.loss:
            parts.append(f"loss {self.loss * 100:g} %")
        if self.has_stalls:
            if self.stall_every_s:
                parts.append(
                    f"stall {self.stall_ms:g} ms every {self.stall_every_s:g} s"
                )
            if self.stall_at_s:
                at = ", ".join(f"{t:g}" for t in self.stall_at_s)
                parts.append(f"stall {self.stall_ms:g} ms at {at} s")
        return ", ".join(parts) or "none"

    def as_dict(self) -> dict[str, object]:
        """JSON-ready fields."""
        out = dataclasses.asdict(self)
        out["stall_at_s"] = list(self.stall_at_s)
        return out


@dataclass(frozen=True, slots=True)
class Decision:
    """What happens to one unit.

    Attributes:
        release_ns: When to send it on [ns from the origin]; None = dropped.
        retransmitted: TCP only: held ``rto_ms`` as a lost segment.
        stalled: Held by a stall window.
    """

    release_ns: int | None
    retransmitted: bool = False
    stalled: bool = False

    @property
    def dropped(self) -> bool:
        """UDP only: the datagram is lost."""
        return self.release_ns is None


class StallSchedule:
    """The stall windows ``[start, start + stall_ms)`` of one direction.

    Args:
        settings: Uses ``stall_every_s``, ``stall_ms`` and ``stall_at_s``.
    """

    def __init__(self, settings: FaultSettings) -> None:
        self.length_ns = round(settings.stall_ms * _NS_PER_MS)
        self.every_ns = round(settings.stall_every_s * _NS_PER_S)
        self.once_ns = sorted(round(t * _NS_PER_S) for t in settings.stall_at_s)
        self.enabled = self.length_ns > 0 and (self.every_ns > 0 or bool(self.once_ns))

    def window_end(self, t_ns: int) -> int | None:
        """End of the latest-ending window containing ``t_ns``; None if in none."""
        if not self.enabled:
            return None
        end: int | None = None
        if self.every_ns:
            k = t_ns // self.every_ns  # period k's window starts at k * every
            if k >= 1 and t_ns < k * self.every_ns + self.length_ns:
                end = k * self.every_ns + self.length_ns
        # One-off windows: those starting at or before t.
        i = bisect.bisect_right(self.once_ns, t_ns)
        for start in self.once_ns[max(0, i - 64) : i]:  # bounded look-back
            if t_ns < start + self.length_ns:
                end = max(end or 0, start + self.length_ns)
        return end

    def hold_until(self, t_ns: int) -> int:
        """The first instant at or after ``t_ns`` outside every window."""
        while (end := self.window_end(t_ns)) is not None:
            t_ns = end  # windows may chain (overlap or touch)
        return t_ns

    def started(self, until_ns: int) -> int:
        """How many windows started at or before ``until_ns``."""
        if not self.enabled:
            return 0
        periodic = until_ns // self.every_ns if self.every_ns and until_ns > 0 else 0
        return periodic + bisect.bisect_right(self.once_ns, until_ns)


class DirectionModel:
    """Release times for the units of one direction.

    Args:
        settings: This direction's faults.
        transport: TCP (ordered, loss = retransmission) or UDP (independent).
        rng: The only source of randomness; seed it for reproducible runs.
    """

    def __init__(
        self, settings: FaultSettings, transport: Transport, rng: random.Random
    ) -> None:
        self.settings = settings
        self.transport = transport
        self.rng = rng
        self.stalls = StallSchedule(settings)
        self._delay_ns = settings.delay_ms * _NS_PER_MS
        self._jitter_ns = settings.jitter_ms * _NS_PER_MS
        self._rto_ns = round(settings.rto_ms * _NS_PER_MS)
        self.last_release_ns = 0
        """TCP: the previous chunk's release (the next one is never earlier)."""
        self.units = 0

    def decide(self, arrival_ns: int) -> Decision:
        """Release time (or drop) of the unit that arrived at ``arrival_ns``."""
        s = self.settings
        self.units += 1
        lost = (
            s.loss > 0.0
            and self.units > s.lossless_first
            and self.rng.random() < s.loss
        )
        if lost and self.transport is Transport.UDP:
            return Decision(None)
        delay = self._delay_ns
        if self._jitter_ns:
            delay += self.rng.uniform(-self._jitter_ns, self._jitter_ns)
        release = arrival_ns + max(0, round(delay))
        if lost:  # TCP: the kernel retransmits after the RTO
            release += self._rto_ns
        # Due inside a window: stalled, even when (TCP) it waits behind a
        # chunk that the same stall already holds to the window's end.
        stalled = self.stalls.window_end(release) is not None
        if self.transport is Transport.TCP:
            release = max(release, self.last_release_ns)
        held = self.stalls.hold_until(release)
        if self.transport is Transport.TCP:
            self.last_release_ns = held
        return Decision(held, retransmitted=lost, stalled=stalled or held != release)
