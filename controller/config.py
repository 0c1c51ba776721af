"""The controller's configuration: defaults in code, a TOML table, then flags.

Loaded by the one loader of :mod:`protocol.process.config` from the ``[controller]``
table of a deployment file, ``--set`` and the named flags. The strategy is
either the shorthand ``strategy = "<name>"`` or the table form::

    [controller.strategy]
    name = "null_space"

    [controller.strategy.null_space]     # that strategy's parameters
    k_ca = 5.0

Every ``[controller.strategy.<name>]`` present is validated, only the active
strategy's is applied; the command line reaches the same keys with ``--set
strategy.<name>.<key>=VALUE`` and, for the active strategy,
``--strategy-set <key>=VALUE``. The strategy's ``mode`` is ``controller.mode``.
Reference: ``docs/configuration.md``.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Final, NamedTuple

from controller.bringup import ROBOT_KINDS
from controller.strategies import (
    STRATEGY_KEY,
    StrategyParams,
    load_strategy_params,
    strategy_class,
)
from controller.strategies.clik_repulsive import ClikRepulsive
from controller.strategies.params import Mode
from protocol.process.config import (
    COMMAND_LINE,
    NOT_A_KEY,
    ConfigError,
    Layer,
    build,
    file_layer,
    read_text,
    to_table,
)
from protocol.process.realtime import MAX_PRIORITY, cpus_problem
from protocol.process.zenoh_settings import is_loopback_endpoint
from protocol.wire.debug import MAX_RATE_HZ as MAX_DEBUG_RATE_HZ
from protocol.world.robots import check_tool

__all__ = [
    "MODES",
    "REAL_ARM_CAPS",
    "TABLE",
    "CommandLimits",
    "ControllerConfig",
    "command_limits",
    "effective_config",
    "load_config",
    "speed_caps",
]

TABLE: Final = "controller"
MODES: Final = tuple(m.value for m in Mode)
TRANSPORTS: Final = ("tcp", "udp")
ON_ROBOT_STOP: Final = ("exit", "wait")
OBSTACLE_CLOCKS: Final = ("estimate", "synchronized")
REAL_ARM_CAPS: Final = {
    "joint_speed_cap": 1.0,
    "joint_accel_cap": 4.0,
    "tcp_speed_cap": 0.25,
}
"""Bring-up caps for ``robot_kind = real`` unless set [rad/s, rad/s^2, m/s]: a
third of a UR5e's joint speed, a tenth of its acceleration, and 250 mm/s at
the TCP, the speed often used for collaborative operation; raise them
deliberately once the cell is proven."""
MAX_MOVE_SPEED: Final = 1.0
"""The move to the start pose is a bring-up motion: never faster than this [rad/s]."""
DEFAULT_FEED_CONNECT: Final = ("tcp/127.0.0.1:7447",)


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """Everything the controller process needs.

    Attributes:
        robot_host: The robot or emulator address.
        rtde_port: RTDE TCP port.
        udp_port: The emulator's RTDE UDP port (transport ``udp``).
        script_port: URScript port the program is sent to.
        transport: ``tcp`` (what a UR offers) or ``udp`` (emulator extension).
        frequency_hz: State rate asked from the robot [Hz].
        scenario: Scenario name or file (task and start configuration).
        mode: Avoidance mode of the paper's method: I, II or III; also the
            strategy's ``mode``.
        strategy: Strategy name in ``controller.strategies.REGISTRY``.
        strategy_params: The strategy's parameters (its ``Params``), from
            ``[controller.strategy.<name>]``; not a key of the table.
        start_at_ns: Shared scenario start, ``time.time_ns()`` epoch; None = now.
        duration_s: Run length [s]; None = the scenario's duration.
        feed_connect: Zenoh endpoints of the obstacle feed; None is
            ``tcp/127.0.0.1:7447``, or the json5 file's own when one is given.
        cell: Zenoh key prefix cell.
        zenoh_config: A zenoh json5 file (e.g. with TLS and access control)
            instead of the embedded peer settings; ``feed_connect``, when
            given, replaces its connect endpoints. None = embedded settings.
        stale_after_s: Obstacle data older than this is stale: slow to rest [s].
        command_acceleration: speedj acceleration of the leading axis
            [rad/s^2]. None (the default): the fastest joint's acceleration
            limit in force, with which speedj reaches every command the guard
            lets through within one period, so the arm does what the safety
            layer planned. A value also lowers each joint's limit to it, for
            the layer and the guard alike (they and the arm agree).
        stop_deceleration: Deceleration when stopping or stale [rad/s^2].
        settle_s: After the task ends, keep controlling this long [s].
        out_dir: Where the per-cycle log and summary go; None = nowhere.
        status_interval_s: Period of the status line [s]; 0 = none.
        record: Also write the run as it goes to ``<out_dir>/recording.mcap``
            (:mod:`controller.recording`, ``docs/recording.md``): joint
            states and commands every cycle, obstacles, pair distances, the
            safety layer's interventions, the status; false writes none.
        reconnect_timeout_s: After the robot link is lost (closed, silent for
            1 s), keep trying to reconnect this long before giving up [s];
            0 = give up at once. The robot's watchdog stops the arm meanwhile.
        resubscribe_after_s: Obstacle data missing this long: declare the zenoh
            subscriber again [s]; 0 = never.
        receive_spin_us: Poll for the next state without sleeping this long
            before it is due [µs]; 0 sleeps. 2000 (a whole period) keeps one core
            busy for a lower latency (docs/performance.md, "Polling for
            states"). Off by default: on a 2-core machine that core is taken
            from the other processes.
        rt_priority: ``SCHED_FIFO`` priority of the whole process, 1-99
            (:mod:`protocol.process.realtime`), zenoh's threads included; 0 is
            the ordinary scheduler. Under the emulator's (the robot) and above
            the feed's.
        cpus: CPUs to pin the whole process to, zenoh's threads included
            (:mod:`protocol.process.realtime`); empty: where the kernel
            places it.
        cell_file: A cell of several arms: a cell name or file
            (:mod:`protocol.world.cell`); with ``arm``, this controller publishes
            its arm's link capsules and avoids the other arms
            (:mod:`controller.arm_link`). None = a single arm.
        arm: This controller's arm in ``cell_file``.
        arm_listen: Zenoh endpoints the arm link listens on (its own).
        arm_connect: The other arms' arm-link endpoints.
        arm_publish_every: Publish the capsules every this many cycles (5:
            100 Hz, the feed's rate; building, validating and converting 8
            capsule obstacles costs a few hundred µs of Python per message
            at each end, too much for every 2 ms cycle on a 2-core machine).
        debug_rate_hz: The live view's debug/status frames per second
            (:mod:`controller.debug_stream`; 0 = none, at most 30), built only
            while a view is subscribed, after the command went out.
        debug_listen: Loopback zenoh endpoints the controller's session also
            listens on, so that a view (``swerve view``) can reach its debug
            stream; empty = reachable only by peers it connects to.
        avoid_arms: Take the other arms' capsules as obstacles; false only
            publishes (the control experiment: the arms may collide).
        safety: Pass every command through the safety layer
            (:mod:`controller.safety`); false runs the strategy's raw method
            (``--safety off``: to show what the method alone does).
        stale_speed_bound: While the obstacle data is stale, the obstacles
            are extrapolated and inflated by this bound on the change of their
            velocity times the data's age [m/s] (:mod:`controller.policy`).
        blocked_after_s: No task progress this long declares the task
            blocked: said in the log and the summary, and held still [s].
        on_robot_stop: What to do when the robot stops by itself (a safety
            stop, power, the program stopped or paused from the pendant;
            :mod:`controller.supervision`): ``exit`` (exit code 3) or
            ``wait`` until it is ready again and resume from rest.
        robot_wait_timeout_s: With ``on_robot_stop = wait``, give up (exit
            code 3) after waiting this long [s]; 0 = wait for ever.
        replace_program: At start, stop another program that is playing and
            upload ``swerve_control`` in its place; false refuses.
        robot_kind: ``emulator`` (swerve's, checked on its dashboard; its
            ground-truth clearance is read) or ``real`` (a UR arm, or URSim).
        dashboard_port: The robot's Dashboard Server port (29999).
        power_on: At start, power the arm on and release its brakes through
            the dashboard when needed; false refuses an arm that is not
            running.
        start_tolerance_rad: The arm must start within this of the scenario's
            ``q0`` on every joint [rad].
        move_to_start: Farther than that: move the arm to ``q0`` first, in a
            slow joint move (``move_speed``) that does not avoid obstacles;
            false refuses.
        move_speed: Speed of the move to the start pose, fastest joint [rad/s].
        joint_speed_cap: Every joint's speed below this as well as below the
            robot's own limit [rad/s]; None = the robot kind's default
            (:data:`REAL_ARM_CAPS` for ``real``, none for ``emulator``);
            0 = no cap.
        joint_accel_cap: The same for joint accelerations [rad/s^2].
        tcp_speed_cap: The TCP's linear speed under the task command [m/s]
            (the safety layer's escapes may exceed it); same defaults.
        obstacle_clock: How a scene's age is measured: ``estimate`` (the
            feed's clock offset from the scenes' arrival, so hosts need no
            clock sync; :mod:`controller.clock_offset`) or ``synchronized``
            (``now - stamp``, for clocks kept in sync, e.g. by PTP).
        tool_capsules: What the arm carries, avoided like its links: one
            ``[x0, y0, z0, x1, y1, z1, radius]`` per capsule in the flange
            frame [m] (:mod:`protocol.world.robots.tool`).
    """

    robot_host: str = "127.0.0.1"
    rtde_port: int = 30004
    udp_port: int = 30004
    script_port: int = 30003
    transport: str = "tcp"
    frequency_hz: float = 500.0
    scenario: str = "case2"
    mode: Mode = Mode.SIX_DOF
    strategy: str = ClikRepulsive.name
    strategy_params: StrategyParams = field(
        default_factory=ClikRepulsive.Params,
        metadata={NOT_A_KEY: "the table [controller.strategy.<name>]"},
    )
    start_at_ns: int | None = None
    duration_s: float | None = None
    feed_connect: tuple[str, ...] | None = None
    cell: str = "default"
    zenoh_config: str | None = None
    stale_after_s: float = 0.1
    command_acceleration: float | None = None
    stop_deceleration: float = 4.0
    settle_s: float = 1.0
    out_dir: str | None = None
    status_interval_s: float = 1.0
    record: bool = True
    reconnect_timeout_s: float = 10.0
    resubscribe_after_s: float = 2.0
    receive_spin_us: int = 0
    rt_priority: int = 70
    cpus: tuple[int, ...] = ()
    cell_file: str | None = None
    arm: str | None = None
    arm_listen: tuple[str, ...] = ()
    arm_connect: tuple[str, ...] = ()
    arm_publish_every: int = 5
    debug_rate_hz: float = 20.0
    debug_listen: tuple[str, ...] = ()
    avoid_arms: bool = True
    safety: bool = True
    stale_speed_bound: float = 0.25
    blocked_after_s: float = 1.0
    on_robot_stop: str = "exit"
    robot_wait_timeout_s: float = 600.0
    replace_program: bool = False
    robot_kind: str = "emulator"
    dashboard_port: int = 29999
    power_on: bool = False
    start_tolerance_rad: float = 0.01
    move_to_start: bool = False
    move_speed: float = 0.25
    joint_speed_cap: float | None = None
    joint_accel_cap: float | None = None
    tcp_speed_cap: float | None = None
    obstacle_clock: str = "estimate"
    tool_capsules: tuple[tuple[float, ...], ...] = ()

    def __post_init__(self) -> None:
        try:
            ipaddress.ip_address(self.robot_host)
        except ValueError:
            raise ConfigError(
                f"{TABLE}.robot_host", f"not an IP address: {self.robot_host!r}"
            ) from None
        params_type = strategy_class(self.strategy).Params
        if type(self.strategy_params) is not params_type:
            raise ConfigError(
                f"{TABLE}.strategy_params",
                f"must be {params_type.__name__} for strategy {self.strategy!r}",
            )
        if self.strategy_params.mode is not self.mode:
            # One mode in force: the deployment's.
            object.__setattr__(
                self,
                "strategy_params",
                replace(self.strategy_params, mode=self.mode),  # type: ignore[type-var]
            )
        if self.transport not in TRANSPORTS:
            raise ConfigError(f"{TABLE}.transport", f"one of {', '.join(TRANSPORTS)}")
        if self.robot_kind not in ROBOT_KINDS:
            raise ConfigError(
                f"{TABLE}.robot_kind",
                f"one of {', '.join(ROBOT_KINDS)}, got {self.robot_kind!r}",
            )
        if not 0 < self.move_speed <= MAX_MOVE_SPEED:
            raise ConfigError(
                f"{TABLE}.move_speed", f"must be in (0, {MAX_MOVE_SPEED}] rad/s"
            )
        for key in ("joint_speed_cap", "joint_accel_cap", "tcp_speed_cap"):
            value = getattr(self, key)
            if value is not None and not value >= 0:
                raise ConfigError(f"{TABLE}.{key}", "must be >= 0 (0 = no cap)")
        try:
            check_tool(self.tool_capsules)
        except ValueError as exc:
            raise ConfigError(f"{TABLE}.tool_capsules", str(exc)) from None
        if not self.start_tolerance_rad > 0:
            raise ConfigError(f"{TABLE}.start_tolerance_rad", "must be > 0")
        if self.obstacle_clock not in OBSTACLE_CLOCKS:
            raise ConfigError(
                f"{TABLE}.obstacle_clock",
                f"one of {', '.join(OBSTACLE_CLOCKS)}, got {self.obstacle_clock!r}",
            )
        if self.on_robot_stop not in ON_ROBOT_STOP:
            raise ConfigError(
                f"{TABLE}.on_robot_stop",
                f"one of {', '.join(ON_ROBOT_STOP)}, got {self.on_robot_stop!r}",
            )
        positive = {
            "frequency_hz": self.frequency_hz,
            "stale_after_s": self.stale_after_s,
            "stop_deceleration": self.stop_deceleration,
        }
        if self.command_acceleration is not None:
            positive["command_acceleration"] = self.command_acceleration
        for key, value in positive.items():
            if not value > 0:
                raise ConfigError(f"{TABLE}.{key}", f"must be > 0, got {value}")
        if self.duration_s is not None and not self.duration_s > 0:
            raise ConfigError(f"{TABLE}.duration_s", "must be > 0")
        if self.receive_spin_us < 0:
            raise ConfigError(f"{TABLE}.receive_spin_us", "must be >= 0")
        if not 0 <= self.rt_priority <= MAX_PRIORITY:
            raise ConfigError(f"{TABLE}.rt_priority", f"must be 0-{MAX_PRIORITY}")
        if problem := cpus_problem(self.cpus):
            raise ConfigError(f"{TABLE}.cpus", problem)
        if (self.cell_file is None) != (self.arm is None):
            raise ConfigError(f"{TABLE}.arm", "cell_file and arm go together")
        if self.arm_publish_every < 1:
            raise ConfigError(f"{TABLE}.arm_publish_every", "must be >= 1")
        if not 0 <= self.debug_rate_hz <= MAX_DEBUG_RATE_HZ:
            raise ConfigError(
                f"{TABLE}.debug_rate_hz", f"must be 0 (off) to {MAX_DEBUG_RATE_HZ:g}"
            )
        for endpoint in self.debug_listen:
            if not is_loopback_endpoint(endpoint):
                raise ConfigError(
                    f"{TABLE}.debug_listen",
                    f"a loopback endpoint (like tcp/127.0.0.1:7450): {endpoint!r}",
                )
        for endpoint in (*self.arm_listen, *self.arm_connect):
            if "/" not in endpoint:
                raise ConfigError(
                    f"{TABLE}.arm_connect",
                    f"not a zenoh endpoint (like tcp/127.0.0.1:7448): {endpoint!r}",
                )
        for key in (
            "reconnect_timeout_s",
            "resubscribe_after_s",
            "robot_wait_timeout_s",
        ):
            if not getattr(self, key) >= 0:
                raise ConfigError(f"{TABLE}.{key}", "must be >= 0")
        if self.settle_s < 0 or self.status_interval_s < 0:
            raise ConfigError(f"{TABLE}.settle_s", "must be >= 0")


class _StrategyParts:
    """The strategy settings of one layer: the name, and tables by strategy."""

    def __init__(self, source: str, text: bool) -> None:
        self.source = source
        self.text = text
        self.name: str | None = None
        self.tables: dict[str, dict[str, Any]] = {}

    def set_name(self, value: Any, key: str) -> None:
        if self.text and isinstance(value, str):
            value = read_text(value, str)
        if not isinstance(value, str):
            raise ConfigError(key, "must be a strategy name (str)", self.source)
        self.name = value

    def add_table(self, name: str, values: Any) -> None:
        key = f"{STRATEGY_KEY}.{name}"
        if not isinstance(values, dict):
            raise ConfigError(key, "must be a table of parameters", self.source)
        strategy_class(name, self.source)
        self.tables.setdefault(name, {}).update(values)


def _split(layer: Layer) -> tuple[Layer, _StrategyParts]:
    """A layer's ``strategy`` keys apart from the rest (the keys as written)."""
    rest: dict[str, Any] = {}
    parts = _StrategyParts(layer.source, layer.text)
    for key, value in layer.values.items():
        head, _, tail = key.partition(".")
        if head != "strategy":
            rest[key] = value
        elif not tail and isinstance(value, dict):  # the table form
            for sub, sub_value in value.items():
                if sub == "name":
                    parts.set_name(sub_value, f"{STRATEGY_KEY}.name")
                else:
                    parts.add_table(sub, sub_value)
        elif not tail or tail == "name":  # the shorthand, or --set strategy.name
            parts.set_name(value, f"{TABLE}.{key}")
        else:  # --set strategy.<name>.<key>=VALUE
            name, _, param = tail.partition(".")
            if not param:
                raise ConfigError(
                    f"{TABLE}.{key}",
                    "needs a parameter: strategy.<name>.<key>=VALUE",
                    layer.source,
                )
            parts.add_table(name, {param: value})
    return Layer(layer.source, rest, layer.text), parts


def load_config(
    path: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
    *,
    sets: Sequence[tuple[str, str]] = (),
    strategy_sets: Sequence[tuple[str, str]] = (),
) -> ControllerConfig:
    """Defaults, ``[controller]`` of the file, ``--set``, ``--strategy-set``, flags.

    Args:
        path: A deployment TOML file, or None.
        overrides: Typed values of the named flags (``--strategy``, ...).
        sets: ``--set`` items as ``(key, text)``.
        strategy_sets: ``--strategy-set`` items: keys of the active
            strategy's table, as ``(key, text)``.

    Returns:
        The configuration, the active strategy's parameters with their
        defaults filled in.

    Raises:
        ConfigError: naming the dotted key at fault and where it came from.
    """
    layers: list[Layer] = []
    if path is not None:
        layers.append(file_layer(path, TABLE))
    if sets:
        layers.append(Layer("--set", dict(sets), text=True))
    if overrides:
        layers.append(Layer(COMMAND_LINE, overrides))
    split = [_split(layer) for layer in layers]
    name: str = ClikRepulsive.name
    name_source = None
    for _, parts in split:
        if parts.name is not None:
            name, name_source = parts.name, parts.source
    strategy_class(name, name_source)
    plain = build(ControllerConfig, TABLE, [rest for rest, _ in split])
    mentioned = {n for _, parts in split for n in parts.tables}

    def params_of(each: str) -> StrategyParams:
        tables = [
            Layer(parts.source, parts.tables[each], parts.text)
            for _, parts in split
            if each in parts.tables
        ]
        if each == name and strategy_sets:
            tables.append(Layer("--strategy-set", dict(strategy_sets), text=True))
        return load_strategy_params(each, tables, mode=plain.mode)

    # The inactive strategies' tables are validated too: a typo there fails
    # now, not on the day the deployment switches strategy.
    for each in sorted(mentioned - {name}):
        params_of(each)
    return replace(plain, strategy=name, strategy_params=params_of(name))


def speed_caps(config: ControllerConfig) -> dict[str, float | None]:
    """The caps in force: the configured ones, else the robot kind's defaults.

    Returns:
        ``joint_speed_cap`` [rad/s], ``joint_accel_cap`` [rad/s^2] and
        ``tcp_speed_cap`` [m/s]; None where there is no cap.
    """
    caps: dict[str, float | None] = {}
    for key, real in REAL_ARM_CAPS.items():
        value = getattr(config, key)
        if value is None:
            value = real if config.robot_kind == "real" else None
        caps[key] = value if value else None  # 0: no cap
    return caps


class CommandLimits(NamedTuple):
    """The limits the safety layer, the guard and the arm's speedj share.

    Attributes:
        qd_max: Joint speed limits [rad/s]: the robot's, under
            ``joint_speed_cap``.
        qdd_max: Joint acceleration limits [rad/s^2]: the robot's, under
            ``joint_accel_cap`` and ``command_acceleration``.
        speedj_acceleration: The ``a`` of every speedj [rad/s^2]: the fastest
            joint's ``qdd_max``. speedj ramps the leading axis at ``a`` and
            lowers it to each joint's limit, so every change within
            ``qdd_max dt`` is reached within one period, as the layer plans.
    """

    qd_max: tuple[float, ...]
    qdd_max: tuple[float, ...]
    speedj_acceleration: float


def command_limits(
    config: ControllerConfig, qd_max: Sequence[float], qdd_max: Sequence[float]
) -> CommandLimits:
    """The limits in force for the robot's ``qd_max`` and ``qdd_max``.

    Args:
        config: The controller configuration (caps, ``command_acceleration``).
        qd_max: The robot description's joint speed limits [rad/s].
        qdd_max: Its joint acceleration limits [rad/s^2].
    """
    caps = speed_caps(config)
    speed = _capped(qd_max, caps["joint_speed_cap"])
    accel = _capped(
        _capped(qdd_max, caps["joint_accel_cap"]), config.command_acceleration
    )
    return CommandLimits(speed, accel, max(accel))


def _capped(limits: Sequence[float], cap: float | None) -> tuple[float, ...]:
    """Each limit, or ``cap`` where that is lower (None: the limits)."""
    return tuple(float(x) if cap is None else min(float(x), cap) for x in limits)


def effective_config(config: ControllerConfig) -> dict[str, Any]:
    """The configuration in force, shaped as the TOML table that would give it.

    The strategy is in the table form, ``strategy = {name = ..., <name> =
    {...}}``, with every parameter (defaults filled in); the strategy's
    ``mode`` is ``controller.mode``. JSON-ready (None stays: TOML has none).
    """
    table = to_table(config)
    table["strategy"] = {
        "name": config.strategy,
        config.strategy: to_table(config.strategy_params),
    }
    return table
