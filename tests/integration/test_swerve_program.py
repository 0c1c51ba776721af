"""The swerve register protocol end to end: upload, commands, watchdog, latency."""

from __future__ import annotations

import itertools
import math
import socket
import time
from typing import Any

import pytest

from protocol.rtde import command_channel as cc
from protocol.world.robots import UR5E
from robot_emulator.kinematics import Kinematics, transform_from_pose
from robot_emulator.programs import load_swerve_program
from tests.support.host import ROBOT_MISSED_SHARE, StealMeter
from tests.support.processes import EmulatorProcess
from tests.support.rtde_client import RtdeTestClient

pytestmark = pytest.mark.timeout(60)

STATE = [
    "timestamp",
    "actual_q",
    "actual_qd",
    "runtime_state",
    "safety_mode",
    "safety_status_bits",
    *cc.STATE_OUTPUTS,
]


class Driver:
    """What a controller does: upload the program, then one command per state."""

    def __init__(self, emu: EmulatorProcess, extra: tuple[str, ...] = ()) -> None:
        self.emu = emu
        self.rtde = RtdeTestClient(emu.host, emu.port())
        self.rtde.handshake()
        assert self.rtde.setup_outputs([*STATE, *extra], 500.0).accepted
        reply = self.rtde.setup_inputs(cc.COMMAND_INPUTS)
        assert reply.accepted
        self.rid = reply.recipe_id
        self.cmd_seq = 0
        assert self.rtde.start()

    def upload(self) -> None:
        with socket.create_connection((self.emu.host, self.emu.port("script"))) as s:
            s.sendall(load_swerve_program().encode())
        deadline = time.monotonic() + 5
        while self.state()["runtime_state"] != 2:
            assert time.monotonic() < deadline, "program did not start"

    def state(self) -> dict[str, Any]:
        return self.rtde.receive()

    def command(
        self,
        state: dict[str, Any],
        qd: list[float],
        accel: float = 2.0,
        mode: cc.CommandMode = cc.CommandMode.SPEEDJ,
    ) -> None:
        self.cmd_seq += 1
        self.rtde.send_inputs(
            self.rid,
            [self.cmd_seq, state[cc.STATE_SEQ_REGISTER], int(mode), *qd, accel],
        )

    def run(self, cycles: int, qd: list[float], accel: float = 2.0) -> dict[str, Any]:
        state = self.state()
        for _ in range(cycles):
            self.command(state, qd, accel)
            state = self.state()
        return state

    def close(self) -> None:
        self.rtde.close()


@pytest.fixture
def driver() -> Any:
    with EmulatorProcess() as emu:
        d = Driver(emu)
        yield d
        d.close()
        assert emu.stop() == 0, emu.log_text()


def test_commands_ignored_until_program_runs(driver: Driver) -> None:
    state = driver.run(20, [0.3, 0, 0, 0, 0, 0])
    assert state["runtime_state"] == 1
    assert state["actual_qd"] == (0.0,) * 6
    assert state[cc.PROGRAM_STATUS_REGISTER] == 0


def test_speedj_tracked_with_latency_and_no_late_commands(
    driver: Driver, host: StealMeter
) -> None:
    driver.upload()
    qd = [0.3, -0.2, 0.1, 0.0, 0.0, 0.05]
    state = driver.run(400, qd, accel=3.0)
    assert state[cc.PROGRAM_STATUS_REGISTER] == cc.ProgramStatus.ACTIVE
    assert state["actual_qd"] == pytest.approx(qd, abs=1e-12)
    # The state read last came before the last command; the one before that
    # is applied in it unless it missed its cycle (a late command, bounded
    # below).
    assert driver.cmd_seq - 2 <= state[cc.APPLIED_CMD_SEQ_REGISTER] <= driver.cmd_seq
    latency = state[cc.LATENCY_REGISTER]
    assert 0.0 < latency < 0.1
    driver.close()
    driver.emu.stop()
    summary = driver.emu.summary()
    lat = summary["control_latency_us"]
    # Every command is taken at a tick (fresh, with a latency) or overwritten
    # by the next before any tick (skipped: a client catching up after a stall).
    assert summary["commands_received"] == driver.cmd_seq
    assert summary["fresh_commands"] + summary["skipped_commands"] == driver.cmd_seq
    assert lat["count"] == summary["fresh_commands"]
    assert 0 < lat["p50"] < 2000, "a loopback echo is far below one cycle"
    # On a loaded 2-core VM a few commands can miss their cycle; most must not,
    # while the host gives both sides their time: the emulator kept its ticks
    # and the client did not have to catch up (a skipped command is one of
    # two sent within one tick, after a stall on either side).
    if host.host_kept_time(summary) and (
        summary["skipped_commands"] <= ROBOT_MISSED_SHARE * driver.cmd_seq
    ):
        late = summary["late_commands"]
        assert late <= 0.05 * summary["fresh_commands"], (late, summary)
    assert summary["rejected_commands"] == 0


def test_every_package_is_one_consistent_snapshot() -> None:
    """actual_TCP_pose in a package is the FK of actual_q in the same package."""
    with EmulatorProcess() as emu:
        driver = Driver(emu, ("actual_TCP_pose",))
        _check_snapshots(driver)
        driver.close()
        assert emu.stop() == 0


def _check_snapshots(driver: Driver) -> None:
    driver.upload()
    fk = Kinematics(UR5E)
    state = driver.state()
    for _ in range(300):
        driver.command(state, [0.4, -0.3, 0.5, 0.2, -0.6, 0.7], accel=3.0)
        state = driver.state()
        expected = fk.tcp_transform(state["actual_q"])
        got = transform_from_pose(state["actual_TCP_pose"])
        # compare transforms: near pi a rotation vector may flip sign
        assert got == pytest.approx(expected, abs=1e-9)
    assert any(abs(x) > 0.1 for x in state["actual_qd"])


def test_watchdog_decelerates_to_rest_within_limits(driver: Driver) -> None:
    driver.upload()
    state = driver.run(300, [0.5, 0, 0, 0, 0, 0], accel=4.0)
    assert state["actual_qd"][0] == pytest.approx(0.5)
    speeds = []
    stamps = []
    t0 = None
    while True:  # stop commanding
        state = driver.state()
        speeds.append(state["actual_qd"][0])
        stamps.append(state["timestamp"])
        if t0 is None and state[cc.PROGRAM_STATUS_REGISTER] == 3:
            t0 = state["timestamp"]
        if state["actual_qd"][0] == 0.0:
            break
    assert t0 is not None
    assert state[cc.WATCHDOG_TRIPS_REGISTER] == 1
    # deceleration of the leading axis within the stop deceleration (10 rad/s^2)
    # per control cycle: a cycle the emulator's host skipped (Robot.catch_up)
    # puts two or more physics steps between two packages
    cycles = [max(1, round((b - a) / 0.002)) for a, b in itertools.pairwise(stamps)]
    steps = [
        (a - b) / n
        for (a, b), n in zip(itertools.pairwise(speeds), cycles, strict=True)
    ]
    assert max(steps) <= cc.DEFAULT_STOP_DECELERATION * 0.002 + 1e-12
    assert state["timestamp"] - t0 == pytest.approx(0.5 / 10.0, abs=0.01)
    # fresh commands resume motion
    state = driver.run(200, [0.2, 0, 0, 0, 0, 0])
    assert state[cc.PROGRAM_STATUS_REGISTER] == cc.ProgramStatus.ACTIVE
    assert state["actual_qd"][0] == pytest.approx(0.2)


@pytest.mark.parametrize(
    ("qd", "accel"),
    [
        ([math.nan, 0, 0, 0, 0, 0], 2.0),
        ([0, math.inf, 0, 0, 0, 0], 2.0),
        ([4.0, 0, 0, 0, 0, 0], 2.0),  # over pi rad/s
        ([0.1, 0, 0, 0, 0, 0], 100.0),  # over the acceleration limit
        ([0.1, 0, 0, 0, 0, 0], 0.0),
    ],
)
def test_unsafe_commands_are_rejected_and_stop_the_arm(
    driver: Driver, qd: list[float], accel: float
) -> None:
    driver.upload()
    state = driver.run(100, [0.2, 0, 0, 0, 0, 0])
    state = driver.run(1, qd, accel)
    for _ in range(200):
        state = driver.state()
    assert state[cc.PROGRAM_STATUS_REGISTER] == cc.ProgramStatus.REJECTED
    assert state[cc.REJECTED_COMMANDS_REGISTER] == 1
    assert state["actual_qd"] == (0.0,) * 6
    assert all(math.isfinite(x) for x in state["actual_q"])


def test_stop_mode_decelerates(driver: Driver) -> None:
    driver.upload()
    state = driver.run(200, [0.4, 0, 0, 0, 0, 0], accel=4.0)
    for _ in range(200):
        driver.command(state, [0.0] * 6, accel=4.0, mode=cc.CommandMode.STOP)
        state = driver.state()
    assert state["actual_qd"] == (0.0,) * 6
    assert state[cc.PROGRAM_STATUS_REGISTER] == cc.ProgramStatus.ACTIVE
    # Stopped, then quiet (a controller's normal exit): not a watchdog trip.
    for _ in range(3 * cc.DEFAULT_WATCHDOG_CYCLES):
        state = driver.state()
    assert state[cc.PROGRAM_STATUS_REGISTER] == cc.ProgramStatus.WAITING
    assert state[cc.WATCHDOG_TRIPS_REGISTER] == 0


def test_quiet_during_a_stop_still_trips_the_watchdog(driver: Driver) -> None:
    driver.upload()
    state = driver.run(200, [0.4, 0, 0, 0, 0, 0], accel=4.0)
    # One STOP at a gentle deceleration, then silence while still moving.
    driver.command(state, [0.0] * 6, accel=0.5, mode=cc.CommandMode.STOP)
    for _ in range(3 * cc.DEFAULT_WATCHDOG_CYCLES):
        state = driver.state()
    assert state[cc.PROGRAM_STATUS_REGISTER] == cc.ProgramStatus.WATCHDOG_STOPPED
    assert state[cc.WATCHDOG_TRIPS_REGISTER] == 1


def test_joint_limit_ends_in_protective_stop_not_past_the_limit() -> None:
    q0 = "6.0,-1.5708,1.5708,-1.5708,-1.5708,0"
    with EmulatorProcess(["--set", f"q0={q0}"]) as emu:
        d = Driver(emu)
        d.upload()
        state = d.run(500, [1.0, 0, 0, 0, 0, 0], accel=10.0)
        assert state["safety_mode"] == 3
        assert state["safety_status_bits"] & (1 << 2)
        assert state["runtime_state"] == 4, "the program is paused"
        for _ in range(100):
            state = d.state()
        assert state["actual_qd"] == (0.0,) * 6
        assert state["actual_q"][0] <= 2 * math.pi
        with socket.create_connection((emu.host, emu.port("dashboard"))) as s:
            f = s.makefile("rw", newline="\n")
            f.readline()
            f.write("unlock protective stop\n")
            f.flush()
            assert f.readline() == "Protective stop releasing\n"
            f.write("safetystatus\n")
            f.flush()
            assert f.readline() == "Safetystatus: NORMAL\n"
        d.close()
        assert emu.stop() == 0
