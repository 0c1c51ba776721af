"""One soak run: the stall probe beside the launcher, sampled, analysed, summarised.

:func:`run_soak` does the steps of :mod:`deploy.soak`'s Theory of operation in
order and writes ``<soak>/summary.json`` (and ``soak.png``).
"""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Final

import numpy as np

from deploy.launcher import RunOptions, launch
from deploy.rundir import link_latest, read_json, stamped_dir
from deploy.soak.analysis import (
    CONTENTION_MS,
    DEADLINE_US,
    PROBE_PERIOD_US,
    WINDOW_MS,
    analyse,
)
from deploy.soak.plot import plot_soak
from deploy.soak.sampling import Sampler
from deploy.soak.summary import (
    FD_GROWTH_LIMIT,
    RSS_GROWTH_LIMIT_KIB,
    STALE_SHARE_LIMIT,
    machine_section,
    probe_section,
    processes_section,
    verdict,
)

__all__ = ["PROBE_THRESHOLD_US", "ProbeProcess", "SoakOptions", "run_soak"]

PROBE_THRESHOLD_US: Final = 1000
"""The probe's stall threshold in a soak [µs]: half a control period."""


class ProbeProcess:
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
        """Wait for the probe's ``ready:`` line.

        Raises:
            RuntimeError: it exited or was not ready within ``timeout_s`` [s].
        """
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
        return read_json(self.out_json)


class _StatusTee(io.StringIO):
    """The launcher's status stream: the controller's line plus the probe's count."""

    def __init__(self, stream: IO[str], probe: ProbeProcess) -> None:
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


def run_soak(options: SoakOptions, status_stream: IO[str] = sys.stdout) -> Any:
    """Run one soak; returns its summary (also written to ``<out>/summary.json``)."""
    out = Path(options.out) if options.out else stamped_dir(options.runs_root)
    out.mkdir(parents=True, exist_ok=True)
    probe = ProbeProcess(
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
        tee.line,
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
        "probe": probe_section(probe_data, a["stalls_in_run"]),
        "latency_us": {
            "robot_side_per_cycle": a["histograms"]["latency_us"],
            "compute": a["histograms"]["compute_us"],
            "period": a["histograms"]["period_us"],
            "emulator_all_commands": run.get("latency_us"),
        },
        "processes": processes_section(sampler.samples),
        "machine": machine_section(sampler.samples),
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
        plot_soak(
            out,
            cycles=cycles,
            analysis=a,
            samples=sampler.samples,
            probe=probe_data,
            start_at_ns=sampler.start_at_ns,
            wall_minus_mono_ns=sampler.wall_minus_mono_ns,
        )
    if options.out is None:
        link_latest(out, Path(options.runs_root))
    summary["soak_dir"] = str(out)
    return summary
