"""The controller's configuration: defaults in code, a TOML table, then flags.

Loaded with :func:`protocol.config.load_config` from the ``[controller]`` table
of a deployment file; strategy parameters come from the table
``[controller.strategy.<name>]`` and are validated by the strategy itself.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from protocol.config import ConfigError
from protocol.config import load_config as load_layered

__all__ = ["MODES", "TABLE", "ControllerConfig", "load_config"]

TABLE: Final = "controller"
MODES: Final = ("I", "II", "III")
TRANSPORTS: Final = ("tcp", "udp")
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
        mode: Avoidance mode of the paper's method: I, II or III.
        strategy: Strategy name in ``controller.strategies.REGISTRY``.
        strategy_params: Overrides of the strategy's parameters.
        start_at_ns: Shared scenario start, ``time.time_ns()`` epoch; None = now.
        duration_s: Run length [s]; None = the scenario's duration.
        feed_connect: Zenoh endpoints of the obstacle feed; None is
            ``tcp/127.0.0.1:7447``, or the json5 file's own when one is given.
        cell: Zenoh key prefix cell.
        zenoh_config: A zenoh json5 file (e.g. with TLS and access control)
            instead of the embedded peer settings; ``feed_connect``, when
            given, replaces its connect endpoints. None = embedded settings.
        stale_after_s: Obstacle data older than this is stale: slow to rest [s].
        command_acceleration: speedj acceleration of the leading axis [rad/s^2].
        stop_deceleration: Deceleration when stopping or stale [rad/s^2].
        settle_s: After the task ends, keep controlling this long [s].
        out_dir: Where the per-cycle log and summary go; None = nowhere.
        status_interval_s: Period of the status line [s]; 0 = none.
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
        cell_file: A cell of several arms: a cell name or file
            (:mod:`protocol.cell`); with ``arm``, this controller publishes
            its arm's link capsules and avoids the other arms
            (:mod:`controller.arm_link`). None = a single arm.
        arm: This controller's arm in ``cell_file``.
        arm_listen: Zenoh endpoints the arm link listens on (its own).
        arm_connect: The other arms' arm-link endpoints.
        arm_publish_every: Publish the capsules every this many cycles (5:
            100 Hz, the feed's rate; building, validating and converting 8
            capsule obstacles costs a few hundred µs of Python per message
            at each end, too much for every 2 ms cycle on a 2-core machine).
        avoid_arms: Take the other arms' capsules as obstacles; false only
            publishes (the control experiment: the arms may collide).
    """

    robot_host: str = "127.0.0.1"
    rtde_port: int = 30004
    udp_port: int = 30004
    script_port: int = 30003
    transport: str = "tcp"
    frequency_hz: float = 500.0
    scenario: str = "case2"
    mode: str = "I"
    strategy: str = "clik_repulsive"
    strategy_params: Mapping[str, Any] = field(default_factory=dict)
    start_at_ns: int | None = None
    duration_s: float | None = None
    feed_connect: tuple[str, ...] | None = None
    cell: str = "default"
    zenoh_config: str | None = None
    stale_after_s: float = 0.1
    command_acceleration: float = 20.0
    stop_deceleration: float = 4.0
    settle_s: float = 1.0
    out_dir: str | None = None
    status_interval_s: float = 1.0
    reconnect_timeout_s: float = 10.0
    resubscribe_after_s: float = 2.0
    receive_spin_us: int = 0
    cell_file: str | None = None
    arm: str | None = None
    arm_listen: tuple[str, ...] = ()
    arm_connect: tuple[str, ...] = ()
    arm_publish_every: int = 5
    avoid_arms: bool = True

    def __post_init__(self) -> None:
        try:
            ipaddress.ip_address(self.robot_host)
        except ValueError:
            raise ConfigError(
                f"{TABLE}.robot_host", f"not an IP address: {self.robot_host!r}"
            ) from None
        if self.mode not in MODES:
            raise ConfigError(f"{TABLE}.mode", f"one of {', '.join(MODES)}")
        if self.transport not in TRANSPORTS:
            raise ConfigError(f"{TABLE}.transport", f"one of {', '.join(TRANSPORTS)}")
        positive = {
            "frequency_hz": self.frequency_hz,
            "stale_after_s": self.stale_after_s,
            "command_acceleration": self.command_acceleration,
            "stop_deceleration": self.stop_deceleration,
        }
        for key, value in positive.items():
            if not value > 0:
                raise ConfigError(f"{TABLE}.{key}", f"must be > 0, got {value}")
        if self.duration_s is not None and not self.duration_s > 0:
            raise ConfigError(f"{TABLE}.duration_s", "must be > 0")
        if self.receive_spin_us < 0:
            raise ConfigError(f"{TABLE}.receive_spin_us", "must be >= 0")
        if (self.cell_file is None) != (self.arm is None):
            raise ConfigError(f"{TABLE}.arm", "cell_file and arm go together")
        if self.arm_publish_every < 1:
            raise ConfigError(f"{TABLE}.arm_publish_every", "must be >= 1")
        for endpoint in (*self.arm_listen, *self.arm_connect):
            if "/" not in endpoint:
                raise ConfigError(
                    f"{TABLE}.arm_connect",
                    f"not a zenoh endpoint (like tcp/127.0.0.1:7448): {endpoint!r}",
                )
        for key in ("reconnect_timeout_s", "resubscribe_after_s"):
            if not getattr(self, key) >= 0:
                raise ConfigError(f"{TABLE}.{key}", "must be >= 0")
        if self.settle_s < 0 or self.status_interval_s < 0:
            raise ConfigError(f"{TABLE}.settle_s", "must be >= 0")


def load_config(
    path: str | Path | None = None, overrides: Mapping[str, Any] | None = None
) -> ControllerConfig:
    """Defaults, then ``[controller]`` of the TOML file, then overrides.

    Raises:
        ConfigError: naming the dotted key at fault.
    """
    return load_layered(ControllerConfig, TABLE, path, overrides)
