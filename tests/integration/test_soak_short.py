"""A 12 s soak: structure, no lost or reordered command, no contact, no fd growth.

Timing (misses, latency) is deliberately not asserted: on a shared 2-core VM it
measures the machine. The 10 min soak is `make soak`.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from deploy.soak import SoakOptions, run_soak

pytestmark = pytest.mark.timeout(120)


def test_short_soak_loses_nothing_touches_nothing_leaks_no_fd(tmp_path: Path) -> None:
    s = run_soak(
        SoakOptions(duration_s=12.0, out=str(tmp_path), sample_interval_s=3,
                    plots=False)
    )  # fmt: skip
    assert s["exit_codes"] == {"controller": 0, "feed": 0, "emulator": 0, "probe": 0}
    assert s["commands_received"] > 12 * 300
    assert s["lost_commands"] == 0
    assert s["reordered_commands"] == 0
    assert s["contacts"] == 0
    assert s["clearance_source"] == "scenario"
    assert s["min_clearance_m"] > 0.0
    assert set(s["processes"]) == {"emulator", "feed", "controller", "probe"}
    for name, p in s["processes"].items():
        assert p["fds_start"] is not None and p["fds_end"] is not None, name
        assert p["fd_growth"] <= 0, (name, p)
        assert p["rss_kib_start"] > 0, name
    labels = [x["label"] for x in s["samples"]]
    assert labels[:2] == ["launch", "start"]
    assert labels[-1] == "end"
    m = s["deadline_misses"]
    assert (
        m["ours"] + m["during_machine_stalls"] + m["during_cpu_contention"]
        == m["total"]
    )
    for key in ("robot_side_per_cycle", "compute", "period"):
        h = s["latency_us"][key]
        assert sum(h["counts"]) + h["below"] + h["above"] == h["n"] > 0
    assert s["probe"]["wakeups"] > 0
    assert (tmp_path / "summary.json").exists()
    assert (tmp_path / "run" / "cycles.npz").exists()
