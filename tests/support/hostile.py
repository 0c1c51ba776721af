"""Hostile-input helpers shared by the property tests and the fuzz harnesses.

Both kinds of test ask the same questions, so the machinery lives here once:

* :class:`StateSpec` / :func:`build_state`: an :class:`RTDEConnection` of either
  role brought into a state that a *valid* conversation reaches (protocol
  version, output and input recipes, streaming or paused, requests awaiting a
  reply), so hostile bytes are tried where they can do the most harm.
* :func:`valid_package`: one well-formed package the peer could send in that
  state; :func:`mutate` and :func:`split` make hostile streams out of them.
* :func:`feed_checked`: feeds chunks and checks the codec's contract on every
  step: only :class:`~protocol.rtde.ProtocolError` subclasses, recoverable
  errors leave the connection usable, fatal ones move it to ``ERROR``, the
  buffer never holds a whole package's worth of undecoded bytes.
* :func:`check_scene`: the invariants every scene :func:`decode_scene` accepts
  must satisfy.

Randomness comes through a :class:`Chooser`, so hypothesis (drawing from
``st.data()``, which keeps shrinking) and a seeded :class:`random.Random` (for
the fuzzers' seed corpora) drive the same code.
"""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, TypeVar

from protocol.rtde import (
    IN_USE,
    NOT_FOUND,
    ConnectionClosed,
    ConnectionState,
    ControlPackagePause,
    ControlPackageSetupInputs,
    ControlPackageSetupOutputs,
    ControlPackageStart,
    DataPackage,
    DataType,
    GetURControlVersion,
    LocalProtocolError,
    MessageLevel,
    NeedData,
    PackageType,
    ProtocolError,
    Recipe,
    RemoteProtocolError,
    Request,
    RequestProtocolVersion,
    Role,
    RTDEConnection,
    TextMessage,
    Value,
)
from protocol.rtde.messages import (
    ControlPackagePauseReply,
    ControlPackageSetupInputsReply,
    ControlPackageSetupOutputsReply,
    ControlPackageStartReply,
    GetURControlVersionReply,
    Reply,
    RequestProtocolVersionReply,
    encode_message,
)
from protocol.wire.obstacles import (
    MAX_COORDINATE_M,
    MAX_OBSTACLES,
    SIZE_FIELDS,
    Scene,
    Shape,
    decode_scene,
    encode_scene,
)
from tests.unit.protocol.rtde_pair import ConnectionPair

__all__ = [
    "INPUT_NAMES",
    "MAX_BUFFER",
    "MAX_PACKAGE",
    "OUTPUT_NAMES",
    "Chooser",
    "FeedResult",
    "RandomChooser",
    "StateSpec",
    "build_state",
    "check_scene",
    "feed_checked",
    "frame_raw",
    "mutate",
    "random_state_spec",
    "split",
    "valid_package",
    "valid_stream",
]

T = TypeVar("T")

MAX_PACKAGE = 8192
"""Package limit of the connections under test: the emulator's."""
MAX_BUFFER = 1 << 16
"""Buffer limit: small, so that the buffer-full path is reachable too."""

# One name per data type the table has (outputs) or accepts (inputs).
OUTPUT_NAMES: tuple[str, ...] = (
    "timestamp",
    "actual_q",
    "actual_digital_input_bits",
    "robot_mode",
    "joint_mode",
    "elbow_position",
    "runtime_state",
    "tool_output_mode",
    "output_bit_register_64",
    "output_int_register_24",
)
INPUT_NAMES: tuple[str, ...] = (
    "input_int_register_24",
    "input_int_register_25",
    "input_double_register_24",
    "input_bit_registers0_to_31",
    "standard_digital_output_mask",
    "external_force_torque",
    "input_bit_register_64",
)
_TYPE_NAMES: tuple[str, ...] = (*(t.ur_name for t in DataType), NOT_FOUND, IN_USE)
_INT_RANGES: dict[str, tuple[int, int]] = {
    "B": (0, 2**8 - 1),
    "I": (0, 2**32 - 1),
    "Q": (0, 2**64 - 1),
    "i": (-(2**31), 2**31 - 1),
}
_HOSTILE_FLOATS: tuple[float, ...] = (
    math.nan,
    math.inf,
    -math.inf,
    0.0,
    -0.0,
    5e-324,
    1e308,
    -1e308,
)


# ------------------------------------------------------------- randomness
class Chooser(Protocol):
    """Where the helpers get their choices from."""

    def integer(self, low: int, high: int) -> int:
        """An int in ``[low, high]``."""
        ...

    def real(self) -> float:
        """Any float, NaN and infinities included."""
        ...

    def raw(self, max_size: int) -> bytes:
        """Up to ``max_size`` arbitrary bytes."""
        ...


def pick(ch: Chooser, options: Sequence[T]) -> T:
    """One of ``options``."""
    return options[ch.integer(0, len(options) - 1)]


class RandomChooser:
    """A :class:`Chooser` over :class:`random.Random` (seed corpora)."""

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)

    def integer(self, low: int, high: int) -> int:
        return self.rng.randint(low, high)

    def real(self) -> float:
        if self.rng.random() < 0.2:
            return self.rng.choice(_HOSTILE_FLOATS)
        return self.rng.uniform(-10.0, 10.0)

    def raw(self, max_size: int) -> bytes:
        return self.rng.randbytes(self.rng.randint(0, max_size))


# ------------------------------------------------------------------ state
@dataclass(frozen=True)
class StateSpec:
    """A connection state reached by a valid conversation.

    Attributes:
        role: The role of the connection under test (it receives the bytes).
        version: Protocol version negotiated (1 without a ``V`` exchange).
        outputs: Output recipe names, or () for none.
        inputs: Input recipes' names, ids 1, 2, ...
        stream: ``setup``, ``streaming`` or ``paused``.
        pending: Requests the client sent and the server has not answered.
    """

    role: Role
    version: int = 1
    outputs: tuple[str, ...] = ()
    inputs: tuple[tuple[str, ...], ...] = ()
    stream: str = "setup"
    pending: tuple[Request, ...] = ()


def _pending_options(version: int) -> tuple[Request, ...]:
    return (
        RequestProtocolVersion(2),
        RequestProtocolVersion(1),
        GetURControlVersion(),
        ControlPackageSetupOutputs(
            ("timestamp", "actual_q"),
            125.0 if version == 2 else None,
        ),
        ControlPackageSetupInputs(("input_int_register_30",)),
        ControlPackageStart(),
        ControlPackagePause(),
    )


def random_state_spec(ch: Chooser, role: Role | None = None) -> StateSpec:
    """A random reachable state."""
    version = ch.integer(1, 2)
    outputs: tuple[str, ...] = ()
    if ch.integer(0, 3):
        outputs = tuple(
            OUTPUT_NAMES[i]
            for i in sorted({ch.integer(0, len(OUTPUT_NAMES) - 1) for _ in range(4)})
        )
    inputs = tuple(
        tuple(
            INPUT_NAMES[i]
            for i in sorted({ch.integer(0, len(INPUT_NAMES) - 1) for _ in range(3)})
        )
        for _ in range(ch.integer(0, 2))
    )
    options = _pending_options(version)
    pending = tuple(pick(ch, options) for _ in range(ch.integer(0, 3)))
    return StateSpec(
        role=role if role is not None else pick(ch, (Role.SERVER, Role.CLIENT)),
        version=version,
        outputs=outputs,
        inputs=inputs,
        stream=pick(ch, ("setup", "streaming", "paused")),
        pending=pending,
    )


def build_state(spec: StateSpec) -> RTDEConnection:
    """The connection of ``spec.role`` after the valid conversation ``spec``.

    Both ends run the conversation (asserting they agree), and the one under
    test is returned with the buffer limits :data:`MAX_PACKAGE` and
    :data:`MAX_BUFFER`.
    """
    pair = ConnectionPair(max_package_size=MAX_PACKAGE, max_buffer_size=MAX_BUFFER)
    if spec.version != 1:
        pair.negotiate(spec.version)
    if spec.outputs:
        pair.setup_outputs(spec.outputs)
    for i, names in enumerate(spec.inputs, start=1):
        pair.setup_inputs(names, recipe_id=i)
    if spec.stream in ("streaming", "paused"):
        pair.start()
    if spec.stream == "paused":
        pair.pause()
    pair.assert_in_step()
    if spec.pending:
        assert pair.client_sends(*spec.pending) == list(spec.pending)
    return pair.connection(spec.role)


# --------------------------------------------------------------- packages
def frame_raw(package_type: int, payload: bytes) -> bytes:
    """A package framed by hand; the size field is right for any length."""
    return struct.pack(">HB", (3 + len(payload)) & 0xFFFF, package_type) + payload


def _element(ch: Chooser, code: str) -> bool | int | float:
    if code == "?":
        return bool(ch.integer(0, 1))
    if code == "d":
        return ch.real()
    low, high = _INT_RANGES[code]
    return ch.integer(low, high)


def _values(ch: Chooser, recipe: Recipe) -> tuple[Value, ...]:
    out: list[Value] = []
    for dtype in recipe.types:
        if dtype.width:
            vector = tuple(_element(ch, dtype.code) for _ in range(dtype.width))
            out.append(vector)
        else:
            out.append(_element(ch, dtype.code))
    return tuple(out)


def _names(ch: Chooser, table: Sequence[str]) -> tuple[str, ...]:
    names = [pick(ch, table) for _ in range(ch.integer(0, 4))]
    if ch.integer(0, 5) == 0:
        names.append("no_such_variable")
    return tuple(names)


def _data(ch: Chooser, recipe: Recipe, *, with_id: bool) -> bytes:
    body = recipe.pack(_values(ch, recipe))
    prefix = bytes((recipe.recipe_id,)) if with_id else b""
    return frame_raw(PackageType.DATA_PACKAGE, prefix + body)


def valid_package(ch: Chooser, conn: RTDEConnection) -> bytes:
    """One well-formed package the peer of ``conn`` could send now."""
    v = conn.protocol_version
    text = TextMessage("x" * ch.integer(0, 40), "fuzz", MessageLevel(ch.integer(0, 3)))
    if conn.our_role is Role.SERVER:  # the peer is a client
        kind = ch.integer(0, 8)
        if kind == 8 and conn.input_recipes:
            recipe = pick(ch, sorted(conn.input_recipes.values(), key=_rid))
            return _data(ch, recipe, with_id=True)
        requests: list[Request | TextMessage] = [
            RequestProtocolVersion(ch.integer(0, 3)),
            GetURControlVersion(),
            ControlPackageSetupOutputs(
                _names(ch, OUTPUT_NAMES),
                pick(ch, (500.0, 125.0, 0.0, -1.0, math.nan, 5e-324))
                if v == 2
                else None,
            ),
            ControlPackageSetupInputs(_names(ch, INPUT_NAMES)),
            ControlPackageStart(),
            ControlPackagePause(),
            text,
            text,
        ]
        message = requests[min(kind, len(requests) - 1)]
        try:
            return encode_message(message, version=v, from_server=False)
        except LocalProtocolError:  # an empty name list cannot be joined
            return encode_message(GetURControlVersion(), version=v, from_server=False)
    kind = ch.integer(0, 8)
    if kind == 8 and conn.output_recipes:
        if v == 1:
            assert conn.output_recipe is not None
            return _data(ch, conn.output_recipe, with_id=False)
        recipe = pick(ch, sorted(conn.output_recipes.values(), key=_rid))
        return _data(ch, recipe, with_id=True)
    n = ch.integer(0, 4)
    types = tuple(pick(ch, _TYPE_NAMES) for _ in range(n))
    replies: list[Reply | TextMessage] = [
        RequestProtocolVersionReply(bool(ch.integer(0, 1))),
        GetURControlVersionReply(5, 11, 1, ch.integer(0, 2**32 - 1)),
        ControlPackageSetupOutputsReply(None if v == 1 else ch.integer(0, 255), types),
        ControlPackageSetupInputsReply(ch.integer(0, 255), types),
        ControlPackageStartReply(bool(ch.integer(0, 1))),
        ControlPackagePauseReply(bool(ch.integer(0, 1))),
        text,
        text,
    ]
    reply = replies[min(kind, len(replies) - 1)]
    try:
        return encode_message(reply, version=v, from_server=True)
    except LocalProtocolError:  # an empty type list cannot be joined
        return encode_message(text, version=v, from_server=True)


def _rid(recipe: Recipe) -> int:
    return recipe.recipe_id


def valid_stream(ch: Chooser, conn: RTDEConnection, count: int) -> list[bytes]:
    """``count`` well-formed packages for ``conn`` (encoded in its current version)."""
    return [valid_package(ch, conn) for _ in range(count)]


# -------------------------------------------------------------- mutations
def mutate(ch: Chooser, packages: Sequence[bytes]) -> bytes:
    """The packages joined, then 1-3 hostile edits.

    Edits: flip a byte, rewrite a size field (random, 0, 1, 2, ±1, 0xFFFF),
    rewrite a type byte, truncate, insert or delete bytes, duplicate or drop a
    package, and coalesce them as sent.
    """
    parts = list(packages)
    starts = []
    pos = 0
    for p in parts:
        starts.append(pos)
        pos += len(p)
    data = bytearray(b"".join(parts))
    for _ in range(ch.integer(1, 3)):
        op = ch.integer(0, 7)
        if op == 0 and data:
            i = ch.integer(0, len(data) - 1)
            data[i] ^= ch.integer(1, 255)
        elif op == 1 and starts:
            s = pick(ch, starts)
            if s + 2 <= len(data):
                old = struct.unpack_from(">H", data, s)[0]
                new = pick(
                    ch,
                    (
                        ch.integer(0, 0xFFFF),
                        0,
                        1,
                        2,
                        (old + 1) & 0xFFFF,
                        (old - 1) & 0xFFFF,
                        0xFFFF,
                        MAX_PACKAGE + 1,
                    ),
                )
                struct.pack_into(">H", data, s, new)
        elif op == 2 and starts:
            s = pick(ch, starts) + 2
            if s < len(data):
                data[s] = ch.integer(0, 255)
        elif op == 3 and data:
            del data[ch.integer(0, len(data) - 1) :]
        elif op == 4:
            i = ch.integer(0, len(data))
            data[i:i] = ch.raw(16)
        elif op == 5 and data:
            i = ch.integer(0, len(data) - 1)
            del data[i : i + ch.integer(1, 8)]
        elif op == 6 and parts:
            data += pick(ch, parts)
        else:
            data += frame_raw(ch.integer(0, 255), ch.raw(32))
    return bytes(data)


def split(ch: Chooser, data: bytes) -> list[bytes]:
    """``data`` cut at random boundaries (possibly inside headers)."""
    if not data:
        return []
    cuts = sorted({ch.integer(1, len(data)) for _ in range(ch.integer(0, 6))})
    pieces = []
    last = 0
    for c in [*cuts, len(data)]:
        if c > last:
            pieces.append(data[last:c])
            last = c
    return pieces


# ---------------------------------------------------------------- checker
@dataclass
class FeedResult:
    """What :func:`feed_checked` saw."""

    events: list[object] = field(default_factory=list)
    recoverable: int = 0
    fatal: bool = False
    buffer_full: bool = False
    closed: bool = False


def feed_checked(
    conn: RTDEConnection, chunks: Sequence[bytes], *, eof: bool = False
) -> FeedResult:
    """Feed ``chunks`` (then end of stream if ``eof``) and check the contract.

    Raises:
        AssertionError: the connection broke its contract.
        Exception: anything the codec raised that is not a
            :class:`~protocol.rtde.ProtocolError` (always a bug).
    """
    result = FeedResult()
    pieces = [*chunks, b""] if eof else list(chunks)
    for piece in pieces:
        before = conn.buffered_bytes
        try:
            conn.receive_data(piece)
        except LocalProtocolError:
            assert piece and before + len(piece) > MAX_BUFFER, "spurious buffer full"
            result.buffer_full = True
            return result
        if not _drain(conn, result):
            return result
        assert conn.buffered_bytes < MAX_PACKAGE, (
            f"{conn.buffered_bytes} undecoded bytes: more than one package"
        )
    return result


def _drain(conn: RTDEConnection, result: FeedResult) -> bool:
    """Pull events to NEED_DATA; False when the stream ended or broke."""
    # Every event or error consumes a whole package (>= 3 bytes), so more
    # steps than that means the codec is looping without consuming: a hang.
    budget = conn.buffered_bytes // 3 + 2
    while True:
        budget -= 1
        assert budget >= 0, "next_event keeps returning without consuming bytes"
        pending_before = len(conn.pending_requests)
        try:
            event = conn.next_event()
        except RemoteProtocolError as exc:
            assert isinstance(exc.reason, str) and exc.reason
            if exc.recoverable:
                assert conn.state is not ConnectionState.ERROR
                result.recoverable += 1
                continue
            assert conn.state is ConnectionState.ERROR
            result.fatal = True
            try:
                conn.next_event()
            except LocalProtocolError:
                pass
            else:
                raise AssertionError("a broken connection went on decoding")
            return False
        except ProtocolError as exc:
            raise AssertionError(f"unexpected {type(exc).__name__}: {exc}") from exc
        if isinstance(event, NeedData):
            return True
        if isinstance(event, ConnectionClosed):
            assert conn.state is ConnectionState.CLOSED
            result.closed = True
            return False
        _check_event(conn, event, pending_before)
        result.events.append(event)


def _check_event(conn: RTDEConnection, event: object, pending_before: int) -> None:
    pending_now = len(conn.pending_requests)
    if isinstance(event, DataPackage):
        assert len(event.values) == len(event.names)
        table = (
            conn.output_recipes if conn.our_role is Role.CLIENT else conn.input_recipes
        )
        assert table[event.recipe_id].names == event.names
        assert pending_now == pending_before
    elif isinstance(event, TextMessage):
        assert isinstance(event.message, str) and isinstance(event.source, str)
        assert pending_now == pending_before
    elif conn.our_role is Role.SERVER:
        assert pending_now == pending_before + 1, "a request is queued"
    else:
        assert pending_now == pending_before - 1, "a reply answers one request"
    assert conn.protocol_version in (1, 2)


# -------------------------------------------------------------- obstacles
_QUATERNION_TOLERANCE = 1e-6


def check_scene(scene: Scene) -> None:
    """Assert the invariants of an accepted scene, and that it round-trips.

    Raises:
        AssertionError: an invariant does not hold.
    """
    assert type(scene.seq) is int and scene.seq >= 0
    assert type(scene.stamp_ns) is int and scene.stamp_ns >= 0
    assert type(scene.scenario_time_s) is float
    assert math.isfinite(scene.scenario_time_s)
    assert type(scene.source) is str
    assert len(scene.obstacles) <= MAX_OBSTACLES
    ids = [o.id for o in scene.obstacles]
    assert len(set(ids)) == len(ids)
    for o in scene.obstacles:
        assert type(o.id) is int and 0 <= o.id < 2**31
        assert isinstance(o.shape, Shape)
        for vector, n in ((o.position, 3), (o.velocity, 3), (o.orientation, 4)):
            assert len(vector) == n
            assert all(type(x) is float and math.isfinite(x) for x in vector)
            assert all(abs(x) <= MAX_COORDINATE_M for x in vector)
        norm = math.sqrt(sum(q * q for q in o.orientation))
        assert abs(norm - 1.0) <= _QUATERNION_TOLERANCE
        assert len(o.size) == len(SIZE_FIELDS[o.shape])
        assert all(
            type(s) is float and math.isfinite(s) and 0.0 < s <= MAX_COORDINATE_M
            for s in o.size
        )
    assert decode_scene(encode_scene(scene)) == scene
