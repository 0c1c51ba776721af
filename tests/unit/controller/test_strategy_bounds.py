"""Every strategy's parameter bounds, from its fields' metadata (check_bounds)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from controller.strategies import REGISTRY
from controller.strategies.params import BOUND
from protocol.process.config import ConfigError

BOUNDED = [
    (name, item.name, item.metadata[BOUND])
    for name, cls in sorted(REGISTRY.items())
    for item in dataclasses.fields(cls.Params)
    if BOUND in item.metadata
]


def test_every_strategy_declares_bounds() -> None:
    assert {name for name, _, _ in BOUNDED} == set(REGISTRY)


@pytest.mark.parametrize(("strategy", "key", "bound"), BOUNDED)
def test_a_value_out_of_its_bound_names_the_key(
    strategy: str, key: str, bound: str
) -> None:
    params = REGISTRY[strategy].Params()
    bad = 0.0 if bound == ">" else -1.0
    with pytest.raises(ConfigError, match=f"{strategy}.{key}.*must be {bound} 0"):
        dataclasses.replace(params, **{key: bad})
    with pytest.raises(ConfigError, match=f"{strategy}.{key}.*finite"):
        dataclasses.replace(params, **{key: math.nan})
