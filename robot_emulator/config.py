"""The emulator's configuration: defaults in code, then a TOML table, then flags.

Loading order: the dataclass defaults, the ``[robot_emulator]`` table of a
deployment file (``deploy/config/*.toml``), the ``--set key=value`` items, then
the named flags; one loader and one rule for every value
(:mod:`protocol.process.config`; reference: ``docs/configuration.md``).
"""

from __future__ import annotations

import ipaddress
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from protocol.process.config import ConfigError, parse_version
from protocol.process.config import load_config as load_layered
from protocol.process.realtime import MAX_PRIORITY, cpus_problem
from protocol.wire.keys import DEFAULT_CELL, scene_key
from protocol.world.robots import DESCRIPTIONS, check_tool

__all__ = [
    "DEFAULT_ROBOT",
    "DEFAULT_VERSION",
    "EmulatorConfig",
    "load_config",
    "parse_version",
]

DEFAULT_VERSION: Final = (5, 11, 1, 108318)
"""PolyScope 5.11.1 (e-Series, 500 Hz; docs/protocol.md, "Controller version")."""
CB3_VERSION: Final = (3, 15, 7, 106331)
"""A CB3 version for the 125 Hz mode."""
PROGRAMS: Final = ("swerve_control", "rtde_control")
BOOT_MODES: Final = ("running", "idle", "power_off")
DEFAULT_ROBOT: Final = "ur5e"
"""The robot emulated when neither ``robot`` nor a scenario names one."""
TABLE: Final = "robot_emulator"


ORDINARY_SPIN_US: Final = 300
"""Busy-wait before each tick under the ordinary scheduler [µs]: its wake-ups
come up to a few hundred µs late; under ``SCHED_FIFO`` they come on time, and
spinning would only take a core from the controller (docs/performance.md,
"The emulator's spin")."""


def resolved_spin_us(spin_us: int | None, realtime: bool) -> int:
    """The busy-wait in force [µs]: ``spin_us``, or the default for the scheduler."""
    if spin_us is not None:
        return spin_us
    return 0 if realtime else ORDINARY_SPIN_US


@dataclass(frozen=True, slots=True)
class EmulatorConfig:
    """Everything the emulator process needs.

    Attributes:
        host: Address every port binds to; loopback unless told otherwise.
        port: RTDE TCP port.
        dashboard_port: Dashboard server port; None disables it.
        script_port: URScript port (the real-time interface); None disables it.
        udp_port: RTDE over UDP (an extension, see README); None disables it.
        version: Controller version reported (major, minor, bugfix, build).
        robot: Robot description name (``protocol.world.robots``); None takes the
            scenario's ``robot``, or ``DEFAULT_ROBOT`` without a scenario.
        q0: Start joint positions [rad]; None uses the description's home.
        program: A program to run at boot, as a robot's default program would.
        tool_capsules: What the arm carries, part of the ground truth: one
            ``[x0, y0, z0, x1, y1, z1, radius]`` per capsule in the flange
            frame [m] (:mod:`protocol.world.robots.tool`).
        boot_mode: The arm after boot: ``running`` (powered, brakes released:
            ready, as the emulator has always started), ``idle`` (powered,
            brakes on) or ``power_off``, as a real arm boots; ``power on`` and
            ``brake release`` on the dashboard bring it up.
        allow_remote: Permit binding a non-loopback address.
        spin_us: Busy-wait before each tick deadline [µs]; 0 only sleeps.
            None: :data:`ORDINARY_SPIN_US` under the ordinary scheduler, 0
            under ``SCHED_FIFO`` (see :func:`resolved_spin_us`).
        rt_priority: ``SCHED_FIFO`` priority of the whole process, 1-99
            (:mod:`protocol.process.realtime`); 0 is the ordinary scheduler. Above
            the controller's: the emulator is the robot, whose cycle nothing
            on the PC may delay.
        cpus: CPUs to pin the whole process to, zenoh's threads included
            (:mod:`protocol.process.realtime`); empty: where the kernel
            places it.
        watchdog_cycles: Swerve program: cycles without a command before it
            decelerates.
        stop_deceleration: Swerve program: deceleration on watchdog or refused
            command [rad/s^2].
        stall_timeout_s: Close a client stuck in mid-package this long [s].
        udp_idle_timeout_s: Forget a UDP peer silent this long [s].
        max_backlog_bytes: Close a client whose unsent output exceeds this.
        status_interval_s: Period of the status log line [s]; 0 disables it.
        summary_path: Write the exit summary as JSON here.
        scenario: Scenario name or file: the obstacles' ground truth comes
            from it, on the emulator's cycle clock (takes precedence over the
            feed).
        start_at_ns: The run's start instant, ``time.time_ns`` epoch [ns]:
            scenario time 0 falls on the first tick at or after it; None
            starts the scenario at the first tick.
        feed_connect: Zenoh endpoints of the obstacle feed (e.g.
            ``tcp/127.0.0.1:7447``); without a scenario, the ground truth
            comes from the feed's scenes.
        cell: The cell whose feed to follow (zenoh keys ``swerve/<cell>/``).
        cell_file: A cell of several arms: a cell name or file
            (:mod:`protocol.world.cell`); with ``arm``, this emulator publishes its
            true capsules and takes the other arms' as obstacles of the
            ground truth (:mod:`robot_emulator.peer_arms`). None = one arm.
        arm: This emulator's arm in ``cell_file``.
        arm_listen: Zenoh endpoints the truth session listens on.
        arm_connect: The other emulators' truth endpoints.
        arm_truth_every: Publish the true capsules every this many ticks (2:
            250 Hz; a peer's truth then lags by at most 4 ms plus the zenoh
            hop, about 1 mm at the two-arm cell's 0.23 m/s).
    """

    host: str = "127.0.0.1"
    port: int = 30004
    dashboard_port: int | None = 29999
    script_port: int | None = 30003
    udp_port: int | None = None
    version: tuple[int, int, int, int] = DEFAULT_VERSION
    robot: str | None = None
    q0: tuple[float, ...] | None = None
    program: str | None = None
    boot_mode: str = "running"
    tool_capsules: tuple[tuple[float, ...], ...] = ()
    allow_remote: bool = False
    spin_us: int | None = None
    rt_priority: int = 80
    cpus: tuple[int, ...] = ()
    watchdog_cycles: int = 5
    stop_deceleration: float = 10.0
    stall_timeout_s: float = 2.0
    udp_idle_timeout_s: float = 10.0
    max_backlog_bytes: int = 256 * 1024
    status_interval_s: float = 10.0
    summary_path: str | None = None
    scenario: str | None = None
    start_at_ns: int | None = None
    feed_connect: tuple[str, ...] = ()
    cell: str = DEFAULT_CELL
    cell_file: str | None = None
    arm: str | None = None
    arm_listen: tuple[str, ...] = ()
    arm_connect: tuple[str, ...] = ()
    arm_truth_every: int = 2

    def __post_init__(self) -> None:
        try:
            address = ipaddress.ip_address(self.host)
        except ValueError:
            raise ConfigError(
                f"{TABLE}.host", f"not an IP address: {self.host!r}"
            ) from None
        if not address.is_loopback and not self.allow_remote:
            raise ConfigError(
                f"{TABLE}.host",
                f"{self.host} is not a loopback address; set allow_remote "
                f"(--allow-remote) to serve other machines",
            )
        for key in ("port", "dashboard_port", "script_port", "udp_port"):
            value = getattr(self, key)
            if value is not None and not 0 <= value <= 0xFFFF:  # noqa: PLR2004
                raise ConfigError(f"{TABLE}.{key}", f"port out of range: {value}")
        if len(self.version) != 4 or any(x < 0 for x in self.version):  # noqa: PLR2004
            raise ConfigError(f"{TABLE}.version", f"need 4 numbers: {self.version}")
        if self.robot is not None and self.robot.strip().lower() not in DESCRIPTIONS:
            known = ", ".join(sorted(DESCRIPTIONS))
            raise ConfigError(f"{TABLE}.robot", f"unknown robot; known: {known}")
        if self.program is not None and self.program not in PROGRAMS:
            raise ConfigError(f"{TABLE}.program", f"one of {', '.join(PROGRAMS)}")
        try:
            check_tool(self.tool_capsules)
        except ValueError as exc:
            raise ConfigError(f"{TABLE}.tool_capsules", str(exc)) from None
        if self.boot_mode not in BOOT_MODES:
            raise ConfigError(f"{TABLE}.boot_mode", f"one of {', '.join(BOOT_MODES)}")
        if self.program is not None and self.boot_mode != "running":
            raise ConfigError(
                f"{TABLE}.program",
                f"a program cannot run at boot in boot_mode {self.boot_mode}",
            )
        positive = {
            "watchdog_cycles": self.watchdog_cycles,
            "stop_deceleration": self.stop_deceleration,
            "stall_timeout_s": self.stall_timeout_s,
            "udp_idle_timeout_s": self.udp_idle_timeout_s,
            "max_backlog_bytes": self.max_backlog_bytes,
        }
        for key, value in positive.items():
            if not value > 0:
                raise ConfigError(f"{TABLE}.{key}", f"must be > 0, got {value}")
        if self.spin_us is not None and self.spin_us < 0:
            raise ConfigError(f"{TABLE}.spin_us", "must be >= 0")
        if self.status_interval_s < 0:
            raise ConfigError(f"{TABLE}.status_interval_s", "must be >= 0")
        if not 0 <= self.rt_priority <= MAX_PRIORITY:
            raise ConfigError(f"{TABLE}.rt_priority", f"must be 0-{MAX_PRIORITY}")
        if problem := cpus_problem(self.cpus):
            raise ConfigError(f"{TABLE}.cpus", problem)
        if self.start_at_ns is not None and self.start_at_ns < 0:
            raise ConfigError(f"{TABLE}.start_at_ns", "must be >= 0 (time.time_ns)")
        if self.scenario is not None and not self.scenario.strip():
            raise ConfigError(f"{TABLE}.scenario", "empty scenario name")
        for endpoint in self.feed_connect:
            if not isinstance(endpoint, str) or "/" not in endpoint:
                raise ConfigError(
                    f"{TABLE}.feed_connect",
                    f"not a zenoh endpoint (like tcp/127.0.0.1:7447): {endpoint!r}",
                )
        try:
            scene_key(self.cell)
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"{TABLE}.cell", str(exc)) from None
        if (self.cell_file is None) != (self.arm is None):
            raise ConfigError(f"{TABLE}.arm", "cell_file and arm go together")
        if self.arm_truth_every < 1:
            raise ConfigError(f"{TABLE}.arm_truth_every", "must be >= 1")
        for endpoint in (*self.arm_listen, *self.arm_connect):
            if "/" not in endpoint:
                raise ConfigError(
                    f"{TABLE}.arm_connect",
                    f"not a zenoh endpoint (like tcp/127.0.0.1:7449): {endpoint!r}",
                )


def load_config(
    path: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
    *,
    sets: Sequence[tuple[str, str]] = (),
) -> EmulatorConfig:
    """Defaults, ``[robot_emulator]`` of the file at ``path``, ``--set``, flags.

    Args:
        path: A deployment TOML file, or None.
        overrides: Typed values of the named flags.
        sets: ``--set`` items as ``(key, text)``.

    Raises:
        ConfigError: an unknown key or an invalid value (names the dotted key
            and where it came from).
    """
    return load_layered(EmulatorConfig, TABLE, path, overrides, sets=sets)
