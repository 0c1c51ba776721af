"""The feed's bounded close: a wedged zenoh call is left behind, not waited for."""

from __future__ import annotations

import threading
import time

import pytest

from obstacle_feed.publisher import finish_within


def test_a_call_that_returns_is_waited_for() -> None:
    done: list[bool] = []
    assert finish_within(lambda: done.append(True), 5.0, "closing")
    assert done == [True]


def test_a_call_that_raises_counts_as_finished_and_is_logged(
    caplog: pytest.LogCaptureFixture,
) -> None:
    def fail() -> None:
        raise RuntimeError("session already closed")

    assert finish_within(fail, 5.0, "closing the zenoh session")
    assert "closing the zenoh session failed: session already closed" in caplog.text


def test_a_wedged_call_is_left_behind_with_the_stacks(
    caplog: pytest.LogCaptureFixture, capfd: pytest.CaptureFixture[str]
) -> None:
    release = threading.Event()

    def wedged() -> None:
        release.wait()

    try:
        start = time.monotonic()
        assert not finish_within(wedged, 0.2, "closing the zenoh session")
        waited = time.monotonic() - start
    finally:
        release.set()
    assert 0.2 <= waited < 2.0
    assert "did not finish within 0.2 s" in caplog.text
    # faulthandler names the stuck thread's frame (threading.Event.wait)
    assert "in wait" in capfd.readouterr().err
