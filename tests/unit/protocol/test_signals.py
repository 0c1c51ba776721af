"""stop_on_signals and StopEvent: a signal stops the loop, and never deadlocks it."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from protocol.process.signals import STOP_SIGNALS, StopEvent, stop_on_signals


@pytest.mark.parametrize("sig", STOP_SIGNALS)
def test_a_stop_signal_calls_stop_inside_the_block(sig: signal.Signals) -> None:
    stops: list[str] = []
    with stop_on_signals(lambda: stops.append("stop")):
        os.kill(os.getpid(), sig)  # handled at the next bytecode, in this thread
        assert stops == ["stop"]


def test_the_previous_handlers_are_restored() -> None:
    before = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}
    with stop_on_signals(lambda: None):
        assert all(signal.getsignal(sig) != before[sig] for sig in STOP_SIGNALS)
    assert {sig: signal.getsignal(sig) for sig in STOP_SIGNALS} == before


def test_a_stop_event_set_by_the_handler_ends_a_wait_at_once() -> None:
    with StopEvent() as stop, stop_on_signals(stop.set):
        timer = threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGTERM))
        timer.start()
        t0 = time.monotonic()
        assert stop.wait(10.0)
        assert time.monotonic() - t0 < 5.0
        timer.join()
    assert stop.is_set()


def test_a_stop_event_wakes_a_waiter_in_another_thread() -> None:
    with StopEvent() as stop:
        woke: list[bool] = []
        waiter = threading.Thread(target=lambda: woke.append(stop.wait(10.0)))
        waiter.start()
        stop.set()
        stop.set()  # twice is fine
        waiter.join(5.0)
        assert woke == [True]
        assert stop.wait(0.0)  # and it stays set


def test_a_stop_event_wait_times_out_unset() -> None:
    with StopEvent() as stop:
        t0 = time.monotonic()
        assert not stop.wait(0.05)
        assert time.monotonic() - t0 >= 0.04
        assert not stop.is_set()
