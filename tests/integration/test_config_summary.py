"""A deployment file with a strategy table, through the real processes to summaries."""

from __future__ import annotations

import importlib.metadata
import json
from pathlib import Path

import pytest

from deploy.launcher import RunOptions, launch

pytestmark = pytest.mark.timeout(120)

DEPLOYMENT = """\
[robot_emulator]
watchdog_cycles = 6

[controller]
stale_after_s = 0.2

[controller.strategy]
name = "null_space"

[controller.strategy.null_space]
k_ca = 8            # an integer for a float parameter
v_ca = 0.5
one_sided = false
"""


def test_the_strategy_table_and_version_reach_the_summaries(tmp_path: Path) -> None:
    config = tmp_path / "deploy.toml"
    config.write_text(DEPLOYMENT)
    run_dir = tmp_path / "run"
    options = RunOptions(
        scenario="case2",
        mode="II",
        strategy="null_space",
        duration_s=2.0,
        out=str(run_dir),
        plots=False,
        controller_args=("--config", str(config), "--strategy-set", "d_full=0.04"),
        emulator_args=("--config", str(config)),
    )
    summary = launch(options)
    assert summary["controller_exit_code"] == 0, (
        run_dir / "controller.log"
    ).read_text()
    version = importlib.metadata.version("swerve")
    on_disk = json.loads((run_dir / "summary.json").read_text())
    controller_own = json.loads((run_dir / "controller_summary.json").read_text())
    for merged in (summary, on_disk):
        assert merged["version"] == version
        controller = merged["config"]["controller"]
        assert controller["mode"] == "II"
        assert controller["stale_after_s"] == 0.2
        strategy = controller["strategy"]
        assert strategy["name"] == "null_space"
        params = strategy["null_space"]
        assert (params["k_ca"], params["v_ca"], params["one_sided"]) == (
            8.0,
            0.5,
            False,
        )
        assert params["d_full"] == 0.04  # --strategy-set
        assert params["d_a"] == 0.15  # a default, filled in
        emulator = merged["config"]["robot_emulator"]
        assert emulator["watchdog_cycles"] == 6
        assert emulator["q0"] is not None  # the launcher's --set q0=...
    assert controller_own["version"] == version
    assert controller_own["config"] == {"controller": on_disk["config"]["controller"]}
