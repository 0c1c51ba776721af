"""The connection state machine, request/reply pairing and local errors."""

from __future__ import annotations

from typing import Any

import pytest

from protocol.rtde import (
    NEED_DATA,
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
    GetURControlVersion,
    GetURControlVersionReply,
    LocalProtocolError,
    Message,
    MessageLevel,
    ProtocolError,
    Recipe,
    RemoteProtocolError,
    RequestProtocolVersion,
    RequestProtocolVersionReply,
    Role,
    RTDEConnection,
    TextMessage,
)
from protocol.rtde.messages import decode_message, encode_message
from tests.unit.protocol.rtde_pair import ConnectionPair, drain, raw_package


def snapshot(connection: RTDEConnection) -> dict[str, Any]:
    return {
        "version": connection.protocol_version,
        "state": connection.state,
        "outputs": dict(connection.output_recipes),
        "output": connection.output_recipe,
        "inputs": dict(connection.input_recipes),
        "pending": connection.pending_requests,
        "buffered": connection.buffered_bytes,
    }


S = ConnectionState


def states(pair: ConnectionPair) -> tuple[ConnectionState, ConnectionState]:
    """(client state, server state)."""
    return pair.client.state, pair.server.state


# ------------------------------------------------------------ reply pairing
def test_server_cannot_reply_without_a_pending_request() -> None:
    server = RTDEConnection(Role.SERVER)
    for reply in (
        RequestProtocolVersionReply(True),
        GetURControlVersionReply(5, 11, 1, 0),
        ControlPackageSetupOutputsReply(None, ("DOUBLE",)),
        ControlPackageSetupInputsReply(1, ("INT32",)),
        ControlPackageStartReply(True),
        ControlPackagePauseReply(True),
    ):
        before = snapshot(server)
        with pytest.raises(LocalProtocolError, match="no pending request"):
            server.send(reply)
        assert snapshot(server) == before


def test_server_cannot_reply_out_of_order(pair: ConnectionPair) -> None:
    pair.client_sends(GetURControlVersion(), ControlPackageStart())
    before = snapshot(pair.server)
    with pytest.raises(
        LocalProtocolError, match="the next reply owed is GET_URCONTROL_VERSION"
    ):
        pair.server.send(ControlPackageStartReply(True))
    assert snapshot(pair.server) == before
    assert pair.server.state is S.SETUP
    pair.server_sends(GetURControlVersionReply(5, 11, 1, 0))
    pair.server_sends(ControlPackageStartReply(True))
    pair.assert_in_step()


def test_replies_pop_requests_in_order(pair: ConnectionPair) -> None:
    requests: list[Message] = [
        RequestProtocolVersion(2),
        GetURControlVersion(),
        ControlPackageSetupInputs(("input_int_register_0",)),
        ControlPackageStart(),
    ]
    assert pair.client_sends(*requests) == requests
    assert list(pair.server.pending_requests) == requests
    assert list(pair.client.pending_requests) == requests
    pair.server_sends(RequestProtocolVersionReply(True))
    assert list(pair.server.pending_requests) == requests[1:]
    assert list(pair.client.pending_requests) == requests[1:]
    pair.server_sends(
        GetURControlVersionReply(5, 11, 1, 0),
        ControlPackageSetupInputsReply(1, ("INT32",)),
        ControlPackageStartReply(True),
    )
    assert pair.client.pending_requests == pair.server.pending_requests == ()
    pair.assert_in_step()


def test_client_receiving_an_unsolicited_reply_is_recoverable() -> None:
    client = RTDEConnection(Role.CLIENT)
    client.receive_data(raw_package("S", b"\x01") + raw_package("M", b"\x03ok"))
    before = snapshot(client)
    with pytest.raises(RemoteProtocolError, match="unsolicited") as info:
        client.next_event()
    assert info.value.recoverable
    assert info.value.package_type == ord("S")
    assert client.state is S.SETUP
    assert client.next_event() == TextMessage("ok")
    assert {k: v for k, v in snapshot(client).items() if k != "buffered"} == {
        k: v for k, v in before.items() if k != "buffered"
    }


def test_client_receiving_a_reply_of_the_wrong_type_is_recoverable() -> None:
    client = RTDEConnection(Role.CLIENT)
    client.send(GetURControlVersion())
    client.receive_data(raw_package("V", b"\x01"))
    with pytest.raises(RemoteProtocolError, match="awaiting GET_URCONTROL_VERSION"):
        client.next_event()
    assert client.pending_requests == (GetURControlVersion(),)
    assert client.protocol_version == 1
    client.receive_data(raw_package("v", bytes(16)))
    assert client.next_event() == GetURControlVersionReply(0, 0, 0, 0)
    assert not client.pending_requests


def test_text_messages_do_not_take_part_in_pairing(pair: ConnectionPair) -> None:
    pair.client_sends(GetURControlVersion(), TextMessage("from client"))
    assert pair.server.pending_requests == (GetURControlVersion(),)
    events = pair.server_sends(
        TextMessage("interleaved"), GetURControlVersionReply(5, 11, 1, 0)
    )
    assert events == [TextMessage("interleaved"), GetURControlVersionReply(5, 11, 1, 0)]
    assert pair.client.pending_requests == ()


def test_client_cannot_send_replies_and_server_cannot_send_requests() -> None:
    client = RTDEConnection(Role.CLIENT)
    server = RTDEConnection(Role.SERVER)
    with pytest.raises(LocalProtocolError, match="a client cannot send"):
        client.send(ControlPackageStartReply(True))
    with pytest.raises(LocalProtocolError, match="a server cannot send"):
        server.send(ControlPackageStart())
    with pytest.raises(LocalProtocolError, match="a client cannot send"):
        client.send("S")  # type: ignore[arg-type]
    with pytest.raises(LocalProtocolError, match="a server cannot send"):
        server.send(object())  # type: ignore[arg-type]
    assert client.pending_requests == server.pending_requests == ()


def test_encode_message_refuses_non_messages() -> None:
    with pytest.raises(LocalProtocolError, match="not an RTDE message"):
        encode_message(object(), version=2, from_server=True)  # type: ignore[arg-type]


def test_decode_message_refuses_data_packages_and_unknown_types() -> None:
    with pytest.raises(RemoteProtocolError, match=r"DATA_PACKAGE \('U'\)"):
        decode_message(ord("U"), b"\x01", version=2, from_server=True)
    with pytest.raises(RemoteProtocolError, match="package type 1"):
        decode_message(1, b"", version=2, from_server=True)


# ------------------------------------------------------------ START / PAUSE
def test_start_and_pause_transitions(pair: ConnectionPair) -> None:
    assert states(pair) == (S.SETUP, S.SETUP)
    pair.start()
    assert states(pair) == (S.STREAMING, S.STREAMING)
    pair.start()  # start while streaming: still streaming
    assert states(pair) == (S.STREAMING, S.STREAMING)
    pair.pause()
    assert states(pair) == (S.PAUSED, S.PAUSED)
    pair.pause()
    assert states(pair) == (S.PAUSED, S.PAUSED)
    pair.start()
    assert states(pair) == (S.STREAMING, S.STREAMING)


def test_pause_before_start(pair: ConnectionPair) -> None:
    pair.pause()
    assert states(pair) == (S.PAUSED, S.PAUSED)


@pytest.mark.parametrize("prior", ["setup", "paused"])
def test_refused_start_leaves_the_state(pair: ConnectionPair, prior: str) -> None:
    if prior == "paused":
        pair.start()
        pair.pause()
    state = pair.client.state
    pair.start(accepted=False)
    assert states(pair) == (state, state)


def test_refused_pause_leaves_streaming(pair: ConnectionPair) -> None:
    pair.start()
    pair.pause(accepted=False)
    assert states(pair) == (S.STREAMING, S.STREAMING)


def test_state_does_not_move_before_the_reply(pair: ConnectionPair) -> None:
    pair.client_sends(ControlPackageStart())
    assert states(pair) == (S.SETUP, S.SETUP)


def test_accepted_given_as_an_int_still_applies_on_both_ends(
    pair: ConnectionPair,
) -> None:
    # 1 goes out as 01 and the peer reads "accepted"; the sender must agree.
    pair.exchange(RequestProtocolVersion(2), RequestProtocolVersionReply(1))  # type: ignore[arg-type]
    assert pair.server.protocol_version == pair.client.protocol_version == 2
    pair.exchange(ControlPackageStart(), ControlPackageStartReply(1))  # type: ignore[arg-type]
    assert states(pair) == (S.STREAMING, S.STREAMING)
    pair.exchange(ControlPackagePause(), ControlPackagePauseReply(2))  # type: ignore[arg-type]
    assert states(pair) == (S.PAUSED, S.PAUSED)
    pair.exchange(ControlPackageStart(), ControlPackageStartReply(0))  # type: ignore[arg-type]
    assert states(pair) == (S.PAUSED, S.PAUSED)


# ------------------------------------------------------------ output data
def test_output_data_before_start_is_a_local_error(pair_v2: ConnectionPair) -> None:
    pair_v2.setup_outputs(["timestamp"])
    before = snapshot(pair_v2.server)
    with pytest.raises(LocalProtocolError, match="only be sent while streaming"):
        pair_v2.server.send(DataPackage(1, (0.0,)))
    assert snapshot(pair_v2.server) == before


def test_output_data_while_paused_is_a_local_error(pair_v2: ConnectionPair) -> None:
    recipe = pair_v2.setup_outputs(["timestamp"])
    pair_v2.start()
    pair_v2.server.send(DataPackage(1, (0.0,)))
    pair_v2.pause()
    with pytest.raises(LocalProtocolError, match="PAUSED"):
        pair_v2.server.send(DataPackage(1, (0.0,)))
    with pytest.raises(LocalProtocolError, match="streaming"):
        pair_v2.server.encode_output(recipe, recipe.pack((0.0,)))


def test_output_data_for_no_recipe_is_a_local_error(pair_v2: ConnectionPair) -> None:
    pair_v2.start()
    with pytest.raises(LocalProtocolError, match="no output recipe 1"):
        pair_v2.server.send(DataPackage(1, (0.0,)))


def test_client_may_send_input_data_before_start(pair: ConnectionPair) -> None:
    # SDU RTDEIOInterface never sends S (docs/protocol.md, "U: data package").
    pair.setup_inputs(["speed_slider_mask", "speed_slider_fraction"], recipe_id=4)
    events = pair.client_sends(DataPackage(4, (1, 0.5)))
    assert events == [
        DataPackage(4, (1, 0.5), ("speed_slider_mask", "speed_slider_fraction"))
    ]
    assert events[0].as_dict() == {  # type: ignore[union-attr]
        "speed_slider_mask": 1,
        "speed_slider_fraction": 0.5,
    }


def test_client_receives_output_data_before_the_start_reply(
    pair_v2: ConnectionPair,
) -> None:
    """URCL accepts a data package racing ahead of the S reply."""
    pair_v2.setup_outputs(["timestamp"])
    pair_v2.client_sends(ControlPackageStart())
    pair_v2.server.send(ControlPackageStartReply(True))  # not yet delivered
    data = pair_v2.server.send(DataPackage(1, (1.0,)))
    assert pair_v2.deliver(Role.CLIENT, data) == [
        DataPackage(1, (1.0,), ("timestamp",))
    ]
    assert pair_v2.client.state is S.SETUP


def test_input_data_for_no_recipe_is_a_local_error() -> None:
    client = RTDEConnection(Role.CLIENT)
    with pytest.raises(LocalProtocolError, match="no input recipe 1"):
        client.send(DataPackage(1, (0,)))


# ------------------------------------------------------------ values that don't fit
@pytest.mark.parametrize(
    ("names", "values", "match"),
    [
        (["input_int_register_0"], (2**31,), "do not fit"),
        (["input_int_register_0"], (-(2**31) - 1,), "do not fit"),
        (["input_int_register_0"], (1.5,), "do not fit"),
        (["speed_slider_mask"], (-1,), "do not fit"),
        (["speed_slider_mask"], (2**32,), "do not fit"),
        (["standard_digital_output"], (256,), "do not fit"),
        (["input_double_register_0"], ("x",), "do not fit"),
        (["external_force_torque"], ((0.0,) * 5,), "needs 6 elements"),
        (["external_force_torque"], ((0.0,) * 7,), "needs 6 elements"),
        (["external_force_torque"], (0.0,), "needs 6 elements"),
        (["external_force_torque", "input_int_register_0"], ((0.0,) * 6, 2**40), "fit"),
        (["input_int_register_0"], (), "has 1 fields, got 0"),
        (["input_int_register_0"], (1, 2), "has 1 fields, got 2"),
        (["input_int_register_0", "external_force_torque"], ((1,), (0.0,) * 6), "fit"),
    ],
)
def test_input_values_that_do_not_fit_leave_state_untouched(
    names: list[str], values: tuple[Any, ...], match: str
) -> None:
    pair = ConnectionPair()
    pair.setup_inputs(names)
    before = snapshot(pair.client)
    with pytest.raises(LocalProtocolError, match=match):
        pair.client.send(DataPackage(1, values))
    assert snapshot(pair.client) == before


def test_output_values_that_do_not_fit_leave_state_untouched(
    pair_v2: ConnectionPair,
) -> None:
    pair_v2.setup_outputs(["actual_q", "actual_digital_input_bits"])
    pair_v2.start()
    before = snapshot(pair_v2.server)
    for values in (
        ((0.0,) * 6, 2**64),
        ((0.0,) * 6, -1),
        ((0.0,) * 3, 0),
        ([0.0] * 6,),
    ):
        with pytest.raises(LocalProtocolError):
            pair_v2.server.send(DataPackage(1, values))  # type: ignore[arg-type]
        assert snapshot(pair_v2.server) == before
    # A list is as good as a tuple for a vector.
    pair_v2.server.send(DataPackage(1, ([0.0] * 6, 0)))  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "message",
    [
        RequestProtocolVersion(2**16),
        RequestProtocolVersion(-1),
        GetURControlVersion(),  # fine: control case
        ControlPackageSetupOutputs(("timestamp",), None),  # v2 needs a frequency
        ControlPackageSetupOutputs(("a,b",), 1.0),
        ControlPackageSetupOutputs(("",), 1.0),
        ControlPackageSetupInputs(("naïve",)),
        TextMessage("x" * 256),
        TextMessage("ok", "s" * 256),
        TextMessage("\ud800"),  # lone surrogate: not encodable as UTF-8
        TextMessage("ok", level=256),  # type: ignore[arg-type]
    ],
)
def test_client_messages_that_cannot_be_encoded_change_nothing(
    pair_v2: ConnectionPair, message: Message
) -> None:
    before = snapshot(pair_v2.client)
    if message == GetURControlVersion():
        pair_v2.client.send(message)
        return
    with pytest.raises(LocalProtocolError):
        pair_v2.client.send(message)
    assert snapshot(pair_v2.client) == before


@pytest.mark.parametrize(
    ("request_", "reply"),
    [
        (GetURControlVersion(), GetURControlVersionReply(2**32, 0, 0, 0)),
        (GetURControlVersion(), GetURControlVersionReply(5, -1, 0, 0)),
        (
            ControlPackageSetupOutputs(("timestamp",), 500.0),
            ControlPackageSetupOutputsReply(None, ("DOUBLE",)),
        ),
        (
            ControlPackageSetupOutputs(("timestamp",), 500.0),
            ControlPackageSetupOutputsReply(256, ("DOUBLE",)),
        ),
        (
            ControlPackageSetupInputs(("input_int_register_0",)),
            ControlPackageSetupInputsReply(-1, ("INT32",)),
        ),
        (
            ControlPackageSetupInputs(("input_int_register_0",)),
            ControlPackageSetupInputsReply(1, ("INT32", "INT32")),  # 2 types, 1 name
        ),
        (
            ControlPackageSetupOutputs(("a", "b"), 500.0),
            ControlPackageSetupOutputsReply(1, ("DOUBLE",)),  # 1 type, 2 names
        ),
        (ControlPackageStart(), ControlPackageStartReply("yes")),  # type: ignore[arg-type]
    ],
)
def test_server_replies_that_cannot_be_sent_change_nothing(
    pair_v2: ConnectionPair, request_: Message, reply: Message
) -> None:
    pair_v2.client_sends(request_)
    before = snapshot(pair_v2.server)
    with pytest.raises(LocalProtocolError):
        pair_v2.server.send(reply)
    assert snapshot(pair_v2.server) == before


def test_client_receiving_a_reply_with_too_few_types(pair_v2: ConnectionPair) -> None:
    """The reply answers the request, but installs no recipe."""
    pair_v2.client.send(ControlPackageSetupInputs(("a", "b")))
    pair_v2.client.receive_data(raw_package("I", b"\x01INT32"))
    with pytest.raises(RemoteProtocolError, match="1 types for 2 names") as info:
        pair_v2.client.next_event()
    assert info.value.recoverable
    assert pair_v2.client.input_recipes == {}
    # The request was answered (one reply per request), so it is no longer owed.
    assert pair_v2.client.pending_requests == ()


# ------------------------------------------------------------ closed / error
def test_nothing_can_be_sent_after_close(pair: ConnectionPair) -> None:
    pair.setup_inputs(["input_int_register_0"])
    pair.close(Role.CLIENT)
    assert pair.client.state is S.CLOSED
    for message in (
        TextMessage("bye"),
        ControlPackagePause(),
        DataPackage(1, (0,)),
    ):
        with pytest.raises(LocalProtocolError, match="CLOSED"):
            pair.client.send(message)
    assert pair.client.pending_requests == ()


def test_error_state_allows_only_text(pair: ConnectionPair) -> None:
    pair.server.receive_data(b"\x00\x01\x00")
    with pytest.raises(RemoteProtocolError):
        pair.server.next_event()
    assert pair.server.state is S.ERROR
    data = pair.server.send(TextMessage("bad size field", "RTDE", MessageLevel.ERROR))
    assert pair.deliver(Role.CLIENT, data) == [
        TextMessage("bad size field", "", MessageLevel.ERROR)
    ]
    with pytest.raises(LocalProtocolError):
        pair.server.send(RequestProtocolVersionReply(True))


# ------------------------------------------------------------ encode_output
@pytest.mark.parametrize("version", [1, 2])
def test_encode_output_matches_send(version: int) -> None:
    pair = ConnectionPair()
    if version == 2:
        pair.negotiate(2)
    recipe = pair.setup_outputs(["timestamp", "actual_q"], recipe_id=3)
    pair.start()
    server_recipe = pair.server.output_recipe
    assert server_recipe is not None
    values = (1.25, (0.0, 1.0, 2.0, 3.0, 4.0, 5.0))
    fast = pair.server.encode_output(server_recipe, server_recipe.pack(values))
    assert fast == pair.server.send(DataPackage(recipe.recipe_id, values))
    assert pair.deliver(Role.CLIENT, fast) == [
        DataPackage(recipe.recipe_id, values, ("timestamp", "actual_q"))
    ]


def test_encode_output_refusals(pair_v2: ConnectionPair) -> None:
    recipe = pair_v2.setup_outputs(["timestamp"])
    payload = recipe.pack((0.0,))
    with pytest.raises(LocalProtocolError, match="streaming"):
        pair_v2.server.encode_output(recipe, payload)  # not started
    pair_v2.start()
    with pytest.raises(LocalProtocolError, match="streaming"):
        pair_v2.client.encode_output(recipe, payload)  # not a server
    # Equal but not the recipe object in force: refused.
    twin = Recipe(recipe.recipe_id, recipe.names, recipe.types)
    assert twin == recipe
    with pytest.raises(LocalProtocolError, match="not in force"):
        pair_v2.server.encode_output(twin, payload)
    with pytest.raises(LocalProtocolError, match="not in force"):
        pair_v2.server.encode_output(Recipe(9, ("x",), recipe.types), payload)
    server_recipe = pair_v2.server.output_recipe
    assert server_recipe is not None
    assert pair_v2.server.encode_output(server_recipe, payload)


def test_v1_output_data_only_for_the_recipe_in_force() -> None:
    """After a v2 -> v1 switch only the newest recipe matches the client's."""
    pair = ConnectionPair()
    pair.negotiate(2)
    pair.setup_outputs(["timestamp"], recipe_id=1)
    pair.setup_outputs(["robot_mode"], recipe_id=2)
    pair.negotiate(1)
    pair.start()
    old = pair.server.output_recipes[1]
    with pytest.raises(LocalProtocolError, match="not in force"):
        pair.server.send(DataPackage(1, (0.0,)))
    with pytest.raises(LocalProtocolError, match="not in force"):
        pair.server.encode_output(old, old.pack((0.0,)))
    assert pair.server_sends(DataPackage(2, (7,))) == [
        DataPackage(2, (7,), ("robot_mode",))
    ]


def test_v2_output_data_for_an_older_recipe_still_decodes(
    pair_v2: ConnectionPair,
) -> None:
    pair_v2.setup_outputs(["timestamp"], recipe_id=1)
    pair_v2.setup_outputs(["robot_mode"], recipe_id=2)
    pair_v2.start()
    assert pair_v2.server_sends(DataPackage(1, (0.5,))) == [
        DataPackage(1, (0.5,), ("timestamp",))
    ]


# ------------------------------------------------------------ misc API
def test_need_data_and_queries() -> None:
    connection = RTDEConnection(Role.CLIENT)
    assert connection.next_event() is NEED_DATA
    assert repr(NEED_DATA) == "NEED_DATA"
    assert connection.pending_requests == ()
    assert connection.buffered_bytes == 0
    assert connection.our_role is Role.CLIENT


def test_error_hierarchy() -> None:
    local = LocalProtocolError("mine")
    remote = RemoteProtocolError("theirs", recoverable=True, package_type=85)
    assert isinstance(local, ProtocolError)
    assert isinstance(remote, ProtocolError)
    assert local.reason == "mine"
    assert str(remote) == "theirs"
    assert remote.recoverable
    assert remote.package_type == 85
    assert RemoteProtocolError("x", recoverable=False).package_type is None


def test_data_package_as_dict() -> None:
    package = DataPackage(1, (1.0, 7), ("timestamp", "robot_mode"))
    assert package.as_dict() == {"timestamp": 1.0, "robot_mode": 7}
    with pytest.raises(ValueError):
        DataPackage(1, (1.0,)).as_dict()


def test_drain_stops_after_connection_closed() -> None:
    connection = RTDEConnection(Role.SERVER)
    connection.receive_data(raw_package("S"))
    connection.receive_data(b"")
    events = drain(connection)
    assert len(events) == 2
    assert events[0] == ControlPackageStart()
