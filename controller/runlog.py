"""The per-cycle log of a run (columnar, ``.npz``) and its summary statistics.

One row per control cycle, one numpy column per quantity, preallocated so that
recording costs a few index assignments in the 500 Hz loop. ``np.savez`` writes
the columns uncompressed: a 60 s run is ~10 MB and loads with ``np.load``.

Columns (``n`` = joints):

============================  =======  ==========================================
column                        shape    meaning
============================  =======  ==========================================
``t``                         (N,)     scenario time from the robot's clock [s]
``state_seq``                 (N,)     robot cycle counter of the state used
``q``, ``qd``                 (N, n)   measured joints [rad], [rad/s]
``qd_cmd``                    (N, n)   commanded joint velocity [rad/s]
``qd_strategy``               (N, n)   the strategy's command, before the layer [rad/s]
``tcp``, ``tcp_ref``          (N, 3)   TCP position, and the task's [m]
``d_min``                     (N,)     controller's closest distance [m] (inf: none)
``clearance``                 (N,)     emulator ground truth [m] (nan: not known)
``period_us``                 (N,)     time since the previous state arrived [µs]
``compute_us``                (N,)     state received → command sent [µs]
``obstacle_age_us``           (N,)     age of the scene in force [µs] (nan: none)
``latency_us``                (N,)     robot-side latency it reported [µs]
``skipped``                   (N,)     states dropped before this one
``stale``                     (N,)     1 when the stale policy held the arm
``activation``                (N,)     repulsion activation a_v in [0, 1]
``filtered``                  (N,)     1 when the safety layer changed the command
``blocked``                   (N,)     1 while the task was held as blocked
``wall_s``                    (N,)     wall clock when the command went out [s, epoch]
``record_us``                 (N,)     recording the cycle to the MCAP [µs] (nan: off)
============================  =======  ==========================================

The run's MCAP recording (``recording.mcap``, :mod:`controller.recording`,
``docs/recording.md``) carries the same rows as JSON messages, written as the
run goes (this log is saved only at the end), with the obstacles, the pair
distances, the safety layer's interventions and the status besides.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Final

import numpy as np

from protocol.process.stats import summarize

__all__ = ["COLUMNS", "CycleLog"]

COLUMNS: Final = {
    "t": 1,
    "state_seq": 1,
    "q": -1,
    "qd": -1,
    "qd_cmd": -1,
    "qd_strategy": -1,
    "tcp": 3,
    "tcp_ref": 3,
    "d_min": 1,
    "clearance": 1,
    "period_us": 1,
    "compute_us": 1,
    "obstacle_age_us": 1,
    "latency_us": 1,
    "skipped": 1,
    "stale": 1,
    "activation": 1,
    "filtered": 1,
    "blocked": 1,
    "wall_s": 1,
    "record_us": 1,
}
"""Column name → width (-1: one per joint)."""


class CycleLog:
    """Preallocated per-cycle columns.

    Args:
        capacity: Rows to allocate; recording stops (and counts) beyond it.
        dof: Joints.
    """

    def __init__(self, capacity: int, dof: int) -> None:
        self.capacity = capacity
        self.rows = 0
        self.dropped = 0
        self.columns: dict[str, np.ndarray[Any, np.dtype[np.float64]]] = {}
        for name, width in COLUMNS.items():
            w = dof if width == -1 else width
            shape = (capacity,) if w == 1 else (capacity, w)
            self.columns[name] = np.full(shape, np.nan)

    def append(self, **row: Any) -> None:
        """Record one cycle; unknown names raise KeyError."""
        i = self.rows
        if i >= self.capacity:
            self.dropped += 1
            return
        cols = self.columns
        for name, value in row.items():
            cols[name][i] = value
        self.rows = i + 1

    def set_last(self, name: str, value: float) -> None:
        """Set one column of the last recorded row (none yet: nothing)."""
        if self.rows:
            self.columns[name][self.rows - 1] = value

    def view(self) -> dict[str, np.ndarray[Any, np.dtype[np.float64]]]:
        """The recorded rows of every column."""
        return {k: v[: self.rows] for k, v in self.columns.items()}

    def save(self, path: str | Path) -> Path:
        """Write the recorded rows as ``.npz``; returns the path."""
        target = Path(path)
        target.parent.mkdir(parents=True, exist_ok=True)
        np.savez(target, **self.view())  # type: ignore[arg-type]
        return target


def stats(
    values: np.ndarray[Any, np.dtype[np.float64]],
) -> dict[str, float | int | None]:
    """Count, p50, p99 and max of the finite values (``protocol.process.stats``)."""
    return summarize(values.tolist())
