"""The soak's /proc sampling: memory, descriptors, CPU and run-queue wait.

:class:`Sampler` is the launcher's ``while_running`` hook: it samples every
process at the soak's instants (:mod:`deploy.soak`, Theory of operation, 2.)
and runs a :class:`RunqueueSampler` on the controller's main thread. The
``read_*`` functions return None for a process that is gone (or a kernel
without the file) instead of raising: a sample is a row of what could be read.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from deploy.launcher import RunProcesses
from deploy.soak.analysis import FloatArray

__all__ = [
    "CPU_PRESSURE_PATH",
    "RunqueueSampler",
    "Sampler",
    "count_fds",
    "read_cpu_pressure_us",
    "read_loadavg",
    "read_rss_kib",
    "read_schedstat",
]

CPU_PRESSURE_PATH: Final = "/proc/pressure/cpu"
WAIT_SAMPLE_PERIOD_S: Final = 0.001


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


def read_cpu_pressure_us(path: str = CPU_PRESSURE_PATH) -> int | None:
    """Cumulative time some task waited for a CPU, system-wide [µs] (PSI).

    Args:
        path: The pressure file (``/proc/pressure/cpu``; a test passes its own).

    Returns:
        The ``some`` line's ``total``; None without PSI or on a malformed file.
    """
    try:
        with open(path, encoding="ascii") as fh:
            for line in fh:
                if line.startswith("some"):
                    return int(line.rsplit("total=", 1)[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def read_loadavg() -> float | None:
    """The 1-minute load average (``/proc/loadavg``); None when unreadable."""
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


class RunqueueSampler(threading.Thread):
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
        """Sample until :attr:`halt` is set or the process is gone."""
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
        """Monotonic instants and cumulative waits of the kept samples [ns, ns]."""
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
        status: Shows a line per sample (the soak's status stream); None = quiet.
    """

    duration_s: float
    interval_s: float
    warmup_s: float
    extra: dict[str, int]
    status: Callable[[str], None] | None = None
    samples: list[dict[str, Any]] = field(default_factory=list)
    start_at_ns: int | None = None
    wall_minus_mono_ns: int = 0
    interrupted: bool = False
    runqueue: RunqueueSampler | None = None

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
        row["loadavg_1min"] = read_loadavg()
        self.samples.append(row)
        if self.status is not None:
            parts = ", ".join(
                f"{n} {v['rss_kib'] / 1024:.1f} MiB/{v['fds']} fds"
                for n, v in row.items()
                if isinstance(v, dict) and v["rss_kib"] is not None
            )
            self.status(f"soak {label} at {row['t_s']:.0f} s: {parts}")
        return row

    def __call__(self, procs: RunProcesses) -> None:
        """Sample ``procs`` (and :attr:`extra`) until the controller has exited."""
        controller = procs["controller"]
        # The launcher's gate gave the instant; a bare dict of processes
        # (a test, another driver) has it on the controller's command line.
        given = getattr(procs, "start_at_ns", None)
        self.start_at_ns = given if isinstance(given, int) else _start_at_ns(controller)
        # One paired reading of both clocks: cycles are on the monotonic one.
        m0 = time.monotonic_ns()
        wall = time.time_ns()
        self.wall_minus_mono_ns = wall - (m0 + time.monotonic_ns()) // 2
        pids = {name: p.pid for name, p in procs.items()} | self.extra
        self.runqueue = RunqueueSampler(controller.pid)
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
