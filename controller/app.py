"""The controller process: connect, follow the scenario's task, avoid, account.

Theory of operation
-------------------
The robot's state stream is the clock. Each cycle:

1. :meth:`RtdeLink.receive_state` returns the newest state (older ones that
   piled up are dropped and counted: a deadline miss).
2. The scene in force, with its age (none yet: no age). It was polled from
   zenoh without blocking, and decoded, in the previous cycle's slack, after
   that cycle's command went out: at most one period older than polling here,
   and never a decode between a state and its command.
3. :class:`~controller.policy.CyclePolicy` decides the command (pure, shared
   with the simulation and the ideal run): the strategy's joint velocity
   through the safety layer (:mod:`controller.safety`) and the command guard;
   stale data (older than ``stale_after_s``) give the task up but keep the
   arm clear of the obstacles extrapolated from their last scene; a task held
   without progress is reported blocked and held still. The command goes out
   echoing the state's ``state_seq``, the policy's events go to the log, and
   the cycle is recorded in the :class:`CycleLog` and, as it runs, in the
   MCAP recording (:mod:`controller.recording`).

When the robot link breaks (closed, or silent for the link's 1 s timeout) the
robot's own watchdog stops the arm, and the controller reconnects for up to
``reconnect_timeout_s``: a new link, the program uploaded again if the robot
restarted, the task clock re-anchored (to the shared start instant when there
is one), and the guard reset to the measured velocity, so the first command
on the new link ramps from where the arm is. A feed silent for
``resubscribe_after_s`` gets its subscriber declared again.

The task time is the robot's ``timestamp`` minus its value at the scenario
start, so the reference advances with the robot's cycles, not with the PC's
jitter. On the way out, whatever the reason (end of the scenario, SIGINT, an
exception), the arm is brought to rest with STOP commands, then the stream is
paused: the robot is never left with a velocity target.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import json
import logging
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np
import zenoh

from controller import native
from controller.arm_link import ArmLink
from controller.bringup import (
    BringupError,
    RobotIdentity,
    check_remote_control,
    ensure_running,
    identify,
    start_pose_error,
)
from controller.command_guard import CommandGuard
from controller.config import (
    DEFAULT_FEED_CONNECT,
    TABLE,
    ControllerConfig,
    command_limits,
    effective_config,
    speed_caps,
)
from controller.dashboard_client import DashboardClient
from controller.debug_stream import DebugStream
from controller.errors import ControllerError, RobotLinkError
from controller.loop import ControlStep
from controller.model import RobotModel
from controller.obstacle_subscriber import ObstacleSubscriber, zenoh_config
from controller.policy import CommandKind, CyclePolicy, PolicyParams, task_outcome
from controller.recording import FILE_NAME as RECORDING_FILE
from controller.recording import Recorder
from controller.rtde_link import RobotState, RtdeLink
from controller.runlog import CycleLog, stats
from controller.safety import SafetyLayer, SafetyParams
from controller.slack_gc import SlackCollector
from controller.strategies import strategy_class
from controller.strategies.base import TaskReference
from controller.supervision import Halt, RobotCondition, Supervisor
from protocol.process.config import project_version
from protocol.process.realtime import Scheduling, current_scheduling
from protocol.process.signals import StopEvent, StopFlag, stop_on_signals
from protocol.process.start_gate import StartGate
from protocol.rtde import command_channel as cc
from protocol.wire.keys import SINGLE_ARM, arm_debug_key
from protocol.wire.obstacles import Obstacle, Shape
from protocol.world.robots import get_description, with_tool
from protocol.world.scenario import Scenario
from protocol.world.scenario_file import load_scenario

__all__ = ["ROBOT_HALT", "run"]

log = logging.getLogger(__name__)

_WARM_UP_CYCLES: Final = 8
"""Cycles of :meth:`_Run._warm_up` before the start."""

PERIOD_NS: Final = 2_000_000
"""Nominal cycle at 500 Hz [ns]; a compute longer than this is a deadline miss."""
GOAL_TOLERANCE_M: Final = 0.005
"""Final TCP position error under which the goal counts as reached [m]."""
STOP_TIMEOUT_S: Final = 3.0
REST_SPEED: Final = 1e-6
"""All joint speeds below this count as at rest [rad/s]."""
RECONNECT_INTERVAL_S: Final = 0.2
"""Between attempts to reach a robot that went away [s]."""
ROBOT_HALT: Final = "robot: "
"""``stopped_by`` of a run the robot ended by stopping itself (``robot: protective
stop``); the command line exits with 3."""
RESUME_SPEED: Final = 0.01
"""A halted arm counts as at rest for resuming below this joint speed [rad/s]
(a real arm's reported speed at rest is noise of ~1e-4 rad/s)."""
_WAIT_NOTE_S: Final = 5.0
"""While waiting for the robot, say so this often [s]."""
PROGRAM_START_TIMEOUT_S: Final = 5.0
"""How long an uploaded program may take to run [s]."""
MOVE_ACCELERATION: Final = 0.5
"""Acceleration of the move to the start pose, fastest joint [rad/s^2]."""
_ENDS_A_WAIT: Final = frozenset({Halt.PROGRAM_STOPPED, Halt.PROGRAM_REPLACED})
"""Halts that end the run even with ``on_robot_stop = wait``: a person stopped
the program, or another program took the robot; neither is undone by uploading
ours again."""
RECORD_INFLUENCE_M: Final = 0.3
"""Without the safety layer, the recording lists the pairs closer than this [m]."""
NO_OBSTACLE_CLEARANCE: Final = 1e8
"""Clearance register values above this mean "no obstacle" (the emulator writes 1e9)."""


def _orientation_error(r: np.ndarray[Any, Any], r_d: np.ndarray[Any, Any]) -> float:
    """Angle of ``r_d^T r`` [rad]."""
    cos = (float(np.trace(r_d.T @ r)) - 1.0) / 2.0
    return math.acos(min(1.0, max(-1.0, cos)))


class _Run:
    """One controller run: the objects and counters of :func:`run`."""

    def __init__(
        self,
        config: ControllerConfig,
        stop: StopFlag,
        gate: StartGate | None = None,
    ) -> None:
        self.config = config
        self.stop = stop
        self.gate = gate if gate is not None else StartGate(config.start_at_ns)
        self.scenario: Scenario = load_scenario(config.scenario)
        self.description = with_tool(
            get_description(self.scenario.robot), config.tool_capsules
        )
        self.model = RobotModel.from_description(self.description)
        self.duration_s = (
            config.duration_s
            if config.duration_s is not None
            else self.scenario.duration_s + config.settle_s
        )
        self.link = self._new_link()
        # In a cell of several arms: the others' capsules (None: a single arm).
        self.arm_link = ArmLink.from_config(config, self.description)
        self.caps = speed_caps(config)
        """The speed caps in force (:func:`controller.config.speed_caps`)."""
        limits = command_limits(
            config, self.description.qd_max, self.description.qdd_max
        )
        self.qd_max = limits.qd_max
        """Joint speed limits the layer and the guard hold [rad/s]."""
        self.qdd_max = limits.qdd_max
        """Joint acceleration limits the layer and the guard hold [rad/s^2]."""
        self._speedj_a = limits.speedj_acceleration
        """The acceleration of every speedj [rad/s^2] (:func:`command_limits`)."""
        self.policy = self._new_policy(self.model)
        self.step = self.policy.step
        self.guard = self.policy.guard
        self.safety = self.policy.safety
        capacity = int((self.duration_s + 5.0) * config.frequency_hz * 1.1) + 100
        self.log = CycleLog(capacity, self.description.dof)
        self.recorder: Recorder | None = None
        """The MCAP recording (``record`` and an ``out_dir``), opened at the start."""
        self.deadline_misses = 0
        self.collector = SlackCollector()
        self.cycles = 0
        self.link_losses = 0
        self.reconnect_ms: list[float] = []
        self.stopped_by: str = "end of scenario"
        self.supervisor = Supervisor()
        self.identity: RobotIdentity | None = None
        """What answered on the dashboard (set by the bring-up)."""
        self.robot_halts: list[dict[str, Any]] = []
        """Every time the robot stopped by itself: when, why, the remedy."""
        self._t0 = 0.0
        """Robot ``timestamp`` at scenario time 0 [s] (re-anchored on reconnect)."""
        self._lost = RobotLinkError("the robot link was lost")
        """Why the last :meth:`_send` failed."""
        self.debug: DebugStream | None = None
        """The live view's debug/status stream (None: ``debug_rate_hz`` 0)."""

    def _zenoh_config(self) -> zenoh.Config:
        """The session settings (embedded, or the json5 file's) and endpoints."""
        config = self.config
        connect = config.feed_connect
        if connect is None and config.zenoh_config is None:
            connect = DEFAULT_FEED_CONNECT
        return zenoh_config(connect or (), config.zenoh_config, config.debug_listen)

    def _new_link(self) -> RtdeLink:
        config = self.config
        port = config.udp_port if config.transport == "udp" else config.rtde_port
        return RtdeLink(
            config.robot_host,
            port,
            script_port=config.script_port,
            transport=config.transport,
            frequency_hz=config.frequency_hz,
            spin_us=config.receive_spin_us,
            dof=self.description.dof,
        )

    # ---------------------------------------------------------------- run
    def execute(self, session: zenoh.Session) -> dict[str, Any]:
        config = self.config
        subscriber = ObstacleSubscriber(
            session,
            config.cell,
            reopen=lambda: zenoh.open(self._zenoh_config()),
            estimate_offset=config.obstacle_clock == "estimate",
        )
        if self.arm_link is not None:
            self.arm_link.open()
        if config.debug_rate_hz > 0:
            self.debug = self._debug_stream(session)
        self.identity = self._bring_up()
        self.link.connect()
        try:
            state = self.link.start(replace_program=config.replace_program)
            state = self._at_start_pose(state)
            self._prepare(state)
            # Before the newest state: opening costs a few ms.
            self.recorder = self._open_recording()
            # The set-up took ~0.2 s: hold still from the newest state on.
            state = self.link.receive_state()
            # Everything allocated so far lives for the whole run: keep it out
            # of the collector's generations so a GC pass never walks it
            # mid-cycle.
            gc.freeze()
            state = self._wait_for_start(state, subscriber)
            self._loop(state, subscriber)
        except BaseException as exc:
            self.stopped_by = (
                f"error: {exc}" if isinstance(exc, Exception) else (type(exc).__name__)
            )
            raise
        finally:
            if not self.stopped_by.startswith(ROBOT_HALT):
                self._bring_to_rest()  # after a robot halt: nothing more into it
            self.link.pause()
            self.link.close()
            subscriber.close()
            if self.debug is not None:
                self.debug.close()
            if self.arm_link is not None:
                # Said stopped only when the arm was brought to rest at the end.
                self.arm_link.close(stopped=self.stopped_by == "end of scenario")
            if self.recorder is not None:
                try:
                    self.recorder.close()  # its summary and index
                except OSError as exc:
                    log.error("could not finish the recording: %s", exc)
        return self._summary(subscriber)

    # ------------------------------------------------------------ bring-up
    def _debug_stream(self, session: zenoh.Session) -> DebugStream:
        config = self.config
        arm = config.arm or SINGLE_ARM
        base: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
        if self.arm_link is not None:
            pose = self.arm_link.arm.base
            base = (*pose.position, *pose.quaternion)
        layer = self.safety.params if self.safety is not None else SafetyParams()
        return DebugStream(
            session,
            arm_debug_key(config.cell, arm),
            arm=arm,
            rate_hz=config.debug_rate_hz,
            base=base,
            d_safe=layer.d_safe,
            d_influence=layer.d_influence,
        )

    def _bring_up(self) -> RobotIdentity:
        """The dashboard checks before the RTDE link (:mod:`controller.bringup`).

        Raises:
            ControllerError: A check refused the start (the words say the fix).
        """
        config = self.config
        with DashboardClient(config.robot_host, config.dashboard_port) as dashboard:
            identity = identify(dashboard, config.robot_kind)
            check_remote_control(dashboard)
            sent = ensure_running(dashboard, power_on=config.power_on)
        log.info(
            "robot: %s, remote control%s",
            identity.describe(),
            f"; sent {' and '.join(sent)}" if sent else "; running",
        )
        units = {"joint_speed_cap": "rad/s", "joint_accel_cap": "rad/s^2"}
        caps = [
            f"{key.removesuffix('_cap').replace('_', ' ')} {value:g} "
            f"{units.get(key, 'm/s')}"
            for key, value in self.caps.items()
            if value is not None
        ]
        log.info(
            "speed caps (robot_kind %s): %s",
            config.robot_kind,
            ", ".join(caps) if caps else "none below the arm's own limits",
        )
        return identity

    @property
    def ground_truth(self) -> bool:
        """Whether the clearance register is the emulator's truth (else ignored)."""
        return (
            self.identity is not None
            and self.identity.emulator
            and self.config.robot_kind == "emulator"
        )

    def _at_start_pose(self, state: RobotState) -> RobotState:
        """The arm at the scenario's ``q0``: checked, or moved there if asked.

        Raises:
            BringupError: Farther than ``start_tolerance_rad`` without
                ``move_to_start``, or the move did not get there.
        """
        config = self.config
        q0 = self.scenario.q0
        error, joint = start_pose_error(state.q, q0)
        if error <= config.start_tolerance_rad:
            return state
        where = f"joint {joint} ({self.description.joint_names[joint]})"
        if not config.move_to_start:
            raise BringupError(
                f"the arm is {error:.3f} rad from scenario {self.scenario.name}'s "
                f"start pose at {where} (tolerance {config.start_tolerance_rad:g} "
                "rad): move it there on the pendant, or start with --move-to-start "
                f"(a slow joint move at up to {config.move_speed:g} rad/s that does "
                "not avoid obstacles)"
            )
        log.warning(
            "moving to scenario %s's start pose: %.3f rad at %s, at up to %g rad/s; "
            "this move does not avoid obstacles",
            self.scenario.name,
            error,
            where,
            config.move_speed,
        )
        return self._move_to(q0, state)

    def _move_to(self, target: Sequence[float], state: RobotState) -> RobotState:
        """A straight joint-space move to ``target`` over the command channel.

        The fastest joint runs at ``move_speed`` and brakes at
        :data:`MOVE_ACCELERATION` to arrive at rest (speedj, one command per
        state), every state supervised. Bounded in time.

        Raises:
            BringupError: The robot stopped on the way, or the move took too long.
        """
        config = self.config
        goal = np.asarray(target, dtype=np.float64)
        start_error, _ = start_pose_error(state.q, target)
        v_max, a = config.move_speed, MOVE_ACCELERATION
        deadline = time.monotonic() + 2.0 + 3.0 * (start_error / v_max + v_max / a)
        tolerance = config.start_tolerance_rad / 2
        while True:
            condition = self.supervisor.check(state.values)
            if condition is not None:
                raise BringupError(
                    f"the robot stopped while moving to the start pose: "
                    f"{condition.describe()}"
                )
            e = goal - np.asarray(state.q, dtype=np.float64)
            worst = float(np.max(np.abs(e)))
            at_rest = max(abs(x) for x in state.qd) < RESUME_SPEED
            if worst <= tolerance and at_rest:
                log.info("at the start pose (%.4f rad)", worst)
                return state
            if time.monotonic() > deadline:
                raise BringupError(
                    f"the move to the start pose did not arrive in time "
                    f"({worst:.3f} rad left)"
                )
            # The speed that still stops at the target, capped.
            speed = min(v_max, math.sqrt(2.0 * a * max(worst - tolerance / 2, 0.0)))
            qd = e / worst * speed if worst > 0 else np.zeros_like(e)
            self.link.send_command(state.state_seq, tuple(qd.tolist()), a)
            state = self.link.receive_state()

    def _new_policy(self, model: RobotModel) -> CyclePolicy:
        """The cycle policy the configuration asks for, on ``model``."""
        config = self.config
        desc = self.description
        dt = 1.0 / config.frequency_hz
        strategy = strategy_class(config.strategy)(model, config.strategy_params)
        safety = (
            SafetyLayer(self.qd_max, self.qdd_max, desc.q_min, desc.q_max, dt)
            if config.safety
            else None
        )
        return CyclePolicy(
            ControlStep(model, strategy),
            CommandGuard(self.qd_max, self.qdd_max, dt),
            safety,
            PolicyParams(
                stale_after_s=config.stale_after_s,
                stale_speed_bound=config.stale_speed_bound,
                blocked_after_s=config.blocked_after_s,
                tcp_speed_cap=self.caps["tcp_speed_cap"],
            ),
        )

    def _prepare(self, state: RobotState) -> None:
        """One-off set-up at the arm's first measured ``q``, before the start.

        A strategy's own (e.g. its self-collision pairs) and the policy's
        (the layer's self pairs), ~0.1 s; then a few warm-up cycles on a
        throwaway policy of the same configuration (its own model, guard,
        layer and counters) with an obstacle closing on the tool, so that
        the first real cycle runs code that already ran. Without both, the
        first cycle took 20-140 ms and the robot's watchdog tripped at the
        start.
        """
        q = np.asarray(state.q, dtype=np.float64)
        qd = np.asarray(state.qd, dtype=np.float64)
        self.model.update(q)
        self.policy.prepare()
        warm_model = RobotModel.from_description(self.description)
        warm_model.update(q)
        warm = self._new_policy(warm_model)
        warm.prepare()
        self._warm_up(warm, q, qd)

    def _warm_up(self, policy: CyclePolicy, q: Any, qd: Any) -> None:
        """Run ``policy`` for a few cycles at ``q`` with a sphere nearing the tool."""
        model = policy.step.model
        policy.reset(qd)
        tcp = model.tcp_position()
        reference = TaskReference(
            p_d=tcp, R_d=model.tcp_rotation(), v_d=np.zeros(3), w_d=np.zeros(3)
        )
        dt = 1.0 / self.config.frequency_hz
        for k in range(_WARM_UP_CYCLES):
            # From 0.2 m down to 0.06 m off the tool centre, approaching.
            gap = 0.2 - 0.14 * k / max(_WARM_UP_CYCLES - 1, 1)
            centre = tcp + np.array([gap, 0.0, 0.0])
            sphere = Obstacle(
                0,
                Shape.SPHERE,
                (float(centre[0]), float(centre[1]), float(centre[2])),
                size=(0.03,),
                velocity=(-0.3, 0.0, 0.0),
            )
            policy.cycle(q, qd, (sphere,), age_s=0.0, reference=reference, dt=dt)

    def _wait_for_start(
        self, state: RobotState, subscriber: ObstacleSubscriber
    ) -> RobotState:
        """Hold the arm still until the run's start instant (if it has one).

        With the start gate open the instant arrives on stdin (the launcher
        writes it once every process is ready); the config then carries it.

        Raises:
            ControllerError: The gate closed without an instant.
            KeyboardInterrupt: Stopped while waiting.
        """
        gate = self.gate
        if gate.waiting:
            log.info("start gate: holding still until the start instant (stdin)")
        while True:
            start_at = gate.start_at_ns
            if start_at is None and not gate.waiting:
                if gate.error is not None:
                    raise ControllerError(f"no start instant: {gate.error}")
                return state  # no shared start: go now
            if start_at is not None and time.time_ns() >= start_at:
                break
            if self.stop.is_set():
                raise KeyboardInterrupt
            subscriber.poll()
            if self.arm_link is not None:  # peers see this arm before the start
                self.arm_link.cycle(state.q, state.qd, None)
            # Hold still, but keep the program's watchdog fed.
            self.link.send_command(
                state.state_seq,
                (0.0,) * self.description.dof,
                self.config.stop_deceleration,
            )
            state = self.link.receive_state()
        if self.config.start_at_ns != start_at:
            self.config = dataclasses.replace(self.config, start_at_ns=start_at)
        return state

    def _loop(self, state: RobotState, subscriber: ObstacleSubscriber) -> None:
        self._anchor_task_clock(state, 0.0)
        model = self.model
        model.update(np.asarray(state.q, dtype=np.float64))
        p0 = model.tcp_position()
        self.start_position = np.array([float(p0[0]), float(p0[1]), float(p0[2])])
        self.r_start = np.array(model.tcp_rotation(), dtype=np.float64)
        # The collector runs after each send, not wherever it would strike.
        if self.debug is not None:
            self.debug.set_plan(self.scenario, self.start_position)
        with self.collector:
            self._cycles(state, subscriber)
        if self.stop.is_set():
            self.stopped_by = "signal"

    def _open_recording(self) -> Recorder | None:
        """The run's MCAP recorder in ``out_dir`` (None: ``record`` off, or nowhere)."""
        config = self.config
        if not config.record or not config.out_dir:
            return None
        out = Path(config.out_dir)
        try:
            out.mkdir(parents=True, exist_ok=True)
            return self._new_recorder(out)
        except OSError as exc:
            log.error("no recording: %s", exc)  # the run goes on without one
            return None

    def _new_recorder(self, out: Path) -> Recorder:
        """A recorder of ``out/recording.mcap``, the run's facts in its metadata."""
        config = self.config
        desc = self.description
        return Recorder(
            out / RECORDING_FILE,
            dof=desc.dof,
            capsule_names=self.model.capsule_names,
            influence_m=self.safety.d_influence
            if self.safety is not None
            else RECORD_INFLUENCE_M,
            metadata={
                "scenario": self.scenario.name,
                "strategy": config.strategy,
                "mode": str(config.mode.value),
                "robot": self.scenario.robot,
                "joint_names": json.dumps(list(desc.joint_names)),
                "capsule_names": json.dumps(list(self.model.capsule_names)),
                "frequency_hz": repr(config.frequency_hz),
                "frame_id": "base",
                "version": project_version(),
                "config": json.dumps(effective_config(config), sort_keys=True),
            },
        )

    def _cycles(self, state: RobotState, subscriber: ObstacleSubscriber) -> None:
        """The control cycles from ``state`` until the end or a stop (:meth:`_loop`)."""
        config = self.config
        scenario = self.scenario
        model = self.model
        dt = 1.0 / config.frequency_hz
        stale_ns = int(config.stale_after_s * 1e9)
        resubscribe_ns = int(config.resubscribe_after_s * 1e9)
        start_position = (
            float(self.start_position[0]),
            float(self.start_position[1]),
            float(self.start_position[2]),
        )
        r_start = self.r_start
        zero3 = np.zeros(3)
        previous_ns = state.received_ns
        policy = self.policy
        policy.reset(state.qd)
        ground_truth = self.ground_truth
        next_status = time.monotonic() + config.status_interval_s
        recorder = self.recorder
        next_resubscribe_ns = time.monotonic_ns() + resubscribe_ns
        t = 0.0
        scene = subscriber.poll()
        while not self.stop.is_set():
            t = float(state.values["timestamp"]) - self._t0
            if t > self.duration_s:
                break
            condition = self.supervisor.check(state.values)
            if condition is not None:
                resumed = self._robot_halted(condition, state, t)
                if resumed is None:
                    break
                state = resumed
                policy.reset(state.qd)
                previous_ns = state.received_ns
                continue
            # The scene was taken from zenoh (and decoded) in the previous
            # cycle's slack: decoding is off the critical path, and the data
            # are at most one period older for it (the age says so).
            age = subscriber.age_ns(time.time_ns())
            if self.arm_link is not None:  # the other arms' capsules count too
                age = self.arm_link.cycle(state.q, state.qd, age)
            stale = age is None or age > stale_ns
            if not stale:
                next_resubscribe_ns = time.monotonic_ns() + resubscribe_ns
            elif resubscribe_ns and time.monotonic_ns() > next_resubscribe_ns:
                # The feed has been silent for long: a subscription that no
                # longer matches is the one failure a redeclare repairs.
                next_resubscribe_ns = time.monotonic_ns() + resubscribe_ns
                log.warning("no obstacle data for long: %s", subscriber.recover())
            ref = scenario.task.reference(min(t, scenario.duration_s), start_position)
            p_d = np.asarray(ref.position, dtype=np.float64)
            v_d = (
                np.asarray(ref.linear_velocity, dtype=np.float64)
                if t <= scenario.duration_s
                else zero3
            )
            q = np.asarray(state.q, dtype=np.float64)
            seq = state.state_seq
            reference = TaskReference(p_d=p_d, R_d=r_start, v_d=v_d, w_d=zero3)
            obstacles = scene.obstacles if scene is not None else ()
            if self.arm_link is not None:
                obstacles = self.arm_link.obstacles(obstacles)
            decision = policy.decide(
                q,
                state.qd,
                obstacles,
                age_s=None if age is None else age / 1e9,
                reference=reference,
                dt=dt,
            )
            link_qd = decision.qd
            mode = (
                cc.CommandMode.STOP
                if decision.kind is CommandKind.STOP
                else cc.CommandMode.SPEEDJ
            )
            sent = self._send(seq, link_qd, mode)
            sent_ns = time.monotonic_ns()
            # The bookkeeping the robot does not wait for: after the send.
            decision = policy.account(decision)
            for event in decision.events:
                log.warning("%s", event)
            d_min = decision.d_min
            activation = decision.activation
            strategy_qd = decision.step.qd if decision.step is not None else link_qd
            filtered = decision.safety is not None and decision.safety.modified
            compute_ns = sent_ns - state.received_ns
            if state.skipped or compute_ns > PERIOD_NS:
                self.deadline_misses += 1
            clearance = (
                float(state.values[cc.CLEARANCE_REGISTER])
                if ground_truth
                else math.nan  # a real arm's register 25 means nothing
            )
            if clearance >= NO_OBSTACLE_CLEARANCE:
                clearance = math.inf
            self.log.append(
                t=t,
                state_seq=seq,
                q=q,
                qd=state.qd,
                qd_cmd=link_qd,
                qd_strategy=strategy_qd,
                tcp=model.tcp_position(),
                tcp_ref=p_d,
                d_min=d_min,
                clearance=clearance,
                period_us=(state.received_ns - previous_ns) / 1e3,
                compute_us=compute_ns / 1e3,
                obstacle_age_us=math.nan if age is None else age / 1e3,
                latency_us=float(state.values[cc.LATENCY_REGISTER]) * 1e6,
                wall_s=time.time_ns() / 1e9,
                skipped=state.skipped,
                stale=float(decision.stale),
                activation=activation,
                filtered=float(filtered),
                blocked=float(decision.blocked),
            )
            if recorder is not None:
                began_ns = time.perf_counter_ns()
                try:
                    recorder.cycle(
                        self.log,
                        t + self._t0,
                        decision,
                        obstacles,
                        self.step.last_scene,
                    )
                except Exception:  # a recording is not worth the run
                    log.exception("recording failed: the run goes on without it")
                    recorder = None
                else:
                    self.log.set_last(
                        "record_us", (time.perf_counter_ns() - began_ns) / 1e3
                    )
            self.cycles += 1
            if config.status_interval_s and time.monotonic() >= next_status:
                next_status += config.status_interval_s
                numbers = self._status(t)
                if recorder is not None:
                    recorder.status(numbers, time.time_ns(), t + self._t0)
            if self.debug is not None:
                self.debug.after_send(
                    sent_ns,
                    t=t,
                    cycles=self.cycles,
                    model=model,
                    policy=policy,
                    decision=decision,
                    run_log=self.log,
                    misses=self.deadline_misses,
                    duration_s=self.duration_s,
                    reference=p_d,
                )
            scene = subscriber.poll()  # for the next cycle (see its top)
            self.collector.collect()
            previous_ns = state.received_ns
            if sent:
                try:
                    state = self.link.receive_state()
                    continue
                except RobotLinkError as exc:
                    lost: RobotLinkError = exc
            else:
                lost = self._lost
            state = self._reconnect(lost, t)
            policy.reset(state.qd)
            previous_ns = state.received_ns

    def _robot_halted(
        self, condition: RobotCondition, state: RobotState, t: float
    ) -> RobotState | None:
        """The robot stopped by itself: stop commanding; end, or wait and resume.

        One STOP command with zero velocity goes out at once, so the registers
        hold no motion if someone presses play. With ``on_robot_stop = exit``
        the run ends (exit code 3); with ``wait`` (unless the program was
        stopped or replaced: :data:`_ENDS_A_WAIT`) the controller waits for
        the robot to be ready (:meth:`_wait_until_ready`) and resumes the task
        where it stopped, from rest: the task clock is re-anchored at ``t``.

        Returns:
            The state to resume from, or None to end the run (``stopped_by``
            says why).
        """
        halted_at = time.monotonic()
        log.error("robot stopped at t = %.3f s: %s", t, condition.describe())
        record: dict[str, Any] = {
            "t_s": round(t, 3),
            **condition.as_dict(),
            "resumed_after_s": None,
        }
        self.robot_halts.append(record)
        self._send(state.state_seq, (0.0,) * self.description.dof, cc.CommandMode.STOP)
        if self.config.on_robot_stop == "exit" or condition.halt in _ENDS_A_WAIT:
            self.stopped_by = f"{ROBOT_HALT}{condition.halt}"
            return None
        ready = self._wait_until_ready(state, condition, halted_at)
        if ready is None:
            return None
        state = ready
        waited_s = time.monotonic() - halted_at
        record["resumed_after_s"] = round(waited_s, 3)
        self._t0 = float(state.values["timestamp"]) - t
        log.warning(
            "robot ready again after %.1f s: resuming the task at t = %.3f s, from "
            "rest",
            waited_s,
            t,
        )
        return state

    def _wait_until_ready(
        self, state: RobotState, condition: RobotCondition, since: float
    ) -> RobotState | None:
        """Hold still until the robot can be commanded again; its first state.

        Every state gets a STOP command with zero velocity (it moves nothing and
        keeps the program's RTDE watchdog fed while it is paused). A change of
        condition is logged; a program the robot stopped on its way (an
        emergency stop, a power loss) is uploaded again once the robot is
        otherwise ready; the arm must be at rest.

        Returns:
            The first commandable state at rest; None (logged, ``stopped_by``
            set) when still not ready after ``robot_wait_timeout_s`` or another
            program took the robot.

        Raises:
            KeyboardInterrupt: Stopped while waiting.
        """
        timeout_s = self.config.robot_wait_timeout_s
        deadline = since + timeout_s if timeout_s else math.inf
        log.warning(
            "waiting for the robot to be ready again (%s)",
            f"up to {timeout_s:g} s" if timeout_s else "for ever",
        )
        zeros = (0.0,) * self.description.dof
        current: RobotCondition | None = condition
        next_note = time.monotonic() + _WAIT_NOTE_S
        while True:
            if self.stop.is_set():
                raise KeyboardInterrupt
            if time.monotonic() > deadline:
                self.stopped_by = f"{ROBOT_HALT}{condition.halt}"
                log.error(
                    "the robot was not ready again within %g s%s: giving up",
                    timeout_s,
                    f" ({current.halt})" if current is not None else "",
                )
                return None
            self._send(state.state_seq, zeros, cc.CommandMode.STOP)
            state = self.link.receive_state()
            now = self.supervisor.check(state.values)
            if now != current:
                if now is not None:
                    log.warning("robot: %s", now.describe())
                current = now
            if now is not None and now.halt is Halt.PROGRAM_STOPPED:
                self.link.upload_program()
                state = self._until_program_plays(state)
                current = self.supervisor.check(state.values)
                continue
            if now is not None and now.halt is Halt.PROGRAM_REPLACED:
                self.stopped_by = f"{ROBOT_HALT}{now.halt}"
                return None  # someone else took the robot: do not fight them
            if now is None and max(abs(x) for x in state.qd) < RESUME_SPEED:
                self.supervisor.reset()
                return state
            if time.monotonic() >= next_note:
                next_note += _WAIT_NOTE_S
                log.info(
                    "still waiting for the robot (%.0f s)%s",
                    time.monotonic() - since,
                    f": {current.halt}" if current is not None else ": arm moving",
                )

    def _until_program_plays(self, state: RobotState) -> RobotState:
        """After an upload: hold still until the program runs (bounded)."""
        deadline = time.monotonic() + PROGRAM_START_TIMEOUT_S
        zeros = (0.0,) * self.description.dof
        while time.monotonic() < deadline:
            self._send(state.state_seq, zeros, cc.CommandMode.STOP)
            state = self.link.receive_state()
            if self.supervisor.check(state.values) is None:
                log.info("program %s running again", cc.PROGRAM_NAME)
                break
        return state

    def _send(self, seq: int, qd: Any, mode: cc.CommandMode) -> bool:
        """Send one command; False (and the error kept) if the link is gone."""
        # speedj's leading axis at the fastest joint's limit: a change the
        # guard let through is reached within one period (command_limits).
        # The robot refuses more than its fastest joint's limit.
        accel = (
            self._speedj_a
            if mode is cc.CommandMode.SPEEDJ
            else min(self.config.stop_deceleration, self._speedj_a)
        )
        try:
            self.link.send_command(seq, qd, accel, mode)
        except RobotLinkError as exc:
            self._lost = exc
            return False
        return True

    def _anchor_task_clock(self, state: RobotState, t_now: float) -> None:
        """Make the robot's ``timestamp`` read scenario time ``t_now`` [s] now.

        With a shared start instant the scenario time is the wall clock's (the
        feed and the emulator's ground truth follow it); otherwise ``t_now``.
        """
        t = t_now
        if self.config.start_at_ns is not None:
            # Joined late or reconnected: the scenario clock kept running.
            t = max(0.0, (time.time_ns() - self.config.start_at_ns) / 1e9)
        self._t0 = float(state.values["timestamp"]) - t

    def _reconnect(self, lost: RobotLinkError, t_lost: float) -> RobotState:
        """Connect again after the link was lost; the first state of the new link.

        The robot's own watchdog stops the arm meanwhile (a real UR's script,
        or the emulator's ``swerve_control``). Retries every
        ``RECONNECT_INTERVAL_S`` for ``reconnect_timeout_s``; the program is
        uploaded again if the robot no longer runs it (it restarted), and the
        task clock is re-anchored to the new robot's timestamps.

        Raises:
            RobotLinkError: Not reconnected within ``reconnect_timeout_s`` (or
                reconnecting is disabled: 0).
        """
        config = self.config
        self.link_losses += 1
        if not config.reconnect_timeout_s:
            raise lost
        log.error(
            "lost the robot link (%s): reconnecting for up to %.1f s",
            lost,
            config.reconnect_timeout_s,
        )
        self.link.close()
        lost_at = time.monotonic()
        deadline = lost_at + config.reconnect_timeout_s
        attempts = 0
        while True:
            if self.stop.is_set():
                raise KeyboardInterrupt
            attempts += 1
            link = self._new_link()
            try:
                link.connect()
                state = link.start()
            except RobotLinkError as exc:
                link.close()
                if time.monotonic() + RECONNECT_INTERVAL_S > deadline:
                    raise RobotLinkError(
                        f"robot link lost and not back within "
                        f"{config.reconnect_timeout_s:g} s ({attempts} attempts; "
                        f"last: {exc})"
                    ) from None
                time.sleep(RECONNECT_INTERVAL_S)
                continue
            break
        self.link = link
        elapsed_s = time.monotonic() - lost_at
        self.reconnect_ms.append(elapsed_s * 1e3)
        self._anchor_task_clock(state, t_lost + elapsed_s)
        log.warning(
            "robot link back after %.0f ms (%d attempts): resuming from the "
            "measured state",
            elapsed_s * 1e3,
            attempts,
        )
        return state

    def _status(self, t: float) -> dict[str, Any]:
        """Log the status line; its numbers (``swerve.Status`` of the recording)."""
        v = self.log.view()
        recent = slice(max(0, self.log.rows - 500), self.log.rows)
        period = v["period_us"][recent]
        mean_us = float(np.nanmean(period)) if period.size else math.nan
        hz = 1e6 / mean_us if mean_us > 0 else math.nan  # (nan > 0 is False)
        lat = stats(v["latency_us"][recent])["p99"]
        clearance = v["clearance"][: self.log.rows]
        finite = clearance[np.isfinite(clearance)]
        log.info(
            "status: t %.1f/%.1f s, loop %.0f Hz, latency p99 %s µs, clearance "
            "min %s, misses %d, stale %d%s",
            t,
            self.duration_s,
            hz,
            "-" if lat is None else f"{lat:.0f}",
            f"{finite.min() * 1e3:.0f} mm" if finite.size else "-",
            self.deadline_misses,
            self.policy.stale_cycles,
            ", BLOCKED" if self.policy.blocked.blocked else "",
        )
        return {
            "t": t,
            "duration_s": self.duration_s,
            "loop_hz": hz,
            "latency_p99_us": lat,
            "clearance_min_m": float(finite.min()) if finite.size else None,
            "deadline_misses": self.deadline_misses,
            "stale_cycles": self.policy.stale_cycles,
            "blocked": self.policy.blocked.blocked,
        }

    def _bring_to_rest(self) -> None:
        """STOP commands until the arm is at rest (bounded), whatever happened."""
        link = self.link
        if link.sock is None or not link.input_recipe_id:
            return
        deadline = time.monotonic() + STOP_TIMEOUT_S
        try:
            while time.monotonic() < deadline:
                state = link.receive_state()
                link.send_command(
                    state.state_seq,
                    (0.0,) * self.description.dof,
                    self.config.stop_deceleration,
                    cc.CommandMode.STOP,
                )
                if max(abs(x) for x in state.qd) < REST_SPEED:
                    log.info("arm at rest")
                    return
            log.error("the arm did not come to rest within %.1f s", STOP_TIMEOUT_S)
        except (RobotLinkError, OSError) as exc:
            log.error(
                "could not command the stop: %s (the robot's watchdog stops it)", exc
            )

    # ------------------------------------------------------------ summary
    def _safety_summary(self) -> dict[str, Any]:
        """The safety layer's and the blocked monitor's counters."""
        policy = self.policy
        layer = self.safety
        return {
            "safety": layer is not None,
            "safety_modified_cycles": None if layer is None else layer.modified_cycles,
            "safety_infeasible_cycles": None
            if layer is None
            else layer.infeasible_cycles,
            "speed_cap_law": None if layer is None else layer.speed_cap_law(),
            "blocked_s": policy.blocked.blocked_s,
            "blocked_episodes": policy.blocked.episodes,
            "stalled_s": policy.arrival.stalled_s,
            "stalled_episodes": policy.arrival.episodes,
            "chatter_reversals_per_s": policy.chatter.per_second,
            "near_obstacle_s": policy.chatter.near_s,
        }

    def _summary(self, subscriber: ObstacleSubscriber) -> dict[str, Any]:
        v = self.log.view()
        model = self.model
        n = self.log.rows
        period = v["period_us"][1:] if n > 1 else v["period_us"]
        mean_period = float(np.nanmean(period)) if period.size else math.nan
        p0 = self.start_position
        end = np.array(
            self.scenario.task.end_position((float(p0[0]), float(p0[1]), float(p0[2])))
        )
        if n:
            model.update(v["q"][-1])
            position_error = float(np.linalg.norm(model.tcp_position() - end))
            orientation_error = _orientation_error(
                np.asarray(model.tcp_rotation()), self.r_start
            )
        else:
            position_error = orientation_error = math.nan
        clearance = v["clearance"]
        finite = clearance[np.isfinite(clearance)]
        return {
            "scenario": self.scenario.name,
            "strategy": self.config.strategy,
            "mode": self.config.mode,
            "transport": self.config.transport,
            "duration_s": float(v["t"][-1]) if n else 0.0,
            "cycles": n,
            "loop_hz_mean": 1e6 / mean_period if mean_period else None,
            "period_us": stats(period),
            "compute_us": stats(v["compute_us"]),
            "record_us": stats(v["record_us"]),
            "recording": None
            if self.recorder is None
            else {
                "file": RECORDING_FILE,
                "dropped_chunks": self.recorder.dropped_chunks,
                "error": self.recorder.error,
            },
            "obstacle_age_us": stats(v["obstacle_age_us"]),
            "reported_latency_us": stats(v["latency_us"]),
            "deadline_misses": self.deadline_misses,
            "gc": self.collector.summary(),
            "skipped_states": int(np.nansum(v["skipped"])),
            "stale_cycles": self.policy.stale_cycles,
            "stale_episodes": self.policy.stale_episodes,
            **self._safety_summary(),
            "min_distance_belief_m": float(np.nanmin(v["d_min"]))
            if n and np.isfinite(v["d_min"]).any()
            else None,
            "min_clearance_reported_m": float(finite.min()) if finite.size else None,
            "final_position_error_m": position_error,
            "final_orientation_error_rad": orientation_error,
            "goal_reached": bool(position_error < GOAL_TOLERANCE_M),
            "task_outcome": task_outcome(
                bool(position_error < GOAL_TOLERANCE_M),
                self.policy.blocked.episodes,
                self.policy.arrival.episodes,
            ),
            "scenes_received": subscriber.received,
            "feed_clock_offset_ms": None
            if subscriber.clock is None or subscriber.clock.offset_ns is None
            else round(subscriber.clock.offset_ns / 1e6, 3),
            "scenes_rejected": subscriber.rejected,
            "scenes_out_of_order": subscriber.out_of_order,
            "feed_restarts_seen": subscriber.restarts_seen,
            "resubscribes": subscriber.resubscribes,
            "commands_blocked": self.guard.blocked,
            "commands_speed_clamped": self.guard.speed_clamps,
            "commands_accel_clamped": self.guard.accel_clamps,
            "link_losses": self.link_losses,
            "reconnect_ms": self.reconnect_ms,
            "stopped_by": self.stopped_by,
            "robot_halts": self.robot_halts,
            "speed_caps": self.caps,
            "robot": None
            if self.identity is None
            else {
                "model": self.identity.model,
                "serial": self.identity.serial,
                "emulator": self.identity.emulator,
                "kind": self.config.robot_kind,
            },
            "arm_link": None if self.arm_link is None else self.arm_link.summary(),
            "debug_stream": None if self.debug is None else self.debug.summary(),
            "version": project_version(),
            "config": {TABLE: effective_config(self.config)},
        }


def run(
    config: ControllerConfig,
    *,
    stop: StopFlag | None = None,
    scheduling: Scheduling | None = None,
    gate: StartGate | None = None,
) -> dict[str, Any]:
    """Run the controller until the scenario ends or ``stop`` is set.

    Without ``stop``, SIGINT and SIGTERM set one. Returns the summary; writes
    ``cycles.npz`` and ``controller_summary.json`` to ``config.out_dir``. The
    summary carries the project ``version``, the effective configuration
    (``config``, one table per process: ``{"controller": {...}}``, see
    :func:`controller.config.effective_config`) and ``scheduling``: the
    process's real-time request as the CLI made it (``scheduling``), else the
    policy in force. ``gate`` holds the run's start instant when it arrives
    later (``--start-at-ns stdin``); without one, ``config.start_at_ns``.

    Raises:
        ControllerError: the robot or the feed could not be reached, the robot
            refused the setup, or the start gate closed without an instant.
    """
    signals = contextlib.ExitStack()  # SIGINT/SIGTERM while no stop is given
    if stop is None:
        stop = signals.enter_context(StopEvent())  # settable from a handler
        signals.enter_context(stop_on_signals(stop.set))
    run_ = _Run(config, stop, gate)
    try:
        try:
            session = zenoh.open(run_._zenoh_config())
        except zenoh.ZError as exc:
            raise ControllerError(f"cannot open a zenoh session: {exc}") from None
        try:
            log.info(
                "ready: scenario %s, strategy %s mode %s, robot %s:%d (%s)",
                run_.scenario.name,
                config.strategy,
                config.mode,
                config.robot_host,
                run_.link.port,
                config.transport,
            )
            if native.REASON:
                log.warning(
                    "safety layer kernels: numba's JIT (%s); it costs numba's "
                    "import at start, nothing per cycle",
                    native.REASON,
                )
            summary = run_.execute(session)
        finally:
            session.close()  # type: ignore[no-untyped-call]
    finally:
        signals.close()
        if config.out_dir:
            out = Path(config.out_dir)
            out.mkdir(parents=True, exist_ok=True)
            run_.log.save(out / "cycles.npz")
    summary["scheduling"] = (scheduling or current_scheduling()).as_dict()
    summary["kernels"] = native.BACKEND
    if config.out_dir:
        with open(Path(config.out_dir) / "controller_summary.json", "w") as fh:
            json.dump(summary, fh, indent=2, sort_keys=True)
            fh.write("\n")
    _say_outcome(summary)
    log.info("summary: %s", json.dumps(summary, sort_keys=True))
    return summary


_OUTCOME_REASONS = {
    "blocked": "reported blocked while it ran",
    "stalled": "its arrival reported stalled while it ran",
    "short": "neither blocked nor stalled while it ran: still closing in when the time "
    "ran out, or ended before its reference arrived",
}


def _say_outcome(summary: dict[str, Any]) -> None:
    """One last line on the task: a missed goal is said, with its reason."""
    outcome = summary.get("task_outcome")
    if outcome is None or outcome == "reached":
        return
    error = summary.get("final_position_error_m")
    far = f"{error * 1e3:.0f} mm" if isinstance(error, float) else "an unknown distance"
    log.warning(
        "task not completed: the TCP ended %s from the goal (%s)",
        far,
        _OUTCOME_REASONS[outcome],
    )
