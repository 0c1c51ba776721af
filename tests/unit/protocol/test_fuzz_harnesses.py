"""The fuzz harnesses in tests/fuzz stay runnable: their seeds replay cleanly.

The harnesses are scripts (``fuzz_*.py``, never collected by pytest) run by
``tests/fuzz/run.py`` under atheris. This replays each one's generated seed
corpus through its ``test_one_input`` without atheris, so a refactor that
breaks a harness, or a seed that already fails, shows up in the default run,
and checks that the runner reads libFuzzer's figures.
"""

from __future__ import annotations

import importlib
import math
from types import ModuleType
from typing import TypeVar

import pytest

from protocol.wire.obstacles import Obstacle, Scene, Shape
from tests.fuzz.run import TARGETS, TargetResult, parse_log

T = TypeVar("T")

pytestmark = pytest.mark.timeout(60)


def _harness(target: str) -> ModuleType:
    return importlib.import_module(f"tests.fuzz.fuzz_{target}")


@pytest.mark.parametrize("target", TARGETS)
def test_seeds_replay_without_failure(target: str) -> None:
    harness = _harness(target)
    seeds = harness.seeds()
    assert 5 <= len(seeds) <= 100, "a small corpus"
    for data in seeds:
        harness.test_one_input(data)
    for data in (b"", b"\x00", b"\xff" * 80):  # degenerate inputs too
        harness.test_one_input(data)


def _unchecked(cls: type[T], **fields: object) -> T:
    """An instance of a frozen dataclass built without its validation."""
    out = object.__new__(cls)
    for name, value in fields.items():
        object.__setattr__(out, name, value)
    return out


def test_harness_catches_a_broken_contract(monkeypatch: pytest.MonkeyPatch) -> None:
    """A decoder that lets NaN through must fail the obstacle harness."""
    harness = _harness("obstacles")
    nan = _unchecked(
        Obstacle,
        id=0,
        shape=Shape.SPHERE,
        position=(math.nan, 0.0, 0.0),
        orientation=(0.0, 0.0, 0.0, 1.0),
        size=(0.1,),
        velocity=(0.0, 0.0, 0.0),
    )
    leaky = _unchecked(
        Scene, seq=1, stamp_ns=1, scenario_time_s=0.0, obstacles=(nan,), source=""
    )
    monkeypatch.setattr(harness, "decode_scene", lambda data: leaky)
    with pytest.raises(AssertionError):
        harness.test_one_input(b"anything")


def test_runner_reads_libfuzzer_figures() -> None:
    log = (
        "#2\tINITED cov: 90 ft: 200 corp: 11/900b exec/s: 0 rss: 48Mb\n"
        "#516499\tDONE   cov: 122 ft: 363 corp: 51/11783b lim: 4096 exec/s: 46954\n"
        "Done 516499 runs in 11 second(s)\n"
        "stat::number_of_executed_units: 516499\n"
        "stat::average_exec_per_sec:     46954\n"
        "stat::peak_rss_mb:              49\n"
    )
    result = TargetResult("obstacles", 10)
    parse_log(log, result)
    assert (result.executions, result.exec_per_sec) == (516499, 46954)
    assert (result.coverage_edges, result.features, result.corpus_entries) == (
        122,
        363,
        51,
    )
    assert result.peak_rss_mb == 49
    crashed = TargetResult("swerve", 10)
    parse_log(
        "#7\tNEW cov: 5 ft: 6 corp: 2/3b\n#1234\tNEW cov: 6 ft: 7 corp: 3/4b\n", crashed
    )
    assert crashed.executions == 1234
