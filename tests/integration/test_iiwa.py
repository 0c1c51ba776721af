"""The 7-joint KUKA LBR iiwa 7 R800 end to end: the emulator and the closed loop."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from controller.rtde_link import RtdeLink
from deploy.launcher import RunOptions, launch
from protocol.rtde import command_channel as cc
from protocol.world.robots import IIWA7
from tests.support.processes import EmulatorProcess
from tests.unit.controller.test_iiwa_controller import (
    UR5E_INPUT_SETUP,
    UR5E_OUTPUT_SETUP,
    _setup_bytes,
)

pytestmark = pytest.mark.timeout(120)


def test_emulator_serves_seven_joints_through_the_extension() -> None:
    with EmulatorProcess(["--robot", "iiwa7", "--program", "swerve_control"]) as emu:
        link = RtdeLink(emu.host, emu.port(), script_port=emu.port("script"), dof=7)
        try:
            link.connect()
            state = link.start()
            assert len(state.q) == 7
            np.testing.assert_allclose(state.q, IIWA7.home_q, atol=1e-12)
            assert len(state.values["actual_q"]) == 6
            target = (0.0, 0.0, 0.0, 0.0, 0.0, 0.05, 0.2)
            for _ in range(250):  # 0.5 s: joint 7 reaches 0.2 rad/s in ~15 ms
                link.send_command(state.state_seq, target, 5.0)
                state = link.receive_state()
            assert state.qd[6] == pytest.approx(0.2, abs=1e-9)
            assert state.qd[5] == pytest.approx(0.05, abs=1e-9)
            assert state.q[6] > IIWA7.home_q[6] + 0.05
            assert state.values[cc.REJECTED_COMMANDS_REGISTER] == 0
            assert state.values[cc.PROGRAM_STATUS_REGISTER] == cc.ProgramStatus.ACTIVE
            for _ in range(100):
                link.send_command(state.state_seq, (0.0,) * 7, 4.0, cc.CommandMode.STOP)
                state = link.receive_state()
            assert max(abs(x) for x in state.qd) < 1e-9
            link.pause()
        finally:
            link.close()
        assert emu.stop() == 0, emu.log_text()
    assert "robot iiwa7 (7 joints)" in emu.log_text()


def test_ur5e_recipes_on_the_wire_are_unchanged() -> None:
    """What a UR5e controller sends in setup is byte for byte what it was."""
    assert _setup_bytes(RtdeLink("127.0.0.1", 1, dof=6)) == (
        UR5E_OUTPUT_SETUP,
        UR5E_INPUT_SETUP,
    )


def test_iiwa_case2_avoids_and_reaches_the_goal(tmp_path: Path) -> None:
    options = RunOptions(
        scenario="iiwa_case2", mode="I", out=str(tmp_path), plots=False
    )
    s = launch(options)
    assert s["controller_exit_code"] == 0
    assert s["emulator_exit_code"] == 0
    assert s["feed_exit_code"] == 0
    assert s["clearance_source"] == "scenario"
    assert s["contacts"] == 0
    assert s["min_clearance_m"] > 0.0
    assert s["rejected_commands"] == 0
    assert not s["protective_stop"]
    assert s["goal_reached"], s["final_position_error_m"]
    assert s["final_orientation_error_rad"] < 0.05
    assert s["robot_at_rest_at_exit"]
    with np.load(tmp_path / "cycles.npz") as cycles:
        assert cycles["q"].shape[1] == 7
        assert np.all(np.abs(cycles["q"]) <= np.array(IIWA7.q_max))
    emulator = json.loads((tmp_path / "emulator_summary.json").read_text())
    assert emulator["min_clearance_capsule"] in {c.name for c in IIWA7.capsules}
