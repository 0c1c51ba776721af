"""The obstacle feed as a real process, heard by a zenoh peer in the test.

Each test starts ``python -m obstacle_feed`` listening on a free loopback port
and, where it listens, opens its own zenoh session: peer mode, multicast
scouting off, no listener, one explicit connect endpoint, and zenoh's default
transport (so the feed's low-latency transport is shown to interoperate).
"""

from __future__ import annotations

import itertools
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import pytest
import zenoh

from protocol.wire.feed_description import decode_description
from protocol.wire.keys import describe_key, feed_liveliness_key, scene_key
from protocol.wire.obstacles import Scene, decode_scene
from protocol.world.scenario_file import load_scenario
from tests.support.host import StealMeter
from tests.support.processes import free_port

pytestmark = pytest.mark.timeout(60)

REPO = Path(__file__).resolve().parents[2]
READY = re.compile(
    r"ready: publishing (?P<scenario>\S+) on (?P<key>\S+) at (?P<rate>[\d.]+) Hz, "
    r"listening on (?P<listen>.*)$"
)
SUMMARY = re.compile(r"summary: (?P<scenes>\d+) scenes published")


class Feed:
    """``python -m obstacle_feed`` as a subprocess; stderr collected."""

    def __init__(self, args: Sequence[str], *, wait_ready: bool = True) -> None:
        self.lines: list[str] = []
        self.ready = threading.Event()
        self.ready_match: re.Match[str] | None = None
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "obstacle_feed", *args],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        if wait_ready and not self.ready.wait(20.0):
            self.kill()
            raise AssertionError("feed not ready:\n" + self.log())

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line.rstrip("\n"))
            match = READY.search(line)
            if match:
                self.ready_match = match
                self.ready.set()

    def log(self) -> str:
        return "\n".join(self.lines)

    def wait(self, timeout_s: float = 10.0) -> int:
        code = self.proc.wait(timeout_s)
        self._reader.join(2.0)
        return code

    def terminate(self, timeout_s: float = 10.0) -> int:
        self.proc.send_signal(signal.SIGTERM)
        return self.wait(timeout_s)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5.0)


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def feeds() -> Iterator[list[Feed]]:
    """Feeds started by a test; killed at the end whatever happened."""
    started: list[Feed] = []
    yield started
    for feed in started:
        feed.kill()


def peer_session(port: int, transport: str = "default") -> zenoh.Session:
    config = zenoh.Config()
    if transport == "lowlatency":
        config.insert_json5("transport/unicast/lowlatency", "true")
        config.insert_json5("transport/unicast/qos/enabled", "false")
    config.insert_json5("mode", json.dumps("peer"))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    config.insert_json5(
        "connect/retry", json.dumps({"period_init_ms": 100, "period_max_ms": 500})
    )
    return zenoh.open(config)


@pytest.fixture
def session(port: int, request: pytest.FixtureRequest) -> Iterator[zenoh.Session]:
    """The test's peer; ``indirect`` parametrisation picks its transport."""
    s = peer_session(port, getattr(request, "param", "default"))
    try:
        yield s
    finally:
        s.close()  # type: ignore[no-untyped-call]


class Received:
    """Scenes as they arrive: (arrival monotonic ns, payload)."""

    def __init__(self) -> None:
        self.items: list[tuple[int, bytes]] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        self.items.append((time.monotonic_ns(), sample.payload.to_bytes()))

    def wait_for(self, n: int, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while len(self.items) < n and time.monotonic() < deadline:
            time.sleep(0.01)
        assert len(self.items) >= n, f"only {len(self.items)} scenes arrived"

    def scenes(self) -> list[Scene]:
        return [decode_scene(payload) for _, payload in self.items]


def start_feed(
    feeds: list[Feed], port: int, *args: str, wait_ready: bool = True
) -> Feed:
    feed = Feed(["--listen", f"tcp/127.0.0.1:{port}", *args], wait_ready=wait_ready)
    feeds.append(feed)
    return feed


def liveliness_events(
    session: zenoh.Session, key: str
) -> tuple[list[tuple[zenoh.SampleKind, float]], zenoh.Subscriber[None]]:
    events: list[tuple[zenoh.SampleKind, float]] = []
    subscriber = session.liveliness().declare_subscriber(
        key, lambda s: events.append((s.kind, time.monotonic())), history=True
    )
    return events, subscriber


def wait_until(predicate: Callable[[], bool], timeout_s: float = 10.0) -> float:
    """Poll ``predicate()`` until true; returns when (monotonic s)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return time.monotonic()
        time.sleep(0.002)
    raise AssertionError("condition not met in time")


# ------------------------------------------------------------------ tests
def test_scenes_arrive_in_order_and_match_the_scenario(
    feeds: list[Feed], port: int, session: zenoh.Session
) -> None:
    start_at_ns = time.time_ns() - 1_000_000_000  # mid-scenario: the sphere moves
    feed = start_feed(
        feeds,
        port,
        "--scenario",
        "case3",
        "--start-at-ns",
        str(start_at_ns),
        "--duration",
        "0",
    )
    assert feed.ready_match is not None
    assert feed.ready_match["scenario"] == "case3"
    assert feed.ready_match["key"] == scene_key()
    assert float(feed.ready_match["rate"]) == 100.0
    assert feed.ready_match["listen"] == f"tcp/127.0.0.1:{port}"
    received = Received()
    subscriber = session.declare_subscriber(scene_key(), received)
    received.wait_for(150)
    subscriber.undeclare()  # type: ignore[no-untyped-call]
    scenes = received.scenes()
    seqs = [s.seq for s in scenes]
    assert all(b > a for a, b in itertools.pairwise(seqs))
    assert seqs[-1] - seqs[0] + 1 - len(seqs) <= 2  # (almost) nothing lost
    scenario = load_scenario("case3")
    for scene in scenes:
        assert scene.source == "case3"
        assert scene.scenario_time_s == (scene.stamp_ns - start_at_ns) / 1e9
        assert scene.obstacles == scenario.obstacles_at(scene.scenario_time_s)
    assert any(o.speed > 0.1 for s in scenes for o in s.obstacles)
    assert abs(scenes[-1].stamp_ns - time.time_ns()) < 1e9
    assert feed.terminate() == 0, feed.log()


@pytest.mark.parametrize("rate_hz", [100, 500])
def test_rate_at_the_subscriber(
    feeds: list[Feed],
    port: int,
    session: zenoh.Session,
    rate_hz: int,
    host: StealMeter,
) -> None:
    start_feed(
        feeds,
        port,
        "--scenario",
        "moving_crowd",
        "--rate",
        str(rate_hz),
        "--duration",
        "0",
        # A 500 Hz feed is a real-time duty, as the loop is: give it a priority
        # (its default, the ordinary scheduler, is for the usual 100 Hz).
        *(("--set", "rt_priority=60") if rate_hz > 100 else ()),
    )
    received = Received()
    subscriber = session.declare_subscriber(scene_key(), received)
    received.wait_for(10)
    # The window is 2 s of the feed's own stamps, not of the test's wall
    # clock: a subscriber that falls behind on a loaded machine then still
    # counts every scene published in the window, and a feed that publishes
    # fewer, or loses some, fails.
    t0_ns = decode_scene(received.items[-1][1]).stamp_ns
    end_ns = t0_ns + 2_000_000_000
    deadline = time.monotonic() + 10.0
    while decode_scene(received.items[-1][1]).stamp_ns < end_ns:
        assert time.monotonic() < deadline, "the feed stopped publishing"
        time.sleep(0.01)
    subscriber.undeclare()  # type: ignore[no-untyped-call]
    window = [
        (arrival, scene)
        for arrival, scene in ((t, decode_scene(p)) for t, p in received.items)
        if t0_ns <= scene.stamp_ns < end_ns
    ]
    seqs = [scene.seq for _, scene in window]
    published = seqs[-1] - seqs[0] + 1
    lost = published - len(seqs)
    # On an idle machine the feed publishes every slot and nothing is lost.
    # Beside a CPU hog the host steals this VM's vCPUs for milliseconds at a
    # time, at any priority (docs/testing.md): the feed skips the slots it
    # slept through (on its grid, no catch-up) and zenoh drops a few scenes
    # queued meanwhile. The bounds hold there and still fail a feed that
    # runs slow, bursts, or loses scenes in earnest. In a phase where the host
    # takes more than that (the steal witness, tests/support/host.py; seen in
    # CI: 31 of 609 lost), only the loose bounds are judged.
    assert published <= 1.05 * 2.0 * rate_hz + 2
    assert lost <= 0.2 * published, f"{lost} of {published} scenes lost"
    assert published >= 0.5 * 2.0 * rate_hz
    if host.host_kept_time():
        assert lost <= 0.05 * published, f"{lost} of {published} scenes lost"
        assert published >= 0.7 * 2.0 * rate_hz
    arrivals = [arrival for arrival, _ in window]
    gaps_us = [(b - a) / 1e3 for a, b in itertools.pairwise(arrivals)]
    assert statistics.median(gaps_us) == pytest.approx(1e6 / rate_hz, rel=0.1)


@pytest.mark.parametrize("session", ["default", "lowlatency"], indirect=True)
def test_describe_queryable(
    feeds: list[Feed], port: int, session: zenoh.Session
) -> None:
    start_at_ns = time.time_ns()
    start_feed(
        feeds,
        port,
        "--scenario",
        "case2",
        "--rate",
        "50",
        "--start-at-ns",
        str(start_at_ns),
        "--duration",
        "0",
    )
    received = Received()
    subscriber = session.declare_subscriber(scene_key(), received)
    received.wait_for(1)  # linked: the feed is reachable
    subscriber.undeclare()  # type: ignore[no-untyped-call]
    answers = []
    for _ in range(2):
        replies = list(session.get(describe_key(), timeout=5.0))
        assert len(replies) == 1
        reply = replies[0]
        assert reply.ok is not None, reply.err
        answers.append(decode_description(reply.ok.payload.to_bytes()))
        time.sleep(0.2)
    first, second = answers
    assert first.scenario == "case2"
    assert first.rate_hz == 50.0
    assert first.start_at_ns == start_at_ns
    assert first.duration_s == 0.0
    assert second.scene is not None
    assert second.seq is not None
    assert first.seq is not None
    assert second.seq > first.seq
    assert second.scene.obstacles == load_scenario("case2").obstacles_at(
        second.scene.scenario_time_s
    )


@pytest.mark.parametrize("session", ["default", "lowlatency"], indirect=True)
def test_liveliness_token_goes_with_sigterm(
    feeds: list[Feed], port: int, session: zenoh.Session
) -> None:
    events, subscriber = liveliness_events(session, feed_liveliness_key())
    feed = start_feed(feeds, port, "--duration", "0")
    wait_until(lambda: any(k == zenoh.SampleKind.PUT for k, _ in events))
    stopped = time.monotonic()
    assert feed.terminate() == 0, feed.log()
    gone = wait_until(lambda: any(k == zenoh.SampleKind.DELETE for k, _ in events))
    assert gone - stopped < 5.0
    subscriber.undeclare()  # type: ignore[no-untyped-call]
    assert any("signal SIGTERM: stopping" in line for line in feed.lines)
    assert any(SUMMARY.search(line) for line in feed.lines), feed.log()


@pytest.mark.parametrize("session", ["default", "lowlatency"], indirect=True)
def test_liveliness_token_goes_with_sigkill(
    feeds: list[Feed], port: int, session: zenoh.Session
) -> None:
    events, subscriber = liveliness_events(session, feed_liveliness_key())
    feed = start_feed(feeds, port, "--duration", "0")
    wait_until(lambda: any(k == zenoh.SampleKind.PUT for k, _ in events))
    killed = time.monotonic()
    feed.proc.send_signal(signal.SIGKILL)
    gone = wait_until(lambda: any(k == zenoh.SampleKind.DELETE for k, _ in events))
    assert gone - killed < 2.0  # the TCP link closes at once; no lease wait
    assert feed.wait() == -signal.SIGKILL
    subscriber.undeclare()  # type: ignore[no-untyped-call]


def test_duration_stops_the_feed(feeds: list[Feed], port: int) -> None:
    began = time.monotonic()
    feed = start_feed(feeds, port, "--scenario", "case1", "--duration", "1.0")
    assert feed.wait(15.0) == 0, feed.log()
    assert time.monotonic() - began < 12.0
    matches = [m for m in map(SUMMARY.search, feed.lines) if m]
    assert matches, feed.log()
    assert 80 <= int(matches[0]["scenes"]) <= 101


def test_port_in_use_exits_1(feeds: list[Feed], port: int) -> None:
    start_feed(feeds, port, "--duration", "0")
    second = start_feed(feeds, port, "--duration", "0", wait_ready=False)
    assert second.wait(20.0) == 1, second.log()
    assert (
        f"cannot listen on tcp/127.0.0.1:{port}: Address already in use" in second.log()
    )
    assert "(another feed running?)" in second.log()
    assert not second.ready.is_set()


def test_bad_scenario_exits_2(feeds: list[Feed], port: int, tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text('q0 = [0.0, -1.9, 1.9, -1.57, -1.57, 0.0]\nduration_s = "long"\n')
    feed = start_feed(feeds, port, "--scenario", str(path), wait_ready=False)
    assert feed.wait(20.0) == 2
    assert f"{path}: duration_s: must be a number" in feed.log()


def test_zenoh_config_file_with_overridden_endpoint(
    feeds: list[Feed], port: int, session: zenoh.Session
) -> None:
    start_feed(
        feeds,
        port,
        "--zenoh-config",
        str(REPO / "deploy/zenoh/peer.json5"),
        "--scenario",
        "case2",
        "--duration",
        "0",
        "--cell",
        "filetest",
    )
    received = Received()
    subscriber = session.declare_subscriber(scene_key("filetest"), received)
    received.wait_for(20)
    subscriber.undeclare()  # type: ignore[no-untyped-call]
    assert {s.source for s in received.scenes()} == {"case2"}


def test_after_a_stop_signal_a_hung_feed_dumps_its_stacks_and_exits() -> None:
    # The deadline runs on faulthandler's own thread: a main thread that
    # never returns (here: sleeping) cannot hold it off.
    script = (
        "import threading, time\n"
        "from obstacle_feed import app\n"
        "app.SHUTDOWN_TIMEOUT_S = 0.3\n"
        "stop = threading.Event()\n"
        "app._stop_within(stop)()\n"
        "assert stop.is_set()\n"
        "time.sleep(30)\n"
    )
    start = time.monotonic()
    out = subprocess.run(
        [sys.executable, "-c", script],
        check=False,
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert out.returncode == 1
    assert time.monotonic() - start < 10.0
    assert "Timeout (0:00:00" in out.stderr
    assert "time.sleep" in out.stderr or "<module>" in out.stderr
