"""The run's shared start instant, known at launch or given later on stdin.

Every process of a run (emulator, feed, controller) puts scenario time 0 at
one wall-clock instant, ``start_at_ns`` (``time.time_ns`` epoch). A caller
that knows it passes ``--start-at-ns N``. The launcher instead passes
``--start-at-ns stdin`` and opens the *start gate*: each process starts, says
it is ready, and waits for one line on its standard input holding the
instant; the launcher writes that line to every process once all are ready,
a short lead ahead. So the run starts when the slowest process is ready,
however long each took to load (the controller's compiled kernels take a
second or two on a cold start, more beside other work), instead of at a
fixed lead that a slow start overruns.

:class:`StartGate` holds the instant (or not yet) and calls back once it
arrives; it does no I/O of its own (this package is sans-I/O): the process
reads its stdin on a daemon thread of its own and hands the line to
:meth:`StartGate.read_from`. The process decides what "before the start"
means: the controller holds the arm still and feeds the robot's watchdog, the
feed publishes scenario time 0, the emulator's ground truth keeps its
obstacles at time 0.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Final, TextIO

__all__ = ["FROM_STDIN", "StartGate", "start_instant"]

log = logging.getLogger(__name__)

FROM_STDIN: Final = "stdin"
"""The ``--start-at-ns`` value that opens the gate."""


def start_instant(text: str) -> int | str:
    """``--start-at-ns``'s type: an instant [ns, >= 0] or :data:`FROM_STDIN`.

    Raises:
        ValueError: Otherwise (argparse reports it as a usage error).
    """
    if text == FROM_STDIN:
        return FROM_STDIN
    value = int(text)
    if value < 0:
        msg = f"a start instant is >= 0 ns (time.time_ns), got {value}"
        raise ValueError(msg)
    return value


class StartGate:
    """The start instant [ns, ``time.time_ns`` epoch], now or once it arrives.

    Args:
        start_at_ns: The instant if known at launch; None with ``waiting``:
            to arrive (:meth:`read_from`); None without: the process has no
            shared start.
        waiting: The instant is to arrive later (``--start-at-ns stdin``).

    Attributes:
        error: Why the gate closed without an instant (the stream ended or
            held something else), or None.
    """

    def __init__(
        self, start_at_ns: int | None = None, *, waiting: bool = False
    ) -> None:
        self._value = start_at_ns
        self._waiting = waiting and start_at_ns is None
        self._on_start: Callable[[int], None] | None = None
        self.error: str | None = None

    @classmethod
    def from_argument(cls, value: int | str | None) -> StartGate:
        """The gate a ``--start-at-ns`` value asks for (``stdin``: waiting)."""
        if value == FROM_STDIN:
            return cls(waiting=True)
        return cls(None if value is None else int(value))

    @property
    def waiting(self) -> bool:
        """True while the instant is still to arrive."""
        return self._waiting

    @property
    def start_at_ns(self) -> int | None:
        """The instant, or None (not yet, or the process has no shared start)."""
        return self._value

    def on_start(self, callback: Callable[[int], None]) -> None:
        """Call ``callback`` with the instant: now if known, else on arrival."""
        self._on_start = callback
        if self._value is not None:
            callback(self._value)

    def read_from(self, stream: TextIO) -> None:
        """Read one line from ``stream`` (blocking) and :meth:`give` it.

        For the process's daemon thread; a stream that ends or breaks first
        closes the gate with :attr:`error` set.
        """
        try:
            line = stream.readline()
        except (OSError, ValueError) as exc:  # a closed or broken stdin
            log.debug("start gate: %s", exc)
            line = ""
        self.give(line)

    def give(self, line: str) -> None:
        """Take the instant from ``line`` (decimal ns); ``""`` is end of stream."""
        if not self._waiting:
            return
        text = line.strip()
        try:
            value = start_instant(text) if text else None
        except ValueError:
            value = None
        if not isinstance(value, int):
            self.error = (
                "the start instant's stream ended before it arrived"
                if not line
                else f"the start instant must be an integer >= 0 [ns], got {text!r}"
            )
            log.error("start gate: %s", self.error)
            self._waiting = False
            return
        self._value = value
        self._waiting = False
        if self._on_start is not None:
            self._on_start(value)
