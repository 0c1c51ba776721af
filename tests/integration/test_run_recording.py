"""The run's MCAP recording, from real runs on loopback, against ``cycles.npz``."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from controller.recording import FILE_NAME, TOPICS, read_recording
from deploy.launcher import RunOptions, RunProcesses, launch
from tests.support.host import StealMeter

pytestmark = pytest.mark.timeout(90)

RATE_HZ = 500.0
RATE_SHARE = 0.8
"""Of the nominal rate, the loop keeps at least this while the host gives the
run its time (:mod:`tests.support.host`); test_loop.py judges
the rate itself. The recording must hold every cycle the controller ran
whatever the host does."""


def test_the_recording_holds_the_cycles_and_the_obstacles(
    tmp_path: Path, host: StealMeter
) -> None:
    options = RunOptions(
        scenario="case3", duration_s=3.0, out=str(tmp_path), plots=False
    )
    s = launch(options)
    assert s["controller_exit_code"] == 0
    path = tmp_path / FILE_NAME
    with open(path, "rb") as fh:  # finished: indexed, with its summary
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        assert summary.statistics is not None
        topics = {c.topic for c in summary.channels.values()}
        counts = {
            summary.channels[i].topic: n
            for i, n in summary.statistics.channel_message_counts.items()
        }
        joints = [
            json.loads(m.data)
            for _, _, m in reader.iter_messages(topics=["/swerve/joint_states"])
        ]
        cycles = [
            (m.log_time, json.loads(m.data))
            for _, _, m in reader.iter_messages(topics=["/swerve/cycle"])
        ]
        obstacles = [
            json.loads(m.data)
            for _, _, m in reader.iter_messages(topics=["/swerve/obstacles"])
        ]
    assert topics == set(TOPICS)
    with np.load(tmp_path / "cycles.npz") as c:
        v = {k: c[k] for k in c.files}
    rows = len(v["t"])
    assert len(joints) == rows == counts["/swerve/joint_states"] == s["cycles"]
    if host.host_kept_time(s):
        assert rows >= RATE_SHARE * RATE_HZ * 3.0, (rows, s["robot_missed_ticks"])
    assert len(cycles) == rows
    for name in ("q", "qd", "qd_cmd", "qd_strategy"):
        np.testing.assert_allclose([m[name] for m in joints], v[name], rtol=1e-9)
    assert [m["state_seq"] for m in joints] == v["state_seq"].astype(int).tolist()
    np.testing.assert_allclose(
        [m["compute_us"] for _, m in cycles], v["compute_us"], rtol=1e-9
    )
    np.testing.assert_allclose(
        [ns / 1e9 for ns, _ in cycles], v["wall_s"], rtol=0, atol=1e-6
    )
    # case 3: one sphere, moving; a scene update for (nearly) every scene.
    assert 0 < len(obstacles) <= s["scenes_received"]
    sphere = obstacles[-1]["entities"][0]
    assert sphere["spheres"] and sphere["arrows"]
    assert counts.get("/swerve/pairs", 0) > 0
    assert counts.get("/swerve/status", 0) >= 2
    assert s["recording"] == {"file": FILE_NAME, "dropped_chunks": 0, "error": None}


def test_a_killed_controller_leaves_a_recording_up_to_the_last_second(
    tmp_path: Path, host: StealMeter
) -> None:
    killed_ns: list[int] = []

    def kill_controller(procs: RunProcesses) -> None:
        procs.wait_until(3.0)
        killed_ns.append(time.time_ns())
        procs["controller"].send_signal(signal.SIGKILL)
        time.sleep(0.5)  # the watchdog stops the arm

    options = RunOptions(
        scenario="case3", duration_s=5.0, out=str(tmp_path), plots=False
    )
    s = launch(options, while_running=kill_controller)
    assert s["controller_exit_code"] == -signal.SIGKILL
    path = tmp_path / FILE_NAME
    # Cut short: no summary, so not the indexed reader; the stream reader
    # reads up to the last chunk written.
    joints = [
        log_ns
        for topic, log_ns, _, _ in read_recording(path)
        if topic == "/swerve/joint_states"
    ]
    assert joints
    first, last = joints[0], joints[-1]
    lost_s = (killed_ns[0] - last) / 1e9
    assert lost_s <= 1.0, lost_s
    elapsed_s = (killed_ns[0] - first) / 1e9
    if host.host_kept_time(s):
        assert len(joints) >= RATE_SHARE * RATE_HZ * (elapsed_s - 1.0), (
            len(joints),
            elapsed_s,
        )
    assert any(topic == "/swerve/obstacles" for topic, *_ in read_recording(path))
