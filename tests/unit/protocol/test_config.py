"""The one configuration loader: its coercion rule, its boolean rule, its errors."""

from __future__ import annotations

import argparse
import enum
import importlib.metadata
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from protocol.process.config import (
    NOT_A_KEY,
    ConfigError,
    Layer,
    build,
    describe,
    file_layer,
    load_config,
    project_version,
    read_text,
    setting,
    to_table,
)


class Colour(enum.StrEnum):
    RED = "r"
    GREEN = "g"


@dataclass(frozen=True, slots=True)
class Sample:
    """Every kind of field the processes' configurations use."""

    flag: bool = False
    count: int = 1
    gain: float = 1.0
    name: str = "x"
    colour: Colour = Colour.RED
    limit: float | None = None
    label: str | None = None
    q0: tuple[float, ...] = ()
    hosts: tuple[str, ...] = ()
    version: tuple[int, int, int, int] = (1, 2, 3, 4)
    derived: int = field(default=0, metadata={NOT_A_KEY: "set by code"})

    def __post_init__(self) -> None:
        if self.count < 0:
            raise ConfigError("sample.count", "must be >= 0")


def _typed(**values: Any) -> Sample:
    return build(Sample, "sample", [Layer("file.toml", values)])


def _text(**values: str) -> Sample:
    return build(Sample, "sample", [Layer("--set", values, text=True)])


# ------------------------------------------------------------ typed values
def test_typed_values_of_the_right_type_are_taken() -> None:
    s = _typed(flag=True, count=3, gain=2.5, name="y", colour="g", q0=[1.0, 2])
    assert (s.flag, s.count, s.gain, s.name, s.colour) == (
        True,
        3,
        2.5,
        "y",
        Colour.GREEN,
    )
    assert s.q0 == (1.0, 2.0)
    assert all(isinstance(x, float) for x in s.q0)


def test_an_int_is_a_float_but_never_the_other_way() -> None:
    assert _typed(gain=2).gain == 2.0
    assert isinstance(_typed(gain=2).gain, float)
    with pytest.raises(ConfigError, match=r"sample.count: cannot read 2.0 as int"):
        _typed(count=2.0)


@pytest.mark.parametrize(
    ("key", "value", "reason"),
    [
        ("gain", True, "cannot read true as float"),
        ("count", False, "cannot read false as int"),
        ("flag", 1, "cannot read 1 as bool (true or false)"),
        ("flag", "true", "cannot read 'true' as bool"),
        ("name", 3, "cannot read 3 as str"),
        ("gain", "1.5", "cannot read '1.5' as float"),
        ("q0", [1.0, "a"], "as list of float"),
        ("version", [1, 2, 3], "as list of 4 int"),
        ("colour", "blue", "as one of r, g"),
        ("gain", {"a": 1}, "cannot read a table as float"),
        ("gain", None, "must not be none"),
    ],
)
def test_a_typed_value_of_the_wrong_type_names_key_and_source(
    key: str, value: object, reason: str
) -> None:
    with pytest.raises(ConfigError) as caught:
        _typed(**{key: value})
    assert caught.value.key == f"sample.{key}"
    assert reason in caught.value.reason
    assert caught.value.source == "file.toml"
    assert str(caught.value).endswith("(file.toml)")


def test_a_fixed_length_list_takes_exactly_its_items() -> None:
    assert _typed(version=[5, 11, 1, 108318]).version == (5, 11, 1, 108318)
    with pytest.raises(ConfigError, match="as list of 4 int"):
        _typed(version=[5, 11, 1, 1.5])


def test_an_enum_takes_its_value_or_name_in_any_case() -> None:
    assert _typed(colour="G").colour is Colour.GREEN
    assert _typed(colour="green").colour is Colour.GREEN
    assert _typed(colour=Colour.GREEN).colour is Colour.GREEN


def test_none_is_only_for_optional_fields() -> None:
    assert _typed(limit=None).limit is None
    assert _typed(limit=3).limit == 3.0


# ------------------------------------------------------------ text (--set)
def test_text_is_read_as_a_toml_value() -> None:
    s = _text(flag="true", count="3", gain="2", limit="1e-3", colour="g")
    assert (s.flag, s.count, s.gain, s.limit, s.colour) == (
        True,
        3,
        2.0,
        1e-3,
        Colour.GREEN,
    )
    assert _text(gain="inf").gain == math.inf
    assert _text(q0="[0.5, -1]").q0 == (0.5, -1.0)
    assert _text(hosts='["a b", "c"]').hosts == ("a b", "c")


def test_a_string_field_takes_the_bare_text_or_a_toml_string() -> None:
    assert _text(name="case2").name == "case2"
    assert _text(name="42").name == "42"
    assert _text(name="true").name == "true"
    assert _text(name='"two words"').name == "two words"
    assert _text(name="deploy/config/local.toml").name == "deploy/config/local.toml"


def test_a_tuple_field_takes_a_comma_list_of_items_by_the_same_rule() -> None:
    # The launcher's form: --set q0=<repr>,<repr>,...
    q0 = (0.0, -1.5707963267948966, 1.5707963267948966)
    assert _text(q0=",".join(repr(x) for x in q0)).q0 == q0
    assert _text(q0="0,-1.57,1.57").q0 == (0.0, -1.57, 1.57)
    assert _text(q0="0.5").q0 == (0.5,)
    assert _text(q0="").q0 == ()
    assert _text(hosts="tcp/a:1, tcp/b:2").hosts == ("tcp/a:1", "tcp/b:2")
    assert _text(version="5,11,1,108318").version == (5, 11, 1, 108318)


def test_none_or_nothing_sets_an_optional_field_to_none() -> None:
    assert _text(limit="none").limit is None
    assert _text(label="").label is None
    assert _text(label="None").label is None
    assert _text(name="none").name == "none"


@pytest.mark.parametrize(
    ("key", "text", "reason"),
    [
        ("flag", "1", "cannot read '1' as bool (true or false)"),
        ("flag", "yes", "cannot read 'yes' as bool"),
        ("flag", "True", "cannot read 'True' as bool"),
        ("count", "2.5", "cannot read '2.5' as int"),
        ("count", "true", "cannot read 'true' as int"),
        ("gain", "abc", "cannot read 'abc' as float"),
        ("gain", ".5", "cannot read '.5' as float"),
        ("q0", "1,a", "cannot read '1,a' as list of float"),
        ("version", "5.11.1.108318", "as list of 4 int"),
        ("version", "1,2,3", "as list of 4 int"),
        ("colour", "blue", "as one of r, g"),
    ],
)
def test_unreadable_text_names_key_text_and_set(
    key: str, text: str, reason: str
) -> None:
    with pytest.raises(ConfigError) as caught:
        _text(**{key: text})
    assert caught.value.key == f"sample.{key}"
    assert reason in caught.value.reason
    assert str(caught.value) == f"sample.{key}: {caught.value.reason} (--set)"


def test_read_text_alone() -> None:
    assert read_text(" 3 ", int) == 3
    assert read_text("false", bool) is False
    with pytest.raises(ValueError, match="cannot read 'no' as bool"):
        read_text("no", bool)


# ------------------------------------------------------------ keys and layers
def test_an_unknown_key_is_named_as_written_with_the_known_ones() -> None:
    with pytest.raises(ConfigError) as caught:
        build(Sample, "sample", [Layer("--set", {"gian": "1"}, text=True)])
    assert caught.value.key == "sample.gian"
    assert caught.value.reason.startswith("unknown key 'gian' (known: colour, count,")
    assert caught.value.source == "--set"


def test_a_field_set_by_code_is_not_a_key() -> None:
    with pytest.raises(ConfigError, match="unknown key 'derived'"):
        _typed(derived=1)
    assert "derived" not in to_table(Sample())


def test_later_layers_win() -> None:
    s = build(
        Sample,
        "sample",
        [
            Layer("a.toml", {"count": 1, "gain": 2.0}),
            Layer("--set", {"count": "2"}, text=True),
            Layer("command line", {"count": 3}),
        ],
    )
    assert (s.count, s.gain) == (3, 2.0)


def test_a_post_init_error_gets_the_source_of_the_key() -> None:
    with pytest.raises(ConfigError) as caught:
        build(
            Sample,
            "sample",
            [Layer("a.toml", {"count": 1}), Layer("--set", {"count": "-1"}, text=True)],
        )
    assert caught.value.key == "sample.count"
    assert caught.value.source == "--set"
    assert str(caught.value) == "sample.count: must be >= 0 (--set)"


def test_a_post_init_error_on_a_default_has_no_source() -> None:
    @dataclass(frozen=True)
    class Pair:
        low: float = 0.0
        high: float = 1.0

        def __post_init__(self) -> None:
            if not self.low < self.high:
                raise ConfigError("pair.high", "must be > low")

    with pytest.raises(ConfigError) as caught:
        build(Pair, "pair", [Layer("--set", {"low": "2"}, text=True)])
    assert caught.value.key == "pair.high"
    assert caught.value.source is None
    assert str(caught.value) == "pair.high: must be > low"


def test_load_config_reads_the_table_of_a_file_then_set_then_flags(
    tmp_path: Path,
) -> None:
    path = tmp_path / "d.toml"
    path.write_text(
        '[other]\nx = 1\n[sample]\ncount = 5\ngain = 3\nhosts = ["tcp/a:1"]\n'
        "flag = true\n"
    )
    s = load_config(Sample, "sample", path, {"gain": 4.5}, sets=[("count", "6")])
    assert (s.count, s.gain, s.hosts, s.flag) == (6, 4.5, ("tcp/a:1",), True)
    assert load_config(Sample, "other_table", path) == Sample()


def test_file_errors_name_the_file(tmp_path: Path) -> None:
    path = tmp_path / "d.toml"
    path.write_text("[sample]\ngain = true\n")
    with pytest.raises(ConfigError) as caught:
        load_config(Sample, "sample", path)
    assert str(caught.value) == f"sample.gain: cannot read true as float ({path})"
    with pytest.raises(ConfigError, match="cannot read"):
        file_layer(tmp_path / "missing.toml", "sample")
    path.write_text("sample = 3\n")
    with pytest.raises(ConfigError, match=r"sample: must be a table \("):
        file_layer(path, "sample")


# ------------------------------------------------------------ the rest
def test_setting_is_the_argparse_type_of_set() -> None:
    assert setting("a.b = 1") == ("a.b", "1")
    assert setting("q0=0,1") == ("q0", "0,1")
    assert setting("label=") == ("label", "")
    for bad in ("novalue", "=1"):
        with pytest.raises(argparse.ArgumentTypeError, match="needs KEY=VALUE"):
            setting(bad)


def test_to_table_is_json_ready() -> None:
    table = to_table(Sample(colour=Colour.GREEN, q0=(1.0,)))
    assert table["colour"] == "g"
    assert table["q0"] == [1.0]
    assert table["limit"] is None
    assert table["version"] == [1, 2, 3, 4]


def test_describe_names_types_as_the_reference_does() -> None:
    assert describe(float) == "float"
    assert describe(float | None) == "float or none"
    assert describe(tuple[str, ...]) == "list of str"
    assert describe(tuple[int, int, int, int]) == "list of 4 int"
    assert describe(bool) == "bool (true or false)"
    assert describe(Colour) == "one of r, g"


def test_project_version_is_the_installed_distributions(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    assert project_version() == importlib.metadata.version("swerve")

    def not_installed(name: str) -> str:
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", not_installed)
    assert project_version() == "unknown"
