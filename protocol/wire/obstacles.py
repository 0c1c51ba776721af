"""The obstacle feed's message schema (msgpack), versioned; the only place coding it.

A :class:`Scene` is what the obstacle feed publishes: every obstacle it knows at
one instant, with a sequence number and timestamps. All geometry is in the robot
base frame, SI units.

Wire layout (msgpack, ``schema_version`` 1): a map
``{"v": 1, "seq": int, "stamp_ns": int, "t": float, "src": str, "obs": [...]}``
where each obstacle is the array
``[id, shape, [x, y, z], [qx, qy, qz, qw], [size...], [vx, vy, vz]]``.
Arrays rather than maps keep a scene small and cheap to pack (figures in
docs/performance.md, "Costs of the parts").

Decoding validates everything a hostile or broken publisher could get wrong:
schema version, types, counts, finiteness, unit quaternions, positive sizes and
the message size. A rejected message raises :class:`ObstacleSchemaError` with
the reason; nothing of it is returned.
"""

from __future__ import annotations

import enum
import math
import reprlib
from dataclasses import dataclass
from typing import Any, Final

import msgpack

__all__ = [
    "MAX_MESSAGE_BYTES",
    "MAX_OBSTACLES",
    "SCHEMA_VERSION",
    "SIZE_FIELDS",
    "Obstacle",
    "ObstacleSchemaError",
    "Scene",
    "Shape",
    "brief",
    "decode_scene",
    "encode_scene",
]

SCHEMA_VERSION: Final = 1
MAX_OBSTACLES: Final = 256
MAX_MESSAGE_BYTES: Final = 64 * 1024
MAX_COORDINATE_M: Final = 100.0
"""Positions, sizes and speeds beyond this are refused as nonsense [m, m/s]."""
_QUATERNION_TOLERANCE: Final = 1e-6

Vec3 = tuple[float, float, float]
Quaternion = tuple[float, float, float, float]


class Shape(enum.StrEnum):
    """Obstacle primitives."""

    SPHERE = "sphere"
    CAPSULE = "capsule"
    BOX = "box"


SIZE_FIELDS: Final[dict[Shape, tuple[str, ...]]] = {
    Shape.SPHERE: ("radius",),
    Shape.CAPSULE: ("radius", "half_length"),
    Shape.BOX: ("half_x", "half_y", "half_z"),
}
"""What ``Obstacle.size`` holds per shape [m]. A capsule's axis is its local z;
a box's half extents are along its local axes."""


class ObstacleSchemaError(ValueError):
    """A scene message that does not follow the schema; ``reason`` says why."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class Obstacle:
    """One obstacle at one instant.

    Attributes:
        id: Stable identifier within the feed.
        shape: Its primitive.
        position: Centre in the robot base frame [m].
        orientation: Unit quaternion ``(x, y, z, w)`` of the obstacle frame in
            the base frame.
        size: Per :data:`SIZE_FIELDS` [m].
        velocity: Linear velocity of the centre in the base frame [m/s].
    """

    id: int
    shape: Shape
    position: Vec3
    orientation: Quaternion = (0.0, 0.0, 0.0, 1.0)
    size: tuple[float, ...] = (0.05,)
    velocity: Vec3 = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        _validate_obstacle(self)

    @property
    def speed(self) -> float:
        """Magnitude of :attr:`velocity` [m/s]."""
        vx, vy, vz = self.velocity
        return math.sqrt(vx * vx + vy * vy + vz * vz)


@dataclass(frozen=True, slots=True)
class Scene:
    """Everything the feed knows at one instant.

    Attributes:
        seq: Increments by one per published scene.
        stamp_ns: When the scene was sampled, ``time.time_ns()`` of the publisher
            (wall clock, so that processes on other machines can compare it).
        scenario_time_s: The scenario clock at sampling [s].
        obstacles: The obstacles, ids unique.
        source: Who published it (scenario name or sensor).
    """

    seq: int
    stamp_ns: int
    scenario_time_s: float
    obstacles: tuple[Obstacle, ...]
    source: str = ""

    def __post_init__(self) -> None:
        if len(self.obstacles) > MAX_OBSTACLES:
            raise ObstacleSchemaError(
                f"{len(self.obstacles)} obstacles exceed the limit of {MAX_OBSTACLES}"
            )
        ids = [o.id for o in self.obstacles]
        if len(set(ids)) != len(ids):
            raise ObstacleSchemaError(f"duplicate obstacle ids in {ids}")
        if not math.isfinite(self.scenario_time_s):
            raise ObstacleSchemaError("scenario time is not finite")


# ------------------------------------------------------------------ checks
_BRIEF: Final = reprlib.Repr()
_BRIEF.maxlevel = 3
_BRIEF.maxlist = _BRIEF.maxtuple = _BRIEF.maxdict = 8
_BRIEF.maxstring = _BRIEF.maxother = 60


def brief(value: object) -> str:
    """A short ``repr`` of an untrusted value, for error messages.

    Bounded in depth and length: a plain ``repr`` of a hostile document (a
    list nested a thousand deep, 2048 elements) recurses past Python's limit
    or floods the log line.
    """
    return _BRIEF.repr(value)


def _finite_vector(value: Any, n: int, what: str) -> tuple[float, ...]:
    if not isinstance(value, list | tuple) or len(value) != n:
        raise ObstacleSchemaError(f"{what} must be {n} numbers, got {brief(value)}")
    out = []
    for x in value:
        if isinstance(x, bool) or not isinstance(x, int | float):
            raise ObstacleSchemaError(f"{what} must be numbers, got {brief(value)}")
        f = float(x)
        if not math.isfinite(f):
            raise ObstacleSchemaError(f"{what} is not finite: {brief(value)}")
        if abs(f) > MAX_COORDINATE_M:
            raise ObstacleSchemaError(
                f"{what} beyond {MAX_COORDINATE_M}: {brief(value)}"
            )
        out.append(f)
    return tuple(out)


def _validate_obstacle(o: Obstacle) -> None:
    if isinstance(o.id, bool) or not isinstance(o.id, int) or not 0 <= o.id < 2**31:
        raise ObstacleSchemaError(
            f"obstacle id must be an int in [0, 2^31): {brief(o.id)}"
        )
    try:
        shape = Shape(o.shape)
    except ValueError:
        raise ObstacleSchemaError(f"unknown shape {brief(o.shape)}") from None
    _finite_vector(o.position, 3, f"obstacle {o.id} position")
    _finite_vector(o.velocity, 3, f"obstacle {o.id} velocity")
    quat = _finite_vector(o.orientation, 4, f"obstacle {o.id} orientation")
    norm = math.sqrt(sum(q * q for q in quat))
    if abs(norm - 1.0) > _QUATERNION_TOLERANCE:
        raise ObstacleSchemaError(
            f"obstacle {o.id} orientation is not a unit quaternion (norm {norm:.6g})"
        )
    fields = SIZE_FIELDS[shape]
    size = _finite_vector(o.size, len(fields), f"obstacle {o.id} {shape} size")
    if any(s <= 0.0 for s in size):
        raise ObstacleSchemaError(f"obstacle {o.id} size must be > 0: {brief(size)}")


# ------------------------------------------------------------------ codec
def encode_scene(scene: Scene) -> bytes:
    """The msgpack bytes of ``scene``."""
    obstacles = [
        [
            o.id,
            str(o.shape),
            list(o.position),
            list(o.orientation),
            list(o.size),
            list(o.velocity),
        ]
        for o in scene.obstacles
    ]
    data: bytes = msgpack.packb(
        {
            "v": SCHEMA_VERSION,
            "seq": scene.seq,
            "stamp_ns": scene.stamp_ns,
            "t": scene.scenario_time_s,
            "src": scene.source,
            "obs": obstacles,
        },
        use_bin_type=True,
    )
    return data


def decode_scene(data: bytes) -> Scene:
    """Decode and validate one scene message.

    Raises:
        ObstacleSchemaError: the message is malformed, of another schema version,
            too large, or holds a value that is not finite or out of range.
    """
    if len(data) > MAX_MESSAGE_BYTES:
        raise ObstacleSchemaError(
            f"message of {len(data)} bytes exceeds {MAX_MESSAGE_BYTES}"
        )
    try:
        doc = msgpack.unpackb(
            data,
            raw=False,
            strict_map_key=True,
            max_array_len=MAX_OBSTACLES * 8,
            max_map_len=16,
            max_str_len=256,
            max_bin_len=0,
            max_ext_len=0,
        )
    except (ValueError, msgpack.UnpackException, TypeError) as exc:
        raise ObstacleSchemaError(f"not a msgpack scene: {exc}") from None
    if not isinstance(doc, dict):
        raise ObstacleSchemaError("a scene must be a map")
    version = doc.get("v")
    # ``type() is int``: True and 1.0 compare equal to 1 but are not version 1.
    if type(version) is not int or version != SCHEMA_VERSION:
        raise ObstacleSchemaError(
            f"schema version {brief(version)}, this build reads {SCHEMA_VERSION}"
        )
    seq, stamp, t, src, obs = (
        doc.get(k) for k in ("seq", "stamp_ns", "t", "src", "obs")
    )
    if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
        raise ObstacleSchemaError(f"seq must be a non-negative int: {brief(seq)}")
    if isinstance(stamp, bool) or not isinstance(stamp, int) or stamp < 0:
        raise ObstacleSchemaError(
            f"stamp_ns must be a non-negative int: {brief(stamp)}"
        )
    if isinstance(t, bool) or not isinstance(t, int | float):
        raise ObstacleSchemaError(f"t must be a number: {brief(t)}")
    if not isinstance(src, str):
        raise ObstacleSchemaError(f"src must be a string: {brief(src)}")
    if not isinstance(obs, list):
        raise ObstacleSchemaError("obs must be an array")
    if len(obs) > MAX_OBSTACLES:
        raise ObstacleSchemaError(f"{len(obs)} obstacles exceed {MAX_OBSTACLES}")
    obstacles = []
    for item in obs:
        if not isinstance(item, list) or len(item) != 6:  # noqa: PLR2004
            raise ObstacleSchemaError(f"an obstacle must be a 6-array: {brief(item)}")
        oid, shape, pos, quat, size, vel = item
        try:
            shape_value = Shape(shape)
        except ValueError:
            raise ObstacleSchemaError(f"unknown shape {brief(shape)}") from None
        obstacles.append(
            Obstacle(
                oid,
                shape_value,
                _finite_vector(pos, 3, "position"),  # type: ignore[arg-type]
                _finite_vector(quat, 4, "orientation"),  # type: ignore[arg-type]
                _finite_vector(size, len(SIZE_FIELDS[shape_value]), "size"),
                _finite_vector(vel, 3, "velocity"),  # type: ignore[arg-type]
            )
        )
    return Scene(seq, stamp, float(t), tuple(obstacles), src)
