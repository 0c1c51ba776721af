"""deploy.run (``python -m deploy``, ``swerve run``): flags into the processes' argv."""

from __future__ import annotations

from typing import Any

import pytest

from deploy import run
from deploy.launcher import RunOptions


def test_strategy_and_process_sets_reach_the_right_command_lines(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    seen: list[RunOptions] = []

    def fake_launch(options: RunOptions) -> dict[str, Any]:
        seen.append(options)
        return {f"{n}_exit_code": 0 for n in ("controller", "feed", "emulator")}

    monkeypatch.setattr(run, "launch", fake_launch)
    code = run.main(
        [
            "--strategy",
            "null_space",
            "--strategy-set",
            "k_ca=8",
            "--strategy-set",
            "one_sided=false",
            "--controller-set",
            "stale_after_s=0.2",
            "--emulator-set",
            "watchdog_cycles=6",
            "--config",
            "deploy.toml",
        ]
    )
    assert code == 0
    (options,) = seen
    assert options.strategy == "null_space"
    assert options.controller_args == (
        "--config",
        "deploy.toml",
        "--safety",
        "on",
        "--set",
        "stale_after_s=0.2",
        "--strategy-set",
        "k_ca=8",
        "--strategy-set",
        "one_sided=false",
    )
    assert options.emulator_args == (
        "--config",
        "deploy.toml",
        "--set",
        "watchdog_cycles=6",
    )
    assert options.feed_args == ("--config", "deploy.toml")
