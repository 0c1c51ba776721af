"""The peer table both processes of an arm keep (protocol/world/peer_table.py)."""

from __future__ import annotations

import pytest

from protocol.wire.keys import arm_truth_key
from protocol.wire.obstacles import Obstacle, Shape, encode_scene
from protocol.world.cell import ARM_OBSTACLE_ID_BASE, MAX_CAPSULES_PER_ARM, Cell
from protocol.world.peer_table import (
    Arrival,
    PeerTable,
    capsule_scene,
    obstacles_in_base,
)
from protocol.world.scenario_file import load_cell

SEGMENT = ((0.0, 0.0, 0.1), (0.0, 0.0, 0.5), 0.05)


@pytest.fixture(scope="module")
def cell() -> Cell:
    return load_cell("two_arm_cell")


def _payload(cell: Cell, arm: str, stamp_ns: int, *, stopped: bool = False) -> bytes:
    scene = capsule_scene(
        cell.arm(arm),
        [SEGMENT],
        [(0.1, 0.0, 0.0)],
        seq=0,
        stamp_ns=stamp_ns,
        stopped=stopped,
    )
    return encode_scene(scene)


def test_capsule_scene_numbers_ids_by_arm_and_turns_into_the_world(
    cell: Cell,
) -> None:
    right = cell.arm("right")
    scene = capsule_scene(
        right, [SEGMENT, SEGMENT], [(0.1, 0.0, 0.0)] * 2, seq=4, stamp_ns=7, t=1.5
    )
    ids = [o.id for o in scene.obstacles]
    first = ARM_OBSTACLE_ID_BASE + right.index * MAX_CAPSULES_PER_ARM
    assert ids == [first, first + 1]
    assert (scene.seq, scene.stamp_ns, scene.scenario_time_s, scene.source) == (
        4,
        7,
        1.5,
        "right",
    )
    capsule = scene.obstacles[0]
    assert capsule.shape is Shape.CAPSULE
    assert capsule.size == pytest.approx((0.05, 0.2))
    assert capsule.position == pytest.approx(right.base.point_to_world((0, 0, 0.3)))
    assert capsule.velocity == pytest.approx(
        right.base.vector_to_world((0.1, 0.0, 0.0))
    )
    back = obstacles_in_base(scene, right.base)
    assert back[0].position == pytest.approx((0.0, 0.0, 0.3))


def test_capsule_scene_marks_the_last_message_of_a_stopped_arm(cell: Cell) -> None:
    scene = capsule_scene(
        cell.arm("left"), [SEGMENT], [(0.0, 0.0, 0.0)], seq=0, stamp_ns=1, stopped=True
    )
    assert scene.source == "left:stopped"


def test_capsule_scene_refuses_a_velocity_count_that_does_not_match(
    cell: Cell,
) -> None:
    with pytest.raises(ValueError):
        capsule_scene(cell.arm("left"), [SEGMENT], [], seq=0, stamp_ns=1)


def test_receive_takes_newer_messages_and_ignores_older_ones(cell: Cell) -> None:
    table = PeerTable(cell, "left", arm_truth_key)
    (peer,) = table.peers
    assert peer.arm.name == "right"
    assert peer.key == arm_truth_key(cell.name, "right")
    assert table.receive(peer, _payload(cell, "right", 100)) == (Arrival.FIRST, None)
    assert table.receive(peer, _payload(cell, "right", 200)) == (Arrival.NEWER, None)
    assert table.receive(peer, _payload(cell, "right", 200)) == (
        Arrival.OUT_OF_ORDER,
        None,
    )
    assert peer.scene is not None
    assert peer.scene.stamp_ns == 200
    assert (peer.received, peer.out_of_order, peer.rejected) == (2, 1, 0)
    # Turned into the owner's (left's) base frame on arrival.
    world = capsule_scene(
        cell.arm("right"), [SEGMENT], [(0.1, 0.0, 0.0)], seq=0, stamp_ns=0
    ).obstacles[0]
    expected = cell.arm("left").base.point_to_base(world.position)
    assert peer.obstacles[0].position == pytest.approx(expected)


def test_receive_rejects_garbage_and_capsules_on_another_arms_key(
    cell: Cell,
) -> None:
    table = PeerTable(cell, "left", arm_truth_key)
    (peer,) = table.peers
    arrival, error = table.receive(peer, b"\xc1 not msgpack")
    assert arrival is Arrival.REJECTED
    assert error is not None
    arrival, error = table.receive(peer, _payload(cell, "left", 100))
    assert arrival is Arrival.REJECTED
    assert "capsules from 'left' on the key of 'right'" in str(error)
    assert (peer.received, peer.rejected, peer.scene) == (0, 2, None)


def test_receive_keeps_the_stopped_mark(cell: Cell) -> None:
    table = PeerTable(cell, "left", arm_truth_key)
    (peer,) = table.peers
    table.receive(peer, _payload(cell, "right", 100, stopped=True))
    assert peer.stopped


def test_age_is_measured_from_the_stamp_and_its_maximum_kept(cell: Cell) -> None:
    table = PeerTable(cell, "left", arm_truth_key)
    (peer,) = table.peers
    assert peer.age_ns(1_000) is None
    table.receive(peer, _payload(cell, "right", 1_000))
    assert peer.age_ns(4_000) == 3_000
    assert peer.age_ns(2_000) == 1_000
    assert peer.age_max_ns == 3_000


def test_obstacles_append_the_peers_and_reuse_the_tuple_until_news(
    cell: Cell,
) -> None:
    table = PeerTable(cell, "left", arm_truth_key)
    (peer,) = table.peers
    own = (Obstacle(1, Shape.SPHERE, (0.5, 0.0, 0.2), size=(0.1,)),)
    assert table.obstacles(own) == own
    table.receive(peer, _payload(cell, "right", 100))
    merged = table.obstacles(own)
    assert merged == own + peer.obstacles
    assert table.obstacles(own) is merged
    other = (Obstacle(2, Shape.SPHERE, (0.5, 0.0, 0.2), size=(0.1,)),)
    assert table.obstacles(other) == other + peer.obstacles
    table.receive(peer, _payload(cell, "right", 200))
    assert table.obstacles(other) is not merged


def test_an_arm_not_in_the_cell_is_refused(cell: Cell) -> None:
    with pytest.raises(KeyError):
        PeerTable(cell, "middle", arm_truth_key)
