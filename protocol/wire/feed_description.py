"""The obstacle feed's self-description (msgpack), answered on its queryable.

A client that joins late, or wants to check what it is listening to, queries
:func:`protocol.wire.keys.describe_key` and gets one :class:`FeedDescription`: which
scenario the feed plays, at what rate, on which clock, and the last scene it
published (so the client has the world at once, without waiting for the next
put).

Wire layout (msgpack, ``schema_version`` 1): a map
``{"v": 1, "scenario": str, "rate_hz": float, "start_at_ns": int,
"duration_s": float, "overruns": int, "seq": int | nil, "scene": bin | nil}``
where ``scene`` holds the bytes of :func:`protocol.wire.obstacles.encode_scene` and
``seq`` repeats its sequence number (``nil`` before the first scene).

Decoding validates every field and the embedded scene; a rejected message
raises :class:`protocol.wire.obstacles.ObstacleSchemaError`, as for scenes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Final

import msgpack

from protocol.wire.obstacles import (
    MAX_MESSAGE_BYTES,
    ObstacleSchemaError,
    Scene,
    brief,
    decode_scene,
    encode_scene,
)

__all__ = [
    "DESCRIPTION_VERSION",
    "FeedDescription",
    "decode_description",
    "encode_description",
]

DESCRIPTION_VERSION: Final = 1
_MAX_BYTES: Final = MAX_MESSAGE_BYTES + 1024
"""A description is a scene plus a few fields [bytes]."""
_MAX_STRING: Final = 256
_KEYS: Final = frozenset(
    (
        "v",
        "scenario",
        "rate_hz",
        "start_at_ns",
        "duration_s",
        "overruns",
        "seq",
        "scene",
    )
)


@dataclass(frozen=True, slots=True)
class FeedDescription:
    """What a running obstacle feed says about itself.

    Attributes:
        scenario: Name of the scenario it plays (``Scene.source``).
        rate_hz: Its publishing rate [Hz], > 0.
        start_at_ns: Wall-clock instant of scenario time 0,
            ``time.time_ns()`` epoch [ns]; scenario time is
            ``(time.time_ns() - start_at_ns) / 1e9`` [s].
        duration_s: Scenario time at which it stops by itself [s]; 0 = never.
        overruns: Ticks so far that ran past the next deadline.
        scene: The last scene published, or ``None`` before the first.
    """

    scenario: str
    rate_hz: float
    start_at_ns: int
    duration_s: float
    overruns: int
    scene: Scene | None

    def __post_init__(self) -> None:
        if not self.scenario or len(self.scenario) > _MAX_STRING:
            raise ObstacleSchemaError(
                f"scenario name must be 1 to {_MAX_STRING} characters"
            )
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise ObstacleSchemaError(f"rate_hz must be > 0: {brief(self.rate_hz)}")
        if not (math.isfinite(self.duration_s) and self.duration_s >= 0.0):
            raise ObstacleSchemaError(
                f"duration_s must be >= 0: {brief(self.duration_s)}"
            )
        if self.start_at_ns < 0 or self.overruns < 0:
            raise ObstacleSchemaError("start_at_ns and overruns must be >= 0")

    @property
    def seq(self) -> int | None:
        """Sequence number of :attr:`scene`, ``None`` before the first."""
        return None if self.scene is None else self.scene.seq


def encode_description(description: FeedDescription) -> bytes:
    """The msgpack bytes of ``description`` (the scene embedded as bytes)."""
    scene = description.scene
    data: bytes = msgpack.packb(
        {
            "v": DESCRIPTION_VERSION,
            "scenario": description.scenario,
            "rate_hz": float(description.rate_hz),
            "start_at_ns": description.start_at_ns,
            "duration_s": float(description.duration_s),
            "overruns": description.overruns,
            "seq": description.seq,
            "scene": None if scene is None else encode_scene(scene),
        },
        use_bin_type=True,
    )
    return data


def _int(doc: dict[str, Any], key: str) -> int:
    value = doc.get(key)
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ObstacleSchemaError(f"{key} must be a non-negative int: {brief(value)}")
    return value


def _float(doc: dict[str, Any], key: str) -> float:
    value = doc.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ObstacleSchemaError(f"{key} must be a number: {brief(value)}")
    return float(value)


def decode_description(data: bytes) -> FeedDescription:
    """Decode and validate a feed description, including its scene.

    Raises:
        ObstacleSchemaError: The message is malformed, of another version,
            too large, holds an invalid field or scene, or a ``seq`` that
            disagrees with its scene.
    """
    if len(data) > _MAX_BYTES:
        raise ObstacleSchemaError(
            f"description of {len(data)} bytes exceeds {_MAX_BYTES}"
        )
    try:
        doc = msgpack.unpackb(
            data,
            raw=False,
            strict_map_key=True,
            max_array_len=0,
            max_map_len=len(_KEYS),
            max_str_len=_MAX_STRING,
            max_bin_len=MAX_MESSAGE_BYTES,
            max_ext_len=0,
        )
    except (ValueError, msgpack.UnpackException, TypeError) as exc:
        raise ObstacleSchemaError(f"not a msgpack feed description: {exc}") from None
    if not isinstance(doc, dict):
        raise ObstacleSchemaError("a feed description must be a map")
    version = doc.get("v")
    # ``type() is int``: True and 1.0 compare equal to 1 but are not version 1.
    if type(version) is not int or version != DESCRIPTION_VERSION:
        raise ObstacleSchemaError(
            f"description version {brief(version)}, "
            f"this build reads {DESCRIPTION_VERSION}"
        )
    unknown = set(doc) - _KEYS
    if unknown:
        raise ObstacleSchemaError(
            f"unknown keys in feed description: {sorted(unknown)}"
        )
    scenario = doc.get("scenario")
    if not isinstance(scenario, str):
        raise ObstacleSchemaError(f"scenario must be a string: {brief(scenario)}")
    raw_scene = doc.get("scene")
    seq = doc.get("seq")
    scene: Scene | None
    if raw_scene is None:
        scene = None
        if seq is not None:
            raise ObstacleSchemaError(f"seq {brief(seq)} without a scene")
    elif isinstance(raw_scene, bytes):
        scene = decode_scene(raw_scene)
        if type(seq) is not int or seq != scene.seq:
            raise ObstacleSchemaError(
                f"seq {brief(seq)} disagrees with the scene's {scene.seq}"
            )
    else:
        raise ObstacleSchemaError("scene must be bytes or nil")
    return FeedDescription(
        scenario=scenario,
        rate_hz=_float(doc, "rate_hz"),
        start_at_ns=_int(doc, "start_at_ns"),
        duration_s=_float(doc, "duration_s"),
        overruns=_int(doc, "overruns"),
        scene=scene,
    )
