"""Ground truth in a cell of arms: the other arms' true capsules as obstacles.

Theory of operation
-------------------
In a cell (:mod:`protocol.world.cell`) every emulator plays one arm. The
:class:`PeerArmsSource` wraps the emulator's usual obstacle source (the
scenario, the feed, or none) and adds, every tick, the **true** link capsules
of the other arms, so that :class:`robot_emulator.clearance.ClearanceMonitor`
measures arm-arm clearance and counts arm-arm contact exactly as any other
contact. Each emulator therefore needs the others' truth, and gives its own:

* **Out.** At each :meth:`PeerArmsSource.poll` (once per tick, before the
  physics step) the arm's capsules at its current ``actual_q`` (the state the
  last tick produced, from the emulator's own numpy kinematics) are turned
  into the world frame and published on :func:`protocol.wire.keys.arm_truth_key`
  as a :class:`protocol.wire.obstacles.Scene`, one capsule obstacle per link
  capsule with id :func:`protocol.world.cell.arm_obstacle_id` and as velocity the
  backward difference of its centre over the ticks since the last
  publication (the emulator has no point Jacobian; one tick, 2 ms, of lag).
  Every ``truth_every``-th tick (``arm_truth_every``, 2: 250 Hz).
* **In.** The other arms are a :class:`protocol.world.peer_table.PeerTable`, shared
  with the controller's arm link; this module adds its zenoh I/O. One
  ``RingChannel(1)`` subscriber per peer arm, ``try_recv`` once
  per tick (never blocks); a message is decoded, validated and checked to
  come from the arm of its key, and taken if newer (by ``stamp_ns``); its
  capsules are turned into this arm's base frame once, on arrival.
* **Staleness.** The truth keeps the last capsules a peer sent, however old
  (a physical arm is where it was last seen until shown otherwise; a peer
  emulator that stopped leaves its arm where it stood), and reports the
  oldest age it used (``peer_truth_age_max_ms``): a judge of the run can
  see whether the truth was fresh. Before a peer's first message there is
  nothing of it.
* **Arm-arm figures.** The robot's clearance of the last tick lists each
  obstacle's least distance; the peer capsules' ids tell the arm-arm part
  apart, read one tick later (and once more at the summary), so the summary
  adds ``min_arm_clearance_m``, ``arm_contacts`` (episodes) and
  ``arm_contact_ticks`` without a second distance computation.

Opened with its own zenoh session, which listens on this emulator's endpoint
and connects to the other emulators' (every publisher is reached directly;
docs/architecture.md, "Zenoh: what the code relies on").
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Sequence
from typing import Any, Final

import numpy as np
import zenoh

from protocol.process.zenoh_settings import PEER_SETTINGS
from protocol.wire.keys import arm_truth_key
from protocol.wire.obstacles import Obstacle, ObstacleSchemaError, Vec3, encode_scene
from protocol.world.cell import ARM_OBSTACLE_ID_BASE, Cell
from protocol.world.peer_table import Arrival, Peer, PeerTable, capsule_scene
from protocol.world.scenario_file import CellError, load_cell
from robot_emulator.config import EmulatorConfig
from robot_emulator.errors import EmulatorError
from robot_emulator.obstacle_source import ObstacleSource
from robot_emulator.robot import Robot

__all__ = ["PeerArmsSource", "with_peer_arms", "zenoh_peer_config"]

log = logging.getLogger(__name__)

_LOG_INTERVAL_NS: Final = 1_000_000_000
PEER_STALE_S: Final = 1.0
"""A peer's truth older than this is logged (once per episode) [s]."""


def zenoh_peer_config(listen: Sequence[str], connect: Sequence[str]) -> zenoh.Config:
    """A peer listening on ``listen`` and linked to ``connect``; scouting off.

    Raises:
        zenoh.ZError: zenoh refuses a value.
    """
    config = zenoh.Config()
    settings = {
        **PEER_SETTINGS,
        "scouting/delay": 0,
        "listen/endpoints": list(listen),
        "connect/endpoints": list(connect),
    }
    for key, value in settings.items():
        config.insert_json5(key, json.dumps(value))
    return config


class PeerArmsSource:
    """The inner source's obstacles plus the other arms' true capsules.

    Args:
        cell: The cell.
        arm: This emulator's arm in it.
        robot: This emulator's robot (its ``actual_q`` and kinematics).
        inner: The scenario's or feed's source, or None.
        session: An open zenoh session (the caller closes it unless
            ``own_session``).
        own_session: Close ``session`` in :meth:`close`.
        truth_every: Publish the truth every this many ticks (>= 1).

    Raises:
        KeyError: ``arm`` is not in the cell.
    """

    def __init__(
        self,
        cell: Cell,
        arm: str,
        robot: Robot,
        inner: ObstacleSource | None,
        session: zenoh.Session,
        *,
        own_session: bool = False,
        truth_every: int = 2,
    ) -> None:
        self.cell = cell
        self.arm = cell.arm(arm)
        self.robot = robot
        self.inner = inner
        self.kind = "arms" if inner is None else f"{inner.kind}+arms"
        self._start_tick = robot.tick_count + 1 if inner is None else inner.start_tick
        self.dt = robot.dt
        self.truth_every = max(1, truth_every)
        self._session = session
        self._own_session = own_session
        self.key = arm_truth_key(cell.name, arm)
        self._publisher = session.declare_publisher(
            self.key,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        self._table = PeerTable(cell, arm, arm_truth_key)
        self.peers = self._table.peers
        self._subs: dict[str, Any] = {
            peer.arm.name: session.declare_subscriber(
                peer.key, zenoh.handlers.RingChannel(1)
            )
            for peer in self.peers
        }
        self._last_log_ns = {peer.arm.name: 0 for peer in self.peers}
        self.published = 0
        self._previous_centres: np.ndarray[Any, np.dtype[np.float64]] | None = None
        self._previous_tick = 0
        # Arm-arm statistics, from the robot's clearance one tick later.
        self._read_tick = robot.tick_count
        self.min_arm_clearance_m = math.inf
        self.min_arm_clearance_s: float | None = None
        self.arm_contact_ticks = 0
        self.arm_contacts = 0
        self.first_arm_contact_s: float | None = None
        self._in_arm_contact = False
        self._closed = False

    # ------------------------------------------------------------ source API
    @property
    def start_tick(self) -> int | None:
        """The tick at which scenario time is 0 (the inner source's); None: not yet."""
        return self.inner.start_tick if self.inner is not None else self._start_tick

    @start_tick.setter
    def start_tick(self, tick: int | None) -> None:
        self._start_tick = tick
        if self.inner is not None:
            self.inner.start_tick = tick

    def time_s(self, tick: int) -> float:
        """Scenario time of ``tick`` [s] (the inner source's clock)."""
        if self.inner is not None:
            return self.inner.time_s(tick)
        start = self._start_tick
        return 0.0 if start is None else (tick - start) * self.dt

    def poll(self, tick: int) -> Sequence[Obstacle]:
        """Publish this arm's truth, take the peers', and return every obstacle.

        The same sequence object is returned while nothing changed (the
        clearance monitor then reuses its conversion).
        """
        self._read_arm_clearance()
        if (tick - 1) % self.truth_every == 0:
            try:
                self._publish(tick)
            except (zenoh.ZError, ObstacleSchemaError) as exc:  # never stop the robot
                log.warning("arm truth not published: %s", exc)
        now = time.time_ns()
        for peer in self.peers:
            self._take(peer)
            age = peer.age_ns(now)
            if age is not None:
                stale = age > PEER_STALE_S * 1e9 and not peer.stopped
                if stale and not peer.stale:
                    log.warning(
                        "truth of arm %s is %.1f s old; the clearance uses it",
                        peer.arm.name,
                        age / 1e9,
                    )
                peer.stale = stale
        inner = self.inner.poll(tick) if self.inner is not None else ()
        return self._table.obstacles(inner)

    def summary(self) -> dict[str, Any]:
        """The inner source's counters, the arm-arm figures and the peers' truth."""
        self._read_arm_clearance()
        out: dict[str, Any] = {} if self.inner is None else self.inner.summary()
        seen = math.isfinite(self.min_arm_clearance_m)
        out.update(
            {
                "arm": self.arm.name,
                "cell": self.cell.name,
                "min_arm_clearance_m": self.min_arm_clearance_m if seen else None,
                "min_arm_clearance_s": self.min_arm_clearance_s,
                "arm_contacts": self.arm_contacts,
                "arm_contact_ticks": self.arm_contact_ticks,
                "first_arm_contact_s": self.first_arm_contact_s,
                "truth_published": self.published,
                "peer_truth": {
                    p.arm.name: {
                        "received": p.received,
                        "rejected": p.rejected,
                        "age_max_ms": round(p.age_max_ns / 1e6, 3),
                    }
                    for p in self.peers
                },
            }
        )
        return out

    def close(self) -> None:
        """Send the last truth marked stopped, undeclare, close (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self.inner is not None:
            self.inner.close()
        try:
            self._publish(self.robot.tick_count + 1, stopped=True)
        except (zenoh.ZError, ObstacleSchemaError) as exc:
            log.warning("last arm truth not published: %s", exc)
        for entity in (self._publisher, *self._subs.values()):
            try:
                entity.undeclare()
            except zenoh.ZError as exc:
                log.warning("undeclaring failed: %s", exc)
        if self._own_session:
            self._session.close()  # type: ignore[no-untyped-call]

    # ------------------------------------------------------------ internals
    def _publish(self, tick: int, *, stopped: bool = False) -> None:
        segments = self.robot.kinematics.capsule_segments_in_base(self.robot.arm.q)
        centres = np.array([0.5 * (s[0] + s[1]) for s in segments])
        previous = self._previous_centres
        if previous is None or stopped or tick <= self._previous_tick:
            velocities = np.zeros_like(centres)
        else:
            velocities = (centres - previous) / ((tick - self._previous_tick) * self.dt)
        self._previous_centres = centres
        self._previous_tick = tick
        capsules: list[tuple[Vec3, Vec3, float]] = [
            (
                (float(p0[0]), float(p0[1]), float(p0[2])),
                (float(p1[0]), float(p1[1]), float(p1[2])),
                float(radius),
            )
            for p0, p1, radius in segments
        ]
        centre_velocities: list[Vec3] = [
            (float(v[0]), float(v[1]), float(v[2])) for v in velocities
        ]
        scene = capsule_scene(
            self.arm,
            capsules,
            centre_velocities,
            seq=self.published,
            stamp_ns=time.time_ns(),
            t=self.time_s(tick),
            stopped=stopped,
        )
        self._publisher.put(encode_scene(scene))
        self.published += 1

    def _take(self, peer: Peer) -> None:
        sample = self._subs[peer.arm.name].try_recv()
        if sample is None:
            return
        try:
            arrival, error = self._table.receive(peer, sample.payload.to_bytes())
        except Exception as exc:  # whatever a peer sends must not stop the robot
            peer.rejected += 1
            arrival, error = Arrival.REJECTED, exc
        if arrival is Arrival.REJECTED:
            now = time.monotonic_ns()
            if now - self._last_log_ns[peer.arm.name] > _LOG_INTERVAL_NS:
                self._last_log_ns[peer.arm.name] = now
                log.warning(
                    "truth of arm %s rejected (%d so far): %s",
                    peer.arm.name,
                    peer.rejected,
                    error,
                )
        elif arrival is Arrival.FIRST:
            log.info("ground truth: first capsules of arm %s", peer.arm.name)

    def _read_arm_clearance(self) -> None:
        """Fold the last tick's arm-arm clearance into the statistics (once)."""
        robot = self.robot
        if robot.tick_count == self._read_tick:
            return
        self._read_tick = robot.tick_count
        clearance = robot.clearance
        distance = math.inf
        for oid, d in zip(
            clearance.obstacle_ids, clearance.obstacle_min_m, strict=True
        ):
            if oid >= ARM_OBSTACLE_ID_BASE and d < distance:
                distance = d
        if not math.isfinite(distance):
            return
        t = robot.obstacle_time_s
        if distance < self.min_arm_clearance_m:
            self.min_arm_clearance_m = distance
            self.min_arm_clearance_s = t
        if distance <= 0.0:
            self.arm_contact_ticks += 1
            if not self._in_arm_contact:
                self._in_arm_contact = True
                self.arm_contacts += 1
                if self.first_arm_contact_s is None:
                    self.first_arm_contact_s = t
        else:
            self._in_arm_contact = False


def with_peer_arms(
    config: EmulatorConfig, robot: Robot, inner: ObstacleSource | None
) -> ObstacleSource | None:
    """``inner`` wrapped in a :class:`PeerArmsSource` if ``config`` names a cell.

    Raises:
        EmulatorError: The cell cannot be loaded, has no such arm, or the
            zenoh session cannot be opened.
    """
    if config.cell_file is None or config.arm is None:
        return inner
    try:
        cell = load_cell(config.cell_file)
        cell.arm(config.arm)
    except (CellError, KeyError) as exc:
        raise EmulatorError(f"cell: {exc}") from None
    try:
        session = zenoh.open(zenoh_peer_config(config.arm_listen, config.arm_connect))
    except zenoh.ZError as exc:
        raise EmulatorError(f"cannot open the arm truth session: {exc}") from None
    try:
        source = PeerArmsSource(
            cell,
            config.arm,
            robot,
            inner,
            session,
            own_session=True,
            truth_every=config.arm_truth_every,
        )
    except BaseException:
        session.close()  # type: ignore[no-untyped-call]
        raise
    log.info(
        "ground truth: arm %s of cell %s, the true capsules of %s as obstacles",
        config.arm,
        cell.name,
        ", ".join(p.arm.name for p in source.peers) or "no other arm",
    )
    return source
