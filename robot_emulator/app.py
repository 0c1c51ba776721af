"""The emulator process: build the robot, serve it, summarise on exit.

Unlike an asyncio shell, the emulator runs one synchronous
``selectors`` loop (see :mod:`robot_emulator.server`): a hard 500 Hz cycle with
I/O served in its slack is simpler to reason about, and measurably steadier,
than an event loop whose callbacks the tick would have to share the GIL with.
SIGINT and SIGTERM are handled here, in one place, by setting a flag the loop
checks every cycle.

The robot is ``config.robot`` (``--robot``), else the scenario's ``robot``,
else the UR5e (:func:`robot_name`).

The ground truth of the obstacles (for the clearance the robot measures every
cycle) comes from the scenario when one is given, else from the obstacle feed
when its endpoints are, else there are none (see
:mod:`robot_emulator.obstacle_source`). The scenario's start instant is turned
into a tick index immediately before the loop starts.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any, Final

import zenoh

from protocol.process.config import project_version, to_table
from protocol.process.realtime import Scheduling, current_scheduling
from protocol.process.signals import StopEvent, StopFlag, stop_on_signals
from protocol.process.start_gate import StartGate
from protocol.process.stats import summarize
from protocol.rtde.robot_status import RobotMode
from protocol.wire.keys import scene_key
from protocol.world.robots import get_description, with_tool
from protocol.world.scenario import Scenario
from protocol.world.scenario_file import ScenarioError, load_scenario
from robot_emulator.config import (
    DEFAULT_ROBOT,
    TABLE,
    EmulatorConfig,
    resolved_spin_us,
)
from robot_emulator.errors import EmulatorError
from robot_emulator.obstacle_source import (
    FeedSource,
    ObstacleSource,
    ScenarioSource,
    open_feed_session,
    start_tick_for,
)
from robot_emulator.peer_arms import with_peer_arms
from robot_emulator.programs.swerve import SwerveProgram
from robot_emulator.programs.ur_rtde import URRtdeProgram
from robot_emulator.robot import Robot, RobotIdentity
from robot_emulator.server import EmulatorServer

__all__ = ["build_obstacle_source", "build_robot", "robot_name", "run", "summary"]

log = logging.getLogger(__name__)

_BOOT_MODES: Final = {
    "running": RobotMode.RUNNING,
    "idle": RobotMode.IDLE,
    "power_off": RobotMode.POWER_OFF,
}


def robot_name(config: EmulatorConfig) -> str:
    """The robot to emulate: ``config.robot``, else the scenario's, else the UR5e.

    Raises:
        EmulatorError: the scenario is needed and cannot be loaded.
    """
    if config.robot is not None:
        return config.robot
    if config.scenario is not None:
        return _load_scenario(config.scenario).robot
    return DEFAULT_ROBOT


def build_robot(config: EmulatorConfig) -> Robot:
    """The robot state described by ``config``, with its boot program if any.

    Raises:
        EmulatorError: the robot is unknown, or ``q0`` does not fit it.
    """
    name = robot_name(config)
    try:
        description = with_tool(get_description(name), config.tool_capsules)
    except KeyError as exc:
        raise EmulatorError(str(exc.args[0])) from None
    try:
        robot = Robot(description, RobotIdentity(version=config.version), config.q0)
    except ValueError as exc:
        raise EmulatorError(f"robot {name}: {exc}") from None
    robot.robot_mode = _BOOT_MODES[config.boot_mode]
    if config.program == SwerveProgram.name:
        robot.start_program(
            SwerveProgram(config.watchdog_cycles, config.stop_deceleration)
        )
    elif config.program == URRtdeProgram.name:
        robot.start_program(URRtdeProgram(0))
    return robot


def _load_scenario(name: str) -> Scenario:
    try:
        return load_scenario(name)
    except (ScenarioError, OSError) as exc:
        raise EmulatorError(f"cannot load scenario: {exc}") from None


def build_obstacle_source(
    config: EmulatorConfig, robot: Robot
) -> tuple[ObstacleSource | None, zenoh.Session | None]:
    """The ground truth's source: the scenario, else the feed, else none.

    Returns:
        The source (scenario time 0 at the first tick until
        :func:`_anchor_start` moves it) and the zenoh session the caller
        closes, if one was opened.

    Raises:
        EmulatorError: the scenario cannot be loaded, or the zenoh session
            cannot be opened.
    """
    if config.scenario is not None:
        scenario = _load_scenario(config.scenario)
        if scenario.robot != robot.description.name:
            log.warning(
                "scenario %s is for robot %s; this emulator is a %s",
                scenario.name,
                scenario.robot,
                robot.description.name,
            )
        if config.feed_connect:
            log.info("the scenario is the ground truth: the feed is not subscribed")
        log.info(
            "ground truth: scenario %s, %d obstacles, %g s",
            scenario.name,
            len(scenario.obstacles),
            scenario.duration_s,
        )
        return ScenarioSource(scenario, robot.tick_count + 1, robot.dt), None
    if not config.feed_connect:
        return None, None
    endpoints = ", ".join(config.feed_connect)
    try:
        session = open_feed_session(config.feed_connect)
    except zenoh.ZError as exc:
        raise EmulatorError(
            f"cannot open a zenoh session to {endpoints}: {exc}"
        ) from None
    try:
        source = FeedSource(
            session,
            scene_key(config.cell),
            start_tick=robot.tick_count + 1,
            dt=robot.dt,
        )
    except BaseException:
        session.close()  # type: ignore[no-untyped-call]
        raise
    log.info("ground truth: obstacle feed %s via %s", source.key, endpoints)
    return source, session


def _anchor_start(start_at_ns: int, server: EmulatorServer) -> None:
    """Put scenario time 0 on the first tick at or after ``start_at_ns``.

    Called once, when the instant is known: at launch, or from the start
    gate's reader thread when it arrives on stdin (one int assignment that
    the tick loop reads; until then scenario time stays 0 from the first
    tick, the obstacles' initial poses).
    """
    source = server.obstacle_source
    if source is None:
        return
    now = time.time_ns()
    source.start_tick = start_tick_for(
        start_at_ns, now, server.period_ns, server.robot.tick_count + 1
    )
    log.info(
        "scenario time 0 at tick %d (%+.3f s from now)",
        source.start_tick,
        (start_at_ns - now) * 1e-9,
    )


def _close_source(source: ObstacleSource | None, session: zenoh.Session | None) -> None:
    if source is not None:
        source.close()
    if session is not None:
        session.close()  # type: ignore[no-untyped-call]


def _clearance_summary(server: EmulatorServer) -> dict[str, Any]:
    """The ground-truth clearance part of the summary."""
    stats = server.robot.clearance_monitor.stats
    source = server.obstacle_source
    seen = stats.ticks_with_obstacles > 0
    out: dict[str, Any] = {
        "clearance_source": "none" if source is None else source.kind,
        "clearance_ticks": stats.ticks_with_obstacles,
        "min_clearance_m": stats.min_distance_m if seen else None,
        "min_clearance_s": stats.min_time_s,
        "min_clearance_capsule": stats.min_capsule,
        "min_clearance_obstacle": stats.min_obstacle_id,
        "contact_ticks": stats.contact_ticks,
        "contacts": stats.contacts,
        "first_contact_s": stats.first_contact_s,
        "feed_scenes_received": 0,
        "feed_rejected": 0,
    }
    own = server.robot.self_clearance_monitor
    if own.pairs:
        self_stats = own.stats
        out.update(
            min_self_clearance_m=self_stats.min_distance_m
            if math.isfinite(self_stats.min_distance_m)
            else None,
            min_self_clearance_pair=self_stats.min_pair,
            self_contacts=self_stats.contacts,
            self_contact_ticks=self_stats.contact_ticks,
        )
    if source is not None:
        out.update(source.summary())
    return out


def summary(server: EmulatorServer) -> dict[str, Any]:
    """What the emulator measured, as a JSON-ready dict (µs, counts)."""
    stats = server.stats
    robot = server.robot
    lat = robot.latency
    return {
        "ticks": stats.ticks,
        "tick_overruns": stats.overruns,
        "missed_ticks": stats.missed_ticks,
        "tick_period_us": summarize(stats.tick_periods_ns, 1e-3),
        "tick_lateness_max_us": stats.tick_lateness_max_ns / 1e3,
        "control_latency_us": summarize(lat.latency_ns, 1e-3),
        "fresh_commands": lat.fresh_commands,
        "late_commands": lat.late_commands,
        "skipped_commands": lat.skipped_commands,
        "commands_received": lat.commands_received,
        "lost_commands": lat.lost_commands,
        "reordered_commands": lat.reordered_commands,
        "watchdog_trips": lat.watchdog_trips,
        "rejected_commands": lat.rejected_commands,
        "rtde_connections": stats.rtde_connections,
        "udp_sessions": stats.udp_sessions,
        "dashboard_connections": stats.dashboard_connections,
        "scripts_received": stats.scripts_received,
        "packages_sent": stats.packages_sent,
        "bad_packages": stats.bad_packages,
        "closed_for_errors": stats.closed_for_errors,
        "closed_for_backlog": stats.closed_for_backlog,
        "closed_for_stall": stats.closed_for_stall,
        "udp_send_drops": stats.udp_send_drops,
        "protective_stop": robot.arm.protective_stop,
        "at_rest": robot.arm.is_at_rest,
        "final_qd_max": float(max(abs(x) for x in robot.arm.qd)),
        **_clearance_summary(server),
    }


def run(
    config: EmulatorConfig,
    *,
    stop: StopFlag | None = None,
    on_ready: Callable[[EmulatorServer], None] | None = None,
    scheduling: Scheduling | None = None,
    gate: StartGate | None = None,
) -> dict[str, Any]:
    """Serve until ``stop`` is set (or SIGINT/SIGTERM without one); return the summary.

    The summary's ``scheduling`` is the real-time request as the CLI made it
    (``scheduling``), else the policy in force. ``gate`` holds the run's start
    instant when it arrives later (``--start-at-ns stdin``); without one,
    ``config.start_at_ns``.

    Raises:
        EmulatorError: a port is taken or cannot be bound.
    """
    scheduling = scheduling or current_scheduling()
    spin_us = resolved_spin_us(config.spin_us, scheduling.realtime)
    config = replace(config, spin_us=spin_us)
    robot = build_robot(config)
    source, session = build_obstacle_source(config, robot)
    try:  # in a cell, the other arms' true capsules join the truth
        source = with_peer_arms(config, robot, source)
    except BaseException:
        _close_source(source, session)
        raise
    server = EmulatorServer(config, robot, obstacle_source=source)
    try:
        addresses = server.open()
    except BaseException:
        _close_source(source, session)
        raise
    signals = contextlib.ExitStack()  # SIGINT/SIGTERM while no stop is given
    if stop is None:
        stop = signals.enter_context(StopEvent())  # settable from a handler
        signals.enter_context(stop_on_signals(stop.set))
    try:
        log.info(
            "ready: listening on %s",
            ", ".join(f"{h}:{p} ({name})" for name, (h, p) in addresses.items()),
        )
        log.info(
            "robot %s (%d joints), controller version %s, %g Hz%s",
            robot.description.name,
            robot.description.dof,
            ".".join(map(str, config.version)),
            robot.base_frequency,
            f", program {config.program} running" if config.program else "",
        )
        if on_ready is not None:
            on_ready(server)
        if gate is None:
            gate = StartGate(config.start_at_ns)
        if gate.waiting and server.obstacle_source is not None:
            server.obstacle_source.start_tick = None  # time 0 until the start
        gate.on_start(lambda start_at_ns: _anchor_start(start_at_ns, server))
        server.serve(stop.is_set)
    finally:
        server.close()
        _close_source(source, session)
        signals.close()
    result = summary(server)
    result["version"] = project_version()
    if gate is not None and gate.start_at_ns is not None:
        config = replace(config, start_at_ns=gate.start_at_ns)
    result["config"] = {TABLE: to_table(config)}
    result["scheduling"] = scheduling.as_dict()
    log.info("summary: %s", json.dumps(result, sort_keys=True))
    if config.summary_path:
        with open(config.summary_path, "w", encoding="utf-8") as fh:
            json.dump(result, fh, indent=2, sort_keys=True)
            fh.write("\n")
    return result
