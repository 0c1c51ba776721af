"""Protocol v1 and version negotiation (docs/protocol.md, "V: protocol version")."""

from __future__ import annotations

import pytest

from protocol.rtde import (
    NEED_DATA,
    V1_OUTPUT_RECIPE_ID,
    ControlPackageSetupOutputs,
    ControlPackageSetupOutputsReply,
    DataPackage,
    GetURControlVersion,
    LocalProtocolError,
    MessageLevel,
    RemoteProtocolError,
    RequestProtocolVersion,
    RequestProtocolVersionReply,
    Role,
    RTDEConnection,
    TextMessage,
)
from protocol.rtde.messages import decode_message, encode_message
from tests.unit.protocol.rtde_pair import ConnectionPair


def test_a_new_connection_speaks_v1() -> None:
    assert RTDEConnection(Role.CLIENT).protocol_version == 1
    assert RTDEConnection(Role.SERVER).protocol_version == 1


# ---------------------------------------------------------------- data
def test_v1_output_data_carries_no_recipe_id(pair: ConnectionPair) -> None:
    recipe = pair.setup_outputs(["timestamp", "robot_mode"])
    assert recipe.recipe_id == V1_OUTPUT_RECIPE_ID
    pair.start()
    data = pair.server.send(DataPackage(V1_OUTPUT_RECIPE_ID, (2.0, 7)))
    assert data == b"\x00\x0f\x55" + bytes.fromhex("4000000000000000 00000007")
    assert pair.deliver(Role.CLIENT, data) == [
        DataPackage(1, (2.0, 7), ("timestamp", "robot_mode"))
    ]


def test_v1_input_data_carries_the_recipe_id(pair: ConnectionPair) -> None:
    pair.setup_inputs(["input_int_register_0"], recipe_id=3)
    data = pair.client.send(DataPackage(3, (-1,)))
    assert data == bytes.fromhex("00 08 55 03 ffffffff")
    assert pair.deliver(Role.SERVER, data) == [
        DataPackage(3, (-1,), ("input_int_register_0",))
    ]


def test_v1_output_data_decodes_with_the_newest_output_recipe(
    pair: ConnectionPair,
) -> None:
    pair.setup_outputs(["timestamp"])
    pair.setup_outputs(["robot_mode", "safety_mode"])
    pair.start()
    assert pair.server_sends(DataPackage(1, (7, 1))) == [
        DataPackage(1, (7, 1), ("robot_mode", "safety_mode"))
    ]


def test_v1_output_data_before_any_output_recipe_is_recoverable() -> None:
    client = RTDEConnection(Role.CLIENT)
    client.receive_data(bytes.fromhex("00 0b 55 3ff8000000000000"))
    with pytest.raises(RemoteProtocolError, match="before any output recipe") as info:
        client.next_event()
    assert info.value.recoverable
    assert info.value.package_type == 0x55
    assert client.next_event() is NEED_DATA


# ---------------------------------------------------------------- text
def test_v1_server_text_is_level_then_text(pair: ConnectionPair) -> None:
    message = TextMessage("careful", "ignored source", MessageLevel.WARNING)
    data = pair.server.send(message)
    assert data == b"\x00\x0b\x4d\x02careful"
    # The source is not on the wire in this layout.
    assert pair.deliver(Role.CLIENT, data) == [
        TextMessage("careful", "", MessageLevel.WARNING)
    ]


def test_v1_server_text_has_no_255_byte_limit(pair: ConnectionPair) -> None:
    long = "x" * 1000
    [event] = pair.server_sends(TextMessage(long, level=MessageLevel.ERROR))
    assert event == TextMessage(long, "", MessageLevel.ERROR)


def test_v1_client_text_uses_the_length_prefixed_layout(pair: ConnectionPair) -> None:
    data = pair.client.send(TextMessage("hi", "me", MessageLevel.INFO))
    assert data == b"\x00\x0a\x4d\x02hi\x02me\x03"
    assert pair.deliver(Role.SERVER, data) == [TextMessage("hi", "me")]


def test_v1_server_text_empty_payload_is_recoverable() -> None:
    with pytest.raises(RemoteProtocolError, match="empty text message") as info:
        decode_message(77, b"", version=1, from_server=True)
    assert info.value.recoverable
    assert info.value.package_type == 77


def test_v1_server_text_with_unknown_level_is_recoverable() -> None:
    with pytest.raises(RemoteProtocolError, match="unknown message level 9"):
        decode_message(77, b"\x09oops", version=1, from_server=True)


def test_v1_server_text_with_empty_text() -> None:
    assert decode_message(77, b"\x01", version=1, from_server=True) == TextMessage(
        "", "", MessageLevel.ERROR
    )


# ---------------------------------------------------------------- setup outputs
def test_v1_output_setup_has_no_frequency_and_reply_no_id(pair: ConnectionPair) -> None:
    request = ControlPackageSetupOutputs(("timestamp",))
    data = pair.client.send(request)
    assert data == b"\x00\x0c\x4ftimestamp"
    assert pair.deliver(Role.SERVER, data) == [request]
    reply = ControlPackageSetupOutputsReply(None, ("DOUBLE",))
    data = pair.server.send(reply)
    assert data == b"\x00\x09\x4fDOUBLE"
    assert pair.deliver(Role.CLIENT, data) == [reply]
    assert pair.client.output_recipe is not None
    assert pair.client.output_recipe.recipe_id == V1_OUTPUT_RECIPE_ID
    pair.assert_in_step()


def test_v1_output_setup_with_frequency_is_refused_locally() -> None:
    client = RTDEConnection(Role.CLIENT)
    with pytest.raises(LocalProtocolError, match="no output frequency"):
        client.send(ControlPackageSetupOutputs(("timestamp",), 500.0))
    assert client.pending_requests == ()


def test_v1_output_reply_with_a_recipe_id_is_refused_locally(
    pair: ConnectionPair,
) -> None:
    pair.client_sends(ControlPackageSetupOutputs(("timestamp",)))
    # The id would be dropped from the wire, so the two ends would disagree.
    with pytest.raises(LocalProtocolError, match="no output recipe id"):
        pair.server.send(ControlPackageSetupOutputsReply(5, ("DOUBLE",)))
    assert pair.server.output_recipes == {}
    assert len(pair.server.pending_requests) == 1


def test_v1_output_reply_empty_is_an_empty_type_list() -> None:
    assert decode_message(79, b"", version=1, from_server=True) == (
        ControlPackageSetupOutputsReply(None, ())
    )


def test_v1_output_request_decodes_every_byte_as_names() -> None:
    # In v2 the first 8 bytes would be the frequency.
    payload = b"actual_q,actual_qd"
    assert decode_message(79, payload, version=1, from_server=False) == (
        ControlPackageSetupOutputs(("actual_q", "actual_qd"), None)
    )
    decoded = decode_message(79, payload, version=2, from_server=False)
    assert isinstance(decoded, ControlPackageSetupOutputs)
    assert decoded.variables == ("", "actual_qd")


# ---------------------------------------------------------------- negotiation
def test_version_switches_only_after_an_accepted_reply(pair: ConnectionPair) -> None:
    data = pair.client.send(RequestProtocolVersion(2))
    assert pair.client.protocol_version == 1  # sent, not answered
    assert pair.deliver(Role.SERVER, data) == [RequestProtocolVersion(2)]
    assert pair.server.protocol_version == 1  # received, not answered
    reply = pair.server.send(RequestProtocolVersionReply(True))
    assert pair.server.protocol_version == 2  # the reply itself went out in v1
    assert reply == b"\x00\x04\x56\x01"
    assert pair.client.protocol_version == 1
    assert pair.deliver(Role.CLIENT, reply) == [RequestProtocolVersionReply(True)]
    assert pair.client.protocol_version == 2
    pair.assert_in_step()


def test_refused_version_keeps_v1(pair: ConnectionPair) -> None:
    reply = pair.exchange(RequestProtocolVersion(2), RequestProtocolVersionReply(False))
    assert reply == RequestProtocolVersionReply(False)
    assert pair.client.protocol_version == pair.server.protocol_version == 1


@pytest.mark.parametrize("version", [0, 3, 0xFFFF])
def test_accepting_an_unsupported_version_changes_nothing(
    pair: ConnectionPair, version: int
) -> None:
    pair.exchange(RequestProtocolVersion(version), RequestProtocolVersionReply(True))
    assert pair.client.protocol_version == pair.server.protocol_version == 1


def test_v2_can_go_back_to_v1(pair_v2: ConnectionPair) -> None:
    pair_v2.negotiate(1)
    assert pair_v2.server.send(TextMessage("x")) == b"\x00\x05\x4d\x03x"


def test_requests_pipelined_before_the_reply_use_the_old_version(
    pair: ConnectionPair,
) -> None:
    """An O sent right after V (before its reply) is a v1 O on both ends."""
    request = ControlPackageSetupOutputs(("timestamp",))
    data = pair.encode(Role.CLIENT, RequestProtocolVersion(2), request)
    assert pair.deliver(Role.SERVER, data) == [RequestProtocolVersion(2), request]
    # The server answers V in v1, then O in v2 (with an id), all in one write.
    data = pair.encode(
        Role.SERVER,
        RequestProtocolVersionReply(True),
        ControlPackageSetupOutputsReply(4, ("DOUBLE",)),
    )
    assert data.endswith(b"\x00\x0a\x4f\x04DOUBLE")
    assert pair.deliver(Role.CLIENT, data, chunks=1) == [
        RequestProtocolVersionReply(True),
        ControlPackageSetupOutputsReply(4, ("DOUBLE",)),
    ]
    assert pair.client.output_recipes[4].names == ("timestamp",)
    pair.assert_in_step()


def test_version_request_bytes_do_not_depend_on_the_version() -> None:
    for version in (1, 2):
        assert (
            encode_message(
                RequestProtocolVersion(2), version=version, from_server=False
            )
            == b"\x00\x05\x56\x00\x02"
        )
        assert (
            encode_message(GetURControlVersion(), version=version, from_server=False)
            == b"\x00\x03\x76"
        )
