r"""Cells: several arms in one world frame.

A :class:`Cell` places arms side by side: each :class:`CellArm` has a name, a
normal per-arm scenario (robot, ``q0``, task, duration, all in *that arm's own
base frame*, as every scenario is) and the pose of its base in the cell's
**world frame** (:class:`BasePose`). Each arm's controller publishes its link
capsules in the world frame and treats the other arms' capsules, turned into
its own base frame, as moving obstacles; each emulator does the same with its
true capsules for the ground truth (keys in :mod:`protocol.wire.keys`:
``arm_capsules_key``, ``arm_truth_key``). The payload is the ordinary
:class:`protocol.wire.obstacles.Scene`, with one capsule (or sphere) obstacle per
link capsule, ids from :func:`arm_obstacle_id`, and ``source`` naming the arm
(:func:`arm_source`).

Cells are written as TOML files, read and validated by
:func:`protocol.world.scenario_file.load_cell`; the format is documented for users in
``protocol/world/scenarios/FORMAT.md`` ("Cells"). The shipped ``two_arm_cell.toml``
and its arm scenarios live in ``protocol/world/scenarios/cells/`` (not beside the
scenarios, so that :func:`protocol.world.scenario_file.list_scenarios` keeps listing
scenarios only).

Frames: a base pose is ``T_world_base``: ``p_world = R p_base + t`` with
``R = Rz(yaw) Ry(pitch) Rx(roll)`` of ``base_rpy_deg = [roll, pitch, yaw]``
(fixed axes x, then y, then z: URDF's ``rpy``) and ``t = base_position``.
Quaternions are ``(x, y, z, w)`` as in :mod:`protocol.wire.obstacles`.

Pure data and maths (stdlib only: no numpy, clocks or I/O), like the rest of
:mod:`protocol`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Final

from protocol.wire.obstacles import Obstacle, Quaternion, Shape, Vec3
from protocol.world.scenario import Scenario

__all__ = [
    "ARM_OBSTACLE_ID_BASE",
    "ARM_STOPPED_MARK",
    "MAX_ANGLE_DEG",
    "MAX_ARMS",
    "MAX_ARM_NAME_LENGTH",
    "MAX_CAPSULES_PER_ARM",
    "BasePose",
    "Cell",
    "CellArm",
    "arm_obstacle_id",
    "arm_source",
    "capsule_obstacle",
    "parse_arm_source",
    "quaternion_multiply",
]

MAX_ARMS: Final = 16
"""Arms a cell may hold (ids of :func:`arm_obstacle_id` stay distinct)."""
MAX_CAPSULES_PER_ARM: Final = 256
"""Link capsules per arm that :func:`arm_obstacle_id` can number."""
ARM_OBSTACLE_ID_BASE: Final = 1 << 30
"""Arm capsule ids start here, above any scenario obstacle id of a cell."""
ARM_STOPPED_MARK: Final = ":stopped"
"""Suffix of ``Scene.source`` in an arm's last message: it is at rest, for good."""
MAX_ARM_NAME_LENGTH: Final = 32
"""An arm's name is a zenoh key chunk and travels in every message."""
MAX_ANGLE_DEG: Final = 360.0
"""Base angles beyond this are refused as typos [deg]."""
_SPHERE_AXIS_M: Final = 1e-9
"""A capsule axis shorter than this [m] is published as a sphere."""

Rotation = tuple[Vec3, Vec3, Vec3]
"""A rotation matrix as three rows."""


# ------------------------------------------------------------------ maths
def _rotate(r: Rotation, v: Vec3) -> Vec3:
    return (
        r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
        r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
        r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
    )


def _rotate_transposed(r: Rotation, v: Vec3) -> Vec3:
    return (
        r[0][0] * v[0] + r[1][0] * v[1] + r[2][0] * v[2],
        r[0][1] * v[0] + r[1][1] * v[1] + r[2][1] * v[2],
        r[0][2] * v[0] + r[1][2] * v[1] + r[2][2] * v[2],
    )


def quaternion_multiply(a: Quaternion, b: Quaternion) -> Quaternion:
    """The Hamilton product ``a * b`` of quaternions ``(x, y, z, w)``.

    ``a * b`` rotates by ``b`` first, then by ``a`` (as ``R_a R_b``).
    """
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def _normalised(q: Quaternion) -> Quaternion:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def _quaternion_z_to(u: Vec3) -> Quaternion:
    """The shortest rotation taking ``e_z`` to the unit vector ``u``.

    ``q = normalise(e_z x u, 1 + e_z . u) = normalise(-u_y, u_x, 0, 1 + u_z)``;
    for ``u = -e_z`` (where that vanishes) a half turn about x.
    """
    x, y, z = u
    if z < -1.0 + 1e-12:
        return (1.0, 0.0, 0.0, 0.0)
    return _normalised((-y, x, 0.0, 1.0 + z))


@dataclass(frozen=True, slots=True)
class BasePose:
    r"""Where an arm's base frame sits in the cell's world frame.

    ``p_world = R p_base + t`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` from
    ``rpy_deg = (roll, pitch, yaw)`` [deg] and ``t = position`` [m].

    Attributes:
        position: Base origin in the world frame ``t`` [m].
        rpy_deg: Roll, pitch, yaw about the fixed world x, y, z axes [deg].
        rotation: ``R`` (rows), derived.
        quaternion: ``R`` as a unit quaternion ``(x, y, z, w)``, derived.
    """

    position: Vec3 = (0.0, 0.0, 0.0)
    rpy_deg: Vec3 = (0.0, 0.0, 0.0)
    rotation: Rotation = field(init=False, repr=False, compare=False)
    quaternion: Quaternion = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        roll, pitch, yaw = (math.radians(a) for a in self.rpy_deg)
        cr, sr = math.cos(roll), math.sin(roll)
        cp, sp = math.cos(pitch), math.sin(pitch)
        cy, sy = math.cos(yaw), math.sin(yaw)
        rotation: Rotation = (
            (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
            (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
            (-sp, cp * sr, cp * cr),
        )
        q_roll = (math.sin(roll / 2), 0.0, 0.0, math.cos(roll / 2))
        q_pitch = (0.0, math.sin(pitch / 2), 0.0, math.cos(pitch / 2))
        q_yaw = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
        quaternion = quaternion_multiply(q_yaw, quaternion_multiply(q_pitch, q_roll))
        object.__setattr__(self, "rotation", rotation)
        object.__setattr__(self, "quaternion", quaternion)

    # ------------------------------------------------------------ points
    def point_to_world(self, p_in_base: Vec3) -> Vec3:
        """``R p + t``: a base-frame point in the world frame [m]."""
        x, y, z = _rotate(self.rotation, p_in_base)
        t = self.position
        return (x + t[0], y + t[1], z + t[2])

    def point_to_base(self, p_in_world: Vec3) -> Vec3:
        """``R^T (p - t)``: a world-frame point in the base frame [m]."""
        t = self.position
        return _rotate_transposed(
            self.rotation,
            (p_in_world[0] - t[0], p_in_world[1] - t[1], p_in_world[2] - t[2]),
        )

    def vector_to_world(self, v_in_base: Vec3) -> Vec3:
        """``R v``: a direction or velocity turned into the world frame."""
        return _rotate(self.rotation, v_in_base)

    def vector_to_base(self, v_in_world: Vec3) -> Vec3:
        """``R^T v``: a direction or velocity turned into the base frame."""
        return _rotate_transposed(self.rotation, v_in_world)

    def quaternion_to_world(self, q_in_base: Quaternion) -> Quaternion:
        """``q_R * q``: an orientation in the base frame, seen from the world."""
        return _normalised(quaternion_multiply(self.quaternion, q_in_base))

    def quaternion_to_base(self, q_in_world: Quaternion) -> Quaternion:
        """``conj(q_R) * q``: an orientation in the world frame, seen from the base."""
        x, y, z, w = self.quaternion
        return _normalised(quaternion_multiply((-x, -y, -z, w), q_in_world))

    # ------------------------------------------------------------ obstacles
    def obstacle_to_world(self, o: Obstacle) -> Obstacle:
        """``o`` (base frame) in the world frame: pose and velocity turned."""
        return Obstacle(
            o.id,
            o.shape,
            self.point_to_world(o.position),
            self.quaternion_to_world(o.orientation),
            o.size,
            self.vector_to_world(o.velocity),
        )

    def obstacle_to_base(self, o: Obstacle) -> Obstacle:
        """``o`` (world frame) in this base frame: pose and velocity turned.

        Raises:
            protocol.wire.obstacles.ObstacleSchemaError: The result is beyond the
                schema's coordinate range (an arm 100 m away).
        """
        return Obstacle(
            o.id,
            o.shape,
            self.point_to_base(o.position),
            self.quaternion_to_base(o.orientation),
            o.size,
            self.vector_to_base(o.velocity),
        )


def capsule_obstacle(
    obstacle_id: int,
    p0: Sequence[float],
    p1: Sequence[float],
    radius: float,
    velocity: Sequence[float] = (0.0, 0.0, 0.0),
) -> Obstacle:
    """A link capsule (segment ``p0``-``p1`` swept by ``radius``) as an obstacle.

    The obstacle's centre is the midpoint, its local z axis along
    ``p1 - p0`` (the shortest rotation from ``e_z``), ``half_length`` half
    the segment; a segment shorter than 1 nm becomes a sphere. Whatever frame
    ``p0`` and ``p1`` are in, the obstacle is in.

    Args:
        obstacle_id: Its id (:func:`arm_obstacle_id`).
        p0: First endpoint (3,) [m].
        p1: Second endpoint (3,) [m].
        radius: Capsule radius [m], > 0.
        velocity: Linear velocity of the centre (3,) [m/s].

    Raises:
        protocol.wire.obstacles.ObstacleSchemaError: A value the schema refuses
            (non-finite, out of range, radius <= 0).
    """
    a = (float(p0[0]), float(p0[1]), float(p0[2]))
    b = (float(p1[0]), float(p1[1]), float(p1[2]))
    v = (float(velocity[0]), float(velocity[1]), float(velocity[2]))
    centre = ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2, (a[2] + b[2]) / 2)
    d = (b[0] - a[0], b[1] - a[1], b[2] - a[2])
    length = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    if not length >= _SPHERE_AXIS_M:  # also NaN: the Obstacle refuses it
        return Obstacle(obstacle_id, Shape.SPHERE, centre, size=(radius,), velocity=v)
    axis = (d[0] / length, d[1] / length, d[2] / length)
    return Obstacle(
        obstacle_id,
        Shape.CAPSULE,
        centre,
        _quaternion_z_to(axis),
        (radius, length / 2),
        v,
    )


def arm_obstacle_id(arm_index: int, capsule_index: int) -> int:
    """The obstacle id of capsule ``capsule_index`` of arm ``arm_index``.

    ``ARM_OBSTACLE_ID_BASE + arm_index * MAX_CAPSULES_PER_ARM + capsule_index``:
    distinct across a cell's arms and above any scenario obstacle's id
    (a cell refuses arm scenarios with obstacles), so the ground truth and
    the controllers can tell arm capsules from other obstacles by id.

    Raises:
        ValueError: An index out of range.
    """
    if not 0 <= arm_index < MAX_ARMS:
        raise ValueError(f"arm index must be in [0, {MAX_ARMS}), got {arm_index}")
    if not 0 <= capsule_index < MAX_CAPSULES_PER_ARM:
        raise ValueError(
            f"capsule index must be in [0, {MAX_CAPSULES_PER_ARM}), got {capsule_index}"
        )
    return ARM_OBSTACLE_ID_BASE + arm_index * MAX_CAPSULES_PER_ARM + capsule_index


def arm_source(arm: str, *, stopped: bool = False) -> str:
    """``Scene.source`` of an arm's capsules: its name, marked in its last one."""
    return f"{arm}{ARM_STOPPED_MARK}" if stopped else arm


def parse_arm_source(source: str) -> tuple[str, bool]:
    """``(arm name, stopped)`` from a ``Scene.source`` made by :func:`arm_source`."""
    if source.endswith(ARM_STOPPED_MARK):
        return source[: -len(ARM_STOPPED_MARK)], True
    return source, False


# ------------------------------------------------------------------ cell
@dataclass(frozen=True, slots=True)
class CellArm:
    """One arm of a cell.

    Attributes:
        name: Unique in the cell; a zenoh key chunk (``[A-Za-z0-9_-]``).
        index: Its position in the file (for :func:`arm_obstacle_id`).
        scenario: Its scenario (robot, ``q0``, task), in its own base frame.
        base: Its base pose in the world frame.
    """

    name: str
    index: int
    scenario: Scenario
    base: BasePose

    @property
    def scenario_arg(self) -> str:
        """What to hand a process's ``--scenario`` (the file it was read from)."""
        path = self.scenario.source_path
        assert path is not None  # every arm scenario is loaded from a file
        return path


@dataclass(frozen=True, slots=True)
class Cell:
    """Arms in one world frame (a cell file, loaded).

    Attributes:
        name: Short name (the file's stem unless the file sets ``name``); the
            zenoh key cell of a run (``swerve/<name>/...``).
        description: Free text: what the cell shows.
        arms: The arms, in file order (``arms[i].index == i``).
        source_path: The file it was read from, if any.
    """

    name: str
    description: str
    arms: tuple[CellArm, ...]
    source_path: str | None = None

    @property
    def duration_s(self) -> float:
        """The longest arm scenario [s]."""
        return max(a.scenario.duration_s for a in self.arms)

    def arm(self, name: str) -> CellArm:
        """The arm called ``name``.

        Raises:
            KeyError: No such arm (the message lists the cell's arms).
        """
        for a in self.arms:
            if a.name == name:
                return a
        known = ", ".join(a.name for a in self.arms)
        raise KeyError(f"cell {self.name} has no arm {name!r} (arms: {known})")

    def peers(self, name: str) -> tuple[CellArm, ...]:
        """Every arm but ``name``, in file order.

        Raises:
            KeyError: No such arm.
        """
        self.arm(name)
        return tuple(a for a in self.arms if a.name != name)
