"""The soak: the whole loop for minutes on moving obstacles, with a stall probe.

``python -m deploy.soak [--duration 600] [--scenario moving_crowd]
[--transport tcp] [--out DIR] [--sample-interval 10]``

Theory of operation
-------------------
1. :mod:`deploy.stallprobe` starts first (threshold 1 ms here, so that it also
   sees the scheduling hiccups of a loaded 2-core VM, not only its 10-50 ms
   stalls) and runs until the launcher is done.
2. :func:`deploy.launcher.launch` runs emulator, feed and controller on the
   scenario (default ``moving_crowd``: six obstacles on periodic and looping
   paths round a held TCP, 10 min; a longer ``--duration`` keeps them moving:
   periodic and looping motions never end) with its run directory at
   ``<soak>/run``. In its ``while_running`` hook :class:`Sampler` reads VmRSS
   (``/proc/<pid>/status``) and the open file descriptors (``/proc/<pid>/fd``) of
   every process (emulator, feed, controller, probe) when the hook is entered,
   at ``warmup_s`` into the scenario (the *start* sample: every process has
   imported, connected and allocated by then), every ``sample_interval_s``, and
   1 s before the scenario's end (the *end* sample: the controller is still in
   its loop), then waits for the controller to exit. The controller's status
   line goes through, with the probe's stall count appended.
3. Attribution (:func:`attribute`): a deadline miss is a cycle with
   ``compute_us`` > 2000 or ``skipped`` > 0 (the controller's own definition).
   Its interval runs from the previous state's arrival to this cycle's command
   (``[r_i - period_i, r_i + compute_i]``). A probe stall woken at ``w``,
   ``L`` late, covers ``[w - L - probe period, w]`` (the probe slept since its
   previous wake-up, so the stall began somewhere in there). A miss whose
   interval, widened by ``window_ms`` (5 ms) on each side, overlaps a stall
   interval happened *during a machine stall*. Of the rest, a miss during
   which the controller's main thread spent ``CONTENTION_MS`` (1 ms) or more
   runnable without a CPU (its run-queue wait in ``/proc/<pid>/schedstat``,
   read at ~1 kHz by :class:`_WaitSampler`, interval widened by 1 ms)
   happened *during CPU contention*: another process had both cores, which
   a sleeping probe does not see (the scheduler favours a waking sleeper over
   a busy thread). Every other miss is *ours*. Stalls shorter than the
   probe's threshold and waits under 1 ms are not seen, so the attribution
   errs against the program.
4. Cycle instants: ``cycles.npz`` has no wall or monotonic instant per cycle.
   ``period_us`` is the exact monotonic difference between consecutive state
   arrivals (row 0: 0) and ``t[0]`` is how late the first cycle was after the
   shared start instant (the controller measures it on the wall clock), so
   ``r_i = start_at - (wall - mono) + t[0] + sum(period_us[:i+1])``: exact
   differences, one anchor good to a few µs. (The task time ``t`` itself will
   not do: it runs on the robot's cycles, which drop behind the wall clock by
   every tick an emulator overrun skips.) A ``received_mono_s`` column, if the
   controller ever records it, is used instead.
5. ``<soak>/summary.json``, ``soak.png`` (latency histograms, RSS and fds over
   time, misses and stalls over time) and ``runs/soak/latest``.

Verdict (:func:`verdict`): fail on any lost or reordered command, any contact
(ground truth), any open-fd growth between start and end samples, RSS growth
over :data:`RSS_GROWTH_LIMIT_KIB`, obstacle data stale for more than
:data:`STALE_SHARE_LIMIT` of the cycles (the arm was held, not dodging), a
non-zero exit code, or an interrupted run.
Timing (misses, latency) is reported, never judged: on a shared VM it measures
the machine as much as the program.
"""

from __future__ import annotations

import argparse
import io
import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from array import array
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Final

import matplotlib
import numpy as np
import numpy.typing as npt

matplotlib.use("Agg")  # files only; no display needed
import matplotlib.pyplot as plt

from deploy.launcher import RunOptions, RunProcesses, launch

__all__ = [
    "HISTOGRAM_EDGES_US",
    "RSS_GROWTH_LIMIT_KIB",
    "SoakOptions",
    "attribute",
    "cycle_instants_ns",
    "histogram",
    "main",
    "miss_mask",
    "run_soak",
    "verdict",
]

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

DEADLINE_US: Final = 2000.0
"""Compute time over which a cycle is a deadline miss: one 500 Hz period [µs]."""
WINDOW_MS: Final = 5.0
"""A miss this close to a probe stall is the machine's [ms]."""
PROBE_THRESHOLD_US: Final = 1000
"""The probe's stall threshold in a soak [µs]: half a control period."""
PROBE_PERIOD_US: Final = 1000
CONTENTION_MS: Final = 1.0
"""Run-queue wait of the controller's thread within a miss that makes it CPU
contention (another process had the CPU) rather than ours [ms]."""
CONTENTION_MARGIN_MS: Final = 1.0
"""Widening of a miss interval for the run-queue wait: the sampling period [ms]."""
WAIT_SAMPLE_PERIOD_S: Final = 0.001
RSS_GROWTH_LIMIT_KIB: Final = 16 * 1024
"""Allowed RSS growth per process between the start and end samples [KiB].

What the processes are expected to grow by in 10 min: the emulator keeps two
``array('q')`` of 8 B per tick (tick periods, control latencies: ~4.7 MiB at
500 Hz), the probe its stall list (~100 B each), the controller nothing (its
cycle log is preallocated and filled at start). 16 MiB leaves room for the
allocator's steps and still catches a leak of a few hundred bytes per cycle.
"""
STALE_SHARE_LIMIT: Final = 0.01
"""Share of cycles the stale policy may hold the arm (a VM stall of 50 ms makes
~25 stale cycles; a feed lost for good makes most of the run stale)."""
FD_GROWTH_LIMIT: Final = 0
"""Allowed growth of open file descriptors between start and end samples."""
MAX_STALLS_LISTED: Final = 200
MAX_MISSES_LISTED: Final = 50
HISTOGRAM_EDGES_US: Final = {
    "latency_us": (0, 100, 200, 300, 400, 500, 750, 1000, 1500, 2000, 3000, 5000,
                   10000, 20000, 50000),
    "compute_us": (0, 100, 200, 300, 400, 500, 750, 1000, 1500, 2000, 3000, 5000,
                   10000, 20000, 50000),
    "period_us": (0, 1000, 1500, 1900, 1950, 1990, 2010, 2050, 2100, 2500, 3000,
                  4000, 6000, 10000, 20000, 50000),
}  # fmt: skip
"""Bin edges per cycles.npz column [µs]; values at or over the last edge are
counted in ``above``."""
MID_STALL_US: Final = 3_000
"""The stall probe's own default threshold [µs]."""
LONG_STALL_US: Final = 10_000
"""A stall this long is the machine's (docs/performance.md, "Machine stalls") [µs]."""
MIN_SLOPE_SAMPLES: Final = 3
"""Samples needed for an RSS slope."""
MIN_DURATION_S: Final = 5.0
PROCESSES: Final = ("emulator", "feed", "controller", "probe")


# ---------------------------------------------------------------- analysis
def histogram(values: FloatArray, edges: Sequence[float]) -> dict[str, Any]:
    """Fixed-bin histogram of the finite values, with exact p50/p99/p99.9/max.

    Returns:
        ``edges_us``, ``counts`` (one per bin ``[e_k, e_k+1)``), ``below``,
        ``above`` (under the first / at or over the last edge), ``n``, ``p50``,
        ``p99``, ``p999``, ``max`` (None when there are no finite values).
    """
    finite = values[np.isfinite(values)]
    edges_a = np.asarray(edges, dtype=np.float64)
    counts, _ = np.histogram(finite, bins=edges_a)
    # np.histogram closes the last bin; keep every bin half-open instead.
    last = int(np.count_nonzero(finite == edges_a[-1]))
    counts[-1] -= last
    out: dict[str, Any] = {
        "edges_us": [float(e) for e in edges],
        "counts": [int(c) for c in counts],
        "below": int(np.count_nonzero(finite < edges_a[0])),
        "above": int(np.count_nonzero(finite >= edges_a[-1])),
        "n": int(finite.size),
    }
    if finite.size:
        p50, p99, p999 = np.percentile(finite, [50, 99, 99.9])
        out.update(p50=float(p50), p99=float(p99), p999=float(p999))
        out["max"] = float(finite.max())
    else:
        out.update(p50=None, p99=None, p999=None, max=None)
    return out


def miss_mask(cycles: dict[str, FloatArray]) -> npt.NDArray[np.bool_]:
    """Deadline misses: compute over one period, or states skipped."""
    compute = np.nan_to_num(cycles["compute_us"], nan=0.0)
    skipped = np.nan_to_num(cycles["skipped"], nan=0.0)
    mask: npt.NDArray[np.bool_] = (compute > DEADLINE_US) | (skipped > 0)
    return mask


def cycle_instants_ns(
    cycles: dict[str, FloatArray], start_at_wall_ns: int, wall_minus_mono_ns: int
) -> tuple[FloatArray, str, str]:
    """The instant each cycle's state arrived [ns], its clock, and how it was found.

    Returns:
        ``(instants, clock, method)``: ``clock`` is ``"wall"`` (compare with the
        probe's ``wall_ns``) or ``"mono"`` (its ``mono_ns``). With a ``wall_s``
        column (the wall clock when the command went out) the arrival is
        ``wall_s - compute_us``; without one it is rebuilt from ``period_us``
        (module docstring, 4.).
    """
    compute = np.nan_to_num(cycles["compute_us"], nan=0.0)
    if (
        "wall_s" in cycles
        and cycles["wall_s"].size
        and np.isfinite(cycles["wall_s"]).all()
    ):
        return cycles["wall_s"] * 1e9 - compute * 1e3, "wall", "wall_s - compute_us"
    period = np.nan_to_num(cycles["period_us"], nan=0.0).copy()
    if period.size:
        period[0] = 0.0  # the first row's period is 0 by construction
    t0 = float(cycles["t"][0]) if cycles["t"].size else 0.0
    anchor = float(start_at_wall_ns - wall_minus_mono_ns) + t0 * 1e9
    instants = anchor + np.cumsum(period) * 1e3
    return instants, "mono", "start_at + t[0] + cumsum(period_us)"


def attribute(
    miss_start_ns: FloatArray,
    miss_end_ns: FloatArray,
    stall_start_ns: FloatArray,
    stall_end_ns: FloatArray,
    window_ns: float,
) -> npt.NDArray[np.bool_]:
    """True for each miss whose widened interval overlaps some stall interval.

    Intervals are closed; each miss ``[a, b]`` is widened to
    ``[a - window, b + window]``. O((misses + stalls) log stalls).
    """
    if stall_start_ns.size == 0 or miss_start_ns.size == 0:
        return np.zeros(miss_start_ns.shape, dtype=bool)
    order = np.argsort(stall_start_ns)
    starts = stall_start_ns[order]
    # The latest end among the stalls that start at or before each one.
    reach = np.maximum.accumulate(stall_end_ns[order])
    hi = miss_end_ns + window_ns
    lo = miss_start_ns - window_ns
    idx = np.searchsorted(starts, hi, side="right")  # stalls starting <= hi
    ok = idx > 0
    out = np.zeros(miss_start_ns.shape, dtype=bool)
    out[ok] = reach[idx[ok] - 1] >= lo[ok]
    return out


def runqueue_wait_in(
    start_ns: FloatArray,
    end_ns: FloatArray,
    sample_mono_ns: FloatArray,
    sample_wait_ns: FloatArray,
) -> FloatArray:
    """Run-queue wait accrued within each interval [ns], from cumulative samples.

    ``sample_wait_ns`` is the thread's cumulative wait, recorded whenever it
    changed (so it is constant between samples); the wait at ``x`` is that of
    the last sample at or before ``x`` (before the first: the first, a baseline).
    """
    if sample_mono_ns.size == 0:
        return np.zeros(start_ns.shape)
    cumulative = np.r_[sample_wait_ns[0], sample_wait_ns]

    def at(x: FloatArray) -> FloatArray:
        idx = np.searchsorted(sample_mono_ns, x, side="right")
        out: FloatArray = cumulative[idx]
        return out

    return at(end_ns) - at(start_ns)


def _seconds(ns: int | None) -> float | None:
    return None if ns is None else round(ns / 1e9, 3)


def _growth(start: int | None, end: int | None) -> int | None:
    return None if start is None or end is None else end - start


def verdict(summary: dict[str, Any]) -> tuple[bool, list[str]]:
    """Pass/fail of a soak summary, and the reasons it failed."""
    reasons: list[str] = []
    for key in ("lost_commands", "reordered_commands", "contacts"):
        value = summary.get(key)
        if value is None:
            reasons.append(f"{key} not reported")
        elif value != 0:
            reasons.append(f"{key} = {value} (must be 0)")
    for name, p in summary.get("processes", {}).items():
        fd = p.get("fd_growth")
        if fd is None:
            reasons.append(f"{name}: fds not sampled at start and end")
        elif fd > FD_GROWTH_LIMIT:
            reasons.append(f"{name}: open fds grew by {fd}")
        rss = p.get("rss_growth_kib")
        if rss is not None and rss > RSS_GROWTH_LIMIT_KIB:
            reasons.append(
                f"{name}: RSS grew by {rss} KiB (limit {RSS_GROWTH_LIMIT_KIB})"
            )
    for name, code in summary.get("exit_codes", {}).items():
        if code != 0:
            reasons.append(f"{name} exited with {code}")
    cycles = summary.get("cycles") or 0
    if not cycles:
        reasons.append("no control cycles")
    stale = summary.get("stale_cycles") or 0
    if cycles and stale > STALE_SHARE_LIMIT * cycles:
        reasons.append(
            f"obstacle data stale in {stale} of {cycles} cycles "
            f"(limit {STALE_SHARE_LIMIT:.0%})"
        )
    if summary.get("interrupted"):
        reasons.append("interrupted")
    return not reasons, reasons


# ---------------------------------------------------------------- sampling
def read_rss_kib(pid: int) -> int | None:
    """VmRSS of ``pid`` [KiB]; None when the process is gone."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


def count_fds(pid: int) -> int | None:
    """Open file descriptors of ``pid``; None when the process is gone."""
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None


def read_schedstat(pid: int) -> tuple[int, int] | None:
    """CPU time and run-queue wait of ``pid``'s main thread [ns, ns].

    The wait is time the thread was runnable but had no CPU: on a shared
    machine, the part of a miss that other processes caused.
    """
    try:
        with open(f"/proc/{pid}/schedstat", encoding="ascii") as fh:
            run_ns, wait_ns, _ = fh.read().split()
            return int(run_ns), int(wait_ns)
    except (OSError, ValueError):
        return None


def read_cpu_pressure_us() -> int | None:
    """Cumulative time some task waited for a CPU, system-wide [µs] (PSI)."""
    try:
        with open("/proc/pressure/cpu", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("some"):
                    return int(line.rsplit("total=", 1)[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def _loadavg() -> float | None:
    try:
        with open("/proc/loadavg", encoding="ascii") as fh:
            return float(fh.read().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def _start_at_ns(proc: subprocess.Popen[str]) -> int:
    """The shared scenario start the launcher gave the controller [ns, wall]."""
    args = [str(a) for a in proc.args] if isinstance(proc.args, list) else []
    try:
        return int(args[args.index("--start-at-ns") + 1])
    except (ValueError, IndexError):
        raise RuntimeError("the controller has no --start-at-ns argument") from None


class _ProbeProcess:
    """The stall probe as a child process, its stderr counted live."""

    def __init__(self, out_json: Path, log_path: Path, threshold_us: int) -> None:
        self.out_json = out_json
        self.stalls = 0
        self.max_ms = 0.0
        self.ready = threading.Event()
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "deploy.stallprobe",
                "--out",
                str(out_json),
                "--period-us",
                str(PROBE_PERIOD_US),
                "--threshold-us",
                str(threshold_us),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self._thread = threading.Thread(target=self._pump, args=(log_path,))
        self._thread.daemon = True
        self._thread.start()

    def _pump(self, log_path: Path) -> None:
        assert self.proc.stderr is not None
        with open(log_path, "w", encoding="utf-8") as out:
            for line in self.proc.stderr:
                out.write(line)
                if line.startswith("stall:"):
                    self.stalls += 1
                    self.max_ms = max(self.max_ms, float(line.split()[1]))
                elif "ready:" in line:
                    self.ready.set()

    def wait_ready(self, timeout_s: float = 15.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not self.ready.wait(0.1):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("the stall probe did not start")

    def stop(self) -> dict[str, Any]:
        """SIGTERM, wait, and return its JSON ({} if it wrote none)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(10.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5.0)
        self._thread.join(5.0)
        try:
            with open(self.out_json, encoding="utf-8") as fh:
                data: dict[str, Any] = json.load(fh)
                return data
        except (OSError, ValueError):
            return {}


class _StatusTee(io.StringIO):
    """The launcher's status stream: the controller's line plus the probe's count."""

    def __init__(self, stream: IO[str], probe: _ProbeProcess) -> None:
        super().__init__()
        self.stream = stream
        self.probe = probe

    def isatty(self) -> bool:
        return self.stream.isatty()

    def write(self, s: str) -> int:
        if " Hz" in s and "misses" in s:  # the controller's status line
            end = "\n" if s.endswith("\n") else ""
            s = (
                f"{s.rstrip(chr(10))}, probe stalls {self.probe.stalls}"
                f" (max {self.probe.max_ms:.1f} ms){end}"
            )
        return self.stream.write(s)

    def line(self, text: str) -> None:
        """A line of our own, without breaking the status line on a terminal."""
        prefix = "\r\x1b[K" if self.stream.isatty() else ""
        self.stream.write(f"{prefix}{text}\n")
        self.stream.flush()

    def flush(self) -> None:
        self.stream.flush()


class _WaitSampler(threading.Thread):
    """Reads a thread's run-queue wait (``/proc/<pid>/schedstat``) at ~1 kHz.

    Keeps a sample only when the cumulative wait changed, so memory grows
    with contention, not with time (at most 16 B per millisecond).
    """

    def __init__(self, pid: int) -> None:
        super().__init__(name="runqueue-sampler", daemon=True)
        self.pid = pid
        self.mono = array("q")
        self.wait = array("q")
        self.halt = threading.Event()

    def run(self) -> None:
        try:
            fd = os.open(f"/proc/{self.pid}/schedstat", os.O_RDONLY)
        except OSError:
            return
        last = -1
        try:
            while not self.halt.is_set():
                try:
                    wait_ns = int(os.pread(fd, 128, 0).split()[1])
                except (OSError, ValueError, IndexError):
                    return  # the process is gone
                if wait_ns != last:
                    self.mono.append(time.monotonic_ns())
                    self.wait.append(wait_ns)
                    last = wait_ns
                time.sleep(WAIT_SAMPLE_PERIOD_S)
        finally:
            os.close(fd)

    def arrays(self) -> tuple[FloatArray, FloatArray]:
        return (
            np.array(self.mono, dtype=np.float64),
            np.array(self.wait, dtype=np.float64),
        )


@dataclass
class Sampler:
    """The ``while_running`` hook: samples RSS and fds until the controller exits.

    Attributes:
        duration_s: Scenario run length [s].
        interval_s: Between samples [s].
        warmup_s: Scenario time of the start sample [s].
        extra: Processes outside the launcher to sample too (the probe).
    """

    duration_s: float
    interval_s: float
    warmup_s: float
    extra: dict[str, int]
    status: _StatusTee | None = None
    samples: list[dict[str, Any]] = field(default_factory=list)
    start_at_ns: int | None = None
    wall_minus_mono_ns: int = 0
    interrupted: bool = False
    runqueue: _WaitSampler | None = None

    def _sample(self, pids: dict[str, int], label: str) -> dict[str, Any]:
        assert self.start_at_ns is not None
        row: dict[str, Any] = {
            "label": label,
            "t_s": round((time.time_ns() - self.start_at_ns) / 1e9, 3),
        }
        for name, pid in pids.items():
            sched = read_schedstat(pid)
            row[name] = {
                "rss_kib": read_rss_kib(pid),
                "fds": count_fds(pid),
                "cpu_ns": None if sched is None else sched[0],
                "runqueue_wait_ns": None if sched is None else sched[1],
            }
        row["cpu_pressure_some_us"] = read_cpu_pressure_us()
        row["loadavg_1min"] = _loadavg()
        self.samples.append(row)
        if self.status is not None:
            parts = ", ".join(
                f"{n} {v['rss_kib'] / 1024:.1f} MiB/{v['fds']} fds"
                for n, v in row.items()
                if isinstance(v, dict) and v["rss_kib"] is not None
            )
            self.status.line(f"soak {label} at {row['t_s']:.0f} s: {parts}")
        return row

    def __call__(self, procs: RunProcesses) -> None:
        controller = procs["controller"]
        self.start_at_ns = _start_at_ns(controller)
        # One paired reading of both clocks: cycles are on the monotonic one.
        m0 = time.monotonic_ns()
        wall = time.time_ns()
        self.wall_minus_mono_ns = wall - (m0 + time.monotonic_ns()) // 2
        pids = {name: p.pid for name, p in procs.items()} | self.extra
        self.runqueue = _WaitSampler(controller.pid)
        self.runqueue.start()
        self._sample(pids, "launch")
        end_t = max(self.warmup_s, self.duration_s - 1.0)
        times = [float(x) for x in np.arange(self.warmup_s, end_t, self.interval_s)]
        times.append(end_t)
        labels = ["sample"] * len(times)
        labels[0] = "start"
        if len(times) > 1:
            labels[-1] = "end"
        try:
            for at, label in zip(times, labels, strict=True):
                due_ns = self.start_at_ns + int(at * 1e9)
                while time.time_ns() < due_ns and controller.poll() is None:
                    time.sleep(min(0.2, max(0.0, (due_ns - time.time_ns()) / 1e9)))
                if controller.poll() is not None:
                    break
                self._sample(pids, label)
            controller.wait()
        except KeyboardInterrupt:
            # The controller got the terminal's SIGINT too; let it end its run
            # cleanly (STOP, summary) so what ran is still reported.
            self.interrupted = True
            if controller.poll() is None:
                controller.send_signal(signal.SIGINT)
            controller.wait(30.0)
        finally:
            self.runqueue.halt.set()
            self.runqueue.join(2.0)


# ---------------------------------------------------------------- summary
def _processes(samples: list[dict[str, Any]]) -> dict[str, Any]:
    def pick(label: str) -> dict[str, Any] | None:
        rows = [s for s in samples if s["label"] == label]
        return rows[-1] if rows else None

    start = pick("start")
    end = pick("end")
    if end is None and len(samples) > 1:
        end = samples[-1]  # the controller ended early: the last sample taken
    out: dict[str, Any] = {}
    names = [
        n for n, v in (samples[0] if samples else {}).items() if isinstance(v, dict)
    ]
    for name in names:
        s = (start or {}).get(name, {})
        e = (end or {}).get(name, {})
        launch_row = samples[0].get(name, {})
        rss = [r[name]["rss_kib"] for r in samples if r["label"] != "launch"]
        rss_t = [r["t_s"] for r in samples if r["label"] != "launch"]
        slope = None
        pairs = [(t, v) for t, v in zip(rss_t, rss, strict=True) if v is not None]
        if len(pairs) >= MIN_SLOPE_SAMPLES:
            tt, vv = np.array(pairs).T
            slope = float(np.polyfit(tt / 60.0, vv, 1)[0])
        out[name] = {
            "rss_kib_launch": launch_row.get("rss_kib"),
            "rss_kib_start": s.get("rss_kib"),
            "rss_kib_end": e.get("rss_kib"),
            "rss_growth_kib": _growth(s.get("rss_kib"), e.get("rss_kib")),
            "rss_slope_kib_per_min": slope,
            "fds_start": s.get("fds"),
            "fds_end": e.get("fds"),
            "fd_growth": _growth(s.get("fds"), e.get("fds")),
            "cpu_s": _seconds(_growth(s.get("cpu_ns"), e.get("cpu_ns"))),
            "runqueue_wait_s": _seconds(
                _growth(s.get("runqueue_wait_ns"), e.get("runqueue_wait_ns"))
            ),
        }
    return out


def _machine(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """CPU contention between the start and end samples (PSI, load average)."""
    start = next((r for r in samples if r["label"] == "start"), None)
    end = next((r for r in reversed(samples) if r["label"] == "end"), None)
    pressure = None
    if start is not None and end is not None:
        p0, p1 = start["cpu_pressure_some_us"], end["cpu_pressure_some_us"]
        dt_us = (end["t_s"] - start["t_s"]) * 1e6
        if p0 is not None and p1 is not None and dt_us > 0:
            pressure = round(100.0 * (p1 - p0) / dt_us, 2)
    loads = [r["loadavg_1min"] for r in samples if r.get("loadavg_1min") is not None]
    return {
        "cpu_pressure_some_pct": pressure,
        "cpu_pressure_note": "share of the time at least one task waited for a "
        "CPU (/proc/pressure/cpu), start to end sample",
        "loadavg_1min_max": max(loads) if loads else None,
        "cpus": os.cpu_count(),
    }


def _probe_section(probe: dict[str, Any], stalls_in_run: list[dict[str, Any]]) -> Any:
    stalls = probe.get("stalls", [])
    lateness = np.array([s["lateness_us"] for s in stalls], dtype=np.float64)
    return {
        "period_us": probe.get("period_us"),
        "threshold_us": probe.get("threshold_us"),
        "wakeups": probe.get("wakeups"),
        "stalls": probe.get("stall_count"),
        "stalls_over_3ms": int(np.count_nonzero(lateness >= MID_STALL_US)),
        "stalls_over_10ms": int(np.count_nonzero(lateness >= LONG_STALL_US)),
        "stalls_during_scenario": len(stalls_in_run),
        "max_stall_ms": (probe.get("max_lateness_us") or 0.0) / 1e3,
        "mean_lateness_us": probe.get("mean_lateness_us"),
        "lateness_histogram": probe.get("histogram"),
        "stalls_list": sorted(stalls, key=lambda s: -s["lateness_us"])[
            :MAX_STALLS_LISTED
        ],
        "stalls_list_note": f"the {MAX_STALLS_LISTED} longest, longest first",
    }


def analyse(
    cycles: dict[str, FloatArray],
    probe: dict[str, Any],
    start_at_ns: int,
    wall_minus_mono_ns: int,
    *,
    window_ms: float = WINDOW_MS,
    runqueue: tuple[FloatArray, FloatArray] | None = None,
) -> dict[str, Any]:
    """Deadline misses (ours vs the machine's) and histograms of one run.

    ``runqueue`` is the controller thread's cumulative run-queue wait
    (monotonic instants [ns], waits [ns]; :class:`_WaitSampler`): a miss the
    probe cannot explain, during which that thread waited ``CONTENTION_MS`` or
    more for a CPU, counts as CPU contention rather than ours.
    """
    n = int(cycles["t"].size)
    recv, clock, method = cycle_instants_ns(cycles, start_at_ns, wall_minus_mono_ns)
    key = f"{clock}_ns"  # compare the stalls on the cycles' own clock
    period = np.nan_to_num(cycles["period_us"], nan=0.0)
    compute = np.nan_to_num(cycles["compute_us"], nan=0.0)
    miss = miss_mask(cycles)
    stalls = probe.get("stalls", [])
    probe_period_ns = float(probe.get("period_us") or PROBE_PERIOD_US) * 1e3
    s_end = np.array([s[key] for s in stalls], dtype=np.float64)
    s_len = np.array([s["lateness_us"] for s in stalls], dtype=np.float64) * 1e3
    s_start = s_end - s_len - probe_period_ns
    m_start = (recv - period * 1e3)[miss]
    m_end = (recv + compute * 1e3)[miss]
    machine = attribute(m_start, m_end, s_start, s_end, window_ms * 1e6)
    waited = np.zeros(m_start.shape)
    if runqueue is not None:
        to_mono = float(wall_minus_mono_ns) if clock == "wall" else 0.0
        margin = CONTENTION_MARGIN_MS * 1e6
        waited = runqueue_wait_in(
            m_start - to_mono - margin, m_end - to_mono + margin, *runqueue
        )
    contention = ~machine & (waited >= CONTENTION_MS * 1e6)
    ours = ~machine & ~contention
    in_run = [s for s in stalls if recv[0] <= s[key] <= recv[-1] + 5e6] if n else []
    # Diagnostic: how far the robot's cycle clock fell behind the monotonic one.
    drift_ms = (
        float(((recv[-1] - recv[0]) / 1e9 - (cycles["t"][-1] - cycles["t"][0])) * 1e3)
        if n
        else None
    )
    ours_idx = np.flatnonzero(miss)[ours]
    listed = []
    for k, i in zip(range(MAX_MISSES_LISTED), ours_idx, strict=False):
        nearest = float(np.min(np.abs(s_end - recv[i]))) / 1e6 if s_end.size else None
        listed.append(
            {
                "t_s": float(cycles["t"][i]),
                "compute_us": float(compute[i]),
                "skipped": int(np.nan_to_num(cycles["skipped"][i])),
                "period_us": float(period[i]),
                "nearest_stall_ms": nearest,
                "runqueue_wait_us": float(waited[ours][k]) / 1e3,
            }
        )
    hist = {
        name: histogram(cycles[name][1:] if name == "period_us" else cycles[name], e)
        for name, e in HISTOGRAM_EDGES_US.items()
    }
    return {
        "cycles": n,
        "deadline_misses": {
            "total": int(miss.sum()),
            "ours": int(ours.sum()),
            "during_machine_stalls": int(machine.sum()),
            "during_cpu_contention": int(contention.sum()),
            "runqueue_sampled": runqueue is not None,
            "compute_over_2ms": int(np.count_nonzero(compute > DEADLINE_US)),
            "with_skipped_states": int(
                np.count_nonzero(np.nan_to_num(cycles["skipped"]) > 0)
            ),
            "window_ms": window_ms,
            "cycle_instants": method,
            "robot_clock_lag_ms": drift_ms,
            "ours_list": listed,
        },
        "histograms": hist,
        "stalls_in_run": in_run,
        "_instants": recv,
        "_clock": clock,
        "_miss": miss,
        "_machine": machine,
        "_contention": contention,
    }


def _plot(
    out: Path,
    *,
    cycles: dict[str, FloatArray],
    analysis: dict[str, Any],
    samples: list[dict[str, Any]],
    probe: dict[str, Any],
    start_at_ns: int,
    wall_minus_mono_ns: int,
) -> Path:
    fig, (ax_h, ax_r, ax_m) = plt.subplots(3, 1, figsize=(10, 11))
    bins = np.logspace(1, 5, 120)
    for name, label in (
        ("latency_us", "robot-side latency"),
        ("compute_us", "compute (state → command)"),
        ("period_us", "state period"),
    ):
        v = cycles[name][1:] if name == "period_us" else cycles[name]
        v = v[np.isfinite(v) & (v > 0)]
        ax_h.hist(np.clip(v, 10, 1e5), bins=bins, histtype="step", lw=1.5, label=label)
    ax_h.axvline(DEADLINE_US, color="red", lw=1, label="2 ms deadline")
    ax_h.set(xscale="log", yscale="log", xlabel="µs", ylabel="cycles")
    ax_h.set_title("per-cycle latency histograms")
    ax_h.legend(fontsize=8)
    ax_h.grid(alpha=0.3)

    rows = [s for s in samples if s["label"] != "launch"]
    ax_f = ax_r.twinx()
    for name in PROCESSES:
        pts = [(s["t_s"], s[name]) for s in rows if name in s]
        pts = [(t, v) for t, v in pts if v["rss_kib"] is not None]
        if not pts:
            continue
        t = [p[0] for p in pts]
        (line,) = ax_r.plot(t, [p[1]["rss_kib"] / 1024 for p in pts], "o-", label=name)
        ax_f.plot(t, [p[1]["fds"] for p in pts], ":", color=line.get_color())
    ax_r.set(xlabel="scenario time [s]", ylabel="RSS [MiB] (solid)")
    ax_f.set_ylabel("open fds (dotted)")
    ax_r.set_title("resident memory and open file descriptors")
    ax_r.legend(fontsize=8, loc="center left")
    ax_r.grid(alpha=0.3)

    recv = analysis["_instants"]
    clock = analysis["_clock"]
    zero = start_at_ns - (0 if clock == "wall" else wall_minus_mono_ns)
    miss, machine = analysis["_miss"], analysis["_machine"]
    contention = analysis["_contention"]
    ours = ~machine & ~contention
    t_miss = (recv[miss] - zero) / 1e9
    compute = np.nan_to_num(cycles["compute_us"], nan=0.0)[miss] / 1e3
    for sel, marker, color, label in (
        (ours, "x", "C3", "miss: ours"),
        (machine, "+", "C0", "miss: machine stall"),
        (contention, "1", "C2", "miss: CPU contention"),
    ):
        ax_m.plot(t_miss[sel], compute[sel], marker, color=color, label=label)
    stalls = probe.get("stalls", [])
    if stalls:
        ts = [(s[f"{clock}_ns"] - zero) / 1e9 for s in stalls]
        ax_m.plot(
            ts, [s["lateness_us"] / 1e3 for s in stalls], ".", color="gray", ms=3,
            label="probe stall (lateness)",
        )  # fmt: skip
    ax_m.set(
        xlabel="time since the scenario start [s, wall clock]",
        ylabel="ms",
        yscale="log",
    )
    ax_m.set_title("deadline misses (compute time) and probe stalls")
    ax_m.legend(fontsize=8)
    ax_m.grid(alpha=0.3)
    fig.tight_layout()
    path = out / "soak.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# ---------------------------------------------------------------- run
@dataclass(frozen=True, slots=True)
class SoakOptions:
    """What to soak.

    Attributes:
        duration_s: Controller run length [s].
        scenario: Scenario name or file (moving obstacles, lasting the run).
        mode: Avoidance mode.
        transport: ``tcp`` or ``udp``.
        out: Soak directory; None = ``<runs_root>/<timestamp>`` and ``latest``.
        runs_root: Where soak directories and ``latest`` go.
        sample_interval_s: Between RSS/fd samples [s].
        warmup_s: Scenario time of the start sample [s]; None = min(5, d/4).
        window_ms: Attribution window [ms].
        probe_threshold_us: The probe's stall threshold [µs].
        plots: Write ``soak.png`` and the launcher's plots.
    """

    duration_s: float = 600.0
    scenario: str = "moving_crowd"
    mode: str = "I"
    transport: str = "tcp"
    out: str | None = None
    runs_root: str = "runs/soak"
    sample_interval_s: float = 10.0
    warmup_s: float | None = None
    window_ms: float = WINDOW_MS
    probe_threshold_us: int = PROBE_THRESHOLD_US
    plots: bool = True


def _link_latest(target: Path, root: Path) -> None:
    latest = root / "latest"
    try:
        if latest.is_symlink() or latest.exists():
            latest.unlink()
        latest.symlink_to(target.resolve(), target_is_directory=True)
    except OSError as exc:
        log.warning("could not update %s: %s", latest, exc)


def run_soak(options: SoakOptions, status_stream: IO[str] = sys.stdout) -> Any:
    """Run one soak; returns its summary (also written to ``<out>/summary.json``)."""
    if options.out:
        out = Path(options.out)
    else:
        out = Path(options.runs_root) / time.strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    probe = _ProbeProcess(
        out / "probe.json", out / "probe.log", options.probe_threshold_us
    )
    tee = _StatusTee(status_stream, probe)
    warmup = (
        options.warmup_s
        if options.warmup_s is not None
        else min(5.0, options.duration_s / 4)
    )
    sampler = Sampler(
        options.duration_s,
        options.sample_interval_s,
        warmup,
        {"probe": probe.proc.pid},
        tee,
    )
    run_options = RunOptions(
        scenario=options.scenario,
        mode=options.mode,
        transport=options.transport,
        duration_s=options.duration_s,
        out=str(out / "run"),
        plots=options.plots,
    )
    started = time.time()
    try:
        probe.wait_ready()
        run = launch(run_options, status_stream=tee, while_running=sampler)
    finally:
        probe_data = probe.stop()
    probe_code = probe.proc.returncode
    with np.load(out / "run" / "cycles.npz") as data:
        cycles = {k: data[k] for k in data.files}
    assert sampler.start_at_ns is not None
    a = analyse(
        cycles,
        probe_data,
        sampler.start_at_ns,
        sampler.wall_minus_mono_ns,
        window_ms=options.window_ms,
        runqueue=None if sampler.runqueue is None else sampler.runqueue.arrays(),
    )
    summary: dict[str, Any] = {
        "scenario": run.get("scenario"),
        "mode": run.get("mode"),
        "transport": run.get("transport"),
        "duration_s": run.get("duration_s"),
        "requested_duration_s": options.duration_s,
        "wall_time_s": round(time.time() - started, 1),
        "cycles": a["cycles"],
        "loop_hz": run.get("loop_hz_mean"),
        "deadline_misses": {
            **a["deadline_misses"],
            "controller_count": run.get("deadline_misses"),
        },
        "probe": _probe_section(probe_data, a["stalls_in_run"]),
        "latency_us": {
            "robot_side_per_cycle": a["histograms"]["latency_us"],
            "compute": a["histograms"]["compute_us"],
            "period": a["histograms"]["period_us"],
            "emulator_all_commands": run.get("latency_us"),
        },
        "processes": _processes(sampler.samples),
        "machine": _machine(sampler.samples),
        "samples": sampler.samples,
        "commands_received": run.get("commands_received"),
        "lost_commands": run.get("lost_commands"),
        "reordered_commands": run.get("reordered_commands"),
        "late_commands": run.get("late_commands"),
        "skipped_commands": run.get("skipped_commands"),
        "rejected_commands": run.get("rejected_commands"),
        "watchdog_trips": run.get("watchdog_trips"),
        "robot_tick_overruns": run.get("robot_tick_overruns"),
        "min_clearance_m": run.get("min_clearance_m"),
        "contacts": run.get("contacts"),
        "contact_ticks": run.get("contact_ticks"),
        "clearance_source": run.get("clearance_source"),
        "stale_cycles": run.get("stale_cycles"),
        "stale_episodes": run.get("stale_episodes"),
        "protective_stop": run.get("protective_stop"),
        "exit_codes": {
            "controller": run.get("controller_exit_code"),
            "feed": run.get("feed_exit_code"),
            "emulator": run.get("emulator_exit_code"),
            "probe": probe_code,
        },
        "interrupted": sampler.interrupted,
        "limits": {
            "rss_growth_kib": RSS_GROWTH_LIMIT_KIB,
            "stale_share": STALE_SHARE_LIMIT,
            "contention_ms": CONTENTION_MS,
            "fd_growth": FD_GROWTH_LIMIT,
            "deadline_us": DEADLINE_US,
        },
        "clock": {
            "start_at_wall_ns": sampler.start_at_ns,
            "wall_minus_mono_ns": sampler.wall_minus_mono_ns,
        },
        "run_dir": str(out / "run"),
    }
    ok, reasons = verdict(summary)
    summary["verdict"] = {"pass": ok, "reasons": reasons}
    with open(out / "summary.json", "w", encoding="utf-8") as fh:
        json.dump(summary, fh, indent=2)
        fh.write("\n")
    if options.plots:
        _plot(
            out,
            cycles=cycles,
            analysis=a,
            samples=sampler.samples,
            probe=probe_data,
            start_at_ns=sampler.start_at_ns,
            wall_minus_mono_ns=sampler.wall_minus_mono_ns,
        )
    if options.out is None:
        _link_latest(out, Path(options.runs_root))
    summary["soak_dir"] = str(out)
    return summary


def _brief(s: dict[str, Any]) -> str:
    m, p, lat = s["deadline_misses"], s["probe"], s["latency_us"]
    r = lat["robot_side_per_cycle"]
    procs = "; ".join(
        f"{n} RSS {v['rss_kib_start']}→{v['rss_kib_end']} KiB, "
        f"fds {v['fds_start']}→{v['fds_end']}"
        for n, v in s["processes"].items()
    )
    clearance = s["min_clearance_m"]
    return (
        f"soak {s['soak_dir']}: {'PASS' if s['verdict']['pass'] else 'FAIL'} "
        f"{s['verdict']['reasons']}\n"
        f"  {s['cycles']} cycles, {s['loop_hz'] or 0:.1f} Hz; misses {m['total']} "
        f"(ours {m['ours']}, during machine stalls {m['during_machine_stalls']}, "
        f"during CPU contention {m['during_cpu_contention']}); "
        f"probe stalls {p['stalls']} (≥10 ms: {p['stalls_over_10ms']}, "
        f"max {p['max_stall_ms']:.1f} ms)\n"
        f"  robot-side latency p50/p99/max {r['p50']:.0f}/{r['p99']:.0f}/"
        f"{r['max']:.0f} µs; lost {s['lost_commands']}, reordered "
        f"{s['reordered_commands']} of {s['commands_received']}; contacts "
        f"{s['contacts']}, min clearance "
        f"{'-' if clearance is None else f'{clearance * 1e3:.1f} mm'}\n"
        f"  {procs}\n"
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run a soak; 0 when the verdict is pass, 1 when fail, 2 on error."""
    p = argparse.ArgumentParser(
        prog="python -m deploy.soak",
        description="Run the whole loop on a scenario with moving obstacles for a "
        "long time beside a stall probe; write runs/soak/<stamp>/summary.json "
        "(misses ours vs the machine's, latency histograms, RSS and fds per "
        "process, lost/reordered commands, ground-truth clearance, a verdict).",
    )
    p.add_argument("--duration", type=float, default=600.0, help="run length [s]")
    p.add_argument("--scenario", default="moving_crowd", metavar="NAME|FILE")
    p.add_argument("--mode", default="I", choices=["I", "II", "III"])
    p.add_argument("--transport", default="tcp", choices=["tcp", "udp"])
    p.add_argument("--out", metavar="DIR", help="soak dir (default runs/soak/<stamp>)")
    p.add_argument("--runs-root", default="runs/soak", metavar="DIR")
    p.add_argument("--sample-interval", type=float, default=10.0, help="[s]")
    p.add_argument("--window-ms", type=float, default=WINDOW_MS, help="[ms]")
    p.add_argument(
        "--probe-threshold-us", type=int, default=PROBE_THRESHOLD_US, help="[µs]"
    )
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--log-level", default="INFO")
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(levelname)s %(message)s")
    if args.duration < MIN_DURATION_S or args.sample_interval <= 0:
        p.error("--duration must be >= 5 s and --sample-interval > 0")
    options = SoakOptions(
        duration_s=args.duration,
        scenario=args.scenario,
        mode=args.mode,
        transport=args.transport,
        out=args.out,
        runs_root=args.runs_root,
        sample_interval_s=args.sample_interval,
        window_ms=args.window_ms,
        probe_threshold_us=args.probe_threshold_us,
        plots=not args.no_plots,
    )
    try:
        summary = run_soak(options)
    except (RuntimeError, ValueError, OSError) as exc:
        logging.error("%s", exc)
        return 2
    sys.stdout.write(_brief(summary))
    return 0 if summary["verdict"]["pass"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
