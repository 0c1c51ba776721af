"""The controller's configuration: the strategy tables, --strategy-set, the summary."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from controller import cli
from controller.config import ControllerConfig, effective_config, load_config
from controller.strategies import REGISTRY
from controller.strategies.clik_repulsive import ClikRepulsiveParams
from controller.strategies.null_space import NullSpaceParams
from controller.strategies.params import Mode
from protocol.process.config import ConfigError

TABLE_FORM = """\
[controller]
mode = "II"
stale_after_s = 0.05

[controller.strategy]
name = "null_space"

[controller.strategy.null_space]
k_ca = 5                  # an integer for a float: read as 5.0
one_sided = false

[controller.strategy.clik_repulsive]   # validated, not applied
v_rep = 1.5
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "deploy.toml"
    path.write_text(text)
    return path


def _error(path: Path | None = None, **kw: object) -> ConfigError:
    with pytest.raises(ConfigError) as caught:
        load_config(path, **kw)  # type: ignore[arg-type]
    return caught.value


def test_defaults_are_the_default_strategys_defaults() -> None:
    config = load_config()
    assert config == ControllerConfig()
    assert config.strategy == "clik_repulsive"
    assert config.strategy_params == ClikRepulsiveParams()


def test_the_table_form_selects_and_parametrises_the_strategy(tmp_path: Path) -> None:
    config = load_config(_write(tmp_path, TABLE_FORM))
    assert config.strategy == "null_space"
    assert config.strategy_params == NullSpaceParams(
        mode=Mode.SCHOENFLIES, k_ca=5.0, one_sided=False
    )
    assert config.stale_after_s == 0.05


def test_the_shorthand_names_the_strategy(tmp_path: Path) -> None:
    path = _write(tmp_path, '[controller]\nstrategy = "potential_field"\n')
    config = load_config(path)
    assert config.strategy == "potential_field"
    assert type(config.strategy_params) is REGISTRY["potential_field"].Params


def test_dotted_keys_in_the_controller_table_are_the_same_table(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        '[controller]\nstrategy.name = "null_space"\nstrategy.null_space.d_a = 0.2\n',
    )
    config = load_config(path)
    assert isinstance(config.strategy_params, NullSpaceParams)
    assert config.strategy_params.d_a == 0.2


def test_set_reaches_every_strategy_key_and_strategy_set_the_active_one(
    tmp_path: Path,
) -> None:
    config = load_config(
        _write(tmp_path, TABLE_FORM),
        sets=[("strategy.null_space.k_ca", "6"), ("strategy.null_space.d_a", "0.2")],
        strategy_sets=[("k_ca", "7")],
    )
    assert isinstance(config.strategy_params, NullSpaceParams)
    assert (config.strategy_params.k_ca, config.strategy_params.d_a) == (7.0, 0.2)
    switched = load_config(
        _write(tmp_path, TABLE_FORM),
        sets=[("strategy", "clik_repulsive")],
        strategy_sets=[("k_ep", "2")],
    )
    assert switched.strategy_params == ClikRepulsiveParams(
        mode=Mode.SCHOENFLIES, v_rep=1.5, k_ep=2.0
    )
    by_name = load_config(sets=[("strategy.name", "task_switching")])
    assert by_name.strategy == "task_switching"


def test_the_strategy_flag_beats_set_and_strategy_set_follows_it() -> None:
    config = load_config(
        None,
        {"strategy": "orthogonal_qp", "mode": "III"},
        sets=[("strategy", "null_space")],
        strategy_sets=[("samples", "8")],
    )
    assert config.strategy == "orthogonal_qp"
    assert config.strategy_params.mode is Mode.FIXED_ORIENTATION
    assert getattr(config.strategy_params, "samples") == 8  # noqa: B009


@pytest.mark.parametrize(
    ("text", "kw", "expected"),
    [
        (
            "[controller.strategy.clik_repulsive]\ngian = 1\n",
            {},
            (
                "controller.strategy.clik_repulsive.gian",
                "unknown key 'gian' (known: d_full, epsilon,",
                "FILE",
            ),
        ),
        (
            "[controller.strategy.null_space]\nk_ca = 'abc'\n",
            {},
            (
                "controller.strategy.null_space.k_ca",
                "cannot read 'abc' as float",
                "FILE",
            ),
        ),
        (
            "[controller.strategy.clik_repulsiv]\nk_ep = 1\n",
            {},
            (
                "controller.strategy",
                "unknown strategy 'clik_repulsiv' (known: clik_repulsive,",
                "FILE",
            ),
        ),
        (
            "[controller.strategy]\nname = 'telepathy'\n",
            {},
            (
                "controller.strategy",
                "unknown strategy 'telepathy'",
                "FILE",
            ),
        ),
        (
            "[controller.strategy.null_space]\nmode = 'III'\n",
            {},
            (
                "controller.strategy.null_space.mode",
                "the mode is controller.mode",
                "FILE",
            ),
        ),
        (
            "[controller.strategy_params]\nk_ep = 1\n",
            {},
            (
                "controller.strategy_params",
                "unknown key 'strategy_params'",
                "FILE",
            ),
        ),
        (
            "[controller.strategy]\nnull_space = 3\n",
            {},
            (
                "controller.strategy.null_space",
                "must be a table",
                "FILE",
            ),
        ),
        (
            "[controller.strategy]\nname = 3\n",
            {},
            (
                "controller.strategy.name",
                "must be a strategy name",
                "FILE",
            ),
        ),
        (
            "",
            {"sets": [("strategy.clik_repulsive.gain", "abc")]},
            (
                "controller.strategy.clik_repulsive.gain",
                "unknown key 'gain'",
                "--set",
            ),
        ),
        (
            "",
            {"sets": [("strategy.clik_repulsive.k_ep", "abc")]},
            (
                "controller.strategy.clik_repulsive.k_ep",
                "cannot read 'abc' as float",
                "--set",
            ),
        ),
        (
            "",
            {"sets": [("strategy.clik_repulsive", "1")]},
            (
                "controller.strategy.clik_repulsive",
                "needs a parameter",
                "--set",
            ),
        ),
        (
            "",
            {"strategy_sets": [("r_inf", "-1")]},
            (
                "controller.strategy.clik_repulsive.r_inf",
                "must be > 0",
                "--strategy-set",
            ),
        ),
        (
            "",
            {"strategy_sets": [("use_surface_distance", "yes")]},
            (
                "controller.strategy.clik_repulsive.use_surface_distance",
                "cannot read 'yes' as bool (true or false)",
                "--strategy-set",
            ),
        ),
        (
            "",
            {"sets": [("mode", "IV")]},
            (
                "controller.mode",
                "as one of I, II, III",
                "--set",
            ),
        ),
        (
            "",
            {"sets": [("stale_after_s", "0")]},
            (
                "controller.stale_after_s",
                "must be > 0",
                "--set",
            ),
        ),
    ],
)
def test_errors_name_the_key_as_written_and_where_it_came_from(
    tmp_path: Path,
    text: str,
    kw: dict[str, object],
    expected: tuple[str, str, str],
) -> None:
    key, reason, source = expected
    path = _write(tmp_path, text) if text else None
    error = _error(path, **kw)
    assert error.key == key
    assert reason in error.reason
    assert error.source == (str(path) if source == "FILE" else source)
    assert str(error) == f"{key}: {error.reason} ({error.source})"


def test_a_python_caller_must_give_the_strategys_own_params() -> None:
    with pytest.raises(ConfigError, match="must be NullSpaceParams"):
        ControllerConfig(strategy="null_space")
    config = ControllerConfig(mode=Mode.SCHOENFLIES)
    assert config.strategy_params.mode is Mode.SCHOENFLIES


def test_the_effective_config_is_the_table_that_gives_it_again(tmp_path: Path) -> None:
    config = load_config(_write(tmp_path, TABLE_FORM), {"rtde_port": 30010})
    table = effective_config(config)
    assert table["strategy"]["name"] == "null_space"
    assert table["strategy"]["null_space"]["k_ca"] == 5.0
    assert table["strategy"]["null_space"]["v_ca"] == NullSpaceParams().v_ca
    assert "mode" not in table["strategy"]["null_space"]
    assert table["mode"] == "II"
    assert "strategy_params" not in table
    json.dumps(table)
    # Without its None values (TOML has no null) it loads to the same config.
    again = load_config(
        None, sets=[], overrides={k: v for k, v in table.items() if v is not None}
    )
    assert again == config


# ------------------------------------------------------------ the command line
def test_the_command_line_strategy_set_and_set_forms(tmp_path: Path) -> None:
    args = cli._parser().parse_args(
        [
            "--config",
            str(_write(tmp_path, TABLE_FORM)),
            "--strategy",
            "clik_repulsive",
            "--mode",
            "III",
            "--strategy-set",
            "k_ep=2.5",
            "--strategy-set",
            "use_surface_distance=false",
            "--set",
            "strategy.clik_repulsive.v_rep=1.25",
            "--set",
            "settle_s=0",
        ]
    )
    config = cli.config_from_args(args)
    assert config.strategy_params == ClikRepulsiveParams(
        mode=Mode.FIXED_ORIENTATION, k_ep=2.5, v_rep=1.25, use_surface_distance=False
    )
    assert config.settle_s == 0.0


def test_a_bad_strategy_set_exits_2_naming_the_key(
    caplog: pytest.LogCaptureFixture,
) -> None:
    assert cli.main(["--strategy-set", "gian=1", "--ideal"]) == 2
    assert "controller.strategy.clik_repulsive.gian: unknown key 'gian'" in caplog.text
    assert "(--strategy-set)" in caplog.text
    with pytest.raises(SystemExit) as info:
        cli.main(["--strategy-set", "k_ep"])
    assert info.value.code == 2


def test_the_ideal_run_writes_the_effective_config_and_version(tmp_path: Path) -> None:
    code = cli.main(
        [
            "--ideal",
            "--duration",
            "0.1",
            "--out",
            str(tmp_path),
            "--strategy",
            "null_space",
            "--strategy-set",
            "k_ca=4",
        ]
    )
    assert code == 0
    summary = json.loads((tmp_path / "controller_summary.json").read_text())
    assert summary["version"] not in (None, "", "unknown")
    table = summary["config"]["controller"]
    assert table["strategy"]["name"] == "null_space"
    assert table["strategy"]["null_space"]["k_ca"] == 4.0
    assert table["duration_s"] == 0.1
