"""Whether the host gave a test its time: the witness for rate and lateness bounds.

This machine is a 2-vCPU VM whose host deschedules the vCPUs now and then, at
any guest priority (docs/testing.md: once 31 % of the CPU time for two
minutes, the emulator missing a third of its cycles while the controller's own
compute stayed at 0.7-1.1 ms). A bound on a rate or on late commands then
measures the host, not swerve. Two witnesses say so:

* the kernel's own account, ``steal`` in ``/proc/stat``: the time the vCPUs
  were ready to run and the host ran something else. :class:`StealMeter`
  reads it over a test; above :data:`HOST_STEAL_SHARE` of the CPU time, the
  host took what a rate bound counts, on whichever vCPU a process was;
* the emulator, the highest-priority process of a run, which counts every
  2 ms tick it could not serve on time (``missed_ticks``): above
  :data:`ROBOT_MISSED_SHARE` of its ticks, the robot's own clock was taken.

Where a witness says the host took the time, a test judges only what does not
depend on it (counts that must match, the controller's own cycle time, bounds
the host can only loosen) and prints why it let the rest go.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

__all__ = [
    "HOST_STEAL_SHARE",
    "ROBOT_MISSED_SHARE",
    "StealMeter",
    "host_kept_time",
]

ROBOT_MISSED_SHARE = 0.05
"""Above this share of the emulator's own ticks missed, the host took them."""

HOST_STEAL_SHARE = 0.05
"""Above this share of the CPU time stolen over a test, the host took it.

An idle VM here shows about 0.6 % (2026-12-21, 10 s); the phases in which
timing bounds failed showed 16-39 % (docs/testing.md)."""

_STAT = Path("/proc/stat")


def _cpu_ticks(stat: Path) -> tuple[int, int] | None:
    """``(total, steal)`` jiffies of the aggregate ``cpu`` line; None: unknown."""
    try:
        line = stat.read_text(encoding="ascii").split("\n", 1)[0]
    except OSError:
        return None
    fields = line.split()
    if len(fields) < 9 or fields[0] != "cpu":  # steal is the 8th number
        return None
    # user nice system idle iowait irq softirq steal [guest guest_nice]:
    # guest time is already counted in user and nice.
    ticks = [int(f) for f in fields[1:9]]
    return sum(ticks), ticks[7]


class StealMeter:
    """The share of the CPU time the host stole between enter and exit (or now).

    Args:
        stat: The kernel's statistics file (a test may point it elsewhere).

    Where the file cannot be read (not Linux), the share reads 0: nothing
    known to be taken.
    """

    def __init__(self, stat: Path = _STAT) -> None:
        self._stat = stat
        self._start: tuple[int, int] | None = None
        self._end: tuple[int, int] | None = None

    def __enter__(self) -> StealMeter:
        self._start = _cpu_ticks(self._stat)
        self._end = None
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        trace: TracebackType | None,
    ) -> None:
        self._end = _cpu_ticks(self._stat)

    @property
    def share(self) -> float:
        """Stolen share of the CPU time so far (until exit, once exited)."""
        end = self._end if self._end is not None else _cpu_ticks(self._stat)
        if self._start is None or end is None:
            return 0.0
        total = end[0] - self._start[0]
        return (end[1] - self._start[1]) / total if total > 0 else 0.0

    def host_kept_time(self, summary: Mapping[str, Any] | None = None) -> bool:
        """True when neither witness says the host took the time.

        Prints the witness that let a bound go, so a run's log shows it.

        Args:
            summary: A run's or the emulator's summary (see
                :func:`host_kept_time`); None: steal alone.
        """
        share = self.share
        if share > HOST_STEAL_SHARE:
            print(f"\nhost stole {share:.1%} of the CPU time: timing bound not judged")  # noqa: T201
            return False
        if summary is not None and not host_kept_time(summary):
            print("\nthe emulator missed its ticks: timing bound not judged")  # noqa: T201
            return False
        return True


def host_kept_time(summary: Mapping[str, Any]) -> bool:
    """True when the emulator kept its 2 ms cycle through the run.

    Args:
        summary: A run's ``summary.json`` (``robot_ticks``,
            ``robot_missed_ticks``) or the emulator's own summary (``ticks``,
            ``missed_ticks``).
    """
    if "robot_ticks" in summary:
        ticks, missed = summary["robot_ticks"], summary["robot_missed_ticks"]
    else:
        ticks, missed = summary["ticks"], summary["missed_ticks"]
    return bool(missed <= ROBOT_MISSED_SHARE * (ticks + missed))
