r"""Arms in one cell: publish this arm's link capsules, take the others' as obstacles.

The only zenoh code in the controller besides :mod:`controller.obstacle_subscriber`.

Theory of operation
-------------------
A cell (:mod:`protocol.world.cell`) places several arms in one world frame. Each
arm's controller runs an :class:`ArmLink` beside its obstacle subscriber, with
its own zenoh session: it **listens** on its own endpoint and **connects** to
every other arm's (peers linked only through a third peer receive nothing, so
every publisher is reached directly: docs/architecture.md, "Zenoh: what the
code relies on").

* **Out.** Every ``publish_every``-th cycle (``arm_publish_every``, 5: 100 Hz
  at 500 Hz, the feed's rate) :meth:`ArmLink.cycle` places the arm's capsules at the
  *measured* joint positions ``q`` with its own :class:`RobotModel` (not the
  strategy's, which it never touches), turns them into the world frame and
  publishes them as a :class:`protocol.wire.obstacles.Scene` on
  :func:`protocol.wire.keys.arm_capsules_key`: one capsule obstacle per link
  capsule (a sphere for a point capsule), id
  :func:`protocol.world.cell.arm_obstacle_id`, ``source`` the arm's name, and as
  velocity the capsule centre's linear velocity ``J_0p(c) qd`` from the
  point Jacobian at the measured ``q`` and ``qd`` (no finite differences: no
  lag, no noise), in the world frame. ``stamp_ns`` is the wall clock.
* **In.** The other arms are a :class:`protocol.world.peer_table.PeerTable`, shared
  with the emulator's ground truth; this module adds its zenoh I/O and its
  staleness policy. One ``RingChannel(1)`` subscriber per peer arm, polled with
  ``try_recv`` once per cycle (never blocks). A message is decoded and
  validated (:func:`protocol.wire.obstacles.decode_scene`), must come from the arm
  whose key it arrived on, and must be newer than the one in force (by
  ``stamp_ns``); its obstacles are turned into this arm's base frame once,
  on arrival. :meth:`ArmLink.obstacles` appends them to the feed's
  obstacles (ids above any scenario id, so they never clash).
* **Staleness.** The same policy as the feed's: a peer whose capsules are
  older than ``stale_after_s``, or that has sent none, makes the data
  stale, and :meth:`ArmLink.cycle` returns an age over the limit (or None)
  so that the app's stale policy brings the arm to rest, and resumes when
  the peer is back. One exception: a peer that *said it stopped* (its last
  message is marked :func:`protocol.world.cell.arm_source` ``stopped=True``,
  sent when its scenario ended with the arm brought to rest) keeps its last
  capsules in force for good, as a static obstacle: an arm at rest whose
  controller has gone is where it stopped.

With ``avoid_arms = false`` (the control experiment) the arm still publishes,
but subscribes to nothing and adds no obstacles.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Sequence
from typing import Any, Final

import numpy as np
import numpy.typing as npt
import zenoh

from controller.config import ControllerConfig
from controller.errors import ControllerError
from controller.model import RobotModel
from protocol.process.zenoh_settings import PEER_SETTINGS
from protocol.wire.keys import arm_capsules_key
from protocol.wire.obstacles import (
    Obstacle,
    ObstacleSchemaError,
    Scene,
    Vec3,
    encode_scene,
)
from protocol.world.cell import Cell, CellArm
from protocol.world.peer_table import Arrival, Peer, PeerTable, capsule_scene
from protocol.world.robots import RobotDescription
from protocol.world.scenario_file import CellError, load_cell

__all__ = ["ArmLink", "arm_scene", "zenoh_arm_config"]

log = logging.getLogger(__name__)

_LOG_INTERVAL_NS: Final = 1_000_000_000


def zenoh_arm_config(listen: Sequence[str], connect: Sequence[str]) -> zenoh.Config:
    """The arm link's zenoh session: a peer listening on ``listen``, linked to peers.

    Peer mode, multicast scouting off, ``listen/endpoints`` exactly
    ``listen`` and ``connect/endpoints`` exactly ``connect`` (the other
    arms' listen endpoints), connect retry 100-500 ms.

    Raises:
        ControllerError: zenoh refuses a value.
    """
    config = zenoh.Config()
    settings = {
        **PEER_SETTINGS,
        "scouting/delay": 0,
        "listen/endpoints": list(listen),
        "connect/endpoints": list(connect),
    }
    for key, value in settings.items():
        try:
            config.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            raise ControllerError(f"zenoh refuses {key} = {value!r}: {exc}") from None
    return config


def arm_scene(
    model: RobotModel,
    qd: npt.ArrayLike,
    arm: CellArm,
    *,
    seq: int,
    stamp_ns: int,
    t: float = 0.0,
    stopped: bool = False,
) -> Scene:
    """This arm's capsules at the model's current ``q``, world frame.

    Args:
        model: Updated at the measured ``q``.
        qd: Measured joint velocities [rad/s], shape (n,).
        arm: The arm (its index and base pose).
        seq: Message counter.
        stamp_ns: Wall-clock stamp [ns].
        t: Scenario time [s] (informational).
        stopped: Mark it as the last message of an arm at rest.

    Returns:
        One obstacle per capsule: centre, axis, radius and half length, and
        the centre's velocity ``J_0p(c) qd``, all in the world frame.
    """
    velocities = np.asarray(qd, dtype=np.float64)
    segments = model.capsule_segments()
    capsules: list[tuple[Vec3, Vec3, float]] = []
    centre_velocities: list[Vec3] = []
    for k in range(len(segments.radius)):
        p0 = segments.p0[k]
        p1 = segments.p1[k]
        centre = 0.5 * (p0 + p1)
        v = model.point_jacobian(int(segments.link[k]), centre) @ velocities
        capsules.append(
            (
                (float(p0[0]), float(p0[1]), float(p0[2])),
                (float(p1[0]), float(p1[1]), float(p1[2])),
                float(segments.radius[k]),
            )
        )
        centre_velocities.append((float(v[0]), float(v[1]), float(v[2])))
    return capsule_scene(
        arm,
        capsules,
        centre_velocities,
        seq=seq,
        stamp_ns=stamp_ns,
        t=t,
        stopped=stopped,
    )


class ArmLink:
    """This arm's capsules out, the other arms' capsules in (see module docstring).

    Args:
        cell: The cell.
        arm: This arm's name in it.
        description: This arm's robot.
        listen: Zenoh endpoints this link listens on.
        connect: The other arms' listen endpoints.
        stale_after_s: Peer capsules older than this are stale [s].
        publish_every: Publish every this many cycles (>= 1).
        avoid: Take the peers' capsules as obstacles; False only publishes.
        wall_clock: ``time.time_ns``; injectable for tests [ns].

    Raises:
        KeyError: ``arm`` is not in the cell.
    """

    def __init__(
        self,
        cell: Cell,
        arm: str,
        description: RobotDescription,
        *,
        listen: Sequence[str] = (),
        connect: Sequence[str] = (),
        stale_after_s: float = 0.1,
        publish_every: int = 5,
        avoid: bool = True,
        start_at_ns: int | None = None,
        wall_clock: Callable[[], int] = time.time_ns,
    ) -> None:
        self.cell = cell
        self.arm = cell.arm(arm)
        self.key = arm_capsules_key(cell.name, arm)
        self.model = RobotModel.from_description(description)
        self.listen = tuple(listen)
        self.connect = tuple(connect)
        self.stale_ns = int(stale_after_s * 1e9)
        self.publish_every = max(1, publish_every)
        self.avoid = avoid
        self.start_at_ns = start_at_ns
        self._wall = wall_clock
        self._table = PeerTable(cell, arm, arm_capsules_key)
        self.peers = self._table.peers
        self._subs: dict[str, Any] = {}
        self._last_log_ns: dict[str, int] = {p.arm.name: 0 for p in self.peers}
        self.published = 0
        self._cycles = 0
        self._q: npt.NDArray[np.float64] | None = None
        self._qd: npt.NDArray[np.float64] | None = None
        self._session: zenoh.Session | None = None
        self._own_session = False
        self._publisher: Any = None

    @classmethod
    def from_config(
        cls, config: ControllerConfig, description: RobotDescription
    ) -> ArmLink | None:
        """The link ``config`` asks for (``cell_file`` and ``arm``), else None.

        Raises:
            ControllerError: The cell cannot be loaded or has no such arm.
        """
        if config.cell_file is None or config.arm is None:
            return None
        try:
            cell = load_cell(config.cell_file)
            return cls(
                cell,
                config.arm,
                description,
                listen=config.arm_listen,
                connect=config.arm_connect,
                stale_after_s=config.stale_after_s,
                publish_every=config.arm_publish_every,
                avoid=config.avoid_arms,
                start_at_ns=config.start_at_ns,
            )
        except (CellError, KeyError) as exc:
            raise ControllerError(f"arm link: {exc}") from None

    # ------------------------------------------------------------ zenoh
    def open(self, session: zenoh.Session | None = None) -> None:
        """Declare the publisher and the peers' subscribers.

        Args:
            session: Use this session (tests); None opens the link's own with
                :func:`zenoh_arm_config` (closed by :meth:`close`).

        Raises:
            ControllerError: The session cannot be opened.
        """
        if session is None:
            try:
                session = zenoh.open(zenoh_arm_config(self.listen, self.connect))
            except zenoh.ZError as exc:
                raise ControllerError(
                    f"arm link: cannot open a zenoh session: {exc}"
                ) from None
            self._own_session = True
        self._session = session
        self._publisher = session.declare_publisher(
            self.key,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        if self.avoid:
            for peer in self.peers:
                self._subs[peer.arm.name] = session.declare_subscriber(
                    peer.key, zenoh.handlers.RingChannel(1)
                )
        log.info(
            "arm link: %s of cell %s publishes on %s%s",
            self.arm.name,
            self.cell.name,
            self.key,
            (
                "; avoids " + ", ".join(p.arm.name for p in self.peers)
                if self.avoid
                else "; avoidance of the other arms is OFF"
            ),
        )

    def close(self, *, stopped: bool = False) -> None:
        """Send the last message (marked ``stopped`` if so), undeclare, close.

        Safe to call when :meth:`open` was not (or failed), and twice.
        """
        if self._publisher is not None:
            if stopped and self._q is not None:
                self._qd = np.zeros_like(self._q)  # brought to rest
                try:
                    self._publish(stopped=True)
                except (zenoh.ZError, ObstacleSchemaError) as exc:
                    log.warning("arm link: last message not sent: %s", exc)
            self._publisher.undeclare()
            self._publisher = None
        for sub in self._subs.values():
            sub.undeclare()
        self._subs.clear()
        if self._own_session and self._session is not None:
            self._session.close()  # type: ignore[no-untyped-call]
        self._session = None

    # ------------------------------------------------------------ per cycle
    def cycle(
        self, q: npt.ArrayLike, qd: npt.ArrayLike, feed_age_ns: int | None
    ) -> int | None:
        """Publish (every ``publish_every``-th call) and take the peers' news.

        Args:
            q: Measured joint positions [rad].
            qd: Measured joint velocities [rad/s].
            feed_age_ns: The feed scene's age [ns] (None: none yet).

        Returns:
            The age that decides staleness [ns]: the oldest of the feed's and
            each live peer's (a peer that said it stopped does not count);
            None if the feed or a live peer has sent nothing yet.
        """
        self._q = np.asarray(q, dtype=np.float64)
        self._qd = np.asarray(qd, dtype=np.float64)
        if self._publisher is not None and self._cycles % self.publish_every == 0:
            self._publish(stopped=False)
        self._cycles += 1
        if not self.avoid:
            return feed_age_ns
        now = self._wall()
        age = feed_age_ns
        missing = feed_age_ns is None
        for peer in self.peers:
            self._poll(peer)
            if peer.stopped:
                continue
            peer_age = peer.age_ns(now)
            self._note_stale(peer, peer_age)
            if peer_age is None:
                missing = True
                continue
            if age is None or peer_age > age:
                age = peer_age
        return None if missing else age

    def obstacles(self, feed_obstacles: tuple[Obstacle, ...]) -> tuple[Obstacle, ...]:
        """The feed's obstacles followed by the peers' capsules, this base frame.

        The same sequence object is returned while nothing changed, so the
        distance code can reuse its conversion.
        """
        if not self.avoid:
            return feed_obstacles
        return self._table.obstacles(feed_obstacles)

    # ------------------------------------------------------------ internals
    def _publish(self, *, stopped: bool) -> None:
        assert self._q is not None and self._qd is not None
        self.model.update(self._q)
        now = self._wall()
        t = 0.0 if self.start_at_ns is None else (now - self.start_at_ns) / 1e9
        scene = arm_scene(
            self.model,
            self._qd,
            self.arm,
            seq=self.published,
            stamp_ns=now,
            t=t,
            stopped=stopped,
        )
        self._publisher.put(encode_scene(scene))
        self.published += 1

    def _poll(self, peer: Peer) -> None:
        sub = self._subs.get(peer.arm.name)
        if sub is None:
            return
        sample = sub.try_recv()
        if sample is None:
            return
        was_stopped = peer.stopped
        arrival, error = self._table.receive(peer, sample.payload.to_bytes())
        if arrival is Arrival.REJECTED:
            now = time.monotonic_ns()
            if now - self._last_log_ns[peer.arm.name] > _LOG_INTERVAL_NS:
                self._last_log_ns[peer.arm.name] = now
                log.warning(
                    "arm link: capsules of %s rejected (%d so far): %s",
                    peer.arm.name,
                    peer.rejected,
                    error,
                )
            return
        if arrival is Arrival.OUT_OF_ORDER:
            return
        if arrival is Arrival.FIRST:
            log.info(
                "arm link: first capsules of %s (%d)",
                peer.arm.name,
                len(peer.obstacles),
            )
        if peer.stopped and not was_stopped:
            log.info(
                "arm link: %s stopped; its last capsules stay in force", peer.arm.name
            )

    def _note_stale(self, peer: Peer, age_ns: int | None) -> None:
        stale = age_ns is None or age_ns > self.stale_ns
        if stale and not peer.stale and peer.received:
            log.warning(
                "arm link: capsules of %s stale (%s)",
                peer.arm.name,
                "none" if age_ns is None else f"age {age_ns / 1e6:.0f} ms",
            )
        elif not stale and peer.stale:
            log.info("arm link: capsules of %s fresh again", peer.arm.name)
        peer.stale = stale

    def summary(self) -> dict[str, Any]:
        """What the link did, JSON-ready."""
        return {
            "arm": self.arm.name,
            "cell": self.cell.name,
            "avoid_arms": self.avoid,
            "capsules_published": self.published,
            "peers": {
                p.arm.name: {
                    "received": p.received,
                    "rejected": p.rejected,
                    "out_of_order": p.out_of_order,
                    "stopped": p.stopped,
                    "age_max_ms": round(p.age_max_ns / 1e6, 3),
                }
                for p in self.peers
            },
        }
