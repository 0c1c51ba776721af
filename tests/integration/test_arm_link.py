"""Arm links over real zenoh sessions on loopback, in one process.

The controller's :class:`controller.arm_link.ArmLink` and the emulator's
:class:`robot_emulator.peer_arms.PeerArmsSource` each open their own session,
listening on a free loopback port and connected to the other arm's (multicast
scouting off). Checks that capsules arrive in the receiver's base frame where
the sender's own kinematics puts them, the velocity, the staleness policy
(none yet / fresh / stale / said stopped), rejection of a message from the
wrong arm, the control switch ``avoid = False``, and that the ground truth
counts arm-arm contact.
"""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from controller.arm_link import ArmLink, zenoh_arm_config
from protocol.wire.keys import arm_capsules_key
from protocol.wire.obstacles import Scene, encode_scene
from protocol.world.cell import Cell
from protocol.world.robots import get_description
from protocol.world.scenario_file import load_cell, parse_cell
from robot_emulator.kinematics import capsule_segments_in_base
from robot_emulator.peer_arms import PeerArmsSource, zenoh_peer_config
from robot_emulator.robot import Robot, RobotIdentity

pytestmark = pytest.mark.timeout(60)

UR5E = get_description("ur5e")
CELLS = Path(__file__).resolve().parents[2] / "protocol/world/scenarios/cells"


def _free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _until(condition: Callable[[], bool], what: str, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, what
        time.sleep(0.005)


class _Clock:
    def __init__(self) -> None:
        self.offset_ns = 0

    def __call__(self) -> int:
        return time.time_ns() + self.offset_ns


@pytest.fixture
def links() -> Iterator[tuple[ArmLink, ArmLink, _Clock]]:
    cell = load_cell("two_arm_cell")
    a, b = _free_endpoint(), _free_endpoint()
    clock = _Clock()
    left = ArmLink(cell, "left", UR5E, listen=[a], connect=[b], publish_every=1)
    right = ArmLink(
        cell, "right", UR5E, listen=[b], connect=[a], publish_every=1, wall_clock=clock
    )
    left.open()
    right.open()
    try:
        yield left, right, clock
    finally:
        right.close()
        left.close()


def _expected_in_right_base(
    cell: Cell, q: np.ndarray[Any, Any]
) -> list[tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]]:
    """Left's capsules at q, by the emulator's kinematics, in right's base frame."""
    left, right = cell.arms
    out = []
    for p0, p1, _r in capsule_segments_in_base(UR5E, q):
        ends = []
        for p in (p0, p1):
            world = left.base.point_to_world((float(p[0]), float(p[1]), float(p[2])))
            ends.append(np.array(right.base.point_to_base(world)))
        out.append((ends[0], ends[1]))
    return out


def test_capsules_arrive_in_the_receivers_base_frame(
    links: tuple[ArmLink, ArmLink, _Clock],
) -> None:
    left, right, _ = links
    cell = left.cell
    q = np.array(cell.arms[0].scenario.q0)
    qd = np.array([0.1, -0.2, 0.3, 0.0, 0.1, 0.2])
    right_q = cell.arms[1].scenario.q0
    assert right.cycle(right_q, (0.0,) * 6, 1) is None

    def arrived() -> bool:
        left.cycle(q, qd, 0)
        return right.cycle(right_q, (0.0,) * 6, 1) is not None

    _until(arrived, "right never received left's capsules")
    obstacles = right.obstacles(())
    assert len(obstacles) == len(UR5E.capsules)
    assert right.obstacles(()) is obstacles  # unchanged: the same object
    for o, (p0, p1), capsule in zip(
        obstacles, _expected_in_right_base(cell, q), UR5E.capsules, strict=True
    ):
        assert o.id >= 1 << 30
        assert np.allclose(o.position, 0.5 * (p0 + p1), atol=1e-9)
        assert o.size[0] == capsule.radius
        assert o.size[1] == pytest.approx(0.5 * np.linalg.norm(p1 - p0))
    # Velocity: the centre's J qd, against a finite difference of the truth.
    h = 1e-6
    ahead = _expected_in_right_base(cell, q + h * qd)
    for o, (p0, p1) in zip(obstacles, ahead, strict=True):
        fd = (0.5 * (p0 + p1) - np.array(o.position)) / h
        assert np.allclose(o.velocity, fd, atol=1e-4)
    feed = (object(),)
    merged = right.obstacles(feed)  # type: ignore[arg-type]
    assert merged[0] is feed[0] and merged[1:] == obstacles
    assert right.summary()["peers"]["left"]["received"] >= 1


def test_stale_peers_stop_the_arm_unless_they_said_stopped(
    links: tuple[ArmLink, ArmLink, _Clock],
) -> None:
    left, right, clock = links
    q = left.arm.scenario.q0
    rest = (0.0,) * 6

    def fresh() -> bool:
        left.cycle(q, rest, 0)
        return right.cycle(q, rest, 5) is not None

    _until(fresh, "no capsules")
    age = right.cycle(q, rest, 5)
    assert age is not None and age < right.stale_ns
    assert right.cycle(q, rest, None) is None  # the feed's "none yet" wins
    clock.offset_ns = 2 * right.stale_ns  # left falls silent
    age = right.cycle(q, rest, 5)
    assert age is not None and age > right.stale_ns
    assert right.peers[0].stale
    left.close(stopped=True)
    _until(lambda: right.cycle(q, rest, 5) == 5, "the stopped mark never arrived")
    assert right.peers[0].stopped
    assert len(right.obstacles(())) == len(UR5E.capsules)  # kept for good
    assert all(o.velocity == (0.0, 0.0, 0.0) for o in right.obstacles(()))


def test_capsules_from_the_wrong_arm_are_rejected(
    links: tuple[ArmLink, ArmLink, _Clock],
) -> None:
    left, right, _ = links
    # Connected to the receiver directly (a third peer reached only through
    # left would not be routed: docs/architecture.md, "Zenoh: what the code relies on").
    session = zenoh.open(zenoh_arm_config([], list(right.listen)))
    try:
        publisher = session.declare_publisher(arm_capsules_key("two_arm_cell", "left"))
        bad = encode_scene(Scene(0, time.time_ns(), 0.0, (), "right"))
        q = left.arm.scenario.q0

        def rejected() -> bool:
            publisher.put(bad)
            right.cycle(q, (0.0,) * 6, 0)
            return right.peers[0].rejected > 0

        _until(rejected, "the forged message was taken")
        assert right.obstacles(()) == ()
        publisher.undeclare()  # type: ignore[no-untyped-call]
    finally:
        session.close()  # type: ignore[no-untyped-call]


def test_without_avoidance_the_link_only_publishes() -> None:
    cell = load_cell("two_arm_cell")
    link = ArmLink(cell, "left", UR5E, avoid=False)
    session = zenoh.open(zenoh_arm_config([], []))
    try:
        link.open(session)
        assert link.cycle(cell.arms[0].scenario.q0, (0.0,) * 6, 7) == 7
        assert link.cycle(cell.arms[0].scenario.q0, (0.0,) * 6, None) is None
        feed = ()
        assert link.obstacles(feed) is feed
        assert link.published == 1  # every 5th cycle by default
        assert link.summary()["avoid_arms"] is False
        link.close(stopped=True)
        link.close()
    finally:
        session.close()  # type: ignore[no-untyped-call]


# ------------------------------------------------------------------ emulator
def _overlapping_cell(tmp_path: Path) -> Cell:
    """Two arms on the same spot: every capsule is inside the other arm."""
    text = ""
    for name in ("a", "b"):
        text += (
            f'[[arms]]\nname = "{name}"\nscenario = "{CELLS}/two_arm_left.toml"\n'
            "base_position = [0.0, 0.0, 0.0]\n"
        )
    return parse_cell(text, default_name="overlap")


def test_the_ground_truth_counts_arm_contact(tmp_path: Path) -> None:
    cell = _overlapping_cell(tmp_path)
    ea, eb = _free_endpoint(), _free_endpoint()
    q0 = cell.arms[0].scenario.q0
    robots = [Robot(UR5E, RobotIdentity(), q0) for _ in range(2)]
    sessions = [
        zenoh.open(zenoh_peer_config([ea], [eb])),
        zenoh.open(zenoh_peer_config([eb], [ea])),
    ]
    sources = [
        PeerArmsSource(cell, name, robot, None, session, truth_every=1)
        for name, robot, session in zip(("a", "b"), robots, sessions, strict=True)
    ]
    try:

        def both() -> bool:
            seen = []
            for source, robot in zip(sources, robots, strict=True):
                tick = robot.tick_count + 1
                robot.set_obstacles(source.poll(tick), source.time_s(tick))
                robot.tick(time.monotonic_ns())
                seen.append(len(robot.obstacles) == len(UR5E.capsules))
            return all(seen)

        _until(both, "the emulators never saw each other's truth")
        summaries = [s.summary() for s in sources]
        for summary in summaries:
            assert summary["arm_contacts"] == 1
            assert summary["arm_contact_ticks"] >= 1
            assert summary["min_arm_clearance_m"] < -0.05
            assert summary["first_arm_contact_s"] is not None
            assert summary["truth_published"] >= 1
        assert sources[0].kind == "arms"
        assert robots[0].clearance_monitor.stats.contacts == 1
        json.dumps(summaries)
    finally:
        for source in sources:
            source.close()
            source.close()
        for session in sessions:
            session.close()  # type: ignore[no-untyped-call]


def test_clear_arms_have_positive_clearance_and_no_contact(tmp_path: Path) -> None:
    cell = load_cell("two_arm_cell")
    ea, eb = _free_endpoint(), _free_endpoint()
    robots = [Robot(UR5E, RobotIdentity(), a.scenario.q0) for a in cell.arms]
    sessions = [
        zenoh.open(zenoh_peer_config([ea], [eb])),
        zenoh.open(zenoh_peer_config([eb], [ea])),
    ]
    sources = [
        PeerArmsSource(cell, arm.name, robot, None, session)
        for arm, robot, session in zip(cell.arms, robots, sessions, strict=True)
    ]
    sources[0].start_tick = 10
    assert sources[0].time_s(12) == pytest.approx(2 * robots[0].dt)
    try:

        def both() -> bool:
            for source, robot in zip(sources, robots, strict=True):
                tick = robot.tick_count + 1
                robot.set_obstacles(source.poll(tick), source.time_s(tick))
                robot.tick(time.monotonic_ns())
            return all(len(r.obstacles) == len(UR5E.capsules) for r in robots)

        _until(both, "no truth")
        for source in sources:
            summary = source.summary()
            # At q0 the TCPs are 0.5 m apart in y (world), far from touching.
            assert summary["min_arm_clearance_m"] > 0.2
            assert summary["arm_contacts"] == 0
    finally:
        for source in sources:
            source.close()
        for session in sessions:
            session.close()  # type: ignore[no-untyped-call]
