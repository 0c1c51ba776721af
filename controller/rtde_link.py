"""The controller's RTDE link: the only socket code talking to the robot.

Theory of operation
-------------------
The robot's output stream is the controller's clock: :meth:`RtdeLink.receive_state`
blocks until the next data package, and the loop sends exactly one command per
state it processes. When the loop falls behind, several packages wait in the
socket; :meth:`receive_state` then returns the newest and reports how many it
skipped (as UR's own clients do), so a late cycle never compounds.

Setup follows what real clients do (docs/protocol.md, "What real clients
expect"): ``V`` (protocol 2), ``v``, one output recipe with the state and the
swerve channel outputs, one input recipe with the command registers (both
sized by the arm's joint count: exactly the standard map for six joints, the
extension of :mod:`protocol.rtde.command_channel` otherwise) (``IN_USE`` means
another client owns them: a clear error), then ``S`` and the program: if
``swerve_control`` is not running the link sends ``protocol.rtde.urscript``'s
program to the script port (30003) and waits for ``runtime_state`` PLAYING.
It uploads only to a robot that can run it (:mod:`controller.supervision`:
no safety stop, powered, brakes released; otherwise it refuses in words with
the remedy), and replaces another program that is playing only when asked to.

The same code serves TCP (what a real UR offers) and the emulator's UDP
extension (one package per datagram).
"""

from __future__ import annotations

import logging
import select
import socket
import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from controller.errors import RobotLinkError
from controller.supervision import Halt, RobotCondition, Supervisor, condition_of
from protocol.rtde import (
    ConnectionClosed,
    ControlPackagePause,
    ControlPackageSetupInputs,
    ControlPackageSetupInputsReply,
    ControlPackageSetupOutputs,
    ControlPackageSetupOutputsReply,
    ControlPackageStart,
    ControlPackageStartReply,
    DataPackage,
    Event,
    GetURControlVersion,
    GetURControlVersionReply,
    Message,
    NeedData,
    ProtocolError,
    RemoteProtocolError,
    RequestProtocolVersion,
    RequestProtocolVersionReply,
    Role,
    RTDEConnection,
    TextMessage,
)
from protocol.rtde import command_channel as cc
from protocol.rtde.urscript import load_swerve_program

__all__ = ["STATE_FIELDS", "RobotState", "RtdeLink", "state_fields"]

log = logging.getLogger(__name__)

_UPLOADABLE: Final = frozenset({Halt.PROGRAM_STOPPED, Halt.PROGRAM_REPLACED})
"""At start, the program is uploaded only when the robot is otherwise ready."""
UDP_RETRY_S: Final = 0.2
"""Over UDP, send a setup request again after this long without a reply [s]."""
_SETUP_REPLIES: Final = (
    RequestProtocolVersionReply,
    GetURControlVersionReply,
    ControlPackageSetupOutputsReply,
    ControlPackageSetupInputsReply,
    ControlPackageStartReply,
)
_STANDARD_FIELDS: Final = (
    "timestamp",
    "actual_q",
    "actual_qd",
    "actual_TCP_pose",
    "robot_mode",
    "safety_mode",
    "runtime_state",
)


@lru_cache(maxsize=16)
def state_fields(dof: int) -> tuple[str, ...]:
    """The output recipe the controller subscribes to, for ``dof`` joints.

    The standard fields, the channel outputs (with the joint-count extension
    of :mod:`protocol.rtde.command_channel` when ``dof != 6``) and the emulator's
    clearance register; exactly :data:`STATE_FIELDS` for ``dof == 6``.

    Raises:
        ValueError: If the channel cannot carry ``dof`` joints.
    """
    return (*_STANDARD_FIELDS, *cc.state_outputs(dof), cc.CLEARANCE_REGISTER)


STATE_FIELDS: Final = state_fields(6)
"""The output recipe for a six-joint (UR) arm."""


@lru_cache(maxsize=16)
def _extension(dof: int) -> tuple[tuple[str, ...], tuple[str, ...]]:
    return cc.joint_position_registers(dof), cc.joint_velocity_registers(dof)


@dataclass(frozen=True, slots=True)
class RobotState:
    """One decoded state package.

    Attributes:
        received_ns: When it was decoded [ns, ``time.monotonic_ns``].
        skipped: Newer packages that were waiting were kept; this many older
            ones were dropped before it.
        values: The recipe's values by name.
        dof: Joints of the arm: ``q`` and ``qd`` have this many entries,
            assembled from ``actual_q``/``actual_qd`` and, past the sixth
            joint, the channel's extension registers.
    """

    received_ns: int
    skipped: int
    values: dict[str, Any]
    dof: int = cc.VECTOR6_JOINTS

    @property
    def q(self) -> tuple[float, ...]:
        """Joint positions [rad], ``dof`` entries (``actual_q`` for six)."""
        q: tuple[float, ...] = self.values["actual_q"]
        if self.dof == cc.VECTOR6_JOINTS:
            return q
        names = _extension(self.dof)[0]
        return cc.joint_vector(q, [self.values[n] for n in names], self.dof)

    @property
    def qd(self) -> tuple[float, ...]:
        """Joint velocities [rad/s], ``dof`` entries (``actual_qd`` for six)."""
        qd: tuple[float, ...] = self.values["actual_qd"]
        if self.dof == cc.VECTOR6_JOINTS:
            return qd
        names = _extension(self.dof)[1]
        return cc.joint_vector(qd, [self.values[n] for n in names], self.dof)

    @property
    def state_seq(self) -> int:
        """The swerve program's cycle counter."""
        seq: int = self.values[cc.STATE_SEQ_REGISTER]
        return seq


class RtdeLink:
    """A blocking RTDE client for the control loop.

    Args:
        host: Robot (or emulator) address.
        port: RTDE port (TCP 30004; or the emulator's UDP port).
        script_port: Where to send the URScript program (30003).
        transport: ``"tcp"`` or ``"udp"``.
        frequency_hz: Output rate asked for [Hz].
        timeout_s: How long any read may block [s].
        spin_us: Poll without sleeping this long before each state is due [µs];
            0 sleeps in ``select`` only.
        dof: Joints of the arm; other than six uses the channel's joint-count
            extension (:mod:`protocol.rtde.command_channel`).

    Raises:
        ValueError: If the channel cannot carry ``dof`` joints.
    """

    def __init__(
        self,
        host: str,
        port: int,
        *,
        script_port: int = 30003,
        transport: str = "tcp",
        frequency_hz: float = 500.0,
        timeout_s: float = 1.0,
        spin_us: int = 0,
        dof: int = cc.VECTOR6_JOINTS,
    ) -> None:
        self.dof = dof
        self.state_fields = state_fields(dof)
        self.command_inputs = cc.command_inputs(dof)
        self.host = host
        self.port = port
        self.script_port = script_port
        self.transport = transport
        self.frequency_hz = frequency_hz
        self.timeout_s = timeout_s
        self.conn = RTDEConnection(Role.CLIENT)
        self.version: tuple[int, int, int, int] | None = None
        self.input_recipe_id = 0
        self.sock: socket.socket | None = None
        self._cmd_seq = 0
        self.texts: list[TextMessage] = []
        self.period_ns = round(1e9 / frequency_hz)
        self.spin_ns = spin_us * 1000
        self._last_rx_ns = 0

    # -------------------------------------------------------------- setup
    def connect(self) -> None:
        """Connect and set up recipes; does not start the stream.

        Raises:
            RobotLinkError: refused, timed out, or the robot refused a recipe.
        """
        kind = socket.SOCK_DGRAM if self.transport == "udp" else socket.SOCK_STREAM
        sock = socket.socket(socket.AF_INET, kind)
        sock.settimeout(self.timeout_s)
        try:
            sock.connect((self.host, self.port))
        except OSError as exc:
            sock.close()
            raise RobotLinkError(
                f"cannot reach the robot at {self.host}:{self.port} "
                f"({self.transport}): {exc}; is the emulator or robot running?"
            ) from None
        if kind == socket.SOCK_STREAM:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock = sock
        reply = self._request(RequestProtocolVersion(2), RequestProtocolVersionReply)
        if not (isinstance(reply, RequestProtocolVersionReply) and reply.accepted):
            raise RobotLinkError("the robot refused RTDE protocol version 2")
        version = self._request(GetURControlVersion(), GetURControlVersionReply)
        if not isinstance(version, GetURControlVersionReply):
            raise RobotLinkError(f"unexpected reply to v: {version!r}")
        self.version = (version.major, version.minor, version.bugfix, version.build)
        outputs = self._request(
            ControlPackageSetupOutputs(self.state_fields, self.frequency_hz),
            ControlPackageSetupOutputsReply,
        )
        if (
            not isinstance(outputs, ControlPackageSetupOutputsReply)
            or not outputs.accepted
        ):
            refused = getattr(outputs, "types", outputs)
            raise RobotLinkError(f"the robot refused the state recipe: {refused}")
        inputs = self._request(
            ControlPackageSetupInputs(self.command_inputs),
            ControlPackageSetupInputsReply,
        )
        if not isinstance(inputs, ControlPackageSetupInputsReply):
            raise RobotLinkError(f"unexpected reply to I: {inputs!r}")
        if not inputs.accepted:
            owned = [
                n
                for n, t in zip(self.command_inputs, inputs.types, strict=True)
                if t == "IN_USE"
            ]
            raise RobotLinkError(
                "the command registers are owned by another RTDE client"
                f" ({', '.join(owned)}); stop it first"
                if owned
                else f"the robot refused the command recipe: {inputs.types}"
            )
        self.input_recipe_id = inputs.recipe_id
        log.info(
            "connected to %s:%d (%s), controller version %s",
            self.host,
            self.port,
            self.transport,
            ".".join(map(str, self.version)),
        )

    def start(
        self, *, program_timeout_s: float = 5.0, replace_program: bool = False
    ) -> RobotState:
        """Start the stream, upload the program if needed; returns the first state.

        Args:
            program_timeout_s: How long the uploaded program may take to run [s].
            replace_program: Upload even while another program plays (it is
                stopped); otherwise that is refused.

        Raises:
            RobotLinkError: the stream did not start; the robot cannot run a
                program (a safety stop, not powered, brakes on: said in words
                with the remedy, :mod:`controller.supervision`); another
                program plays; or the program did not run in time.
        """
        reply = self._request(ControlPackageStart(), ControlPackageStartReply)
        if not isinstance(reply, ControlPackageStartReply) or not reply.accepted:
            raise RobotLinkError("the robot refused to start the output stream")
        state = self.receive_state()
        condition = condition_of(state.values)
        if condition is None:
            # Registers keep a stopped program's last values: a program plays
            # and the status looks like ours; is ours still beating?
            state, condition = self._heartbeat(state)
        if condition is None:
            log.info("program %s already running", cc.PROGRAM_NAME)
            return state
        if condition.halt is Halt.PROGRAM_REPLACED and not replace_program:
            raise RobotLinkError(
                f"another program is playing on the robot; {cc.PROGRAM_NAME} "
                "replaces it only with replace_program (--replace-program)"
            )
        if condition.halt not in _UPLOADABLE:
            raise RobotLinkError(
                f"the robot cannot run {cc.PROGRAM_NAME}: {condition.describe()}"
            )
        self.upload_program()
        deadline = time.monotonic() + program_timeout_s
        while condition is not None:
            if time.monotonic() > deadline:
                raise RobotLinkError(
                    f"program {cc.PROGRAM_NAME} did not start within "
                    f"{program_timeout_s:g} s: {condition.describe()}"
                )
            state = self.receive_state()
            condition = condition_of(state.values)
        log.info("program %s running", cc.PROGRAM_NAME)
        return state

    def _heartbeat(self, state: RobotState) -> tuple[RobotState, RobotCondition | None]:
        """Watch ``state_seq`` for a few states: None if the program beats."""
        supervisor = Supervisor()
        for _ in range(supervisor.frozen_after + 2):
            condition = supervisor.check(state.values)
            if condition is not None:
                return state, condition
            state = self.receive_state()
        return state, None

    def upload_program(self) -> None:
        """Send ``swerve_control`` to the script port."""
        try:
            with socket.create_connection(
                (self.host, self.script_port), timeout=self.timeout_s
            ) as s:
                s.sendall(load_swerve_program().encode())
        except OSError as exc:
            raise RobotLinkError(
                f"cannot send the program to {self.host}:{self.script_port}: {exc}"
            ) from None
        log.info(
            "sent program %s to %s:%d", cc.PROGRAM_NAME, self.host, self.script_port
        )

    # ------------------------------------------------------------ running
    def receive_state(self) -> RobotState:
        """The newest state package; blocks for the next one if none is waiting.

        Raises:
            RobotLinkError: the link timed out, closed, or broke the protocol.
        """
        newest: DataPackage | None = None
        skipped = -1
        while True:
            event = self._next_event(block=newest is None)
            if event is None:
                break
            if isinstance(event, DataPackage):
                newest = event
                skipped += 1
        assert newest is not None
        return RobotState(time.monotonic_ns(), skipped, newest.as_dict(), self.dof)

    def send_command(
        self,
        state_seq: int,
        qd: Sequence[float] | npt.NDArray[np.float64],
        accel: float,
        mode: cc.CommandMode = cc.CommandMode.SPEEDJ,
    ) -> int:
        """One command on the swerve channel; returns its ``cmd_seq``.

        Args:
            state_seq: The ``state_seq`` the command was computed from.
            qd: Joint velocity target [rad/s], ``dof`` entries.
            accel: Acceleration of the leading axis [rad/s^2].
            mode: SPEEDJ or STOP.

        Raises:
            ValueError: If ``qd`` does not have ``dof`` entries.
            RobotLinkError: The link is gone.
        """
        velocities = tuple(map(float, qd))
        if len(velocities) != self.dof:
            msg = f"a command has {self.dof} joint velocities, got {len(velocities)}"
            raise ValueError(msg)
        self._cmd_seq = (self._cmd_seq + 1) & 0x7FFFFFFF
        values = (self._cmd_seq, state_seq, int(mode), *velocities, float(accel))
        self._send(DataPackage(self.input_recipe_id, values))
        return self._cmd_seq

    def pause(self) -> None:
        """Pause the output stream (best effort, bounded by the timeout)."""
        if self.sock is None:
            return
        try:
            self._send(ControlPackagePause())
            deadline = time.monotonic() + self.timeout_s
            while time.monotonic() < deadline:
                event = self._next_event(block=True)
                if event is not None and not isinstance(event, DataPackage):
                    break
        except (RobotLinkError, OSError):
            pass

    def close(self) -> None:
        """Close the socket."""
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    # ------------------------------------------------------------ plumbing
    def _recv(self, *, block: bool) -> bytes | None:
        """Bytes from the robot; None if none are waiting and not ``block``.

        Blocking waits sleep in ``select`` until ``spin_us`` before the next state
        is due (one period after the last one), then poll without sleeping. A
        process that sleeps between states wakes on a cold core and computes
        slower (docs/performance.md, "Polling for states"). Past twice the
        window the wait sleeps again, so a stalled robot costs no CPU.
        """
        sock = self.sock
        assert sock is not None
        now = time.monotonic_ns()
        deadline = now + int(self.timeout_s * 1e9)
        if block and self.spin_ns and self._last_rx_ns:
            spin_from = self._last_rx_ns + self.period_ns - self.spin_ns
            if now < spin_from:
                select.select([sock], [], [], (spin_from - now) / 1e9)
            spin_until = spin_from + 2 * self.spin_ns
            while not select.select([sock], [], [], 0)[0]:
                if time.monotonic_ns() > spin_until:
                    break
        remaining = (deadline - time.monotonic_ns()) / 1e9 if block else 0.0
        if not select.select([sock], [], [], max(remaining, 0.0))[0]:
            if not block:
                return None
            raise RobotLinkError(f"no data from the robot for {self.timeout_s} s")
        try:
            data = sock.recv(65536)
        except OSError as exc:
            raise RobotLinkError(f"lost the robot link: {exc}") from None
        self._last_rx_ns = time.monotonic_ns()
        return data

    def _send(self, message: Message) -> None:
        self._send_bytes(self.conn.send(message))

    def _send_bytes(self, data: bytes) -> None:
        assert self.sock is not None
        try:
            self.sock.sendall(data)
        except OSError as exc:
            raise RobotLinkError(f"lost the robot link: {exc}") from None

    def _request(self, message: Message, reply: type[Event]) -> Event:
        """Send a request and return its reply (or whatever else answers).

        Over UDP a datagram may be lost either way, so the request's bytes are
        sent again every ``UDP_RETRY_S`` until the link timeout: every setup
        request is idempotent, and a duplicate reply is skipped (by type, or by
        the connection as unsolicited).
        """
        assert self.sock is not None
        data = self.conn.send(message)
        self._send_bytes(data)
        if self.transport != "udp":
            while True:
                event = self._next_event(block=True)
                if event is not None and not isinstance(event, DataPackage):
                    return event
        deadline = time.monotonic() + self.timeout_s
        resend_at = time.monotonic() + UDP_RETRY_S
        while True:
            event = self._next_event(block=False)
            if event is None:
                now = time.monotonic()
                if now > deadline:
                    raise RobotLinkError(
                        f"no reply from the robot for {self.timeout_s} s"
                    )
                if now > resend_at:
                    # The same bytes: the connection awaits one reply, and a
                    # duplicate is skipped as unsolicited (recoverable).
                    resend_at = now + UDP_RETRY_S
                    self._send_bytes(data)
                assert self.sock is not None
                select.select([self.sock], [], [], min(resend_at, deadline) - now)
                continue
            if isinstance(event, reply):
                return event
            if not isinstance(event, (DataPackage, *_SETUP_REPLIES)):
                return event  # e.g. a refusal of another kind: the caller says

    def _next_event(self, *, block: bool) -> Event | None:
        """The next non-text event; None when nothing is buffered and not blocking."""
        assert self.sock is not None
        while True:
            try:
                event = self.conn.next_event()
            except RemoteProtocolError as exc:
                if exc.recoverable:
                    log.warning("robot sent a malformed package: %s", exc.reason)
                    continue
                raise RobotLinkError(f"robot link broken: {exc.reason}") from None
            except ProtocolError as exc:
                raise RobotLinkError(str(exc)) from None
            if isinstance(event, NeedData):
                data = self._recv(block=block)
                if data is None:
                    return None
                if not data and self.transport == "udp":
                    continue
                self.conn.receive_data(data)
                continue
            if isinstance(event, ConnectionClosed):
                raise RobotLinkError("the robot closed the connection")
            if isinstance(event, TextMessage):
                log.warning("robot says (%s): %s", event.level.name, event.message)
                self.texts.append(event)
                continue
            return event
