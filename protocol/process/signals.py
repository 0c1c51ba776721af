"""SIGINT and SIGTERM, handled in one place for every process and tool.

A process that runs until it is told to stop (the emulator, the feed, the
controller, the fault proxy, the stall probe) wraps its loop in
:func:`stop_on_signals` with the callable that ends the loop; the handler only
calls it, so the loop finishes its own clean-up (zero velocity, close the
sockets, write the summary) and ``main`` returns 0.
"""

from __future__ import annotations

import contextlib
import logging
import signal
from collections.abc import Callable, Iterator
from types import FrameType
from typing import Final

__all__ = ["STOP_SIGNALS", "stop_on_signals"]

log = logging.getLogger(__name__)

STOP_SIGNALS: Final = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def stop_on_signals(stop: Callable[[], None]) -> Iterator[None]:
    """Call ``stop`` on SIGINT or SIGTERM inside the block; restore the handlers after.

    Args:
        stop: Ends the tool's loop; called from the signal handler, so it must
            only set a flag or wake the loop (e.g. ``threading.Event.set``).
    """

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("signal %s: stopping", signal.Signals(signum).name)
        stop()

    previous = {sig: signal.signal(sig, on_signal) for sig in STOP_SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
