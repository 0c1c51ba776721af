"""One RTDE connection, as client or server: bytes in, events out, no I/O.

Theory of operation
-------------------
RTDE is request/reply during setup and a one-way stream afterwards. Every
request (``V v O I S P``) gets exactly one reply, in order, and clients rely on
that: ur_rtde reads one package after each request without checking its type
(docs/protocol.md, "One reply per request"). :class:`RTDEConnection` therefore keeps the
queue of requests awaiting a reply. Receiving a request (server) or sending one
(client) appends to it; the matching reply pops it. A reply with no matching
request is the replier's error: local when we send it, remote when we receive
it.

The connection also learns what the setup exchanges mean, so the caller does
not have to: an accepted ``V`` switches the protocol version; an accepted
``O`` or ``I`` reply compiles the recipe that decodes and encodes later data
packages; accepted ``S`` and ``P`` replies move :attr:`state` per
``_TRANSITIONS``. Output data packages may only be sent while streaming, so a
server cannot send data before its ``S`` reply.

Errors never leave half a package applied: a package is decoded whole before
any state changes. A malformed but correctly framed package raises a
recoverable :class:`RemoteProtocolError` and is dropped; a broken byte stream
raises a fatal one and moves the connection to ``ERROR``.

The connection holds no clock and no socket: the caller feeds received bytes
to :meth:`receive_data` (``b""`` for end of stream), pulls events with
:meth:`next_event`, and writes what :meth:`send` returns.
"""

from __future__ import annotations

import enum
from collections import deque
from typing import Final, TypeAlias

from protocol.rtde.datatypes import DataType
from protocol.rtde.errors import LocalProtocolError, RemoteProtocolError
from protocol.rtde.header import FrameBuffer, PackageType, frame
from protocol.rtde.messages import (
    REPLY_TYPES,
    REQUEST_TYPES,
    ControlPackagePauseReply,
    ControlPackageSetupInputs,
    ControlPackageSetupInputsReply,
    ControlPackageSetupOutputs,
    ControlPackageSetupOutputsReply,
    ControlPackageStartReply,
    DataPackage,
    Message,
    Reply,
    Request,
    RequestProtocolVersion,
    RequestProtocolVersionReply,
    TextMessage,
    decode_message,
    encode_message,
)
from protocol.rtde.recipe import Recipe

__all__ = [
    "NEED_DATA",
    "SUPPORTED_VERSIONS",
    "V1_OUTPUT_RECIPE_ID",
    "ConnectionClosed",
    "ConnectionState",
    "Event",
    "NeedData",
    "RTDEConnection",
    "Role",
]

SUPPORTED_VERSIONS: Final = frozenset({1, 2})
V1_OUTPUT_RECIPE_ID: Final = 1
"""Protocol v1 has one output recipe and sends no id; it is numbered 1 here."""


class Role(enum.Enum):
    """Which end of the connection we are."""

    CLIENT = "client"
    SERVER = "server"


class ConnectionState(enum.Enum):
    """What the connection can do next."""

    SETUP = "setup"
    """Connected, never started: setup requests and input data only."""
    STREAMING = "streaming"
    """Started: the controller streams output data packages."""
    PAUSED = "paused"
    """Paused after streaming; setup may change, start resumes."""
    CLOSED = "closed"
    """The peer closed the stream (or we were told it did)."""
    ERROR = "error"
    """The byte stream broke; nothing more is decoded."""


class _Transition(enum.Enum):
    START_ACCEPTED = enum.auto()
    PAUSE_ACCEPTED = enum.auto()


_S = ConnectionState
_T = _Transition
# Only accepted S and P replies move the state; a refused one leaves it.
_TRANSITIONS: Final[dict[tuple[ConnectionState, _Transition], ConnectionState]] = {
    (_S.SETUP, _T.START_ACCEPTED): _S.STREAMING,
    (_S.PAUSED, _T.START_ACCEPTED): _S.STREAMING,
    (_S.STREAMING, _T.START_ACCEPTED): _S.STREAMING,
    (_S.SETUP, _T.PAUSE_ACCEPTED): _S.PAUSED,
    (_S.STREAMING, _T.PAUSE_ACCEPTED): _S.PAUSED,
    (_S.PAUSED, _T.PAUSE_ACCEPTED): _S.PAUSED,
}


class NeedData:
    """Sentinel type: no complete event is buffered yet."""

    __slots__ = ()

    def __repr__(self) -> str:
        return "NEED_DATA"


NEED_DATA: Final = NeedData()


class ConnectionClosed:
    """Event: the peer ended the stream cleanly (between packages)."""

    def __repr__(self) -> str:
        return "ConnectionClosed()"


Event: TypeAlias = Message | ConnectionClosed


class RTDEConnection:
    """The sans-I/O RTDE state machine for one connection.

    Args:
        our_role: Whether we are the client or the controller.
        max_package_size: Largest package accepted from the peer [bytes].
        max_buffer_size: Most unconsumed bytes held [bytes].
    """

    def __init__(
        self,
        our_role: Role,
        *,
        max_package_size: int = 0xFFFF,
        max_buffer_size: int = 1 << 20,
    ) -> None:
        self.our_role = our_role
        self.protocol_version = 1
        """Version 1 until an ``V`` request is accepted (URCL and the guide)."""
        self.state = ConnectionState.SETUP
        self.output_recipes: dict[int, Recipe] = {}
        """Output recipes by id; only the newest is in force (the guide allows one)."""
        self.output_recipe: Recipe | None = None
        """The output recipe in force."""
        self.input_recipes: dict[int, Recipe] = {}
        """Input recipes by id, as the controller numbered them."""
        self._frames = FrameBuffer(
            max_package_size=max_package_size, max_buffer_size=max_buffer_size
        )
        self._pending: deque[Request] = deque()
        self._eof = False

    # ------------------------------------------------------------- queries
    @property
    def pending_requests(self) -> tuple[Request, ...]:
        """Requests awaiting a reply, oldest first."""
        return tuple(self._pending)

    @property
    def buffered_bytes(self) -> int:
        """Received bytes not yet returned as events (a partial package)."""
        return len(self._frames)

    # ------------------------------------------------------------- receive
    def receive_data(self, data: bytes) -> None:
        """Feed bytes read from the peer; ``b""`` means the peer closed.

        Raises:
            LocalProtocolError: data after end of stream, or the buffer is full.
        """
        if self._eof:
            raise LocalProtocolError("data received after end of stream")
        if not data:
            self._eof = True
            return
        self._frames.feed(data)

    def next_event(self) -> Event | NeedData:
        """The next complete event, or :data:`NEED_DATA`.

        Raises:
            RemoteProtocolError: the peer broke the protocol; see its
                ``recoverable`` flag.
            LocalProtocolError: called after a fatal error.
        """
        if self.state is ConnectionState.ERROR:
            raise LocalProtocolError("connection is in ERROR state")
        if self.state is ConnectionState.CLOSED:
            return ConnectionClosed()
        try:
            package = self._frames.next_package()
        except RemoteProtocolError:
            self.state = ConnectionState.ERROR
            raise
        if package is None:
            if self._eof:
                if len(self._frames):
                    self.state = ConnectionState.ERROR
                    raise RemoteProtocolError(
                        f"stream ended inside a package "
                        f"({len(self._frames)} bytes dropped)",
                        recoverable=False,
                    )
                self.state = ConnectionState.CLOSED
                return ConnectionClosed()
            return NEED_DATA
        package_type, payload = package
        from_server = self.our_role is Role.CLIENT
        if package_type == PackageType.DATA_PACKAGE:
            return self._decode_data(payload, from_server=from_server)
        message = decode_message(
            package_type,
            payload,
            version=self.protocol_version,
            from_server=from_server,
        )
        if isinstance(message, TextMessage):
            return message
        if from_server:
            self._on_reply(message)  # type: ignore[arg-type]
        else:
            self._pending.append(message)  # type: ignore[arg-type]
        return message

    def _decode_data(self, payload: bytes, *, from_server: bool) -> DataPackage:
        t = PackageType.DATA_PACKAGE
        if from_server and self.protocol_version == 1:
            recipe = self.output_recipe
            offset = 0
            if recipe is None:
                raise RemoteProtocolError(
                    "data package before any output recipe",
                    recoverable=True,
                    package_type=t,
                )
        else:
            if not payload:
                raise RemoteProtocolError(
                    "data package without recipe id", recoverable=True, package_type=t
                )
            recipes = self.output_recipes if from_server else self.input_recipes
            found = recipes.get(payload[0])
            if found is None:
                raise RemoteProtocolError(
                    f"data package for unknown recipe {payload[0]}",
                    recoverable=True,
                    package_type=t,
                )
            recipe = found
            offset = 1
        try:
            values = recipe.unpack(payload, offset)
        except ValueError as exc:
            raise RemoteProtocolError(
                str(exc), recoverable=True, package_type=t
            ) from None
        return DataPackage(recipe.recipe_id, values, recipe.names)

    def _on_reply(self, reply: Reply) -> None:
        """Pair a received reply with our oldest request and apply it."""
        expected = REPLY_TYPES[type(reply)]
        if not self._pending or REQUEST_TYPES[type(self._pending[0])] != expected:
            raise RemoteProtocolError(
                f"unsolicited {expected.name} reply"
                + (
                    f" (awaiting {REQUEST_TYPES[type(self._pending[0])].name})"
                    if self._pending
                    else ""
                ),
                recoverable=True,
                package_type=expected,
            )
        # The reply answers the request even if it turns out malformed.
        self._apply(self._pending.popleft(), reply)

    # ---------------------------------------------------------------- send
    def send(self, message: Message) -> bytes:
        """The bytes to write for ``message``; updates state as if sent.

        Raises:
            LocalProtocolError: the message does not fit the connection's state
                (a reply nobody asked for, data for an unknown recipe, output
                data before start, anything after close or error but a text
                message).
        """
        if self.state is ConnectionState.CLOSED or (
            self.state is ConnectionState.ERROR and not isinstance(message, TextMessage)
        ):
            raise LocalProtocolError(f"cannot send in state {self.state.name}")
        if isinstance(message, DataPackage):
            return self._encode_data(message)
        server = self.our_role is Role.SERVER
        if isinstance(message, TextMessage):
            return encode_message(
                message, version=self.protocol_version, from_server=server
            )
        if server:
            return self._send_reply(message)  # type: ignore[arg-type]
        if type(message) not in REQUEST_TYPES:
            raise LocalProtocolError(f"a client cannot send {type(message).__name__}")
        data = encode_message(message, version=self.protocol_version, from_server=False)
        self._pending.append(message)  # type: ignore[arg-type]
        return data

    def _send_reply(self, reply: Reply) -> bytes:
        if type(reply) not in REPLY_TYPES:
            raise LocalProtocolError(f"a server cannot send {type(reply).__name__}")
        expected = REPLY_TYPES[type(reply)]
        owed = REQUEST_TYPES[type(self._pending[0])] if self._pending else None
        if owed != expected:
            raise LocalProtocolError(
                f"no pending request for a {expected.name} reply"
                + (f"; the next reply owed is {owed.name}" if owed else "")
            )
        # Encode in the version in force before this reply: a V reply is one
        # byte in every version, and only later packages use the new version.
        data = encode_message(reply, version=self.protocol_version, from_server=True)
        self._apply(self._pending[0], reply)  # may raise: then nothing changed
        self._pending.popleft()
        return data

    def _encode_data(self, package: DataPackage) -> bytes:
        if self.our_role is Role.SERVER:
            if self.state is not ConnectionState.STREAMING:
                raise LocalProtocolError(
                    f"output data may only be sent while streaming, "
                    f"not in state {self.state.name}"
                )
            recipe = self.output_recipes.get(package.recipe_id)
            if recipe is None:
                raise LocalProtocolError(f"no output recipe {package.recipe_id}")
            self._check_v1_output(recipe)
            body = recipe.pack(package.values)
            if self.protocol_version == 1:
                return frame(PackageType.DATA_PACKAGE, body)
        else:
            recipe = self.input_recipes.get(package.recipe_id)
            if recipe is None:
                raise LocalProtocolError(f"no input recipe {package.recipe_id}")
            body = recipe.pack(package.values)
        return frame(PackageType.DATA_PACKAGE, bytes((recipe.recipe_id,)) + body)

    def encode_output(self, recipe: Recipe, payload: bytes) -> bytes:
        """Frame already-packed output fields (server fast path, no checks of values).

        The caller packed ``payload`` with ``recipe.pack``; this adds the recipe id
        (v2) and the header, so several connections sharing a recipe layout can
        share one ``pack`` per tick.

        Raises:
            LocalProtocolError: not a server, not streaming, or not our recipe.
        """
        if (
            self.our_role is not Role.SERVER
            or self.state is not ConnectionState.STREAMING
        ):
            raise LocalProtocolError("output data may only be sent while streaming")
        if self.output_recipes.get(recipe.recipe_id) is not recipe:
            raise LocalProtocolError(f"recipe {recipe.recipe_id} is not in force")
        self._check_v1_output(recipe)
        if self.protocol_version == 1:
            return frame(PackageType.DATA_PACKAGE, payload)
        return frame(PackageType.DATA_PACKAGE, bytes((recipe.recipe_id,)) + payload)

    def _check_v1_output(self, recipe: Recipe) -> None:
        # v1 data carries no recipe id, so the client decodes every output
        # package with its newest recipe; an older one (left from v2 before a
        # switch back to v1) would be misread.
        if self.protocol_version == 1 and recipe is not self.output_recipe:
            raise LocalProtocolError(
                f"output recipe {recipe.recipe_id} is not in force: protocol v1 "
                f"data carries no recipe id"
            )

    # ---------------------------------------------------------------- apply
    def _apply(self, request: Request, reply: Reply) -> None:
        """What an accepted reply means for the connection (both roles)."""
        match reply:
            # Truthiness, not ``accepted=True`` (a literal pattern compares with
            # ``is``): a reply sent with accepted=1 goes out as 01, which the
            # peer reads as accepted, so we must apply it too.
            case RequestProtocolVersionReply() if reply.accepted:
                assert isinstance(request, RequestProtocolVersion)
                if request.version in SUPPORTED_VERSIONS:
                    self.protocol_version = request.version
            case ControlPackageSetupOutputsReply() if reply.accepted:
                assert isinstance(request, ControlPackageSetupOutputs)
                rid = (
                    V1_OUTPUT_RECIPE_ID if reply.recipe_id is None else reply.recipe_id
                )
                recipe = self._recipe(rid, request.variables, reply.types)
                self.output_recipes[rid] = recipe
                self.output_recipe = recipe
            case ControlPackageSetupInputsReply() if reply.accepted:
                assert isinstance(request, ControlPackageSetupInputs)
                self.input_recipes[reply.recipe_id] = self._recipe(
                    reply.recipe_id, request.variables, reply.types
                )
            case ControlPackageStartReply() if reply.accepted:
                self._transition(_Transition.START_ACCEPTED)
            case ControlPackagePauseReply() if reply.accepted:
                self._transition(_Transition.PAUSE_ACCEPTED)

    def _recipe(
        self, recipe_id: int, names: tuple[str, ...], types: tuple[str, ...]
    ) -> Recipe:
        if len(names) != len(types):
            error = (
                LocalProtocolError
                if self.our_role is Role.SERVER
                else RemoteProtocolError
            )
            reason = f"setup reply has {len(types)} types for {len(names)} names"
            if error is LocalProtocolError:
                raise LocalProtocolError(reason)
            raise RemoteProtocolError(reason, recoverable=True)
        return Recipe(recipe_id, names, tuple(DataType.from_ur_name(t) for t in types))

    def _transition(self, transition: _Transition) -> None:
        self.state = _TRANSITIONS.get((self.state, transition), self.state)
