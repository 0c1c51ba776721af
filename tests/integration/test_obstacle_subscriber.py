"""The controller's obstacle subscriber over a real zenoh link on loopback.

A publisher session listens on a free loopback port; the subscriber connects
with the controller's own settings. Covers ordering by stamp (a restarted feed
counts from seq 0 again), rejection of hostile payloads with the previous
scene kept in force, and the resubscribe recovery step.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator

import pytest
import zenoh

from controller.obstacle_subscriber import ObstacleSubscriber, zenoh_config
from protocol.process.zenoh_settings import PEER_SETTINGS
from protocol.wire.keys import scene_key
from protocol.wire.obstacles import Obstacle, Scene, Shape, encode_scene
from tests.support.processes import free_port

pytestmark = pytest.mark.timeout(60)


def _scene(seq: int, stamp_ns: int, x: float = 0.5) -> bytes:
    sphere = Obstacle(0, Shape.SPHERE, (x, 0.0, 0.3), size=(0.05,))
    return encode_scene(Scene(seq, stamp_ns, seq * 0.01, (sphere,), "test"))


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def link(
    endpoint: str,
) -> Iterator[tuple[Callable[[bytes], None], ObstacleSubscriber]]:
    pub_config = zenoh.Config()
    for key, value in {**PEER_SETTINGS, "listen/endpoints": [endpoint]}.items():
        pub_config.insert_json5(key, json.dumps(value))
    publisher_session = zenoh.open(pub_config)
    subscriber_session = zenoh.open(zenoh_config([endpoint]))
    publisher = publisher_session.declare_publisher(scene_key("default"))
    subscriber = ObstacleSubscriber(
        subscriber_session, reopen=lambda: zenoh.open(zenoh_config([endpoint]))
    )
    deadline = time.monotonic() + 10.0
    # matching_status is always truthy (docs/architecture.md, zenoh): read .matching.
    while not getattr(publisher.matching_status, "matching", False):
        assert time.monotonic() < deadline, "subscriber never matched"
        time.sleep(0.01)
    try:
        yield publisher.put, subscriber
    finally:
        subscriber.close()
        subscriber_session.close()  # type: ignore[no-untyped-call]
        publisher_session.close()  # type: ignore[no-untyped-call]


def _poll_until(sub: ObstacleSubscriber, done: Callable[[], bool]) -> None:
    deadline = time.monotonic() + 5.0
    while not done():
        assert time.monotonic() < deadline, "no sample arrived"
        sub.poll()
        time.sleep(0.002)


def test_newest_scene_in_force_and_older_stamps_dropped(
    link: tuple[Callable[[bytes], None], ObstacleSubscriber],
) -> None:
    put, sub = link
    now = time.time_ns()
    put(_scene(5, now))
    _poll_until(sub, lambda: sub.received == 1)
    put(_scene(6, now - 1_000_000))  # a higher seq but an older stamp
    _poll_until(sub, lambda: sub.out_of_order == 1)
    assert sub.scene is not None and sub.scene.seq == 5
    # Age against our clock, less the feed's estimated offset: the fastest
    # delivery seen (arrival - stamp), never more than this one took.
    assert sub.clock is not None and sub.clock.offset_ns is not None
    assert 0 <= sub.clock.offset_ns < 1_000_000_000
    assert sub.age_ns(now + 10) == now + 10 - now - sub.clock.offset_ns


def test_a_feed_whose_clock_is_off_still_ages_its_scenes_right(
    link: tuple[Callable[[bytes], None], ObstacleSubscriber],
) -> None:
    """Two unsynchronised hosts: the feed's clock 5 s behind, then 5 s ahead."""
    put, sub = link
    for seq, skew_ns in enumerate((-5_000_000_000, 5_000_000_000)):
        if seq:
            put(_scene(0, time.time_ns() + skew_ns))  # restarted, elsewhere
        for k in range(20):
            put(_scene(seq * 100 + k + 1, time.time_ns() + skew_ns))
            time.sleep(0.01)
            sub.poll()
        _poll_until(sub, lambda: sub.scene is not None and sub.scene.seq % 100 == 20)
        age_ms = (sub.age_ns(time.time_ns()) or 0) / 1e6
        print(f"\nskew {skew_ns / 1e9:+.0f} s: age {age_ms:.1f} ms")  # noqa: T201
        assert 0 <= age_ms < 50, "the skew read as age"
        # Silent from now on (frozen): the age grows with our clock.
        time.sleep(0.2)
        assert (sub.age_ns(time.time_ns()) or 0) / 1e6 >= 200


def test_restarted_feed_counting_from_zero_is_accepted(
    link: tuple[Callable[[bytes], None], ObstacleSubscriber],
) -> None:
    put, sub = link
    now = time.time_ns()
    put(_scene(900, now))
    _poll_until(sub, lambda: sub.received == 1)
    put(_scene(0, now + 1_000_000))
    _poll_until(sub, lambda: sub.received == 2)
    assert sub.restarts_seen == 1
    assert sub.scene is not None and sub.scene.seq == 0


@pytest.mark.parametrize(
    "payload",
    [
        b"",
        b"\xc1",  # never used in msgpack
        b"\x81\xa1v\x63",  # {"v": 99}: unknown schema version
        b"\x00" * (70 * 1024),  # beyond the 64 KiB cap
    ],
)
def test_hostile_payload_rejected_previous_scene_kept(
    link: tuple[Callable[[bytes], None], ObstacleSubscriber], payload: bytes
) -> None:
    put, sub = link
    put(_scene(1, time.time_ns()))
    _poll_until(sub, lambda: sub.received == 1)
    put(payload)
    _poll_until(sub, lambda: sub.rejected == 1)
    assert sub.scene is not None and sub.scene.seq == 1
    put(_scene(2, time.time_ns()))
    _poll_until(sub, lambda: sub.received == 2)


def test_resubscribe_keeps_receiving(
    link: tuple[Callable[[bytes], None], ObstacleSubscriber],
) -> None:
    put, sub = link
    put(_scene(1, time.time_ns()))
    _poll_until(sub, lambda: sub.received == 1)
    sub.resubscribe()
    assert sub.resubscribes == 1
    deadline = time.monotonic() + 5.0
    seq = 2
    while sub.received < 2:  # the new subscription may need a moment to match
        assert time.monotonic() < deadline
        put(_scene(seq, time.time_ns()))
        seq += 1
        time.sleep(0.01)
        sub.poll()


def test_recover_alternates_redeclare_and_a_new_session(
    link: tuple[Callable[[bytes], None], ObstacleSubscriber],
) -> None:
    put, sub = link
    assert sub.recover() == "declared the subscriber again"
    assert sub.recover() == "opened a new zenoh session"
    assert sub.recover() == "declared the subscriber again"
    assert (sub.resubscribes, sub.reopens) == (2, 1)
    deadline = time.monotonic() + 10.0
    seq = 1
    while sub.received < 1:  # the new session links to the publisher anew
        assert time.monotonic() < deadline, "the new session never received"
        put(_scene(seq, time.time_ns()))
        seq += 1
        time.sleep(0.01)
        sub.poll()
