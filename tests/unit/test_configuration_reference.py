"""docs/configuration.md cannot drift from the configuration dataclasses."""

from __future__ import annotations

import dataclasses
import enum
import math
import re
import typing
from pathlib import Path
from typing import Any

import pytest

from controller.config import ControllerConfig
from controller.config import load_config as load_controller
from controller.strategies import REGISTRY
from obstacle_feed.config import FeedConfig
from obstacle_feed.config import load_config as load_feed
from protocol.process.config import NOT_A_KEY, describe
from robot_emulator.config import EmulatorConfig
from robot_emulator.config import load_config as load_emulator

REPO = Path(__file__).resolve().parents[2]
REFERENCE = (REPO / "docs" / "configuration.md").read_text(encoding="utf-8")
TABLES: list[tuple[str, type[Any]]] = [
    ("robot_emulator", EmulatorConfig),
    ("obstacle_feed", FeedConfig),
    ("controller", ControllerConfig),
    *[(f"controller.strategy.{n}", cls.Params) for n, cls in sorted(REGISTRY.items())],
]
_ROW = re.compile(
    r"^\| `(?P<key>\w+)` \| (?P<type>[^|]+) \| (?P<default>[^|]+) \|", re.M
)


def _section(table: str) -> str:
    """The reference's text under ``### `[table]``` up to the next heading."""
    heading = f"### `[{table}]`\n"
    assert heading in REFERENCE, f"docs/configuration.md has no section {heading!r}"
    return REFERENCE.split(heading, 1)[1].split("\n### ", 1)[0]


def _default(item: dataclasses.Field[Any]) -> str:
    """A field's default as the reference writes it."""
    if item.default_factory is not dataclasses.MISSING:
        value = item.default_factory()
    else:
        value = item.default
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "`true`" if value else "`false`"
    if isinstance(value, enum.Enum):
        return f'`"{value.value}"`'
    if isinstance(value, str):
        return f'`"{value}"`'
    if isinstance(value, float) and value == math.pi:
        return "`3.141592653589793` (π)"
    if isinstance(value, tuple):
        items = ", ".join(f'"{x}"' if isinstance(x, str) else repr(x) for x in value)
        return f"`[{items}]`"
    return f"`{value!r}`"


@pytest.mark.parametrize(("table", "cls"), TABLES, ids=[t for t, _ in TABLES])
def test_every_key_has_a_row_with_its_type_and_default(
    table: str, cls: type[Any]
) -> None:
    rows = {m["key"]: m for m in _ROW.finditer(_section(table))}
    hints = typing.get_type_hints(cls)
    keys = [f for f in dataclasses.fields(cls) if f.metadata.get(NOT_A_KEY) is None]
    for item in keys:
        assert item.name in rows, (
            f"[{table}] {item.name} is not in docs/configuration.md"
        )
        row = rows[item.name]
        assert row["type"].strip() == describe(hints[item.name]), item.name
        assert row["default"].strip() == _default(item), item.name
    assert set(rows) == {f.name for f in keys}, "rows for keys that do not exist"


@pytest.mark.parametrize(("table", "cls"), TABLES, ids=[t for t, _ in TABLES])
def test_fields_that_are_not_keys_are_explained(table: str, cls: type[Any]) -> None:
    for item in dataclasses.fields(cls):
        if item.metadata.get(NOT_A_KEY) is not None:
            assert f"`{item.name}`" in REFERENCE, f"{table}: {item.name} unexplained"


def _block(language: str, after: str) -> str:
    """The first fenced block of ``language`` after the heading ``after``."""
    text = REFERENCE.split(after, 1)[1]
    return text.split(f"```{language}\n", 1)[1].split("```", 1)[0]


def test_the_example_file_loads_for_every_process(tmp_path: Path) -> None:
    path = tmp_path / "example.toml"
    path.write_text(_block("toml", "## Example\n"))
    assert load_emulator(path).watchdog_cycles == 5
    assert load_feed(path).rate_hz == 100.0
    controller = load_controller(path)
    assert controller.strategy == "clik_repulsive"
    assert getattr(controller.strategy_params, "k_er") == 0.16  # noqa: B009


def test_the_shipped_deployment_file_writes_out_the_defaults() -> None:
    path = REPO / "deploy" / "config" / "local.toml"
    assert load_emulator(path) == EmulatorConfig()
    assert load_feed(path) == FeedConfig()
    assert load_controller(path) == ControllerConfig()


def test_the_real_arm_example_loads_and_asks_for_a_real_arm() -> None:
    path = REPO / "deploy" / "config" / "ur-real.toml"
    controller = load_controller(path)
    assert controller.robot_kind == "real"
    assert controller.robot_host == "192.168.1.10"
    assert controller.zenoh_config == "deploy/zenoh/client.json5"
    assert getattr(controller.strategy_params, "k_er") == 0.16  # noqa: B009
    assert load_feed(path).connect == ("tcp/192.168.1.20:7447",)
