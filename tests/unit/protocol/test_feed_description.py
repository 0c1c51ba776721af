"""The feed's describe reply: round trips and refusals."""

from __future__ import annotations

from typing import Any

import msgpack
import pytest

from protocol.wire.feed_description import (
    DESCRIPTION_VERSION,
    FeedDescription,
    decode_description,
    encode_description,
)
from protocol.wire.obstacles import (
    MAX_MESSAGE_BYTES,
    ObstacleSchemaError,
    Scene,
    encode_scene,
)
from protocol.world.scenario_file import load_scenario

SCENE = Scene(
    42,
    1_700_000_000_000_000_000,
    1.25,
    load_scenario("case3").obstacles_at(1.25),
    "case3",
)


def description(scene: Scene | None = SCENE, **kw: Any) -> FeedDescription:
    args: dict[str, Any] = {
        "scenario": "case3",
        "rate_hz": 100.0,
        "start_at_ns": 1_699_999_998_750_000_000,
        "duration_s": 6.0,
        "overruns": 2,
        "scene": scene,
    }
    args.update(kw)
    return FeedDescription(**args)


def wire(**changes: Any) -> bytes:
    doc: dict[str, Any] = {
        "v": DESCRIPTION_VERSION,
        "scenario": "case3",
        "rate_hz": 100.0,
        "start_at_ns": 5,
        "duration_s": 0.0,
        "overruns": 0,
        "seq": SCENE.seq,
        "scene": encode_scene(SCENE),
    }
    for key, value in changes.items():
        if value is ...:
            del doc[key]
        else:
            doc[key] = value
    data: bytes = msgpack.packb(doc, use_bin_type=True)
    return data


@pytest.mark.parametrize("scene", [SCENE, None])
def test_round_trip(scene: Scene | None) -> None:
    d = description(scene)
    back = decode_description(encode_description(d))
    assert back == d
    assert back.seq == (None if scene is None else 42)


def test_wire_layout() -> None:
    doc = msgpack.unpackb(encode_description(description()), raw=False)
    assert set(doc) == {
        "v",
        "scenario",
        "rate_hz",
        "start_at_ns",
        "duration_s",
        "overruns",
        "seq",
        "scene",
    }
    assert doc["v"] == 1
    assert doc["scene"] == encode_scene(SCENE)


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"\xc1", "not a msgpack"),
        (msgpack.packb("text"), "must be a map"),
        (wire(v=2), "version 2"),
        (wire(v=...), "version None"),
        (wire(extra=1, overruns=...), "unknown keys"),
        (wire(scenario=3), "scenario must be a string"),
        (wire(scenario=""), "1 to 256"),
        (wire(rate_hz="fast"), "rate_hz must be a number"),
        (wire(rate_hz=True), "rate_hz must be a number"),
        (wire(rate_hz=0.0), "rate_hz must be > 0"),
        (wire(duration_s=-1.0), "duration_s must be >= 0"),
        (wire(start_at_ns=-1), "start_at_ns must be a non-negative int"),
        (wire(overruns=1.5), "overruns must be a non-negative int"),
        (wire(seq=None), "disagrees"),
        (wire(seq=7), "disagrees"),
        (wire(scene=None), "without a scene"),
        (wire(scene="text"), "bytes or nil"),
        (wire(scene=msgpack.packb([1])), "a scene must be a map"),
        (b"\x00" * (MAX_MESSAGE_BYTES + 2048), "exceeds"),
    ],
)
def test_refusals(data: bytes, reason: str) -> None:
    with pytest.raises(ObstacleSchemaError, match=reason):
        decode_description(data)


def test_none_scene_and_seq_decode() -> None:
    d = decode_description(wire(scene=None, seq=None))
    assert d.scene is None
    assert d.seq is None
    assert d.start_at_ns == 5


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"scenario": "x" * 257}, "1 to 256"),
        ({"rate_hz": float("nan")}, "rate_hz"),
        ({"duration_s": float("inf")}, "duration_s"),
        ({"overruns": -1}, "overruns"),
    ],
)
def test_construction_validates(change: dict[str, Any], reason: str) -> None:
    with pytest.raises(ObstacleSchemaError, match=reason):
        description(**change)
