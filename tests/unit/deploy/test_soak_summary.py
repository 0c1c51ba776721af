"""The soak's summary sections (processes, machine) and its verdict."""

from __future__ import annotations

from typing import Any

import pytest

from deploy.soak.summary import (
    RSS_GROWTH_LIMIT_KIB,
    machine_section,
    processes_section,
    verdict,
)


# ---------------------------------------------------------------- verdict
def _good() -> dict[str, Any]:
    return {
        "cycles": 1000,
        "lost_commands": 0,
        "reordered_commands": 0,
        "contacts": 0,
        "processes": {
            "controller": {"fd_growth": 0, "rss_growth_kib": 100},
            "emulator": {"fd_growth": -1, "rss_growth_kib": 5000},
        },
        "exit_codes": {"controller": 0, "feed": 0, "emulator": 0, "probe": 0},
        "interrupted": False,
        "stale_cycles": 10,  # 1 %: allowed
        # Misses the host caused are not ours: allowed.
        "deadline_misses": {"ours": 0, "during_machine_stalls": 3, "total": 3},
    }


def test_verdict_passes_a_clean_soak() -> None:
    assert verdict(_good()) == (True, [])


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"lost_commands": 2}, "lost_commands = 2"),
        ({"reordered_commands": 1}, "reordered_commands = 1"),
        ({"lost_commands": None}, "lost_commands not reported"),
        ({"contacts": 1}, "contacts = 1"),
        ({"cycles": 0}, "no control cycles"),
        ({"interrupted": True}, "interrupted"),
        ({"deadline_misses": {"ours": 14}}, "14 deadline misses of our own"),
        ({"deadline_misses": {}}, "deadline misses not analysed"),
        ({"stale_cycles": 11}, "obstacle data stale in 11 of 1000"),
        ({"exit_codes": {"feed": -9}}, "feed exited with -9"),
        ({"processes": {"feed": {"fd_growth": 1}}}, "feed: open fds grew by 1"),
        ({"processes": {"feed": {"fd_growth": None}}}, "feed: fds not sampled"),
        (
            {
                "processes": {
                    "feed": {"fd_growth": 0, "rss_growth_kib": RSS_GROWTH_LIMIT_KIB + 1}
                }
            },
            "feed: RSS grew",
        ),
    ],
)
def test_verdict_fails_with_a_reason(change: dict[str, Any], reason: str) -> None:
    ok, reasons = verdict({**_good(), **change})
    assert not ok
    assert any(r.startswith(reason) for r in reasons), reasons


# ---------------------------------------------------------------- sections
def test_processes_summary_growth_slope_and_early_end() -> None:
    def row(label: str, t: float, rss: int, fds: int) -> dict[str, Any]:
        return {"label": label, "t_s": t, "x": {"rss_kib": rss, "fds": fds}}

    samples = [row("launch", -1, 10, 1), row("start", 0, 1000, 5),
               row("sample", 60, 1100, 5), row("end", 120, 1200, 6)]  # fmt: skip
    p = processes_section(samples)["x"]
    assert p["rss_kib_launch"] == 10
    assert (p["rss_kib_start"], p["rss_kib_end"], p["rss_growth_kib"]) == (
        1000,
        1200,
        200,
    )
    assert p["rss_slope_kib_per_min"] == pytest.approx(100.0)
    assert (p["fds_start"], p["fds_end"], p["fd_growth"]) == (5, 6, 1)
    # No end sample (the controller ended early): the last sample stands in.
    early = processes_section(samples[:3])["x"]
    assert early["rss_kib_end"] == 1100
    assert early["rss_slope_kib_per_min"] is None


def test_machine_contention_between_start_and_end() -> None:
    samples = [
        {"label": "launch", "t_s": -1.0, "cpu_pressure_some_us": 0, "loadavg_1min": 3},
        {"label": "start", "t_s": 0.0, "cpu_pressure_some_us": 1_000_000,
         "loadavg_1min": 1.0},
        {"label": "end", "t_s": 10.0, "cpu_pressure_some_us": 3_500_000,
         "loadavg_1min": 2.0},
    ]  # fmt: skip
    m = machine_section(samples)
    assert m["cpu_pressure_some_pct"] == pytest.approx(25.0)
    assert m["loadavg_1min_max"] == 3
    assert machine_section(samples[:2])["cpu_pressure_some_pct"] is None
