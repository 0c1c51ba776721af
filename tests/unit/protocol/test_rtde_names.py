"""Name and type lists: trailing commas, NOT_FOUND / IN_USE, ``accepted``."""

from __future__ import annotations

import pytest

from protocol.rtde import (
    IN_USE,
    NOT_FOUND,
    ControlPackageSetupInputs,
    ControlPackageSetupInputsReply,
    ControlPackageSetupOutputs,
    ControlPackageSetupOutputsReply,
    ControlPackageStart,
    DataPackage,
    LocalProtocolError,
    RemoteProtocolError,
)
from protocol.rtde.messages import (
    Reply,
    Request,
    decode_message,
    encode_message,
    parse_names,
)
from tests.unit.protocol.rtde_pair import ConnectionPair, raw_package

O_TYPE = 0x4F
I_TYPE = 0x49


# ------------------------------------------------------------ trailing comma
@pytest.mark.parametrize(
    ("text", "names"),
    [
        (b"a,b,c", ("a", "b", "c")),
        (b"a,b,c,", ("a", "b", "c")),
        (b"a", ("a",)),
        (b"a,", ("a",)),
        (b"", ()),
        # Only one trailing empty name is dropped; the rest are the peer's.
        (b"a,,", ("a", "")),
        (b",", ("",)),
        (b"a,,b", ("a", "", "b")),
    ],
)
def test_parse_names(text: bytes, names: tuple[str, ...]) -> None:
    assert parse_names(text) == names


def test_parse_names_rejects_non_ascii() -> None:
    with pytest.raises(ValueError):
        parse_names("é".encode())


def test_server_accepts_ur_rtde_trailing_comma_in_o(pair_v2: ConnectionPair) -> None:
    # ur_rtde: double frequency, then "a,b,c," (docs/protocol.md, "O: output setup").
    wire = raw_package(
        "O", bytes.fromhex("407f400000000000") + b"timestamp,actual_q,robot_mode,"
    )
    pair_v2.server.receive_data(wire)
    assert pair_v2.server.next_event() == ControlPackageSetupOutputs(
        ("timestamp", "actual_q", "robot_mode"), 500.0
    )


def test_server_accepts_trailing_comma_in_i(pair: ConnectionPair) -> None:
    pair.server.receive_data(raw_package("I", b"input_int_register_0,"))
    assert pair.server.next_event() == ControlPackageSetupInputs(
        ("input_int_register_0",)
    )


def test_client_accepts_trailing_comma_in_replies() -> None:
    assert decode_message(O_TYPE, b"\x01DOUBLE,", version=2, from_server=True) == (
        ControlPackageSetupOutputsReply(1, ("DOUBLE",))
    )
    assert decode_message(I_TYPE, b"\x02INT32,", version=1, from_server=True) == (
        ControlPackageSetupInputsReply(2, ("INT32",))
    )


def test_trailing_comma_is_never_emitted(pair_v2: ConnectionPair) -> None:
    pair_v2.server.receive_data(raw_package("I", b"input_int_register_0,"))
    request = pair_v2.server.next_event()
    assert request == ControlPackageSetupInputs(("input_int_register_0",))
    reply = pair_v2.server.send(ControlPackageSetupInputsReply(1, ("INT32",)))
    assert reply == b"\x00\x09\x49\x01INT32"
    cases: list[tuple[Request | Reply, int]] = [
        (ControlPackageSetupOutputs(("a", "b"), 1.0), 2),
        (ControlPackageSetupOutputs(("a", "b")), 1),
        (ControlPackageSetupInputs(("a", "b")), 1),
        (ControlPackageSetupInputs(("a", "b")), 2),
        (ControlPackageSetupOutputsReply(1, ("DOUBLE", "INT32")), 2),
        (ControlPackageSetupOutputsReply(None, ("DOUBLE", "INT32")), 1),
        (ControlPackageSetupInputsReply(1, ("DOUBLE", "INT32")), 1),
        (ControlPackageSetupInputsReply(1, ("DOUBLE", "INT32")), 2),
    ]
    for message, version in cases:
        data = encode_message(message, version=version, from_server=True)
        assert not data.endswith(b","), (message, data)
        assert data.endswith(b"a,b") or data.endswith(b"DOUBLE,INT32")


def test_full_recipe_after_trailing_comma_works_for_data(pair: ConnectionPair) -> None:
    pair.server.receive_data(
        raw_package("I", b"input_int_register_0,input_double_register_0,")
    )
    [request] = [pair.server.next_event()]
    assert isinstance(request, ControlPackageSetupInputs)
    assert request.variables == ("input_int_register_0", "input_double_register_0")
    pair.server.send(ControlPackageSetupInputsReply(1, ("INT32", "DOUBLE")))
    pair.server.receive_data(bytes.fromhex("00 10 55 01 00000009 3ff0000000000000"))
    assert pair.server.next_event() == DataPackage(
        1, (9, 1.0), ("input_int_register_0", "input_double_register_0")
    )


@pytest.mark.parametrize("bad", ["", "a,b", "é"])
def test_invalid_names_are_refused_locally(bad: str) -> None:
    with pytest.raises(LocalProtocolError):
        encode_message(
            ControlPackageSetupInputs(("ok", bad)), version=2, from_server=False
        )


def test_non_ascii_names_from_the_peer_are_recoverable(pair: ConnectionPair) -> None:
    pair.server.receive_data(raw_package("I", "é".encode()) + raw_package("S"))
    with pytest.raises(RemoteProtocolError, match="not ASCII") as info:
        pair.server.next_event()
    assert info.value.recoverable
    assert pair.server.pending_requests == ()
    assert pair.server.next_event() == ControlPackageStart()


# ------------------------------------------------------------ NOT_FOUND / IN_USE
def test_not_found_output_reply_installs_no_recipe(pair_v2: ConnectionPair) -> None:
    reply = ControlPackageSetupOutputsReply(0, (NOT_FOUND, "VECTOR6D"))
    assert not reply.accepted
    event = pair_v2.exchange(
        ControlPackageSetupOutputs(("bogus", "actual_q"), 500.0), reply
    )
    assert event == reply
    assert pair_v2.client.output_recipes == pair_v2.server.output_recipes == {}
    assert pair_v2.client.output_recipe is None


def test_not_found_with_a_nonzero_id_is_still_refused(pair_v2: ConnectionPair) -> None:
    # "In case of one or more NOT_FOUND return values, the recipe is invalid."
    reply = ControlPackageSetupOutputsReply(3, ("DOUBLE", NOT_FOUND))
    assert not reply.accepted
    pair_v2.exchange(ControlPackageSetupOutputs(("timestamp", "bogus"), 500.0), reply)
    assert pair_v2.client.output_recipes == {}
    pair_v2.assert_in_step()


def test_in_use_input_reply_installs_no_recipe(pair: ConnectionPair) -> None:
    reply = ControlPackageSetupInputsReply(0, (IN_USE, IN_USE))
    assert not reply.accepted
    event = pair.exchange(
        ControlPackageSetupInputs(("speed_slider_mask", "speed_slider_fraction")),
        reply,
    )
    assert event == reply
    assert pair.client.input_recipes == pair.server.input_recipes == {}
    with pytest.raises(LocalProtocolError, match="no input recipe 0"):
        pair.client.send(DataPackage(0, (1, 0.5)))


def test_mixed_in_use_and_not_found(pair: ConnectionPair) -> None:
    reply = ControlPackageSetupInputsReply(2, ("INT32", IN_USE, NOT_FOUND))
    assert not reply.accepted
    pair.exchange(ControlPackageSetupInputs(("a", "b", "c")), reply)
    assert pair.client.input_recipes == {}


def test_an_earlier_recipe_survives_a_refused_one(pair_v2: ConnectionPair) -> None:
    recipe = pair_v2.setup_outputs(["timestamp"])
    pair_v2.exchange(
        ControlPackageSetupOutputs(("bogus",), 500.0),
        ControlPackageSetupOutputsReply(0, (NOT_FOUND,)),
    )
    assert pair_v2.client.output_recipe == recipe
    assert pair_v2.server.output_recipe == recipe


@pytest.mark.parametrize("reply_type", ["BOGUS", "", "double"])
def test_server_cannot_reply_with_an_unknown_type(
    pair: ConnectionPair, reply_type: str
) -> None:
    pair.client_sends(ControlPackageSetupInputs(("x",)))
    with pytest.raises(LocalProtocolError):
        pair.server.send(ControlPackageSetupInputsReply(1, (reply_type,)))
    assert len(pair.server.pending_requests) == 1


def test_client_sees_an_unknown_reply_type_as_refused(pair: ConnectionPair) -> None:
    pair.client.send(ControlPackageSetupInputs(("x",)))
    pair.client.receive_data(b"\x00\x09\x49\x01BOGUS")
    event = pair.client.next_event()
    assert event == ControlPackageSetupInputsReply(1, ("BOGUS",))
    assert isinstance(event, ControlPackageSetupInputsReply)
    assert not event.accepted
    assert pair.client.input_recipes == {}
    assert pair.client.pending_requests == ()


# ------------------------------------------------------------ accepted
@pytest.mark.parametrize(
    ("recipe_id", "types", "accepted"),
    [
        (1, ("UINT32", "DOUBLE"), True),
        (255, ("BOOL",), True),
        (1, (), True),
        (0, ("UINT32", "DOUBLE"), False),
        (1, ("IN_USE", "DOUBLE"), False),
        (1, ("UINT32", "NOT_FOUND"), False),
        (1, ("",), False),
    ],
)
def test_input_reply_accepted(
    recipe_id: int, types: tuple[str, ...], accepted: bool
) -> None:
    assert ControlPackageSetupInputsReply(recipe_id, types).accepted is accepted


@pytest.mark.parametrize(
    ("recipe_id", "types", "accepted"),
    [
        (1, ("DOUBLE", "VECTOR6D"), True),
        (None, ("DOUBLE", "VECTOR6D"), True),  # v1: no id at all
        (0, ("DOUBLE", "VECTOR6D"), False),
        (1, ("NOT_FOUND", "VECTOR6D"), False),
        (None, ("NOT_FOUND",), False),
        (1, ("VECTOR6UINT32", "UINT64", "UINT8"), True),
    ],
)
def test_output_reply_accepted(
    recipe_id: int | None, types: tuple[str, ...], accepted: bool
) -> None:
    assert ControlPackageSetupOutputsReply(recipe_id, types).accepted is accepted


def test_client_received_recipe_id_is_used(pair_v2: ConnectionPair) -> None:
    """The client decodes by the id the server chose, not one it assumed."""
    recipe = pair_v2.setup_outputs(["timestamp"], recipe_id=42)
    assert recipe.recipe_id == 42
    pair_v2.start()
    assert pair_v2.server.send(DataPackage(42, (1.0,)))[3] == 42
    with pytest.raises(LocalProtocolError, match="no output recipe 1"):
        pair_v2.server.send(DataPackage(1, (1.0,)))
    pair_v2.client.receive_data(bytes.fromhex("00 0c 55 01 3ff0000000000000"))
    with pytest.raises(RemoteProtocolError, match="unknown recipe 1"):
        pair_v2.client.next_event()
