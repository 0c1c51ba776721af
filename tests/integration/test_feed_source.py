"""The emulator's feed obstacle source on a real zenoh session (no other process).

:class:`robot_emulator.obstacle_source.FeedSource` keeps the latest valid scene
published on its key, counts and logs (at most once a second) what it rejects,
and reports the age of what it holds on its injected wall clock.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator, Sequence
from typing import Any

import pytest
import zenoh

from protocol.wire.keys import scene_key
from protocol.wire.obstacles import Obstacle, Scene, Shape, encode_scene
from robot_emulator.obstacle_source import FeedSource, zenoh_feed_config

pytestmark = pytest.mark.timeout(30)


def sphere(oid: int, position: Sequence[float], radius: float = 0.05) -> Obstacle:
    return Obstacle(
        oid, Shape.SPHERE, (position[0], position[1], position[2]), size=(radius,)
    )


@pytest.fixture
def zenoh_session() -> Iterator[zenoh.Session]:
    """A zenoh session with no endpoints: publishes to itself, no sockets."""
    session = zenoh.open(zenoh_feed_config(()))
    yield session
    session.close()  # type: ignore[no-untyped-call]


def _wait_for(source: FeedSource, tick: int, count: int) -> Sequence[Obstacle]:
    deadline = time.monotonic() + 5.0
    while True:
        obstacles = source.poll(tick)
        if source.received + source.rejected >= count:
            return obstacles
        assert time.monotonic() < deadline, "sample never arrived"
        time.sleep(0.001)


def test_feed_source_keeps_latest_scene_and_counts_rejects(
    zenoh_session: zenoh.Session, caplog: pytest.LogCaptureFixture
) -> None:
    key = scene_key("unit-feed")
    wall = [0]
    source = FeedSource(zenoh_session, key, wall_clock=lambda: wall[0])
    assert source.poll(1) == ()
    assert source.age_s() is None
    scene = Scene(1, 1_000_000_000, 0.0, (sphere(5, (0.1, 0.2, 0.3)),), "test")
    wall[0] = 1_250_000_000
    zenoh_session.put(key, encode_scene(scene))
    assert _wait_for(source, 2, 1) == scene.obstacles
    assert source.age_s() == pytest.approx(0.25)
    caplog.set_level(logging.WARNING)
    zenoh_session.put(key, b"\x93not a scene")
    assert _wait_for(source, 3, 2) == scene.obstacles  # the old scene stays
    zenoh_session.put(key, b"\xc1")
    _wait_for(source, 4, 3)
    assert source.rejected == 2 and source.received == 1
    rejected_logs = [r for r in caplog.records if "rejected" in r.message]
    assert len(rejected_logs) == 1  # at most one line a second
    wall[0] = 3_000_000_000
    source.poll(5)
    assert any("stale" in r.message for r in caplog.records)
    summary: dict[str, Any] = source.summary()
    assert summary["feed_scenes_received"] == 1
    assert summary["feed_rejected"] == 2
    assert summary["feed_scene_age_max_s"] == pytest.approx(2.0)
    source.close()
    source.close()
