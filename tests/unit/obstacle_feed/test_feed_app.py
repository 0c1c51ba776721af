"""The feed's pure parts: deadlines, scene sampling, durations, exit codes."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from obstacle_feed import app, cli
from obstacle_feed.app import (
    Clock,
    Ticker,
    make_scene,
    resolve_duration_s,
    scenario_time_s,
)
from obstacle_feed.config import load_config
from protocol.wire.obstacles import decode_scene, encode_scene
from protocol.world.scenario_file import load_scenario

PERIOD = 10_000_000  # 100 Hz [ns]


def test_ticker_stays_on_the_grid() -> None:
    ticker = Ticker(PERIOD, 1_000)
    assert ticker.deadline_ns == 1_000
    assert ticker.advance(1_000 + 500_000) == 0
    assert ticker.deadline_ns == 1_000 + PERIOD
    assert ticker.advance(1_000 + PERIOD + 9_999_999) == 0
    assert ticker.deadline_ns == 1_000 + 2 * PERIOD
    assert (ticker.overruns, ticker.skipped) == (0, 0)


def test_ticker_overrun_skips_missed_slots_without_a_burst() -> None:
    ticker = Ticker(PERIOD, 0)
    # the tick that was due at 0 ends at 2.5 periods: slots 1 and 2 are lost
    assert ticker.advance(25_000_000) == 2
    assert ticker.deadline_ns == 3 * PERIOD
    assert (ticker.overruns, ticker.skipped) == (1, 2)
    # finishing exactly on the next deadline is an overrun too
    assert ticker.advance(4 * PERIOD) == 1
    assert ticker.deadline_ns == 5 * PERIOD
    assert (ticker.overruns, ticker.skipped) == (2, 3)


def test_ticker_refuses_a_zero_period() -> None:
    with pytest.raises(ValueError, match="period"):
        Ticker(0, 0)


def test_scenario_time() -> None:
    assert scenario_time_s(3_500_000_000, 1_000_000_000) == 2.5
    assert scenario_time_s(0, 1_000_000_000) == -1.0


def test_make_scene_samples_the_scenario() -> None:
    scenario = load_scenario("case3")
    start = 1_700_000_000_000_000_000
    scene = make_scene(scenario, 7, start + 2_500_000_000, start)
    assert scene.seq == 7
    assert scene.stamp_ns == start + 2_500_000_000
    assert scene.scenario_time_s == 2.5
    assert scene.source == "case3"
    assert scene.obstacles == scenario.obstacles_at(2.5)
    assert decode_scene(encode_scene(scene)) == scene
    before = make_scene(scenario, 0, start - 1_000_000_000, start)
    assert before.scenario_time_s == -1.0
    assert before.obstacles == scenario.obstacles_at(0.0)


def test_duration() -> None:
    scenario = load_scenario("case2")
    assert resolve_duration_s(load_config(), scenario) == scenario.duration_s + 1.0
    assert resolve_duration_s(load_config(overrides={"duration_s": 0}), scenario) == 0
    assert resolve_duration_s(load_config(overrides={"duration_s": 2}), scenario) == 2


class FakeClock:
    def __init__(self) -> None:
        self.now = 0

    def monotonic_ns(self) -> int:
        self.now += 100_000  # every read advances 100 µs
        return self.now


def test_wait_until_spins_to_the_deadline() -> None:
    fake = FakeClock()
    stop = threading.Event()
    app._wait_until(
        1_000_000, stop, Clock(fake.monotonic_ns, fake.monotonic_ns), 2_000_000
    )
    assert fake.now >= 1_000_000


def test_wait_until_returns_on_stop() -> None:
    fake = FakeClock()
    stop = threading.Event()
    stop.set()
    app._wait_until(10**12, stop, Clock(fake.monotonic_ns, fake.monotonic_ns), 0)
    app._wait_until(10**12, stop, Clock(fake.monotonic_ns, fake.monotonic_ns), 10**12)
    assert fake.now < 10**6


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--scenario", "no_such_case"], "no shipped scenario of that name"),
        (["--rate", "1000"], "obstacle_feed.rate_hz"),
        (["--set", "colour=blue"], "unknown key"),
        (["--listen", "nowhere"], "obstacle_feed.listen"),
    ],
)
def test_bad_usage_exits_2_before_any_socket(
    argv: list[str], message: str, caplog: pytest.LogCaptureFixture
) -> None:
    assert cli.main(argv) == 2
    assert message in caplog.text


def test_bad_scenario_file_exits_2_with_the_key(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("q0 = [0.0, 0.0]\nduration_s = 1\n")
    assert cli.main(["--scenario", str(path)]) == 2
    assert f"{path}: q0: has 2 joints" in caplog.text


def test_set_without_equals_is_a_usage_error() -> None:
    with pytest.raises(SystemExit) as info:
        cli.main(["--set", "rate_hz"])
    assert info.value.code == 2
