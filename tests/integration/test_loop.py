"""The three processes end to end on loopback, judged by the emulator's ground truth."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest

from deploy.launcher import RunOptions, RunProcesses, launch
from tests.support.host import StealMeter

pytestmark = pytest.mark.timeout(120)


def _assert_loop_rate(s: dict, host: StealMeter) -> None:  # type: ignore[type-arg]
    """The controller's cycle fits its 2 ms; the loop ran near 500 Hz if let run.

    The loop runs at the rate of the robot's states. On this VM the host
    steals the vCPUs now and then at any priority: once 31 % of the CPU time
    for two minutes, when the emulator itself missed 1651 of its ~4900
    cycles and the loop ran at 99-394 Hz while its own compute p50 stayed at
    0.7-1.1 ms; once at 364 Hz with the emulator keeping its ticks, the
    controller's vCPU taken instead (docs/testing.md). The rate is judged
    only when neither witness of tests/support/host.py objects; the
    controller's own cycle time always.
    """
    assert s["compute_us"]["p50"] < 2000, s["compute_us"]
    if host.host_kept_time(s):
        assert s["loop_hz_mean"] > 400, (s["loop_hz_mean"], s["robot_missed_ticks"])


def _run(tmp_path: Path, scenario: str, mode: str = "I", **kw: object) -> dict:  # type: ignore[type-arg]
    options = RunOptions(scenario=scenario, mode=mode, out=str(tmp_path), plots=False)
    return launch(options, **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("scenario", "mode"),
    [("case1", "I"), ("case2", "I"), ("case2", "II"), ("case2", "III"), ("case3", "I")],
)
def test_paper_case_avoids_and_reaches_goal(
    tmp_path: Path, scenario: str, mode: str, host: StealMeter
) -> None:
    s = _run(tmp_path, scenario, mode)
    assert s["controller_exit_code"] == 0
    assert s["emulator_exit_code"] == 0
    assert s["feed_exit_code"] == 0
    assert s["contacts"] == 0
    if scenario != "case1":
        assert s["clearance_source"] == "scenario"
        assert s["min_clearance_m"] > 0.0
    assert s["goal_reached"], s["final_position_error_m"]
    assert s["final_orientation_error_rad"] < 0.05
    _assert_loop_rate(s, host)
    assert s["robot_at_rest_at_exit"]
    for name in ("cycles.npz", "summary.json", "controller.log", "emulator.log"):
        assert (tmp_path / name).exists()


def test_udp_transport_runs_the_same_loop(tmp_path: Path) -> None:
    options = RunOptions(
        scenario="case3", mode="II", transport="udp", out=str(tmp_path), plots=False
    )
    s = launch(options)
    assert s["transport"] == "udp"
    assert s["controller_exit_code"] == 0
    assert s["contacts"] == 0
    assert s["min_clearance_m"] > 0.0
    assert s["goal_reached"]


def test_killing_the_feed_triggers_the_stale_policy(tmp_path: Path) -> None:
    def kill_feed(procs: RunProcesses) -> None:
        procs.wait_until(3.0)  # mid-path
        procs["feed"].send_signal(signal.SIGKILL)

    # case 2's obstacle is static, so an arm at rest is safe. (In case 3 the
    # sphere keeps moving and hits the stopped arm: the ground truth says so.)
    s = _run(tmp_path, "case2", while_running=kill_feed)
    assert s["stale_episodes"] >= 1
    assert s["contacts"] == 0
    with np.load(tmp_path / "cycles.npz") as c:
        stale = c["stale"] > 0
        qd = np.abs(c["qd"]).max(axis=1)
    assert stale[-1], "still stale at the end: the feed is gone"
    assert qd[-1] < 1e-6, "the stale policy brought the arm to rest"
    log = (tmp_path / "controller.log").read_text()
    assert "obstacle data stale" in log


def test_controller_killed_arm_stops_through_the_watchdog(tmp_path: Path) -> None:
    def kill_controller(procs: RunProcesses) -> None:
        procs.wait_until(4.0)  # mid-path in case 2
        procs["controller"].send_signal(signal.SIGKILL)
        time.sleep(1.0)  # let the watchdog decelerate before the emulator stops

    s = _run(tmp_path, "case2", while_running=kill_controller)
    assert s["controller_exit_code"] == -signal.SIGKILL
    assert s["watchdog_trips"] >= 1
    assert s["robot_at_rest_at_exit"]
    assert s["contacts"] == 0


def test_a_frozen_feed_with_a_crossing_sphere(tmp_path: Path) -> None:
    # frozen_crossing: the launcher freezes the feed (SIGSTOP) from 1.0 s to
    # 2.5 s while the sphere, in the emulator's ground truth, crosses the
    # forearm; stopped where it is, the arm is hit (the raw stale rule, shown
    # deterministically in tests/unit/controller/test_policy.py). The safety
    # layer keeps it clear.
    s = _run(tmp_path, "frozen_crossing")
    assert s["controller_exit_code"] == 0
    assert s["feed_exit_code"] == 0
    assert s["feed_frozen_s"] == pytest.approx(1.5, abs=0.2)
    assert s["stale_episodes"] >= 1
    assert s["clearance_source"] == "scenario"
    assert s["contacts"] == 0, s["min_clearance_m"]
    assert s["min_clearance_m"] > 0.0
    log = (tmp_path / "controller.log").read_text()
    assert "clear of the obstacles extrapolated" in log
