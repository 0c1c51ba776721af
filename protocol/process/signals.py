"""SIGINT and SIGTERM, handled in one place for every process and tool.

A process that runs until it is told to stop (the emulator, the feed, the
controller, the fault proxy, the stall probe) wraps its loop in
:func:`stop_on_signals` with the callable that ends the loop; the handler only
calls it, so the loop finishes its own clean-up (zero velocity, close the
sockets, write the summary) and ``main`` returns 0.

That callable must not take a lock. Python runs a signal handler in the main
thread between two bytecodes of whatever it was doing, so a handler that takes
a lock the interrupted code holds waits for itself forever.
``threading.Event.set`` is such a handler: ``Event.wait`` holds the event's
(non-reentrant) lock for a few bytecodes around each wait, and a signal that
lands there deadlocks the process. Beside CPU hogs, where a descheduled thread
resumes with the signal pending, the feed (which waits on its stop event 100
times a second) hung this way after SIGTERM until the launcher's SIGKILL.
:class:`StopEvent` is the stop flag to set from a handler: a boolean and a
self-pipe, no lock.
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import signal
from collections.abc import Callable, Iterator
from types import FrameType, TracebackType
from typing import Final, Protocol

__all__ = ["STOP_SIGNALS", "StopEvent", "StopFlag", "stop_on_signals"]

log = logging.getLogger(__name__)

STOP_SIGNALS: Final = (signal.SIGINT, signal.SIGTERM)


class StopFlag(Protocol):
    """What a loop reads to know it should end.

    A :class:`StopEvent`, or a ``threading.Event`` when a test or an embedding
    launcher sets it from another thread (never from a signal handler).
    """

    def set(self) -> None:
        """Ask the loop to end."""

    def is_set(self) -> bool:
        """Whether :meth:`set` was called."""

    def wait(self, timeout: float | None = None) -> bool:
        """Block until set or ``timeout`` [s]; returns :meth:`is_set`."""


class StopEvent:
    """A stop flag that a signal handler may set (no lock: see the module notes).

    :meth:`set` stores a boolean and writes one byte to a non-blocking pipe;
    :meth:`wait` is a ``select`` on the pipe, so a wait in any thread ends as
    soon as the flag is set. Once set it stays set. Close it (or use it as a
    context manager) to release the pipe's two file descriptors.
    """

    def __init__(self) -> None:
        self._flag = False
        self._read_fd, self._write_fd = os.pipe()
        os.set_blocking(self._read_fd, False)
        os.set_blocking(self._write_fd, False)

    def set(self) -> None:
        """Set the flag and wake every waiter (safe in a signal handler)."""
        self._flag = True
        # Full pipe: a byte is already there, every waiter wakes anyway.
        with contextlib.suppress(OSError):
            os.write(self._write_fd, b"\0")

    def is_set(self) -> bool:
        """Whether :meth:`set` was called."""
        return self._flag

    def wait(self, timeout: float | None = None) -> bool:
        """Block until set or ``timeout`` [s] has passed; returns :meth:`is_set`.

        A signal handled during the wait that sets the flag ends it at once
        (``select`` is resumed after the handler, PEP 475, and finds the byte).
        """
        if not self._flag:
            select.select([self._read_fd], [], [], timeout)
        return self._flag

    def close(self) -> None:
        """Release the pipe (the flag stays readable; wait must not be called)."""
        for fd in (self._read_fd, self._write_fd):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> StopEvent:
        return self

    def __exit__(
        self,
        _type: type[BaseException] | None,
        _value: BaseException | None,
        _traceback: TracebackType | None,
    ) -> None:
        self.close()


@contextlib.contextmanager
def stop_on_signals(stop: Callable[[], None]) -> Iterator[None]:
    """Call ``stop`` on SIGINT or SIGTERM inside the block; restore the handlers after.

    Args:
        stop: Ends the tool's loop; called from the signal handler, so it must
            only set a flag or wake the loop without taking a lock
            (:meth:`StopEvent.set`, a socket write; not
            ``threading.Event.set``).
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
