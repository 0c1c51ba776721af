"""The debug frame's wire schema (protocol.wire.debug): round trip and refusals."""

from __future__ import annotations

import math

import msgpack
import pytest

from protocol.wire.debug import (
    MAX_PAIRS,
    DebugFrame,
    DebugSchemaError,
    decode_debug,
    encode_debug,
)
from protocol.wire.keys import (
    arm_capsules_key,
    arm_debug_key,
    arm_debug_selector,
    arm_truth_key,
    describe_key,
    feed_liveliness_key,
    scene_key,
)


def _frame(**kw: object) -> DebugFrame:
    fields: dict[str, object] = {
        "arm": "left",
        "seq": 12,
        "stamp_ns": 1_790_000_000_000_000_000,
        "t": 1.25,
        "q": (0.0, -1.57, 1.57, -1.57, -1.57, 0.0),
        "capsules": (((0.0, 0.0, 0.0), (0.0, 0.0, 0.16), 0.06),),
        "tcp": (0.3, 0.1, 0.4),
        "reference": (0.31, 0.1, 0.4),
        "pairs": (((0.1, 0.0, 0.3), (0.2, 0.0, 0.3), 0.1, 7),),
        "plan": ((0.3, 0.1, 0.4), (0.32, 0.1, 0.4)),
        "status": {"hz": 499.0, "stale": False, "clearance_m": None},
    }
    fields.update(kw)
    return DebugFrame(**fields)  # type: ignore[arg-type]


def _doc(frame: DebugFrame) -> dict[str, object]:
    doc: dict[str, object] = msgpack.unpackb(encode_debug(frame))
    return doc


def test_a_frame_survives_the_wire() -> None:
    frame = _frame()
    assert decode_debug(encode_debug(frame)) == frame


def test_keys_put_every_arm_under_its_cell() -> None:
    assert arm_debug_key("lab", "left") == "swerve/lab/arms/left/debug"
    assert arm_debug_selector("lab") == "swerve/lab/arms/*/debug"
    assert scene_key("lab") == "swerve/lab/obstacles/scene"
    assert describe_key("lab") == "swerve/lab/obstacles/describe"
    assert feed_liveliness_key("lab") == "swerve/lab/obstacles/alive"
    assert arm_capsules_key("lab", "left") == "swerve/lab/arms/left/capsules"
    assert arm_truth_key("lab", "left") == "swerve/lab/arms/left/truth"
    with pytest.raises(ValueError, match="cell name"):
        scene_key("a*")
    with pytest.raises(ValueError, match="plain key chunk"):
        arm_debug_key("lab", "a/b")


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"v": 2}, "schema version"),
        ({"arm": ""}, "arm must be a name"),
        ({"seq": -1}, "seq must be"),
        ({"t": math.nan}, "t is not finite"),
        ({"q": []}, "q must be"),
        ({"tcp": [0.0, 1.0]}, "tcp must be 3 numbers"),
        ({"caps": [[0.0] * 6]}, "capsules must be 7 numbers"),
        ({"pairs": [[0.0] * 8] * (MAX_PAIRS + 1)}, "pairs exceed"),
        ({"pairs": [[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, math.inf, 1]]}, "not finite"),
        ({"status": {"hz": "fast"}}, "status hz must be a number"),
        ({"status": []}, "status must be a map"),
    ],
)
def test_a_broken_frame_is_refused_with_its_reason(
    change: dict[str, object], reason: str
) -> None:
    doc = _doc(_frame())
    doc.update(change)
    with pytest.raises(DebugSchemaError, match=reason):
        decode_debug(msgpack.packb(doc))


def test_garbage_and_oversize_are_refused() -> None:
    with pytest.raises(DebugSchemaError, match="not a msgpack"):
        decode_debug(b"\xc1")
    with pytest.raises(DebugSchemaError, match="exceeds"):
        decode_debug(b"\x00" * (64 * 1024 + 1))


def test_a_newer_publishers_status_field_is_ignored_not_refused() -> None:
    doc = _doc(_frame())
    doc["status"] = {"hz": 500.0, "future_field": 3.0, "misses": float("nan")}
    with pytest.raises(DebugSchemaError, match="misses"):
        decode_debug(msgpack.packb(doc))
    doc["status"] = {"hz": 500.0, "future_field": 3.0}
    assert dict(decode_debug(msgpack.packb(doc)).status) == {"hz": 500.0}
