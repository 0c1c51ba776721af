"""Python's garbage collector run in the loop's slack time, never inside a cycle.

CPython collects its youngest generation whenever allocations outnumber
deallocations by ``gc.get_threshold()[0]`` (700): every few cycles of the
control loop, at whatever line allocates the 700th object, often between
receiving a state and sending its command. Each such pass walks the young
objects (tens of µs), and every tenth one the next generation too.

:class:`SlackCollector` turns the automatic collector off for the loop and
collects explicitly right after a command has gone out: the youngest
generation once it holds ``young`` objects, the middle one every ``middle``
young passes, the oldest every ``oldest`` middle passes. What was allocated
before the loop is frozen (``gc.freeze()``, in ``controller.app``) and never
walked. The counts and the longest pass go into the summary, so a user can
see what collection cost and where.
"""

from __future__ import annotations

import gc
import time
from types import TracebackType
from typing import Final

__all__ = ["SlackCollector"]

YOUNG: Final = 700
"""Objects in the youngest generation that trigger a pass (CPython's threshold)."""
MIDDLE: Final = 10
"""Young passes per middle-generation pass (CPython's threshold)."""
OLDEST: Final = 10
"""Middle passes per full pass (CPython's threshold)."""


class SlackCollector:
    """Context manager: automatic collection off inside, :meth:`collect` after sends.

    Args:
        young: Youngest-generation objects that make :meth:`collect` run a pass.
        middle: Young passes per middle-generation pass.
        oldest: Middle passes per full pass.

    Attributes:
        passes: Passes run, per generation (0, 1, 2).
        longest_us: The longest pass [µs].
    """

    def __init__(
        self, young: int = YOUNG, middle: int = MIDDLE, oldest: int = OLDEST
    ) -> None:
        if young < 1 or middle < 1 or oldest < 1:
            msg = f"young, middle, oldest must be >= 1, got {young}, {middle}, {oldest}"
            raise ValueError(msg)
        self.young = young
        self.middle = middle
        self.oldest = oldest
        self.passes = [0, 0, 0]
        self.longest_us = 0.0
        self._was_enabled = True

    def __enter__(self) -> SlackCollector:
        self._was_enabled = gc.isenabled()
        gc.disable()
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if self._was_enabled:
            gc.enable()

    def collect(self) -> None:
        """One pass if one is due: call right after a command was sent."""
        if gc.get_count()[0] < self.young:
            return
        young_passes = self.passes[0] + 1
        generation = 0
        if young_passes % self.middle == 0:
            generation = 1
            if (self.passes[1] + 1) % self.oldest == 0:
                generation = 2
        start = time.perf_counter_ns()
        gc.collect(generation)
        self.longest_us = max(self.longest_us, (time.perf_counter_ns() - start) / 1e3)
        self.passes[0] = young_passes
        if generation >= 1:
            self.passes[1] += 1
        if generation == 2:  # noqa: PLR2004 (the oldest generation)
            self.passes[2] += 1

    def summary(self) -> dict[str, object]:
        """For ``summary.json``: passes per generation and the longest [µs]."""
        return {"passes": list(self.passes), "longest_us": round(self.longest_us, 1)}
