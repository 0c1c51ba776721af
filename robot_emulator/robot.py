"""The emulated controller's state: registers, I/O, modes, program and arm.

Pure: no sockets, threads or clocks. The server owns the clock and calls
:meth:`Robot.tick` once per control cycle with the time it read; everything the
robot measures (control latency, input update times) uses times handed in.

Theory of operation
-------------------
One dict, :attr:`Robot.values`, holds the value of every output variable the
controller version knows, including the input registers clients may read back.
Inputs are applied the moment a data package is decoded (RTDE guide: "input
packages will always be processed in the control cycle they are received");
:meth:`tick` then runs, in this order, the running program (which reads input
registers and commands the arm), one physics step of the arm, and the update
of every derived output (kinematics, modes, status bits), and last the
ground-truth clearance between the arm's capsules at that ``actual_q`` and the
obstacles the server set for the tick (:meth:`set_obstacles`). The server packs
all of one tick's data packages from :attr:`values` after :meth:`tick` returns and
before the next one starts, so every package of a tick comes from one
consistent snapshot.

Input ownership follows the guide: "only one RTDE client is allowed to control
a specific variable at any time". A connection owns the inputs of each input
recipe it set up successfully; another connection asking for one of them gets
``IN_USE``; the ownership ends when the connection closes.
"""

from __future__ import annotations

import logging
import math
from array import array
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Final, Protocol

import numpy as np

from protocol.rtde import (
    IN_USE,
    INPUTS,
    NOT_FOUND,
    OUTPUTS,
    DataType,
    Value,
    input_type,
    output_type,
)
from protocol.rtde import command_channel as cc
from protocol.rtde.command_channel import CLEARANCE_REGISTER
from protocol.rtde.robot_status import RobotMode, RuntimeState, SafetyMode
from protocol.wire.obstacles import Obstacle
from protocol.world.robots import RobotDescription
from robot_emulator.arm import Arm
from robot_emulator.clearance import (
    NO_OBSTACLES,
    NO_OBSTACLES_REGISTER_M,
    Clearance,
    ClearanceMonitor,
)
from robot_emulator.kinematics import Kinematics
from robot_emulator.self_clearance import SelfClearanceMonitor

__all__ = [
    "CONTROL_PERIOD_S",
    "MAX_CATCH_UP_CYCLES",
    "Program",
    "Robot",
    "RobotIdentity",
]

log = logging.getLogger(__name__)

CONTROL_PERIOD_S: Final = {True: 0.002, False: 0.008}
"""Control period by series: e-Series 500 Hz, CB3 125 Hz [s]."""
TIMESTAMP_AT_START_S: Final = 42.0
"""``timestamp`` at the first tick [s]; URCL waits until it passes 40 s."""
MAX_CATCH_UP_CYCLES: Final = 500
"""Most physics steps :meth:`Robot.catch_up` runs for one overrun (1 s at 500 Hz)."""
SEND_TIME_HISTORY: Final = 4096
"""Ticks of output send times kept for latency measurement (8 s at 500 Hz)."""
JOINT_MODE_RUNNING: Final = 253


# robot_status_bits and safety_status_bits (RTDE guide outputs table)
_SEQ_MASK: Final = 0x7FFFFFFF
_STATUS_POWER_ON: Final = 1 << 0
_STATUS_PROGRAM_RUNNING: Final = 1 << 1
_SAFETY_BIT_NORMAL: Final = 1 << 0
_SAFETY_BIT_STOPPED_DUE_TO_SAFETY: Final = 1 << 10
_SAFETY_BITS_EMERGENCY: Final = (1 << 6) | (1 << 7)  # robot e-stop, e-stopped
_SAFETY_BITS: Final[dict[SafetyMode, int]] = {
    SafetyMode.NORMAL: _SAFETY_BIT_NORMAL,
    SafetyMode.PROTECTIVE_STOP: 1 << 2 | _SAFETY_BIT_STOPPED_DUE_TO_SAFETY,
    SafetyMode.SAFEGUARD_STOP: 1 << 4 | _SAFETY_BIT_STOPPED_DUE_TO_SAFETY,
    SafetyMode.ROBOT_EMERGENCY_STOP: _SAFETY_BITS_EMERGENCY
    | _SAFETY_BIT_STOPPED_DUE_TO_SAFETY,
}
"""``safety_status_bits`` (RTDE guide): bit 2 protective stopped, 4 safeguard
stopped, 6 robot emergency stopped, 7 emergency stopped, 10 stopped due to
safety."""

_ZERO: Final[dict[DataType, Value]] = {
    DataType.BOOL: False,
    DataType.UINT8: 0,
    DataType.UINT32: 0,
    DataType.UINT64: 0,
    DataType.INT32: 0,
    DataType.DOUBLE: 0.0,
    DataType.VECTOR3D: (0.0, 0.0, 0.0),
    DataType.VECTOR6D: (0.0,) * 6,
    DataType.VECTOR6INT32: (0,) * 6,
    DataType.VECTOR6UINT32: (0,) * 6,
}


class Program(Protocol):
    """A robot program the emulator runs natively, once per control cycle."""

    name: str

    def tick(self, robot: Robot, now_ns: int) -> None:
        """Run one control cycle: read input registers, command the arm."""
        ...

    def on_stop(self, robot: Robot) -> None:
        """The program is being stopped (replaced, dashboard stop, stopScript)."""
        ...


@dataclass(frozen=True, slots=True)
class RobotIdentity:
    """What the controller says about itself.

    Attributes:
        version: Controller software version (major, minor, bugfix, build).
        build_date: As PolyScope prints it.
        serial_number: Digits only.
        model: Robot model name.
    """

    version: tuple[int, int, int, int] = (5, 11, 1, 108318)
    build_date: str = "Mar 22 2021"
    serial_number: str = "20205500001"
    model: str = "UR5e"

    @property
    def e_series(self) -> bool:
        """True for PolyScope 5 and later (500 Hz), False for CB3 (125 Hz)."""
        return self.version[0] >= 5  # noqa: PLR2004


@dataclass(slots=True)
class LatencyLog:
    """Robot-side control latency samples and command accounting."""

    latency_ns: array[int] = field(default_factory=lambda: array("q"))
    fresh_commands: int = 0
    late_commands: int = 0
    skipped_commands: int = 0
    """Commands overwritten before a tick saw them (gaps in ``cmd_seq``)."""
    watchdog_trips: int = 0
    rejected_commands: int = 0
    commands_received: int = 0
    """Input packages carrying ``cmd_seq`` (every arrival, before any tick)."""
    lost_commands: int = 0
    """Gaps in ``cmd_seq`` on arrival: commands that never reached the robot."""
    reordered_commands: int = 0
    """Arrivals older than (or equal to) one already received: out of order."""
    last_arrived_seq: int | None = None
    """Newest ``cmd_seq`` received from the current owner of the registers."""


class Robot:
    """The emulated robot controller.

    Args:
        description: The arm's kinematic and limit data; any joint count the
            command channel carries (joints past the sixth are reported in
            its extension registers, see :mod:`protocol.rtde.command_channel`).
        identity: Version, serial number and model reported.
        q0: Start joint positions [rad], shape (dof,).

    Raises:
        ValueError: If the description has more joints than the channel
            carries, or ``q0`` does not fit it.
    """

    def __init__(
        self,
        description: RobotDescription,
        identity: RobotIdentity,
        q0: Sequence[float] | None = None,
    ) -> None:
        self.description = description
        self.identity = identity
        self.version3 = identity.version[:3]
        self.dt = CONTROL_PERIOD_S[identity.e_series]
        self.base_frequency = 1.0 / self.dt
        start = np.asarray(
            q0 if q0 is not None else description.home_q, dtype=np.float64
        )
        self.arm = Arm(description, start, dt=self.dt)
        self.kinematics = Kinematics(description)
        self._q_registers = cc.joint_position_registers(description.dof)
        self._qd_registers = cc.joint_velocity_registers(description.dof)
        self.tick_count = 0
        self.values: dict[str, Value] = {
            name: _ZERO[v.type]
            for name, v in OUTPUTS.items()
            if v.available(self.version3)
        }
        self.input_write_ns: dict[str, int] = {}
        """When each input variable was last written [ns, server clock]."""
        self.sent_ns: list[int] = [0] * SEND_TIME_HISTORY
        """Send time of each tick's outputs, indexed ``tick % SEND_TIME_HISTORY``."""
        self.program: Program | None = None
        self.program_paused = False
        self.robot_mode = RobotMode.RUNNING
        self.safety_mode = SafetyMode.NORMAL
        self.remote_control = True
        """Remote control (the pendant's setting): in Local the script port refuses."""
        self.protective_stop_tick: int | None = None
        self.latency = LatencyLog()
        self.clearance_monitor = ClearanceMonitor(description)
        self.self_clearance_monitor = SelfClearanceMonitor(description)
        self.self_clearance = math.inf
        """The least self distance of the last tick at which the arm moved [m]."""
        self._self_checked_q: tuple[float, ...] | None = None
        self.clearance: Clearance = NO_OBSTACLES
        """The ground-truth clearance of the last tick."""
        self.obstacles: Sequence[Obstacle] = ()
        self.obstacle_time_s = 0.0
        self._owners: dict[str, int] = {}
        self._digital_out = 0
        self._init_static_outputs()
        self._update_outputs()
        if CLEARANCE_REGISTER in self.values:
            self.values[CLEARANCE_REGISTER] = NO_OBSTACLES_REGISTER_M

    # ---------------------------------------------------------------- setup
    def _init_static_outputs(self) -> None:
        v = self.values
        v["joint_mode"] = (JOINT_MODE_RUNNING,) * 6
        v["speed_scaling"] = 1.0
        v["target_speed_fraction"] = 1.0
        v["actual_main_voltage"] = 48.0
        v["actual_robot_voltage"] = 48.0
        v["actual_joint_voltage"] = (48.0,) * 6
        v["joint_temperatures"] = (30.0,) * 6
        v["tool_temperature"] = 30.0
        v["tool_mode"] = 255  # UR: tool running
        v["actual_tool_accelerometer"] = (0.0, 0.0, 9.81)

    def output_types(self, names: Iterable[str]) -> tuple[str, ...]:
        """Reply types for an output setup: each type, or NOT_FOUND."""
        out = []
        for name in names:
            t = output_type(name, self.version3)
            out.append(t.ur_name if t is not None else NOT_FOUND)
        return tuple(out)

    def claim_inputs(self, owner: int, names: Sequence[str]) -> tuple[str, ...]:
        """Reply types for an input setup by connection ``owner``.

        Claims the inputs only if every name is known and free (or already
        ``owner``'s); otherwise claims nothing.
        """
        types: list[str] = []
        for name in names:
            t = input_type(name, self.version3)
            if t is None:
                types.append(NOT_FOUND)
            elif self._owners.get(name, owner) != owner:
                types.append(IN_USE)
            else:
                types.append(t.ur_name)
        if all(t not in (NOT_FOUND, IN_USE) for t in types):
            for name in names:
                self._owners[name] = owner
            if cc.CMD_SEQ_REGISTER in names:
                # A new owner counts its own sequence from wherever it starts.
                self.latency.last_arrived_seq = None
        return tuple(types)

    def release_inputs(self, owner: int) -> list[str]:
        """Free every input ``owner`` holds; returns their names."""
        freed = [n for n, o in self._owners.items() if o == owner]
        for name in freed:
            del self._owners[name]
        return freed

    # --------------------------------------------------------------- inputs
    def apply_inputs(
        self, names: Sequence[str], values: Sequence[Value], now_ns: int
    ) -> None:
        """Apply one input data package, whole (validated by the caller's recipe)."""
        package = dict(zip(names, values, strict=True))
        v = self.values
        cmd_seq = package.get(cc.CMD_SEQ_REGISTER)
        if isinstance(cmd_seq, int):
            self._account_arrival(cmd_seq)
        for name, value in package.items():
            self.input_write_ns[name] = now_ns
            if name in v:  # registers are readable as outputs
                v[name] = value
        if "standard_digital_output_mask" in package:
            self._set_digital(
                package, "standard_digital_output_mask", "standard_digital_output", 0
            )
        if "configurable_digital_output_mask" in package:
            self._set_digital(
                package,
                "configurable_digital_output_mask",
                "configurable_digital_output",
                8,
            )
        if "tool_digital_output_mask" in package:
            self._set_digital(
                package, "tool_digital_output_mask", "tool_digital_output", 16
            )
        if package.get("speed_slider_mask") == 1 and "speed_slider_fraction" in package:
            fraction = float(package["speed_slider_fraction"])  # type: ignore[arg-type]
            if math.isfinite(fraction):
                v["target_speed_fraction"] = min(max(fraction, 0.0), 1.0)
        mask = package.get("standard_analog_output_mask")
        if isinstance(mask, int):
            for i in range(2):
                analog = package.get(f"standard_analog_output_{i}")
                if mask & (1 << i) and isinstance(analog, float):
                    v[f"standard_analog_output{i}"] = analog

    def _account_arrival(self, cmd_seq: int) -> None:
        """Count lost and reordered commands by ``cmd_seq`` (31-bit wrap)."""
        lat = self.latency
        lat.commands_received += 1
        last = lat.last_arrived_seq
        if last is not None:
            gap = (cmd_seq - last) & _SEQ_MASK
            if gap == 0 or gap >= 1 << 30:
                lat.reordered_commands += 1
                return
            lat.lost_commands += gap - 1
        lat.last_arrived_seq = cmd_seq

    def _set_digital(
        self, package: dict[str, Value], mask_name: str, value_name: str, shift: int
    ) -> None:
        mask = int(package[mask_name])  # type: ignore[arg-type]
        value = int(package.get(value_name, 0))  # type: ignore[arg-type]
        width = 2 if shift == 16 else 8  # noqa: PLR2004 (two tool outputs)
        field_mask = ((1 << width) - 1) << shift
        mask = (mask << shift) & field_mask
        self._digital_out = (self._digital_out & ~mask) | ((value << shift) & mask)
        self.values["actual_digital_output_bits"] = self._digital_out

    def input_value(self, name: str) -> Value:
        """The last value written to input ``name`` (zero if never written)."""
        value = self.values.get(name)
        if value is None:
            return _ZERO[INPUTS[name].type]
        return value

    # ------------------------------------------------------------- programs
    def start_program(self, program: Program) -> None:
        """Run ``program`` from the next tick, replacing any running one."""
        if self.program is not None:
            self.stop_program(reason=f"replaced by {program.name}")
        self.program = program
        self.program_paused = False
        log.info("program %s started", program.name)

    def stop_program(self, *, reason: str) -> None:
        """Stop the running program; the arm decelerates to rest."""
        if self.program is None:
            return
        log.info("program %s stopped: %s", self.program.name, reason)
        self.program.on_stop(self)
        self.program = None
        self.program_paused = False
        if not self.arm.protective_stop:
            self.arm.stopj(self.description.program_stop_deceleration)

    @property
    def runtime_state(self) -> RuntimeState:
        """``runtime_state`` as UR reports it."""
        if self.program is None:
            return RuntimeState.STOPPED
        return RuntimeState.PAUSED if self.program_paused else RuntimeState.PLAYING

    # ---------------------------------------------------------------- tick
    def tick(self, now_ns: int) -> None:
        """One control cycle at server time ``now_ns`` [ns]."""
        self.tick_count += 1
        if self.program is not None and not self.program_paused:
            self.program.tick(self, now_ns)
        self._step_arm()
        self._update_outputs()
        self._update_clearance()

    def catch_up(self, cycles: int) -> None:
        """The ``cycles`` control cycles the host could not run on time.

        A real controller's cycle never stops; an emulator on a loaded or
        stolen-from VM can miss some (the server counts them as overruns).
        Robot time keeps pace with the wall clock as a real one would:
        ``timestamp``, the scenario's ground-truth time and the output
        decimation grid advance by ``cycles``, and the arm moves on under the
        command it holds (at most :data:`MAX_CATCH_UP_CYCLES` physics steps;
        past that it holds still). The program does not run in them (its
        watchdog counts only the cycles it ran), no package is sent and the
        clearance is measured again at the next :meth:`tick`.
        """
        for _ in range(min(cycles, MAX_CATCH_UP_CYCLES)):
            self._step_arm()
        self.tick_count += cycles

    def _step_arm(self) -> None:
        was_stopped = self.arm.protective_stop
        self.arm.step()
        if self.arm.protective_stop and not was_stopped:
            self._enter_protective_stop()

    def set_obstacles(self, obstacles: Sequence[Obstacle], t_s: float) -> None:
        """The obstacles true during the next :meth:`tick`, base frame.

        Args:
            obstacles: Every obstacle (the same sequence object as last time
                reuses its conversion).
            t_s: Scenario time of that tick [s], for the clearance statistics.
        """
        self.obstacles = obstacles
        self.obstacle_time_s = t_s

    def _update_clearance(self) -> None:
        """Clearance at this tick's ``actual_q`` (after the physics step)."""
        obstacles = self.obstacles
        q = self.arm.q
        q_key = tuple(q.tolist())
        moved = q_key != self._self_checked_q
        segments = (
            self.kinematics.capsule_segments_in_base(q) if obstacles or moved else ()
        )
        if moved:  # at rest the self distance cannot change: skip the work
            self._self_checked_q = q_key
            self.self_clearance = self.self_clearance_monitor.update(
                segments, self.obstacle_time_s
            )
        clearance = self.clearance_monitor.update(
            segments, obstacles, self.obstacle_time_s
        )
        self.clearance = clearance
        if CLEARANCE_REGISTER in self.values:
            self.values[CLEARANCE_REGISTER] = (
                clearance.min_distance_m if obstacles else NO_OBSTACLES_REGISTER_M
            )

    def note_sent(self, now_ns: int) -> None:
        """Record when this tick's outputs went out (for latency)."""
        self.sent_ns[self.tick_count % SEND_TIME_HISTORY] = now_ns

    def sent_time(self, state_seq: int) -> int | None:
        """When the outputs of cycle ``state_seq`` were sent [ns], if still known."""
        age = (self.state_seq() - state_seq) & 0x7FFFFFFF
        if not 0 <= age < SEND_TIME_HISTORY:
            return None
        sent = self.sent_ns[state_seq % SEND_TIME_HISTORY]
        return sent or None

    def state_seq(self) -> int:
        """The cycle counter programs write to their output registers."""
        return self.tick_count & 0x7FFFFFFF

    def _enter_protective_stop(self) -> None:
        self.safety_mode = SafetyMode.PROTECTIVE_STOP
        self.protective_stop_tick = self.tick_count
        log.warning("protective stop: %s", self.arm.protective_stop_reason)
        if self.program is not None:
            self.program_paused = True  # PolyScope pauses the program

    # ------------------------------------------- stops from outside the arm
    # What a real cell raises and the emulator cannot detect: its triggers are
    # emulator-only dashboard commands (robot_emulator.dashboard.EmulatorEvent);
    # how the robot then behaves follows UR's.
    def protective_stop_now(self, reason: str) -> None:
        """A protective stop (e.g. a force limit): brake at the limits, pause."""
        if self.arm.protective_stop:
            return
        self.arm.protective_stop_now(reason)
        self._enter_protective_stop()

    def open_safeguard(self) -> None:
        """A safeguard input opened: a controlled stop, the program paused.

        Category 2, as UR's: the arm decelerates at the program-stop
        deceleration and stays powered; motion resumes only after the input
        closes and the program is played again.
        """
        if self.safety_mode is not SafetyMode.NORMAL:
            return
        self.safety_mode = SafetyMode.SAFEGUARD_STOP
        log.warning("safeguard stop: a safeguard input opened")
        if self.program is not None:
            self.program_paused = True
        self.arm.stopj(self.description.program_stop_deceleration)

    def close_safeguard(self) -> None:
        """The safeguard input closed (automatic reset); the program stays paused."""
        if self.safety_mode is SafetyMode.SAFEGUARD_STOP:
            self.safety_mode = SafetyMode.NORMAL
            log.info("safeguard reset")

    def press_emergency_stop(self) -> None:
        """The arm's emergency-stop button: program stopped, arm braked, power off."""
        if self.safety_mode is SafetyMode.ROBOT_EMERGENCY_STOP:
            return
        log.warning("emergency stop pressed")
        self.stop_program(reason="emergency stop")
        self.arm.stopj(float(np.max(self.description.qdd_max)))
        self.safety_mode = SafetyMode.ROBOT_EMERGENCY_STOP
        self.robot_mode = RobotMode.POWER_OFF

    def release_emergency_stop(self) -> None:
        """Release the button: safety normal, the arm still powered off."""
        if self.safety_mode is SafetyMode.ROBOT_EMERGENCY_STOP:
            self.safety_mode = SafetyMode.NORMAL
            log.info("emergency stop released; power on and release the brakes")

    def unlock_protective_stop(self) -> bool:
        """Clear a protective stop once the arm is at rest (dashboard command)."""
        if self.safety_mode is not SafetyMode.PROTECTIVE_STOP:
            return True
        if not self.arm.is_at_rest:
            return False
        self.arm.unlock_protective_stop()
        self.safety_mode = SafetyMode.NORMAL
        self.protective_stop_tick = None
        log.info("protective stop released")
        return True

    def _update_outputs(self) -> None:
        v = self.values
        arm = self.arm
        v["timestamp"] = TIMESTAMP_AT_START_S + self.tick_count * self.dt
        # VECTOR6D fields carry joints 0-5; joints 6 and up of a non-UR arm
        # go to the channel's extension registers (protocol.rtde.command_channel).
        q, q_extra = cc.split_joint_vector(arm.q.tolist())
        qd, qd_extra = cc.split_joint_vector(arm.qd.tolist())
        v["actual_q"] = q
        v["actual_qd"] = qd
        v["target_q"] = cc.split_joint_vector(arm.target_q.tolist())[0]
        v["target_qd"] = cc.split_joint_vector(arm.target_qd.tolist())[0]
        v["target_qdd"] = cc.split_joint_vector(arm.target_qdd.tolist())[0]
        if q_extra:
            for name, value in zip(self._q_registers, q_extra, strict=True):
                v[name] = value
            for name, value in zip(self._qd_registers, qd_extra, strict=True):
                v[name] = value
        pose, speed, elbow = self.kinematics.update(arm.q, arm.qd)
        pose_t = tuple(pose.tolist())
        speed_t = tuple(speed.tolist())
        v["actual_TCP_pose"] = pose_t
        v["target_TCP_pose"] = pose_t
        v["actual_TCP_speed"] = speed_t
        v["target_TCP_speed"] = speed_t
        v["elbow_position"] = tuple(elbow.tolist())
        v["elbow_velocity"] = tuple(
            self.kinematics.elbow_velocity(arm.q, arm.qd).tolist()
        )
        v["robot_mode"] = int(self.robot_mode)
        v["safety_mode"] = int(self.safety_mode)
        if "safety_status" in v:
            v["safety_status"] = int(self.safety_mode)
        v["safety_status_bits"] = _SAFETY_BITS.get(
            self.safety_mode, _SAFETY_BIT_STOPPED_DUE_TO_SAFETY
        )
        runtime = self.runtime_state
        v["runtime_state"] = int(runtime)
        powered = self.robot_mode >= RobotMode.POWER_ON
        v["robot_status_bits"] = (_STATUS_POWER_ON if powered else 0) | (
            _STATUS_PROGRAM_RUNNING if runtime is RuntimeState.PLAYING else 0
        )
