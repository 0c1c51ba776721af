"""Golden byte tables: every package type, both versions, both directions.

The tables live in tests/data/rtde/golden.toml (its header documents the
format). Each case checks that the sender encodes the message to exactly the
bytes, and that the other role decodes the bytes back to exactly the message.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

import pytest

from protocol.rtde import (
    ConnectionState,
    ControlPackagePause,
    ControlPackagePauseReply,
    ControlPackageSetupInputs,
    ControlPackageSetupInputsReply,
    ControlPackageSetupOutputs,
    ControlPackageSetupOutputsReply,
    ControlPackageStart,
    ControlPackageStartReply,
    DataPackage,
    DataType,
    GetURControlVersion,
    GetURControlVersionReply,
    Message,
    MessageLevel,
    Recipe,
    RequestProtocolVersion,
    RequestProtocolVersionReply,
    Role,
    TextMessage,
)
from protocol.rtde.messages import REQUEST_TYPES
from tests.unit.protocol.rtde_pair import ConnectionPair, other

GOLDEN = Path(__file__).resolve().parents[2] / "data" / "rtde" / "golden.toml"

_CLASSES: dict[str, type[Any]] = {
    cls.__name__: cls
    for cls in (
        RequestProtocolVersion,
        RequestProtocolVersionReply,
        GetURControlVersion,
        GetURControlVersionReply,
        TextMessage,
        ControlPackageSetupOutputs,
        ControlPackageSetupOutputsReply,
        ControlPackageSetupInputs,
        ControlPackageSetupInputsReply,
        ControlPackageStart,
        ControlPackageStartReply,
        ControlPackagePause,
        ControlPackagePauseReply,
        DataPackage,
    )
}

_TOKEN = re.compile(r'"(?P<text>[^"]*)"|(?P<hex>[0-9A-Fa-f]+)|(?P<bad>\S)')


def parse_bytes(text: str) -> bytes:
    """Bytes from hex digits and "quoted" ASCII runs; whitespace is ignored."""
    out = bytearray()
    for match in _TOKEN.finditer(text):
        if match["text"] is not None:
            out += match["text"].encode("ascii")
        elif match["hex"] is not None:
            if len(match["hex"]) % 2:
                raise ValueError(f"odd number of hex digits: {match['hex']!r}")
            out += bytes.fromhex(match["hex"])
        else:
            raise ValueError(f"unexpected character {match['bad']!r} in {text!r}")
    return bytes(out)


def _tuplify(value: Any) -> Any:
    if isinstance(value, list):
        return tuple(_tuplify(v) for v in value)
    return value


def build_message(spec: dict[str, Any]) -> Message:
    """The message a golden.toml ``message`` / ``request`` table describes."""
    fields = {k: _tuplify(v) for k, v in spec.items() if k != "type"}
    cls = _CLASSES[spec["type"]]
    if cls is TextMessage and "level" in fields:
        fields["level"] = MessageLevel[fields["level"]]
    if cls is ControlPackageSetupOutputsReply:
        fields.setdefault("recipe_id", None)
    message: Message = cls(**fields)
    return message


def _load() -> dict[str, Any]:
    with GOLDEN.open("rb") as f:
        return tomllib.load(f)


TABLE = _load()
CASES = [
    pytest.param(case, version, id=f"{case['id']}-v{version}")
    for case in TABLE["case"]
    for version in case["versions"]
]


def _prepare(case: dict[str, Any], version: int) -> ConnectionPair:
    """A pair in protocol ``version`` with the case's recipe and request in place."""
    pair = ConnectionPair()
    if version != 1:
        pair.negotiate(version)
    recipe = case.get("recipe")
    if recipe is not None:
        if recipe["direction"] == "output":
            pair.setup_outputs(recipe["names"], recipe_id=recipe["id"])
            pair.start()
        else:
            pair.setup_inputs(recipe["names"], recipe_id=recipe["id"])
    if "request" in case:
        request = build_message(case["request"])
        assert pair.client_sends(request) == [request]
    return pair


@pytest.mark.parametrize(("case", "version"), CASES)
def test_golden_package(case: dict[str, Any], version: int) -> None:
    pair = _prepare(case, version)
    sender = Role(case["sender"])
    message = build_message(case["message"])
    expected = parse_bytes(case["bytes"])

    # The table itself is consistent: size field, and the type letter per class.
    assert int.from_bytes(expected[:2], "big") == len(expected)

    data = pair.connection(sender).send(message)
    assert data.hex(" ") == expected.hex(" ")

    receiver = other(sender)
    events = pair.deliver(receiver, data)
    if isinstance(message, DataPackage):
        recipes = (
            pair.client.output_recipes
            if sender is Role.SERVER
            else pair.server.input_recipes
        )
        names = recipes[message.recipe_id].names
        assert events == [DataPackage(message.recipe_id, message.values, names)]
    else:
        assert events == [message]

    # Same bytes fed one at a time decode to the same event.
    fresh = _prepare(case, version)
    fresh.connection(sender).send(message)  # keep the sender's state in step
    assert fresh.deliver(receiver, data, chunks=1) == events

    if "request" in case:
        assert not pair.client.pending_requests
        assert not pair.server.pending_requests
    if "version_after" in case:
        assert pair.client.protocol_version == case["version_after"]
    if "state_after" in case:
        assert pair.client.state is ConnectionState[case["state_after"]]
    pair.assert_in_step()


def test_golden_table_covers_every_type_version_and_direction() -> None:
    seen = {
        (chr(parse_bytes(case["bytes"])[2]), version, case["sender"])
        for case in TABLE["case"]
        for version in case["versions"]
    }
    wanted = {
        (letter, version, sender)
        for letter in "VvMUOISP"
        for version in (1, 2)
        for sender in ("client", "server")
    }
    assert wanted <= seen, sorted(wanted - seen)


def test_golden_table_quotes_the_reference_examples() -> None:
    """The examples quoted in docs/protocol.md appear verbatim in the table."""
    quoted = {
        "00 05 56 00 02",
        "00 05 56 00 01",
        "00 04 56 01",
        "00 03 76",
        "00 13 76 00000005 00000008 00000000 00000000",
        "00 18 4d 05 68656c6c6f 0d 507974686f6e20436c69656e74 03",
        "00 1d 4f 407f400000000000 61637475616c5f71 2c 61637475616c5f7164",
        '00 2a 49 "speed_slider_mask,speed_slider_fraction"',
        '00 11 49 01 "UINT32,DOUBLE"',
        "00 03 53",
        "00 04 53 01",
        "00 03 50",
        "00 04 50 01",
        "00 08 55 01 00000001",
        "00 08 55 04 00000000",
    }
    table = {case["bytes"] for case in TABLE["case"]}
    assert quoted <= table, sorted(quoted - table)
    speedj = parse_bytes(
        "00 48 55 0d 00000009 3fc999999999999a 0000000000000000 0000000000000000 "
        "0000000000000000 0000000000000000 3fb999999999999a 3fe0000000000000 "
        "3f60624dd2f1a9fc"
    )
    assert speedj in {parse_bytes(case["bytes"]) for case in TABLE["case"]}


def test_golden_ids_are_unique() -> None:
    ids = [case["id"] for case in TABLE["case"]]
    assert len(ids) == len(set(ids))


def test_golden_requests_and_replies_share_their_type_letter() -> None:
    for case in TABLE["case"]:
        if "request" in case:
            request = build_message(case["request"])
            letter = parse_bytes(case["bytes"])[2]
            assert REQUEST_TYPES[type(request)] == letter, case["id"]  # type: ignore[index]


@pytest.mark.parametrize(
    "field",
    TABLE["field"],
    ids=[f"{f['type']}-{i}" for i, f in enumerate(TABLE["field"])],
)
def test_golden_field(field: dict[str, Any]) -> None:
    dtype = DataType.from_ur_name(field["type"])
    value = _tuplify(field["value"])
    recipe = Recipe(1, ("field",), (dtype,))
    expected = parse_bytes(field["bytes"])
    assert recipe.pack((value,)) == expected
    assert recipe.size == len(expected)
    assert recipe.unpack(expected) == (value,)


def test_golden_fields_cover_every_data_type() -> None:
    assert {f["type"] for f in TABLE["field"]} == {t.ur_name for t in DataType}


def test_parse_bytes() -> None:
    assert (
        parse_bytes('00 11 49 01 "UINT32,DOUBLE"') == b"\x00\x11\x49\x01UINT32,DOUBLE"
    )
    assert parse_bytes("0a0B \n ff") == b"\x0a\x0b\xff"
    with pytest.raises(ValueError, match="odd"):
        parse_bytes("abc")
    with pytest.raises(ValueError, match="unexpected"):
        parse_bytes("00 zz")
