"""Faults of the running loop, each ending in a known, measured, safe state.

Every test is a full closed-loop run of case 2 (static obstacle) through the
launcher, with a fault injected by the ``while_running`` hook; the bounds are
measured from the per-cycle log (``cycles.npz``: ``wall_s`` is the wall clock
of each cycle) and logged: ``pytest --log-cli-level=INFO`` shows the figures.
"""

from __future__ import annotations

import logging
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from deploy.launcher import RunOptions, RunProcesses, launch
from protocol.rtde import ControlPackageSetupInputsReply
from protocol.rtde import command_channel as cc
from protocol.world.robots import get_description
from tests.support.rtde_client import RtdeTestClient

pytestmark = pytest.mark.timeout(120)
log = logging.getLogger(__name__)

UR5E = get_description("ur5e")
DT = 0.002
STALE_AFTER_S = 0.1  # the controller's default
FAULT_AT_S = 3.0  # scenario time of each fault [s]: mid-path in case 2


def _run(
    tmp_path: Path, hook: Any, scenario: str = "case2", *extra: str
) -> dict[str, Any]:
    options = RunOptions(
        scenario=scenario, out=str(tmp_path), plots=False, controller_args=extra
    )
    summary: dict[str, Any] = launch(options, while_running=hook)
    return summary


def _cycles(tmp_path: Path) -> dict[str, np.ndarray[Any, Any]]:
    with np.load(tmp_path / "cycles.npz") as data:
        return {k: data[k] for k in data.files}


def _assert_commands_within_limits(
    c: dict[str, np.ndarray[Any, Any]], link_gap: int | None = None
) -> None:
    """Speed limits on every command; acceleration limits between SPEEDJ ones.

    ``link_gap``: index of the last cycle before a reconnect; the pair across
    it is checked against the measured velocity instead, by the caller.
    """
    qd_cmd = c["qd_cmd"]
    assert np.all(np.abs(qd_cmd) <= np.array(UR5E.qd_max) * (1 + 1e-9))
    assert np.all(np.abs(c["qd"]) <= np.array(UR5E.qd_max) * (1 + 1e-9))
    moving = c["stale"] == 0
    pairs = moving[1:] & moving[:-1]
    if link_gap is not None:
        pairs[link_gap] = False
    dqd = np.abs(np.diff(qd_cmd, axis=0))[pairs]
    assert np.all(dqd <= np.array(UR5E.qdd_max) * DT * (1 + 1e-6)), dqd.max()


def test_emulator_restart_controller_reconnects_and_resumes(tmp_path: Path) -> None:
    restarted: dict[str, float] = {}

    def restart(procs: RunProcesses) -> None:
        procs.wait_until(FAULT_AT_S)
        restarted["killed"] = time.time()
        procs.restart("emulator", downtime_s=0.5)
        restarted["ready"] = time.time()

    s = _run(tmp_path, restart)
    assert s["controller_exit_code"] == 0, s["stopped_by"]
    assert s["link_losses"] == 1
    (reconnect_ms,) = s["reconnect_ms"]
    log.info(f"reconnected {reconnect_ms:.0f} ms after the link was lost")
    # Downtime 0.5 s plus the emulator's start-up (~1 s of imports here).
    assert reconnect_ms < 8000
    c = _cycles(tmp_path)
    gap = int(np.argmax(np.diff(c["wall_s"])))
    assert c["wall_s"][gap] < restarted["killed"] + 0.1 < c["wall_s"][gap + 1]
    # The first command on the new link starts from the measured velocity
    # (the restarted arm is at rest): no jump.
    first = gap + 1
    jump = np.abs(c["qd_cmd"][first] - c["qd"][first])
    assert np.all(jump <= np.array(UR5E.qdd_max) * DT * (1 + 1e-6)), jump
    _assert_commands_within_limits(c, link_gap=gap)
    assert s["contacts"] == 0
    assert s["robot_at_rest_at_exit"]
    assert s["goal_reached"], s["final_position_error_m"]


def test_feed_killed_and_restarted_avoidance_resumes(tmp_path: Path) -> None:
    marks: dict[str, float] = {}

    def kill_and_restart(procs: RunProcesses) -> None:
        procs.wait_until(FAULT_AT_S)
        marks["killed"] = time.time()
        procs.restart("feed", downtime_s=1.0)
        marks["back"] = time.time()

    s = _run(tmp_path, kill_and_restart)
    assert s["controller_exit_code"] == 0, s["stopped_by"]
    c = _cycles(tmp_path)
    stale = c["stale"] > 0
    # From the kill on (a loaded machine may delay a scene past stale_after_s
    # before it: the product counts that episode too, this test does not).
    after = c["wall_s"] >= marks["killed"]
    first_stale = int(np.argmax(stale & after))
    engaged_s = c["wall_s"][first_stale] - marks["killed"]
    assert (stale & after).any()
    log.info(f"stale policy engaged {engaged_s * 1e3:.0f} ms after SIGKILL")
    assert engaged_s < STALE_AFTER_S + 0.05
    rising = np.flatnonzero(np.diff(stale.astype(int)) == 1) + 1
    assert sum(after[i] for i in rising) == 1, "one stale episode for the kill"
    assert s["stale_episodes"] >= 1
    assert not stale[-1], "avoidance resumed once the feed was back"
    resumed = first_stale + int(np.argmin(stale[first_stale:]))
    log.info(
        f"resumed {(c['wall_s'][resumed] - marks['back']) * 1e3:.0f} ms after ready"
    )
    assert s["feed_restarts_seen"] == 1
    _assert_commands_within_limits(c)
    assert s["contacts"] == 0
    assert s["robot_at_rest_at_exit"]


@pytest.mark.parametrize("safety", ["on", "off"])
def test_feed_frozen_then_thawed_avoidance_resumes(tmp_path: Path, safety: str) -> None:
    marks: dict[str, float] = {}

    def freeze(procs: RunProcesses) -> None:
        procs.wait_until(FAULT_AT_S)
        feed = procs["feed"]
        marks["stopped"] = time.time()
        feed.send_signal(signal.SIGSTOP)
        time.sleep(1.5)  # beyond the feed's 1 s zenoh lease
        feed.send_signal(signal.SIGCONT)
        marks["continued"] = time.time()

    s = _run(tmp_path, freeze, "case2", "--safety", safety)
    assert s["controller_exit_code"] == 0, s["stopped_by"]
    c = _cycles(tmp_path)
    stale = c["stale"] > 0
    first_stale = int(np.argmax(stale))
    engaged_s = c["wall_s"][first_stale] - marks["stopped"]
    log.info(f"stale policy engaged {engaged_s * 1e3:.0f} ms after SIGSTOP")
    assert stale.any() and engaged_s < STALE_AFTER_S + 0.05
    assert not stale[-1], "avoidance resumed after SIGCONT"
    resumed = first_stale + int(np.argmin(stale[first_stale:]))
    log.info(
        f"resumed {(c['wall_s'][resumed] - marks['continued']) * 1e3:.0f} ms after"
    )
    if safety == "off":
        # The raw stale rule: decelerate to rest at the stop deceleration.
        at_rest = np.abs(c["qd"][first_stale:resumed]).max(axis=1) < 1e-6
        assert at_rest.any(), "the arm came to rest while the feed was frozen"
    else:
        # The layer gives the task up but keeps the arm clear of the sphere
        # as extrapolated and inflated while the data age (docs/safety.md):
        # it may move away instead of resting. Its changes are counted.
        assert s["safety_modified_cycles"] > 0
    _assert_commands_within_limits(c)
    assert s["contacts"] == 0


def test_second_client_gets_in_use_and_the_owner_is_unaffected(
    tmp_path: Path,
) -> None:
    replies: list[ControlPackageSetupInputsReply] = []

    def intrude(procs: RunProcesses) -> None:
        procs.wait_until(FAULT_AT_S)
        with RtdeTestClient("127.0.0.1", procs.ports["rtde"]) as client:
            client.handshake()
            replies.append(client.setup_inputs(cc.COMMAND_INPUTS))
            # Its own free registers are fine: the refusal is about ownership.
            replies.append(client.setup_inputs(("input_int_register_40",)))

    s = _run(tmp_path, intrude)
    refused, other = replies
    assert not refused.accepted
    assert set(refused.types) == {"IN_USE"}
    assert other.accepted
    assert s["controller_exit_code"] == 0
    # (No assertion on watchdog trips: a VM stall trips the 10 ms watchdog
    # now and then, intruder or not; docs/performance.md, "Machine stalls".)
    assert s["link_losses"] == 0
    assert s["rejected_commands"] == 0
    assert s["lost_commands"] == 0
    assert s["reordered_commands"] == 0
    assert s["goal_reached"]
    assert s["contacts"] == 0
