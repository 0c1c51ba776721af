"""The emulator's ground-truth clearance as a real process: scenario and feed.

The expected clearances are computed here independently of
:mod:`robot_emulator.clearance`: the emulator's own kinematics places the
capsules (:mod:`robot_emulator.kinematics`), and a plain segment-point formula
gives the distance to each sphere. The emulator's value arrives in
``CLEARANCE_REGISTER`` of the same RTDE package as ``actual_q``.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest
import zenoh

from protocol.rtde.command_channel import CLEARANCE_REGISTER
from protocol.wire.keys import scene_key
from protocol.wire.obstacles import Obstacle, Scene, Shape, encode_scene
from protocol.world.robots import UR5E
from protocol.world.scenario_file import load_scenario
from robot_emulator.kinematics import capsule_segments_in_base
from tests.support.processes import REPO, EmulatorProcess, free_port
from tests.support.rtde_client import RtdeTestClient

pytestmark = pytest.mark.timeout(60)

DT = 0.002
TIMESTAMP_AT_START_S = 42.0
HOME = tuple(UR5E.home_q)
OUTPUTS = ["timestamp", "actual_q", CLEARANCE_REGISTER]


# ------------------------------------------------------------------ helpers
def sphere_clearance(
    q: Sequence[float], centre: Sequence[float], radius: float
) -> float:
    """Least surface distance from the arm at ``q`` to a sphere [m]."""
    c = np.asarray(centre, dtype=float)
    best = math.inf
    for p0, p1, r in capsule_segments_in_base(UR5E, q):
        d = p1 - p0
        t = min(max(float(np.dot(c - p0, d)) / float(np.dot(d, d)), 0.0), 1.0)
        best = min(best, float(np.linalg.norm(c - p0 - t * d)) - r - radius)
    return best


def scene_clearance(q: Sequence[float], obstacles: Sequence[Obstacle]) -> float:
    assert all(o.shape is Shape.SPHERE for o in obstacles)
    return min(sphere_clearance(q, o.position, o.size[0]) for o in obstacles)


def upper_arm_midpoint() -> tuple[float, float, float]:
    p0, p1, _ = capsule_segments_in_base(UR5E, HOME)[2]
    assert UR5E.capsules[2].name == "upper_arm"
    x, y, z = ((p0 + p1) / 2).tolist()
    return (x, y, z)


def write_scenario(path: Path, obstacles_toml: str, duration_s: float = 60.0) -> Path:
    q0 = ", ".join(repr(x) for x in HOME)
    path.write_text(
        f'name = "{path.stem}"\nq0 = [{q0}]\nduration_s = {duration_s}\n\n'
        + obstacles_toml,
        encoding="utf-8",
    )
    return path


def static_sphere(oid: int, position: Sequence[float], radius: float) -> str:
    x, y, z = position
    return (
        f'[[obstacles]]\nid = {oid}\nshape = "sphere"\nradius = {radius!r}\n'
        f'motion = "static"\nposition = [{x!r}, {y!r}, {z!r}]\n\n'
    )


def client(emu: EmulatorProcess) -> RtdeTestClient:
    c = RtdeTestClient(emu.host, emu.port())
    c.handshake()
    assert c.setup_outputs(OUTPUTS, 500.0).accepted
    assert c.start()
    return c


def receive_until(
    c: RtdeTestClient, done: Callable[[dict[str, Any]], bool], timeout_s: float = 5.0
) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        sample = c.receive()
        if done(sample):
            return sample
        assert time.monotonic() < deadline, f"condition not met; last {sample}"


def wait_matched(publisher: zenoh.Publisher, emu: EmulatorProcess) -> None:
    """Until the emulator's subscriber matches (puts before that are lost)."""
    deadline = time.monotonic() + 10.0
    # The stubs say bool; zenoh returns an always-truthy status (docs/architecture.md).
    while not cast(Any, publisher.matching_status).matching:
        assert time.monotonic() < deadline, emu.log_text()
        time.sleep(0.01)


# ------------------------------------------------------------------ scenario
def test_scenario_sphere_in_the_arm_is_a_contact(tmp_path: Path) -> None:
    centre = upper_arm_midpoint()
    path = write_scenario(tmp_path / "touch.toml", static_sphere(1, centre, 0.05))
    expected = sphere_clearance(HOME, centre, 0.05)
    assert expected == pytest.approx(-(0.055 + 0.05), abs=1e-12)
    # A feed that nobody serves is ignored: the scenario is the truth.
    dead_feed = f"tcp/127.0.0.1:{free_port()}"
    with EmulatorProcess(["--scenario", str(path), "--feed-connect", dead_feed]) as emu:
        with client(emu) as c:
            for _ in range(50):
                sample = c.receive()
                assert sample[CLEARANCE_REGISTER] < 0.0
                assert sample[CLEARANCE_REGISTER] == pytest.approx(expected, abs=1e-9)
        emu.wait_for_log(
            r"contact: capsule upper_arm with obstacle 1, penetration 105\.0 mm"
        )
        assert emu.stop() == 0, emu.log_text()
        summary = emu.summary()
    assert summary["clearance_source"] == "scenario"
    assert summary["contacts"] == 1
    assert summary["contact_ticks"] == summary["ticks"]
    assert summary["first_contact_s"] == 0.0
    assert summary["min_clearance_m"] == pytest.approx(expected, abs=1e-9)
    assert summary["min_clearance_capsule"] == "upper_arm"
    assert summary["feed_scenes_received"] == 0


def test_scenario_far_sphere_matches_the_analytic_clearance(tmp_path: Path) -> None:
    centre, radius = (0.6, 0.5, 0.9), 0.1
    path = write_scenario(tmp_path / "far.toml", static_sphere(3, centre, radius))
    expected = sphere_clearance(HOME, centre, radius)
    assert expected > 0.3
    with EmulatorProcess(["--scenario", str(path)]) as emu:
        with client(emu) as c:
            for _ in range(100):
                sample = c.receive()
                assert sample["actual_q"] == pytest.approx(HOME, abs=1e-15)
                assert abs(sample[CLEARANCE_REGISTER] - expected) <= 1e-9
        assert emu.stop() == 0, emu.log_text()
        summary = emu.summary()
    assert summary["contacts"] == 0 and summary["contact_ticks"] == 0
    assert summary["first_contact_s"] is None
    assert summary["min_clearance_m"] == pytest.approx(expected, abs=1e-9)


def test_scenario_moves_on_the_emulators_cycle_clock(tmp_path: Path) -> None:
    """A sphere sweeps past the arm; every package matches the scenario at its
    own tick: t = (tick - start_tick) * dt, start_tick from --start-at-ns."""
    obstacles = (
        '[[obstacles]]\nid = 7\nshape = "sphere"\nradius = 0.05\n'
        'motion = "waypoints"\npoints = [[0.6, -0.6, 0.6], [0.6, 0.6, 0.6]]\n'
        "speed = 0.4\n"
    )
    path = write_scenario(tmp_path / "sweep.toml", obstacles)
    scenario = load_scenario(str(path))
    start_at_ns = time.time_ns() + 2_000_000_000
    args = ["--scenario", str(path), "--start-at-ns", str(start_at_ns)]
    with EmulatorProcess(args) as emu:
        line = emu.wait_for_log(r"scenario time 0 at tick -?\d+")
        match = re.search(r"at tick (-?\d+)", line)
        assert match is not None
        start_tick = int(match.group(1))
        seen: list[tuple[float, float]] = []
        with client(emu) as c:
            deadline = time.monotonic() + 30.0
            while not seen or seen[-1][0] < 1.0:
                assert time.monotonic() < deadline
                sample = c.receive()
                tick = round((sample["timestamp"] - TIMESTAMP_AT_START_S) / DT)
                t = (tick - start_tick) * DT
                expected = scene_clearance(sample["actual_q"], scenario.obstacles_at(t))
                assert abs(sample[CLEARANCE_REGISTER] - expected) <= 1e-9, (t, tick)
                seen.append((t, sample[CLEARANCE_REGISTER]))
        assert emu.stop() == 0, emu.log_text()
    before = {v for t, v in seen if t <= 0.0}
    assert len(before) == 1  # held at the t = 0 state until the start
    assert min(t for t, _ in seen) < 0.0
    assert len({v for t, v in seen if t > 0.0}) > 100  # then it moves
    # The wall-clock start: the first tick at or after start_at_ns (+- a tick
    # of scheduling; the emulator's clock is its cycle count).
    assert start_tick > 0


def test_without_a_source_there_are_no_obstacles(emulator: EmulatorProcess) -> None:
    with client(emulator) as c:
        assert c.receive()[CLEARANCE_REGISTER] == 1e9
    assert emulator.stop() == 0
    summary = emulator.summary()
    assert summary["clearance_source"] == "none"
    assert summary["min_clearance_m"] is None
    assert summary["contacts"] == 0


@pytest.mark.parametrize(
    ("args", "message", "code"),
    [
        (["--scenario", "no/such/file.toml"], "cannot load scenario", 1),
        (["--scenario", "no_such_name"], "cannot load scenario", 1),
        # Configuration errors are usage errors (2), as for feed and controller.
        (["--feed-connect", "localhost"], "not a zenoh endpoint", 2),
        (["--cell", "a/b"], "cell", 2),
    ],
)
def test_bad_source_settings_exit_with_a_reason(
    args: list[str], message: str, code: int
) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "robot_emulator", "--port", "0", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert proc.returncode == code, proc.stderr
    assert message in proc.stderr
    assert "ready:" not in proc.stderr


# ------------------------------------------------------------------ feed
@pytest.fixture
def feed_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def _publisher_session(endpoint: str) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("peer"))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("connect/endpoints", "[]")
    return zenoh.open(config)


@pytest.fixture
def feed_session(feed_endpoint: str) -> Iterator[zenoh.Session]:
    session = _publisher_session(feed_endpoint)
    yield session
    session.close()  # type: ignore[no-untyped-call]


def test_feed_scenes_drive_the_clearance_and_bad_ones_are_counted(
    feed_endpoint: str,
) -> None:
    cell = f"clearance{free_port()}"
    args = ["--feed-connect", feed_endpoint, "--cell", cell]
    # The emulator starts first: it must link once the feed listens (retry).
    with EmulatorProcess(args) as emu:
        session = _publisher_session(feed_endpoint)
        try:
            publisher = session.declare_publisher(scene_key(cell))
            wait_matched(publisher, emu)
            seq = iter(range(1, 100))

            def publish(obstacles: tuple[Obstacle, ...]) -> float:
                scene = Scene(next(seq), time.time_ns(), 0.0, obstacles, "test")
                publisher.put(encode_scene(scene))
                return scene_clearance(HOME, obstacles)

            with client(emu) as c:
                assert c.receive()[CLEARANCE_REGISTER] == 1e9  # nothing yet
                far = (Obstacle(1, Shape.SPHERE, (0.6, 0.5, 0.9), size=(0.1,)),)
                expected = publish(far)
                receive_until(
                    c, lambda s: abs(s[CLEARANCE_REGISTER] - expected) <= 1e-9
                )
                touching = (
                    Obstacle(2, Shape.SPHERE, upper_arm_midpoint(), size=(0.05,)),
                )
                expected = publish(touching)
                assert expected < 0
                receive_until(
                    c, lambda s: abs(s[CLEARANCE_REGISTER] - expected) <= 1e-9
                )
                publisher.put(b"\x00 not msgpack at all")
                time.sleep(0.1)
                publisher.put(encode_scene(Scene(50, 0, 0.0, ()))[:-3])  # cut short
                time.sleep(0.1)
                # Still in force: the last good scene.
                assert c.receive()[CLEARANCE_REGISTER] == pytest.approx(
                    expected, abs=1e-9
                )
                moved = (Obstacle(3, Shape.SPHERE, (0.0, 0.7, 0.4), size=(0.08,)),)
                expected = publish(moved)
                receive_until(
                    c, lambda s: abs(s[CLEARANCE_REGISTER] - expected) <= 1e-9
                )
            assert emu.proc.poll() is None
        finally:
            session.close()  # type: ignore[no-untyped-call]
        emu.wait_for_log(r"obstacle message rejected")
        assert emu.stop() == 0, emu.log_text()
        summary = emu.summary()
    assert summary["clearance_source"] == "feed"
    assert summary["feed_scenes_received"] == 3
    assert summary["feed_rejected"] == 2
    assert summary["contacts"] == 1
    assert summary["min_clearance_m"] == pytest.approx(-0.105, abs=1e-9)
    assert summary["feed_scene_age_max_s"] is not None


def test_feed_listening_first_then_emulator_connects(
    feed_endpoint: str, feed_session: zenoh.Session
) -> None:
    cell = f"clearance{free_port()}"
    publisher = feed_session.declare_publisher(scene_key(cell))
    with EmulatorProcess(["--feed-connect", feed_endpoint, "--cell", cell]) as emu:
        wait_matched(publisher, emu)
        obstacles = (Obstacle(1, Shape.SPHERE, (0.6, 0.5, 0.9), size=(0.1,)),)
        publisher.put(encode_scene(Scene(1, time.time_ns(), 0.0, obstacles)))
        expected = scene_clearance(HOME, obstacles)
        with client(emu) as c:
            receive_until(c, lambda s: abs(s[CLEARANCE_REGISTER] - expected) <= 1e-9)
        assert emu.stop() == 0, emu.log_text()
        assert emu.summary()["feed_scenes_received"] == 1
