"""``swerve``: argv to the right tool's main, help listing every command, exit codes."""

from __future__ import annotations

import importlib
import runpy
import tomllib
from pathlib import Path

import pytest

from deploy import cli
from deploy.cli import COMMANDS, help_text, main

REPO = Path(__file__).resolve().parents[3]
EXPECTED = {
    "run": "deploy.run",
    "compare": "deploy.compare",
    "cell": "deploy.cell",
    "paper": "deploy.paper",
    "soak": "deploy.soak",
    "faults": "deploy.faults",
    "faultproxy": "deploy.faultproxy",
    "stallprobe": "deploy.stallprobe",
    "certs": "deploy.zenoh_secure",
    "router": "deploy.router",
    "view": "viewer.cli",
}


def test_every_deploy_tool_is_a_command_of_its_module() -> None:
    assert {name: c.module for name, c in COMMANDS.items()} == EXPECTED


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_argv_after_the_command_goes_to_that_tools_main(
    name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    module = importlib.import_module(EXPECTED[name])
    calls: list[list[str]] = []

    def fake_main(argv: list[str]) -> int:
        calls.append(argv)
        return 1

    monkeypatch.setattr(module, "main", fake_main)
    assert main([name, "--flag", "value", "positional"]) == 1
    assert calls == [["--flag", "value", "positional"]]


def test_help_lists_every_command_with_its_module_and_one_line(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert out == help_text()
    listed = [line.split() for line in out.splitlines() if line.startswith("  ")]
    rows = {words[0]: words[1] for words in listed if words[0] in COMMANDS}
    assert rows == EXPECTED
    for name, command in COMMANDS.items():
        assert command.summary in out, name
    assert main(["-h"]) == 0


def test_a_commands_own_help_and_usage_errors_keep_argparses_codes(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["stallprobe", "--help"]) == 0
    assert "--threshold-us" in capsys.readouterr().out
    assert main(["stallprobe", "--no-such-flag"]) == 2
    assert "--out" in capsys.readouterr().err  # argparse's usage line


def test_no_command_or_an_unknown_one_is_bad_usage(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main([]) == 2
    assert "usage: swerve COMMAND" in capsys.readouterr().err
    assert main(["launch"]) == 2
    err = capsys.readouterr().err
    assert "unknown command 'launch'" in err
    assert "run, compare" in err


def test_a_string_exit_is_reported_and_fails(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def exits(argv: list[str]) -> int:
        raise SystemExit("broken pipe to the feed")

    monkeypatch.setattr(importlib.import_module("deploy.paper"), "main", exits)
    assert main(["paper"]) == 1
    assert "broken pipe to the feed" in capsys.readouterr().err


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("swerve ")


def test_the_console_script_is_this_dispatcher() -> None:
    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["swerve"] == f"{cli.__name__}:{main.__name__}"


def test_python_m_deploy_runs_the_main_job(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(importlib.import_module("deploy.run"), "main", lambda: 7)
    with pytest.raises(SystemExit) as exc:
        runpy.run_module("deploy", run_name="__main__")
    assert exc.value.code == 7
