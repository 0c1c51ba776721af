"""The soak's figure: latency histograms, RSS and fds over time, misses and stalls."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Final

import matplotlib
import numpy as np

matplotlib.use("Agg")  # files only; no display needed
import matplotlib.pyplot as plt

from deploy.soak.analysis import DEADLINE_US, FloatArray

__all__ = ["plot_soak"]

PROCESSES: Final = ("emulator", "feed", "controller", "probe")


def plot_soak(
    out: Path,
    *,
    cycles: dict[str, FloatArray],
    analysis: dict[str, Any],
    samples: list[dict[str, Any]],
    probe: dict[str, Any],
    start_at_ns: int,
    wall_minus_mono_ns: int,
) -> Path:
    """Write ``<out>/soak.png``; returns its path.

    Args:
        out: The soak directory.
        cycles: The controller's ``cycles.npz`` columns.
        analysis: :func:`deploy.soak.analysis.analyse`'s result.
        samples: The sampler's rows.
        probe: The stall probe's JSON.
        start_at_ns: The scenario's start [ns, wall clock].
        wall_minus_mono_ns: Wall minus monotonic clock [ns].
    """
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
    miss, machine = analysis["_miss"], analysis["machine_section"]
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
