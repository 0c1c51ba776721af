"""Hostile input to the obstacle decoder: only ObstacleSchemaError, sound scenes.

``decode_scene`` is what stands between a broken or hostile publisher and the
controller's geometry, so: whatever the bytes, it raises
:class:`ObstacleSchemaError` or returns a scene that meets the documented
invariants (finite values within range, unit quaternions, positive sizes,
counts within the cap, unique ids) and round-trips. Mutations that the schema
forbids (NaN, infinities, a wrong or missing schema version, bool for int,
bytes for str, non-unit quaternions, more obstacles than the cap, an
oversized message, deep nesting, huge declared counts) must be refused.
"""

from __future__ import annotations

import math
import string
from typing import Any

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol.wire.feed_description import (
    FeedDescription,
    decode_description,
    encode_description,
)
from protocol.wire.obstacles import (
    MAX_COORDINATE_M,
    MAX_MESSAGE_BYTES,
    MAX_OBSTACLES,
    SIZE_FIELDS,
    Obstacle,
    ObstacleSchemaError,
    Scene,
    Shape,
    decode_scene,
    encode_scene,
)
from tests.support.hostile import check_scene

HOSTILE = settings(
    max_examples=300,
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

pytestmark = pytest.mark.timeout(60)

# ---------------------------------------------------------------- strategies
coordinate = st.floats(-MAX_COORDINATE_M, MAX_COORDINATE_M)
extent = st.floats(1e-6, MAX_COORDINATE_M)
vec3 = st.tuples(coordinate, coordinate, coordinate)


@st.composite
def quaternions(draw: st.DrawFn) -> tuple[float, float, float, float]:
    raw = draw(st.tuples(*[st.floats(-1.0, 1.0)] * 4))
    norm = math.sqrt(sum(q * q for q in raw))
    if norm < 0.1:
        return (0.0, 0.0, 0.0, 1.0)
    x, y, z, w = (q / norm for q in raw)
    return (x, y, z, w)


@st.composite
def obstacles(draw: st.DrawFn, oid: int) -> Obstacle:
    shape = draw(st.sampled_from(list(Shape)))
    size = draw(st.tuples(*[extent] * len(SIZE_FIELDS[shape])))
    return Obstacle(oid, shape, draw(vec3), draw(quaternions()), size, draw(vec3))


@st.composite
def scenes(draw: st.DrawFn, max_obstacles: int = 8) -> Scene:
    ids = draw(st.lists(st.integers(0, 2**31 - 1), max_size=max_obstacles, unique=True))
    return Scene(
        seq=draw(st.integers(0, 2**64 - 1)),
        stamp_ns=draw(st.integers(0, 2**64 - 1)),
        scenario_time_s=draw(st.floats(allow_nan=False, allow_infinity=False)),
        obstacles=tuple(draw(obstacles(i)) for i in ids),
        source=draw(st.text(string.ascii_letters + "-_ äé", max_size=40)),
    )


HOSTILE_VALUES: tuple[Any, ...] = (
    math.nan,
    math.inf,
    -math.inf,
    True,
    False,
    None,
    2**64 - 1,
    -(2**63),
    -1,
    0,
    1.0,
    1e300,
    -1e300,
    5e-324,
    "",
    "sphere",
    b"sphere",
    b"",
    [],
    {},
    [[[[[]]]]],
    {"v": 1},
    [0.0] * 7,
)
hostile_value = st.one_of(
    st.sampled_from(HOSTILE_VALUES),
    st.integers(-(2**63), 2**64 - 1),
    st.floats(),
    st.text(max_size=8),
    st.binary(max_size=8),
)
msgpackable = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=10)
    | st.binary(max_size=10),
    lambda children: (
        st.lists(children, max_size=6)
        | st.dictionaries(
            st.one_of(
                st.sampled_from(["v", "seq", "stamp_ns", "t", "src", "obs"]),
                st.text(max_size=5),
            ),
            children,
            max_size=6,
        )
    ),
    max_leaves=40,
)


def _doc(scene: Scene) -> dict[str, Any]:
    doc: dict[str, Any] = msgpack.unpackb(encode_scene(scene), raw=False)
    return doc


def _pack(doc: object) -> bytes:
    data: bytes = msgpack.packb(doc, use_bin_type=True)
    return data


def _decode_checked(data: bytes) -> Scene | None:
    """decode_scene, with the contract checked: the scene, or None if refused."""
    try:
        scene = decode_scene(data)
    except ObstacleSchemaError as exc:
        assert exc.reason
        return None
    check_scene(scene)
    return scene


# ---------------------------------------------------------------- properties
@HOSTILE
@given(scenes())
def test_valid_scenes_round_trip(scene: Scene) -> None:
    assert _decode_checked(encode_scene(scene)) == scene


@HOSTILE
@given(st.binary(max_size=2000))
def test_arbitrary_bytes(data: bytes) -> None:
    _decode_checked(data)


@HOSTILE
@given(msgpackable)
def test_arbitrary_msgpack_objects(doc: object) -> None:
    _decode_checked(_pack(doc))


@HOSTILE
@given(scenes(max_obstacles=3), st.data())
def test_targeted_mutations_are_refused_or_sound(
    scene: Scene, data: st.DataObject
) -> None:
    """Replace, drop or add one part of a valid scene's document."""
    doc = _doc(scene)
    op = data.draw(st.sampled_from(["top", "drop", "add", "obstacle", "element"]))
    if op == "top":
        doc[data.draw(st.sampled_from(sorted(doc)))] = data.draw(hostile_value)
    elif op == "drop":
        del doc[data.draw(st.sampled_from(sorted(doc)))]
    elif op == "add":
        doc[data.draw(st.text(max_size=8))] = data.draw(hostile_value)
    elif doc["obs"]:
        item = data.draw(st.sampled_from(doc["obs"]))
        j = data.draw(st.integers(0, 5))
        if op == "obstacle" or not isinstance(item[j], list):
            item[j] = data.draw(hostile_value)
        else:
            k = data.draw(st.integers(0, len(item[j])))
            if k == len(item[j]):
                item[j].append(data.draw(hostile_value))
            else:
                item[j][k] = data.draw(hostile_value)
    _decode_checked(_pack(doc))


# ------------------------------------------------- mutations that must fail
def _numeric_slots(doc: dict[str, Any]) -> list[tuple[list[Any], int]]:
    """Every float slot of the obstacles: (list, index)."""
    return [
        (item[j], k)
        for item in doc["obs"]
        for j in (2, 3, 4, 5)
        for k in range(len(item[j]))
    ]


@HOSTILE
@given(
    scenes(max_obstacles=3).filter(lambda s: bool(s.obstacles)),
    st.sampled_from([math.nan, math.inf, -math.inf]),
    st.data(),
)
def test_non_finite_anywhere_is_refused(
    scene: Scene, bad: float, data: st.DataObject
) -> None:
    doc = _doc(scene)
    slots = [*_numeric_slots(doc), (None, 0)]
    target, k = data.draw(st.sampled_from(slots))
    if target is None:
        doc["t"] = bad
    else:
        target[k] = bad
    assert _decode_checked(_pack(doc)) is None


@HOSTILE
@given(
    scenes(max_obstacles=2),
    st.one_of(
        st.sampled_from([True, 1.0, "1", b"\x01", None, [1], {"v": 1}]),
        st.integers(-(2**63), 2**64 - 1).filter(lambda v: v != 1),
        st.floats(),
    ),
    st.booleans(),
)
def test_wrong_or_missing_schema_version_is_refused(
    scene: Scene, version: object, missing: bool
) -> None:
    doc = _doc(scene)
    if missing:
        del doc["v"]
    else:
        doc["v"] = version
    # Binary is refused by the unpacker before any field is read (no message
    # carries bytes), so a bytes version fails there, and says so.
    binary = isinstance(version, bytes) and not missing
    reason = "not a msgpack scene" if binary else "schema version"
    with pytest.raises(ObstacleSchemaError, match=reason):
        decode_scene(_pack(doc))


@HOSTILE
@given(
    scenes(max_obstacles=3).filter(lambda s: bool(s.obstacles)),
    st.one_of(st.floats(0.0, 1.0 - 1e-5), st.floats(1.0 + 1e-5, 1e3)),
    st.data(),
)
def test_non_unit_quaternion_is_refused(
    scene: Scene, factor: float, data: st.DataObject
) -> None:
    doc = _doc(scene)
    item = data.draw(st.sampled_from(doc["obs"]))
    item[3] = [q * factor for q in item[3]]
    assert _decode_checked(_pack(doc)) is None


@HOSTILE
@given(
    scenes(max_obstacles=2).filter(lambda s: bool(s.obstacles)),
    st.sampled_from(["seq", "stamp_ns", "id", "src", "shape", "t"]),
)
def test_bool_for_int_and_bytes_for_str_are_refused(scene: Scene, key: str) -> None:
    doc = _doc(scene)
    item = doc["obs"][0]
    if key == "id":
        item[0] = True
    elif key == "shape":
        item[1] = item[1].encode()
    elif key == "src":
        doc["src"] = doc["src"].encode()
    else:
        doc[key] = True
    assert _decode_checked(_pack(doc)) is None


def test_obstacle_count_cap_is_enforced_at_the_boundary() -> None:
    def scene_doc(n: int) -> dict[str, Any]:
        base = Scene(0, 0, 0.0, (Obstacle(0, Shape.SPHERE, (0.0, 0.0, 0.0)),))
        doc = _doc(base)
        doc["obs"] = [[i, *doc["obs"][0][1:]] for i in range(n)]
        return doc

    accepted = _decode_checked(_pack(scene_doc(MAX_OBSTACLES)))
    assert accepted is not None and len(accepted.obstacles) == MAX_OBSTACLES
    with pytest.raises(ObstacleSchemaError, match="exceed"):
        decode_scene(_pack(scene_doc(MAX_OBSTACLES + 1)))


def test_oversized_message_is_refused_by_size_alone() -> None:
    """A document the schema would accept, padded past the cap by an extra key."""
    doc = _doc(Scene(1, 2, 0.5, ()))
    doc["pad"] = ["p" * 200] * 400  # unknown keys are tolerated, so only size fails
    data = _pack(doc)
    assert len(data) > MAX_MESSAGE_BYTES
    with pytest.raises(ObstacleSchemaError, match="exceeds"):
        decode_scene(data)
    del doc["pad"]
    assert _decode_checked(_pack(doc)) is not None


def _valid_prefix_with(obs_bytes: bytes) -> bytes:
    """A valid scene map whose ``obs`` value is the raw msgpack ``obs_bytes``."""
    head = _pack({"v": 1, "seq": 0, "stamp_ns": 0, "t": 0.0, "src": ""})
    assert head[0] == 0x85
    return b"\x86" + head[1:] + _pack("obs") + obs_bytes


@pytest.mark.parametrize("depth", [3, 100, 1000, 60000])
def test_deep_nesting_is_refused(depth: int) -> None:
    assert _decode_checked(_valid_prefix_with(b"\x91" * depth + b"\xc0")) is None


@pytest.mark.parametrize(
    "declared",
    [
        b"\xdd\xff\xff\xff\xff",  # array32 of 2^32-1 elements, none sent
        b"\xdc\xff\xff",  # array16 of 65535
        b"\xdf\xff\xff\xff\xff",  # map32
        b"\xdb\xff\xff\xff\xff",  # str32
        b"\xc6\xff\xff\xff\xff",  # bin32
        b"\xc9\xff\xff\xff\xff\x01",  # ext32
    ],
)
def test_huge_declared_counts_are_refused_without_allocating(declared: bytes) -> None:
    assert _decode_checked(_valid_prefix_with(declared)) is None
    assert _decode_checked(declared) is None


def test_feed_description_refuses_bool_version() -> None:
    """The describe-queryable's reply has its own version field: same rule."""
    data = FeedDescription(
        scenario="case2",
        rate_hz=100.0,
        start_at_ns=0,
        duration_s=5.0,
        overruns=0,
        scene=Scene(3, 4, 0.0, ()),
    )
    doc = msgpack.unpackb(encode_description(data), raw=False)
    assert decode_description(_pack(doc)) == data
    for bad in (True, 1.0):
        doc["v"] = bad
        with pytest.raises(ObstacleSchemaError, match="version"):
            decode_description(_pack(doc))
