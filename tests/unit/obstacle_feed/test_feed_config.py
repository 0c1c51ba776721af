"""Feed configuration: defaults, TOML table, --set overrides, validation."""

from __future__ import annotations

from pathlib import Path

import pytest

from obstacle_feed.config import DEFAULT_LISTEN, FeedConfig, load_config
from obstacle_feed.errors import ConfigError, FeedError


def test_defaults() -> None:
    config = load_config()
    assert config == FeedConfig()
    assert config.scenario == "case2"
    assert config.rate_hz is None
    assert config.start_at_ns is None
    assert config.duration_s is None
    assert config.listen is None
    assert config.resolved_listen == DEFAULT_LISTEN == ("tcp/127.0.0.1:7447",)
    assert config.connect is None
    assert config.cell == "default"
    assert config.spin_us == 0


def test_toml_table_then_overrides(tmp_path: Path) -> None:
    path = tmp_path / "cell.toml"
    path.write_text(
        "[robot_emulator]\nport = 1\n\n"
        "[obstacle_feed]\n"
        'scenario = "case3"\nrate_hz = 250\nlisten = ["tcp/127.0.0.1:7500"]\n'
        'connect = ["tcp/127.0.0.1:7501", "tcp/127.0.0.1:7502"]\n'
        "lowlatency = false\nduration_s = 0\n"
    )
    config = load_config(
        path, {"cell": "bench"}, sets=[("rate_hz", "50"), ("start_at_ns", "123")]
    )
    assert config.scenario == "case3"
    assert config.rate_hz == 50.0
    assert config.listen == ("tcp/127.0.0.1:7500",)
    assert config.connect == ("tcp/127.0.0.1:7501", "tcp/127.0.0.1:7502")
    assert config.lowlatency is False
    assert config.duration_s == 0.0
    assert config.cell == "bench"
    assert config.start_at_ns == 123


def test_set_strings_are_converted() -> None:
    config = load_config(
        sets=[
            ("listen", "tcp/127.0.0.1:1, tcp/127.0.0.1:2"),
            ("connect", "none"),
            ("lowlatency", "false"),
            ("spin_us", "300"),
            ("duration_s", "2.5"),
            ("zenoh_config", "deploy/zenoh/peer.json5"),
        ]
    )
    assert config.listen == ("tcp/127.0.0.1:1", "tcp/127.0.0.1:2")
    assert config.connect is None
    assert config.lowlatency is False
    assert config.spin_us == 300
    assert config.duration_s == 2.5
    assert config.zenoh_config == "deploy/zenoh/peer.json5"


def test_file_without_the_table_keeps_defaults(tmp_path: Path) -> None:
    path = tmp_path / "other.toml"
    path.write_text("[controller]\nx = 1\n")
    assert load_config(path) == FeedConfig()


@pytest.mark.parametrize(
    ("overrides", "key", "reason"),
    [
        ({"rate_hz": 0.5}, "obstacle_feed.rate_hz", "[1, 500]"),
        ({"rate_hz": 501}, "obstacle_feed.rate_hz", "[1, 500]"),
        ({"rate_hz": "fast"}, "obstacle_feed.rate_hz", "cannot read 'fast' as float"),
        ({"rate_hz": True}, "obstacle_feed.rate_hz", "cannot read true as float"),
        ({"start_at_ns": -1}, "obstacle_feed.start_at_ns", ">= 0"),
        ({"start_at_ns": 1.5}, "obstacle_feed.start_at_ns", "as int"),
        ({"duration_s": -1.0}, "obstacle_feed.duration_s", ">= 0"),
        ({"listen": ("127.0.0.1:7447",)}, "obstacle_feed.listen", "<proto>/<address>"),
        ({"listen": "tcp/127.0.0.1:7447"}, "obstacle_feed.listen", "as list of str"),
        ({"connect": ["tcp/127.0.0.1:1", 3]}, "obstacle_feed.connect", "list of str"),
        ({"listen": []}, "obstacle_feed.listen", "no link"),
        ({"cell": "a/b"}, "obstacle_feed.cell", "plain key chunk"),
        ({"scenario": ""}, "obstacle_feed.scenario", "empty"),
        ({"lease_s": 0.01}, "obstacle_feed.lease_s", ">= 0.1"),
        ({"spin_us": -1}, "obstacle_feed.spin_us", ">= 0"),
        ({"status_interval_s": -1.0}, "obstacle_feed.status_interval_s", ">= 0"),
        ({"lowlatency": "false"}, "obstacle_feed.lowlatency", "as bool"),
        ({"lowlatency": 1}, "obstacle_feed.lowlatency", "as bool"),
        ({"cell": None}, "obstacle_feed.cell", "must not be none"),
        ({"scenario": 3}, "obstacle_feed.scenario", "cannot read 3 as str"),
        ({"rate": 100}, "obstacle_feed.rate", "unknown key 'rate'"),
    ],
)
def test_invalid_values_name_the_key(
    overrides: dict[str, object], key: str, reason: str
) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(overrides=overrides)
    assert info.value.key == key
    assert reason in str(info.value)
    assert isinstance(info.value, FeedError)


@pytest.mark.parametrize(
    ("item", "key", "reason"),
    [
        (("rate_hz", "fast"), "obstacle_feed.rate_hz", "cannot read 'fast' as float"),
        (("rate_hz", ".5"), "obstacle_feed.rate_hz", "cannot read '.5' as float"),
        (("lowlatency", "1"), "obstacle_feed.lowlatency", "as bool (true or false)"),
        (("lowlatency", "yes"), "obstacle_feed.lowlatency", "as bool (true or false)"),
        (("spin_us", "2.5"), "obstacle_feed.spin_us", "cannot read '2.5' as int"),
    ],
)
def test_set_text_is_read_as_toml_and_errors_say_set(
    item: tuple[str, str], key: str, reason: str
) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(sets=[item])
    assert info.value.key == key
    assert reason in str(info.value)
    assert "(--set)" in str(info.value)


def test_listen_may_be_empty_when_connecting() -> None:
    config = load_config(overrides={"listen": [], "connect": ["tcp/127.0.0.1:9"]})
    assert config.resolved_listen == ()


def test_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[obstacle_feed\n")
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(bad)
    not_table = tmp_path / "flat.toml"
    not_table.write_text("obstacle_feed = 3\n")
    with pytest.raises(ConfigError, match="must be a table"):
        load_config(not_table)
