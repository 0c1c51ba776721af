"""The files a cell across machines ships: router and client configs, systemd units."""

from __future__ import annotations

import configparser
import json
from pathlib import Path

import pytest
import zenoh

from deploy.router import DEFAULT_CONFIG, RouterError, router_config

REPO = Path(__file__).resolve().parents[3]
ZENOH = REPO / "deploy" / "zenoh"
SYSTEMD = REPO / "deploy" / "systemd"


def _get(config: zenoh.Config, key: str) -> object:
    return json.loads(config.get_json(key))


def test_the_router_config_is_a_loopback_router_without_scouting() -> None:
    config = router_config(DEFAULT_CONFIG, [])
    assert _get(config, "mode") == "router"
    assert _get(config, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _get(config, "scouting/multicast/enabled") is False
    moved = router_config(DEFAULT_CONFIG, ["tcp/10.0.0.5:7447"])
    assert _get(moved, "listen/endpoints") == ["tcp/10.0.0.5:7447"]


def test_a_client_file_is_not_a_router() -> None:
    with pytest.raises(RouterError, match="needs mode 'router'"):
        router_config(ZENOH / "client.json5", [])
    with pytest.raises(RouterError, match="cannot load"):
        router_config(ZENOH / "missing.json5", [])


def test_the_client_config_listens_on_nothing_and_does_not_scout() -> None:
    config = zenoh.Config.from_file(str(ZENOH / "client.json5"))
    assert _get(config, "mode") == "client"
    assert _get(config, "scouting/multicast/enabled") is False
    assert _get(config, "connect/endpoints") == ["tcp/127.0.0.1:7447"]


def _unit(name: str) -> configparser.ConfigParser:
    parser = configparser.ConfigParser(interpolation=None, strict=False)
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read(SYSTEMD / name)
    return parser


@pytest.mark.parametrize(
    ("unit", "module"),
    [
        ("swerve-router.service", "deploy.router"),
        ("swerve-feed.service", "obstacle_feed"),
        ("swerve-controller.service", "controller"),
    ],
)
def test_each_unit_runs_its_module_from_the_venv(unit: str, module: str) -> None:
    service = _unit(unit)["Service"]
    assert service["EnvironmentFile"] == "/etc/swerve/swerve.env"
    command = service["ExecStart"].split()
    assert command[:3] == ["/opt/swerve/.venv/bin/python", "-m", module]


def test_the_controller_is_never_started_or_restarted_by_systemd() -> None:
    unit = _unit("swerve-controller.service")
    assert unit["Service"]["Restart"] == "no"
    assert not unit.has_section("Install")
    for name in ("swerve-router.service", "swerve-feed.service"):
        assert _unit(name)["Service"]["Restart"] == "on-failure"


def test_the_environment_file_names_what_the_units_read() -> None:
    text = (SYSTEMD / "swerve.env").read_text()
    used = {
        word.strip("${}")
        for name in SYSTEMD.glob("*.service")
        for word in name.read_text().split()
        if word.startswith("${")
    }
    assert used == {"SWERVE_ROUTER", "SWERVE_CONFIG", "SWERVE_SCENARIO"}
    for variable in used:
        assert f"\n{variable}=" in text
