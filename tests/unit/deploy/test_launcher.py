"""The one emulator command line the launcher and the cell start."""

from __future__ import annotations

from pathlib import Path

from deploy.launcher import emulator_command


def _flags(args: list[str]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for flag, value in zip(args[1::2], args[2::2], strict=True):
        out.setdefault(flag, []).append(value)
    return out


def test_emulator_on_free_ports_for_the_scenario_from_the_shared_start() -> None:
    args = emulator_command(
        host="127.0.0.1",
        scenario="case2",
        q0=(0.0, -1.5707963267948966, 0.25),
        summary=Path("/runs/x/emulator_summary.json"),
        start_at_ns=123,
    )
    assert args[0] == "robot_emulator"
    assert _flags(args) == {
        "--host": ["127.0.0.1"],
        "--port": ["0"],
        "--dashboard-port": ["0"],
        "--script-port": ["0"],
        "--summary": ["/runs/x/emulator_summary.json"],
        "--set": ["q0=0.0,-1.5707963267948966,0.25", "status_interval_s=0"],
        "--scenario": ["case2"],
        "--start-at-ns": ["123"],
    }
