"""stop_on_signals: SIGINT and SIGTERM call the stop, the old handlers come back."""

from __future__ import annotations

import os
import signal

import pytest

from protocol.process.signals import STOP_SIGNALS, stop_on_signals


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
