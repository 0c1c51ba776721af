"""Why every process stops on a StopEvent, shown in a child process.

A signal that lands while the loop holds a ``threading.Event``'s lock
deadlocks the handler's ``Event.set`` (protocol/process/signals.py). Seen as
the feed hanging after SIGTERM beside CPU hogs; reproduced here
deterministically.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

_SIGNAL_INSIDE_THE_LOCK = """
import os, signal, sys, threading
from protocol.process.signals import StopEvent
stop = threading.Event() if sys.argv[1] == "threading" else StopEvent()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
lock = getattr(stop, "_cond", threading.Lock())  # what Event.wait holds
with lock:
    os.kill(os.getpid(), signal.SIGTERM)  # handled here, inside the lock
    pass
print(stop.is_set())
"""


@pytest.mark.parametrize(
    ("flag", "hangs"), [("threading", True), ("stop_event", False)]
)
def test_a_signal_landing_while_the_loop_holds_the_event_lock(
    flag: str, hangs: bool
) -> None:
    """Why the processes stop on a StopEvent: Event.set in a handler deadlocks."""
    argv = [sys.executable, "-c", _SIGNAL_INSIDE_THE_LOCK, flag]
    try:
        done = subprocess.run(
            argv, capture_output=True, text=True, timeout=2.0, check=False
        )
    except subprocess.TimeoutExpired:
        assert hangs, "the StopEvent deadlocked"
    else:
        assert not hangs, "threading.Event.set no longer deadlocks in a handler"
        assert done.returncode == 0, done.stderr
        assert done.stdout.strip() == "True"
