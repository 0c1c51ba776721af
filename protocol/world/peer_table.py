r"""The other arms of a cell, as both processes of an arm keep them: a peer table.

In a cell (:mod:`protocol.world.cell`) each arm's controller
(``controller.arm_link``) and emulator (``robot_emulator.peer_arms``)
publish the arm's link capsules in the world frame and take every other
arm's as obstacles. The two differ in where the capsules come from (the
controller's belief, the emulator's truth) and in their I/O; what they share
is here, pure:

* :func:`capsule_scene`: an arm's capsules (base frame) as the world-frame
  :class:`protocol.wire.obstacles.Scene` that travels.
* :class:`PeerTable`: one :class:`Peer` per other arm, what is known of it.
  :meth:`PeerTable.receive` decodes and validates a message from a peer's
  key, checks it comes from that arm and is newer (by ``stamp_ns``) than the
  one in force, and turns its capsules into this arm's base frame once, on
  arrival; :meth:`PeerTable.obstacles` appends every peer's capsules to the
  owner's other obstacles.

No clocks: ages are computed from the ``now_ns`` the caller passes (wall clock
[ns], the clock of ``Scene.stamp_ns``).
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from protocol.wire.obstacles import (
    Obstacle,
    ObstacleSchemaError,
    Scene,
    Vec3,
    decode_scene,
)
from protocol.world.cell import (
    BasePose,
    Cell,
    CellArm,
    arm_obstacle_id,
    arm_source,
    capsule_obstacle,
    parse_arm_source,
)

__all__ = ["Arrival", "Peer", "PeerTable", "capsule_scene", "obstacles_in_base"]


def capsule_scene(
    arm: CellArm,
    segments: Sequence[tuple[Vec3, Vec3, float]],
    velocities: Sequence[Vec3],
    *,
    seq: int,
    stamp_ns: int,
    t: float = 0.0,
    stopped: bool = False,
) -> Scene:
    """An arm's link capsules as the world-frame scene that travels.

    Args:
        arm: The arm (its index numbers the ids, its base pose turns frames).
        segments: Per capsule ``(p0, p1, radius)``: the segment's endpoints
            in the arm's base frame [m] and the radius [m].
        velocities: Per capsule, its centre's linear velocity, base frame
            axes [m/s].
        seq: Message counter.
        stamp_ns: Wall-clock stamp [ns].
        t: Scenario time [s] (informational).
        stopped: Mark it as the last message of an arm at rest.

    Returns:
        One capsule obstacle per segment (a sphere for a point capsule), id
        :func:`protocol.world.cell.arm_obstacle_id`, pose and velocity in the world
        frame; ``source`` from :func:`protocol.world.cell.arm_source`.

    Raises:
        protocol.wire.obstacles.ObstacleSchemaError: A value the schema refuses.
    """
    base = arm.base
    obstacles = tuple(
        capsule_obstacle(
            arm_obstacle_id(arm.index, k),
            base.point_to_world(p0),
            base.point_to_world(p1),
            radius,
            base.vector_to_world(v),
        )
        for k, ((p0, p1, radius), v) in enumerate(
            zip(segments, velocities, strict=True)
        )
    )
    return Scene(seq, stamp_ns, t, obstacles, arm_source(arm.name, stopped=stopped))


def obstacles_in_base(scene: Scene, base: BasePose) -> tuple[Obstacle, ...]:
    """A peer's world-frame capsules in the base frame ``base`` (this arm's).

    Raises:
        protocol.wire.obstacles.ObstacleSchemaError: A converted obstacle is out of
            the schema's range.
    """
    return tuple(base.obstacle_to_base(o) for o in scene.obstacles)


class Arrival(enum.Enum):
    """What :meth:`PeerTable.receive` made of a message."""

    FIRST = "first"
    """The peer's first message: taken."""
    NEWER = "newer"
    """Newer than the one in force: taken."""
    OUT_OF_ORDER = "out_of_order"
    """Not newer than the one in force (by ``stamp_ns``): ignored."""
    REJECTED = "rejected"
    """Not a valid scene of this peer: ignored, counted."""


@dataclass
class Peer:
    """What is known of one other arm.

    Attributes:
        arm: The arm.
        key: The zenoh key its capsules arrive on.
        scene: The message in force (world frame), None before the first.
        obstacles: Its capsules in the owner's base frame.
        stopped: Its message in force says it is at rest for good.
        received: Messages taken.
        rejected: Messages refused as invalid.
        out_of_order: Valid messages ignored as not newer.
        stale: The owner's staleness verdict, kept to log changes only.
        age_max_ns: Oldest age of its message in force the owner used [ns].
    """

    arm: CellArm
    key: str
    scene: Scene | None = None
    obstacles: tuple[Obstacle, ...] = ()
    stopped: bool = False
    received: int = 0
    rejected: int = 0
    out_of_order: int = 0
    stale: bool = False
    age_max_ns: int = 0

    def age_ns(self, now_ns: int) -> int | None:
        """Age of the message in force at ``now_ns`` [ns], kept in :attr:`age_max_ns`.

        Returns:
            ``now_ns - scene.stamp_ns``, or None before the first message.
        """
        if self.scene is None:
            return None
        age = now_ns - self.scene.stamp_ns
        self.age_max_ns = max(self.age_max_ns, age)
        return age


class PeerTable:
    """Every other arm of a cell, seen from one arm (see module docstring).

    Args:
        cell: The cell.
        arm: The owner's arm in it.
        key: The zenoh key of an arm's messages, ``key(cell_name, arm_name)``
            (:func:`protocol.wire.keys.arm_capsules_key` or ``arm_truth_key``).

    Raises:
        KeyError: ``arm`` is not in the cell.
    """

    def __init__(self, cell: Cell, arm: str, key: Callable[[str, str], str]) -> None:
        self.arm = cell.arm(arm)
        self.peers = [Peer(p, key(cell.name, p.name)) for p in cell.peers(arm)]
        self._others: Sequence[Obstacle] | None = None
        self._merged: tuple[Obstacle, ...] = ()
        self._dirty = True

    def receive(self, peer: Peer, payload: bytes) -> tuple[Arrival, Exception | None]:
        """Take a message that arrived on ``peer``'s key, if valid and newer.

        Args:
            peer: One of :attr:`peers`.
            payload: The encoded scene.

        Returns:
            What became of it, and for :attr:`Arrival.REJECTED` the reason.
        """
        try:
            scene = decode_scene(payload)
            name, stopped = parse_arm_source(scene.source)
            if name != peer.arm.name:
                raise ObstacleSchemaError(
                    f"capsules from {name!r} on the key of {peer.arm.name!r}"
                )
            obstacles = obstacles_in_base(scene, self.arm.base)
        except ObstacleSchemaError as exc:
            peer.rejected += 1
            return Arrival.REJECTED, exc
        if peer.scene is not None and scene.stamp_ns <= peer.scene.stamp_ns:
            peer.out_of_order += 1
            return Arrival.OUT_OF_ORDER, None
        arrival = Arrival.FIRST if peer.scene is None else Arrival.NEWER
        peer.scene = scene
        peer.obstacles = obstacles
        peer.stopped = stopped
        peer.received += 1
        self._dirty = True
        return arrival, None

    def obstacles(self, others: Sequence[Obstacle]) -> tuple[Obstacle, ...]:
        """``others`` followed by every peer's capsules, the owner's base frame.

        The same sequence object is returned while nothing changed (neither
        ``others``, by identity, nor a peer), so that the distance code can
        reuse its conversion.
        """
        if self._dirty or others is not self._others:
            merged = list(others)
            for peer in self.peers:
                merged.extend(peer.obstacles)
            self._merged = tuple(merged)
            self._others = others
            self._dirty = False
        return self._merged
