"""The controller's debug/status frames (msgpack), versioned: what the live view draws.

A controller publishes a :class:`DebugFrame` on
:func:`protocol.wire.keys.arm_debug_key` at a low rate (``debug_rate_hz``, 20 Hz
by default, never above :data:`MAX_RATE_HZ`), after the cycle's command went out,
and only while a subscriber is matched: what it believes about its arm (link
capsules at the measured joints), the pairs the safety layer is looking at,
the task's reference and the loop's health. Geometry is in the arm's **base**
frame, SI units; ``base`` places that frame in the world (the identity for a
single arm), so a view of a cell draws every arm in one frame. The obstacles
themselves are not repeated: the view subscribes to the feed's scene
(:func:`protocol.wire.keys.scene_key`).

Wire layout (msgpack, ``v`` 1): a map

``{"v": 1, "arm": str, "seq": int, "stamp_ns": int, "t": float,
"base": [x, y, z, qx, qy, qz, qw], "q": [n], "caps": [[ax, ay, az, bx, by, bz, r], ...],
"tcp": [3], "ref": [3], "pairs": [[rx, ry, rz, ox, oy, oz, d, id], ...],
"d_safe": float, "d_infl": float, "plan": [[x, y, z], ...], "status": {...}}``

* ``caps``: each link capsule's axis end points and radius [m].
* ``pairs``: up to :data:`MAX_PAIRS` robot-obstacle pairs within the influence
  distance, nearest first: the closest point on the link's surface, the
  closest point on the obstacle's surface, the surface distance ``d`` [m]
  (negative: penetration) and the obstacle's feed id.
* ``plan``: the task's reference path sampled over the scenario (TCP positions
  [m]); sent about once a second, empty otherwise.
* ``status``: the numbers of the controller's status line (:data:`STATUS_FIELDS`),
  ``None`` where not known.

Decoding validates what a broken publisher could get wrong (types, counts,
finiteness, size); a rejected frame raises :class:`DebugSchemaError`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Final

import msgpack

from protocol.wire.obstacles import brief

__all__ = [
    "MAX_PAIRS",
    "MAX_RATE_HZ",
    "SCHEMA_VERSION",
    "STATUS_FIELDS",
    "DebugFrame",
    "DebugSchemaError",
    "decode_debug",
    "encode_debug",
]

SCHEMA_VERSION: Final = 1
MAX_RATE_HZ: Final = 30.0
"""The highest debug rate a controller accepts [Hz]: the view never needs more."""
MAX_PAIRS: Final = 16
MAX_CAPSULES: Final = 32
MAX_JOINTS: Final = 16
MAX_PLAN_POINTS: Final = 512
MAX_MESSAGE_BYTES: Final = 64 * 1024

STATUS_FIELDS: Final[Mapping[str, str]] = {
    "hz": "loop rate over the last second [Hz]",
    "latency_p99_us": "robot-side latency p99 over the last second [µs]",
    "compute_p50_us": "state received -> command sent, p50 over the last second [µs]",
    "d_min_m": "the controller's least distance to an obstacle [m]",
    "clearance_m": "the emulator's ground-truth clearance [m] (None: a real arm)",
    "clearance_min_m": "the least ground-truth clearance of the run so far [m]",
    "stale": "the obstacle data are stale (the stale policy holds the arm)",
    "blocked": "the task is held as blocked",
    "filtered": "share of the last second's cycles the safety layer changed, 0-1",
    "infeasible": "cycles the safety layer could not satisfy, so far",
    "misses": "deadline misses so far",
    "cycles": "control cycles so far",
    "duration_s": "the run's length [s]",
}
"""What ``status`` may hold, and its unit."""

Vec3 = tuple[float, float, float]
_IDENTITY: Final = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


class DebugSchemaError(ValueError):
    """A debug frame that does not follow the schema; ``reason`` says why."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class DebugFrame:
    """One controller's view of its arm at one cycle.

    Attributes:
        arm: The arm's name (``arm`` of the key).
        seq: The controller's cycle counter.
        stamp_ns: Wall clock at publication [ns].
        t: Scenario time [s].
        q: Measured joint positions [rad].
        capsules: Link capsules ``(a, b, radius)``, base frame [m].
        tcp: TCP position, base frame [m].
        reference: The task's TCP reference, base frame [m].
        pairs: ``(p_robot, p_obstacle, d, obstacle_id)``, nearest first
            (surface points, base frame [m], distance [m]).
        d_safe: The safety distance [m].
        d_influence: The influence distance [m].
        base: The base frame's pose in the world ``(x, y, z, qx, qy, qz, qw)``.
        plan: The reference path [m] (empty in most frames).
        status: Per :data:`STATUS_FIELDS`.
    """

    arm: str
    seq: int
    stamp_ns: int
    t: float
    q: tuple[float, ...]
    capsules: tuple[tuple[Vec3, Vec3, float], ...]
    tcp: Vec3
    reference: Vec3
    pairs: tuple[tuple[Vec3, Vec3, float, int], ...] = ()
    d_safe: float = 0.02
    d_influence: float = 0.15
    base: tuple[float, ...] = _IDENTITY
    plan: tuple[Vec3, ...] = ()
    status: Mapping[str, float | bool | None] = field(default_factory=dict)


def encode_debug(frame: DebugFrame) -> bytes:
    """The msgpack bytes of ``frame``."""
    data: bytes = msgpack.packb(
        {
            "v": SCHEMA_VERSION,
            "arm": frame.arm,
            "seq": frame.seq,
            "stamp_ns": frame.stamp_ns,
            "t": frame.t,
            "base": list(frame.base),
            "q": list(frame.q),
            "caps": [[*a, *b, r] for a, b, r in frame.capsules],
            "tcp": list(frame.tcp),
            "ref": list(frame.reference),
            "pairs": [[*pr, *po, d, oid] for pr, po, d, oid in frame.pairs],
            "d_safe": frame.d_safe,
            "d_infl": frame.d_influence,
            "plan": [list(p) for p in frame.plan],
            "status": dict(frame.status),
        },
        use_bin_type=True,
    )
    return data


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise DebugSchemaError(f"{what} must be a number: {brief(value)}")
    if not math.isfinite(value):
        raise DebugSchemaError(f"{what} is not finite")
    return float(value)


def _vector(value: Any, n: int, what: str) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != n:
        raise DebugSchemaError(f"{what} must be {n} numbers: {brief(value)}")
    return tuple(_number(v, what) for v in value)


def _rows(value: Any, width: int, limit: int, what: str) -> list[tuple[float, ...]]:
    if not isinstance(value, list):
        raise DebugSchemaError(f"{what} must be an array")
    if len(value) > limit:
        raise DebugSchemaError(f"{len(value)} {what} exceed {limit}")
    return [_vector(row, width, what) for row in value]


def _status(value: Any) -> dict[str, float | bool | None]:
    if not isinstance(value, dict):
        raise DebugSchemaError("status must be a map")
    out: dict[str, float | bool | None] = {}
    for key, item in value.items():
        if key not in STATUS_FIELDS:
            continue  # a newer publisher's field: ignored, not an error
        if item is None or isinstance(item, bool):
            out[key] = item
        elif isinstance(item, int | float) and not math.isnan(item):
            out[key] = float(item)
        else:
            raise DebugSchemaError(f"status {key} must be a number: {brief(item)}")
    return out


def decode_debug(data: bytes) -> DebugFrame:
    """Decode and validate one debug frame.

    Raises:
        DebugSchemaError: Malformed, of another version, too large, or holding
            a value that is not finite.
    """
    if len(data) > MAX_MESSAGE_BYTES:
        raise DebugSchemaError(
            f"frame of {len(data)} bytes exceeds {MAX_MESSAGE_BYTES}"
        )
    try:
        doc = msgpack.unpackb(
            data,
            raw=False,
            strict_map_key=True,
            max_array_len=MAX_PLAN_POINTS,
            max_map_len=32,
            max_str_len=256,
            max_bin_len=0,
            max_ext_len=0,
        )
    except (ValueError, msgpack.UnpackException, TypeError) as exc:
        raise DebugSchemaError(f"not a msgpack debug frame: {exc}") from None
    if not isinstance(doc, dict):
        raise DebugSchemaError("a debug frame must be a map")
    version = doc.get("v")
    if type(version) is not int or version != SCHEMA_VERSION:
        raise DebugSchemaError(
            f"schema version {brief(version)}, this build reads {SCHEMA_VERSION}"
        )
    arm, seq, stamp = doc.get("arm"), doc.get("seq"), doc.get("stamp_ns")
    if not isinstance(arm, str) or not arm:
        raise DebugSchemaError(f"arm must be a name: {brief(arm)}")
    for name, value in (("seq", seq), ("stamp_ns", stamp)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise DebugSchemaError(f"{name} must be a non-negative int: {brief(value)}")
    q = doc.get("q")
    if not isinstance(q, list) or not 0 < len(q) <= MAX_JOINTS:
        raise DebugSchemaError(f"q must be 1-{MAX_JOINTS} numbers: {brief(q)}")
    caps = _rows(doc.get("caps"), 7, MAX_CAPSULES, "capsules")
    pairs = _rows(doc.get("pairs"), 8, MAX_PAIRS, "pairs")
    plan = _rows(doc.get("plan", []), 3, MAX_PLAN_POINTS, "plan points")

    def vec3(row: tuple[float, ...]) -> Vec3:
        return (row[0], row[1], row[2])

    return DebugFrame(
        arm=arm,
        seq=seq,  # type: ignore[arg-type]
        stamp_ns=stamp,  # type: ignore[arg-type]
        t=_number(doc.get("t"), "t"),
        q=_vector(q, len(q), "q"),
        capsules=tuple((vec3(c), vec3(c[3:6]), c[6]) for c in caps),
        tcp=vec3(_vector(doc.get("tcp"), 3, "tcp")),
        reference=vec3(_vector(doc.get("ref"), 3, "ref")),
        pairs=tuple((vec3(p), vec3(p[3:6]), p[6], int(p[7])) for p in pairs),
        d_safe=_number(doc.get("d_safe"), "d_safe"),
        d_influence=_number(doc.get("d_infl"), "d_infl"),
        base=_vector(doc.get("base"), 7, "base"),
        plan=tuple(vec3(p) for p in plan),
        status=_status(doc.get("status", {})),
    )
