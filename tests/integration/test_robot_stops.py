"""The controller against a robot that stops by itself (docs/real-robot.md).

Emulator, feed and controller as three processes on loopback; the stops come
from the emulator's dashboard: UR's own commands (``stop``, ``pause``, ``power
off``) and the emulator-only triggers for what a cell raises (``emulator
protective stop``, ``emulator safeguard stop``, ``emulator emergency stop``).
Each time the controller must stop commanding at once, say what happened with
the remedy, leave zero velocity in the registers, and exit with 3; or, with
``--on-robot-stop wait``, resume from rest once the robot is ready again.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from contextlib import suppress
from pathlib import Path

import numpy as np
import pytest

from protocol.rtde import command_channel as cc
from tests.support.cell import CASE2, Cell, Process
from tests.support.processes import EmulatorProcess, free_port
from tests.support.rtde_client import RtdeTestClient

EXIT_ROBOT_STOPPED = 3


@pytest.fixture
def cell(tmp_path: Path) -> Iterator[Cell]:
    with EmulatorProcess(CASE2) as emu:
        c = Cell(tmp_path, emu)
        try:
            yield c
        finally:
            c.close()


def _moving(cell: Cell, controller: Process) -> None:
    """Wait until the task runs (the first status line comes 1 s in)."""
    controller.wait_for(r"program swerve_control running")
    controller.wait_for(r"status: t [1-9]")


@pytest.mark.parametrize(
    ("command", "halt", "words"),
    [
        ("emulator protective stop", "protective stop", "`unlock protective stop`"),
        ("emulator safeguard stop", "safeguard stop", "a safeguard input is open"),
        ("emulator emergency stop", "emergency stop", "release the emergency-stop"),
        ("stop", "program stopped", "start the controller again"),
        ("pause", "program paused", "`play` resumes it"),
        ("power off", "arm not running", "`power on` then `brake release`"),
    ],
)
def test_a_robot_stop_ends_the_run_in_words_with_zero_velocity_left(
    cell: Cell, command: str, halt: str, words: str
) -> None:
    controller = cell.start_controller()
    _moving(cell, controller)
    cell.dashboard(command)
    assert controller.wait(15.0) == EXIT_ROBOT_STOPPED, controller.text()
    line = controller.wait_for(rf"robot stopped at t = [\d.]+ s: {halt} \(")
    assert words in line
    s = cell.summary()
    assert s["stopped_by"] == f"robot: {halt}"
    [record] = s["robot_halts"]
    assert record["halt"] == halt and record["resumed_after_s"] is None
    assert record["t_s"] > 0.5
    assert words in record["remedy"]
    # The registers hold a STOP at zero velocity: play moves nothing.
    mode, qd = cell.command_registers()
    assert mode == cc.CommandMode.STOP
    assert qd == [0.0] * 6
    # Nothing was commanded into the stopped robot: the controller's last
    # cycle is the halt's (its one STOP command is outside the cycle log).
    with np.load(cell.tmp / "cycles.npz") as c:
        assert float(c["t"][-1]) <= record["t_s"] + 1e-9


def test_with_wait_it_resumes_from_rest_after_the_stop_is_cleared(
    cell: Cell,
) -> None:
    controller = cell.start_controller("--on-robot-stop", "wait")
    _moving(cell, controller)
    cell.dashboard("emulator protective stop")
    controller.wait_for("waiting for the robot to be ready again")
    time.sleep(0.5)  # at rest, as unlocking needs
    assert cell.dashboard("unlock protective stop", "play") == [
        "Protective stop releasing",
        "Starting program",
    ]
    controller.wait_for(r"resuming the task at t = [\d.]+ s, from rest")
    assert controller.wait(30.0) == 0, controller.text()
    s = cell.summary()
    assert s["stopped_by"] == "end of scenario"
    assert s["goal_reached"], s["final_position_error_m"]
    assert s["min_clearance_reported_m"] > 0.05  # the sphere, avoided as ever
    [record] = s["robot_halts"]
    assert record["halt"] == "protective stop"
    assert record["resumed_after_s"] >= 0.5
    with np.load(cell.tmp / "cycles.npz") as c:
        t, qd_cmd, qd = c["t"], c["qd_cmd"], c["qd"]
    # The task clock was held: no cycle jumps past the halt's instant.
    assert np.all(np.diff(t) < 0.05)
    # The first cycle after the wait is at the halt's instant itself (the
    # halted state is not a cycle: nothing was computed from it).
    resume = int(np.flatnonzero(t >= record["t_s"] - 1e-3)[0])
    assert abs(t[resume] - record["t_s"]) < 1e-3
    assert np.abs(qd[resume]).max() < 0.01, "resumed from rest"
    assert np.abs(qd_cmd[resume]).max() < 0.1, "no jump on resuming"


def test_wait_gives_up_after_its_timeout_with_exit_3(cell: Cell) -> None:
    controller = cell.start_controller(
        "--on-robot-stop", "wait", "--set", "robot_wait_timeout_s=1.5"
    )
    _moving(cell, controller)
    cell.dashboard("emulator safeguard stop")
    assert controller.wait(15.0) == EXIT_ROBOT_STOPPED, controller.text()
    controller.wait_for(r"not ready again within 1.5 s \(safeguard stop\): giving up")
    assert cell.summary()["stopped_by"] == "robot: safeguard stop"


def test_a_powered_off_robot_is_refused_at_start_with_the_remedy(cell: Cell) -> None:
    assert cell.dashboard("power off") == ["Powering off"]
    controller = cell.start_controller()
    assert controller.wait(20.0) == 1, controller.text()
    line = controller.wait_for("the arm is powered off")
    assert "(robot mode POWER_OFF): power it on and release the brakes" in line
    assert "--power-on" in line
    assert "sent program" not in controller.text()


def test_with_power_on_the_controller_powers_the_arm_up_first(cell: Cell) -> None:
    cell.dashboard("power off")
    controller = cell.start_controller("--power-on", "--duration", "1")
    assert controller.wait(30.0) == 0, controller.text()
    controller.wait_for("sent power on and brake release")


def test_an_arm_booted_with_its_brakes_on_gets_only_the_brake_release(
    tmp_path: Path,
) -> None:
    with EmulatorProcess([*CASE2, "--boot-mode", "idle"]) as emu:
        cell = Cell(tmp_path, emu)
        try:
            assert cell.dashboard("robotmode") == ["Robotmode: IDLE"]
            refused = cell.start_controller()
            assert refused.wait(20.0) == 1, refused.text()
            refused.wait_for(
                r"the arm is powered with its brakes on \(robot mode IDLE\)"
            )
            started = cell.start_controller("--power-on", "--duration", "1")
            assert started.wait(30.0) == 0, started.text()
            started.wait_for("; sent brake release$")
        finally:
            cell.close()


def test_another_program_uploaded_mid_run_is_a_replaced_program(cell: Cell) -> None:
    controller = cell.start_controller()
    _moving(cell, controller)
    with socket.create_connection((cell.emu.host, cell.emu.port("script")), 5) as s:
        s.sendall(b"def rtde_control():\n  sync()\nend\n")
    assert controller.wait(15.0) == EXIT_ROBOT_STOPPED, controller.text()
    line = controller.wait_for(r"robot stopped at t = [\d.]+ s: program replaced \(")
    assert "another program replaced swerve_control" in line
    assert cell.summary()["stopped_by"] == "robot: program replaced"


def test_a_protective_stop_at_start_is_refused_in_words(cell: Cell) -> None:
    cell.dashboard("emulator protective stop")
    controller = cell.start_controller()
    assert controller.wait(20.0) == 1, controller.text()
    line = controller.wait_for("the robot cannot run swerve_control: protective stop")
    assert "`unlock protective stop`" in line
    assert "sent program" not in controller.text()


def test_local_control_is_refused_before_anything_is_sent(cell: Cell) -> None:
    cell.dashboard("emulator local control")
    controller = cell.start_controller()
    assert controller.wait(20.0) == 1, controller.text()
    controller.wait_for("the robot is in Local control")
    assert "connected to" not in controller.text()  # not even the RTDE link


def test_real_settings_against_the_emulator_read_no_ground_truth(cell: Cell) -> None:
    controller = cell.start_controller("--robot-kind", "real", "--duration", "2")
    assert controller.wait(30.0) == 0, controller.text()
    controller.wait_for("robot_kind is real, but UR5e serial")
    s = cell.summary()
    assert s["robot"]["emulator"] and s["robot"]["kind"] == "real"
    assert s["min_clearance_reported_m"] is None
    assert s["speed_caps"] == {
        "joint_speed_cap": 1.0,
        "joint_accel_cap": 4.0,
        "tcp_speed_cap": 0.25,
    }
    controller.wait_for(
        r"speed caps \(robot_kind real\): joint speed 1 rad/s, joint accel 4 "
        r"rad/s\^2, tcp speed 0.25 m/s"
    )
    with np.load(cell.tmp / "cycles.npz") as c:
        assert np.isnan(c["clearance"]).all()
        qd_cmd, t = c["qd_cmd"], c["t"]
    assert np.abs(qd_cmd).max() <= 1.0 + 1e-9
    dqd = np.abs(np.diff(qd_cmd, axis=0)).max(axis=1) / np.diff(t).clip(min=2e-3)
    assert dqd.max() <= 4.0 * 1.01


def test_emulator_settings_are_refused_by_an_arm_that_is_not_the_emulator(
    tmp_path: Path,
) -> None:
    with _NotTheEmulator() as dashboard:
        controller = Process(
            [
                *("-m", "controller", "--robot-host", "127.0.0.1"),
                *("--dashboard-port", str(dashboard.port), "--rtde-port", "1"),
            ],
            tmp_path / "controller.log",
        )
        assert controller.wait(20.0) == 1, controller.text()
    line = controller.wait_for("robot_kind is emulator, but UR5e serial")
    assert "(not swerve's emulator) answers" in line
    assert "--robot-kind real" in line


def test_an_arm_away_from_the_start_pose_is_refused_or_moved_there(
    tmp_path: Path,
) -> None:
    with EmulatorProcess(["--scenario", "case2"]) as emu:  # at its home pose
        cell = Cell(tmp_path, emu)
        try:
            refused = cell.start_controller()
            assert refused.wait(20.0) == 1, refused.text()
            line = refused.wait_for(r"rad from scenario case2's start pose at joint")
            assert "--move-to-start" in line
            moved = cell.start_controller("--move-to-start", "--duration", "1")
            assert moved.wait(60.0) == 0, moved.text()
            moved.wait_for("moving to scenario case2's start pose")
            moved.wait_for("at the start pose")
        finally:
            cell.close()


class _NotTheEmulator:
    """A dashboard that answers as a real UR5e would (no emulator commands)."""

    def __init__(self) -> None:
        self._server = socket.create_server(("127.0.0.1", 0))
        self.port: int = self._server.getsockname()[1]
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        replies = {"get robot model": "UR5e", "get serial number": "20235500123"}
        while True:
            try:
                conn, _ = self._server.accept()
            except OSError:
                return
            # The controller may drop the link at any point (it refuses and exits).
            with conn, conn.makefile("rw", newline="\n") as f, suppress(OSError):
                f.write("Connected: Universal Robots Dashboard Server\n")
                f.flush()
                for line in f:
                    command = line.strip()
                    f.write(replies.get(command, f"could not understand: '{command}'"))
                    f.write("\n")
                    f.flush()

    def __enter__(self) -> _NotTheEmulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self._server.close()


def test_another_program_is_replaced_only_when_asked(tmp_path: Path) -> None:
    with EmulatorProcess([*CASE2, "--program", "rtde_control"]) as emu:
        cell = Cell(tmp_path, emu)
        try:
            refused = cell.start_controller()
            assert refused.wait(20.0) == 1, refused.text()
            refused.wait_for("another program is playing on the robot")
            assert "sent program" not in refused.text()
            replacing = cell.start_controller("--replace-program", "--duration", "1")
            assert replacing.wait(30.0) == 0, replacing.text()
            replacing.wait_for("program swerve_control running")
        finally:
            cell.close()


def test_with_wait_an_emergency_stop_resumes_with_the_program_uploaded_again(
    cell: Cell,
) -> None:
    controller = cell.start_controller("--on-robot-stop", "wait")
    _moving(cell, controller)
    cell.dashboard("emulator emergency stop")
    controller.wait_for("waiting for the robot to be ready again")
    assert cell.dashboard("power on") == ["Powering on"]  # refused while pressed
    cell.dashboard("emulator emergency release", "power on", "brake release")
    controller.wait_for("program swerve_control running again")
    controller.wait_for(r"resuming the task at t = [\d.]+ s, from rest")
    assert controller.wait(30.0) == 0, controller.text()
    s = cell.summary()
    assert s["goal_reached"], s["final_position_error_m"]
    [record] = s["robot_halts"]
    assert record["halt"] == "emergency stop"
    assert record["robot_mode"] == "POWER_OFF"
    assert controller.text().count("sent program swerve_control") == 2


def test_command_registers_owned_by_another_client_are_refused_by_name(
    cell: Cell,
) -> None:
    with RtdeTestClient(cell.emu.host, cell.emu.port()) as other:
        other.handshake()
        assert other.setup_inputs(cc.COMMAND_INPUTS).accepted
        controller = cell.start_controller()
        assert controller.wait(20.0) == 1, controller.text()
    line = controller.wait_for("the command registers are owned by another RTDE client")
    assert cc.CMD_SEQ_REGISTER in line
    assert "sent program" not in controller.text()


def test_no_program_starts_while_a_safety_stop_holds_the_arm(cell: Cell) -> None:
    cell.dashboard("emulator safeguard stop")
    with socket.create_connection((cell.emu.host, cell.emu.port("script")), 5) as s:
        s.sendall(b"def swerve_control():\n  sync()\nend\n")
    cell.emu.wait_for_log(
        r"program swerve_control from .* refused: safety mode SAFEGUARD"
    )
    assert cell.dashboard("programState") == ["STOPPED <unnamed>"]


def test_a_dashboard_that_does_not_answer_is_refused_with_what_to_check(
    tmp_path: Path,
) -> None:
    closed = free_port()
    controller = Process(
        [
            *("-m", "controller", "--robot-host", "127.0.0.1"),
            *("--dashboard-port", str(closed)),
        ],
        tmp_path / "controller.log",
    )
    assert controller.wait(20.0) == 1, controller.text()
    line = controller.wait_for(
        f"cannot reach the dashboard server at 127.0.0.1:{closed}"
    )
    assert "is the robot on and the address right?" in line
    assert "connected to" not in controller.text()
