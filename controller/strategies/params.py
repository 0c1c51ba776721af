"""What every strategy's parameters share: the avoidance mode.

Each strategy keeps its parameters in a frozen ``<Name>Params`` dataclass,
loaded from ``[controller.strategy.<name>]`` by the one loader
(:func:`protocol.process.config.build`), so a value is read by the same rule for every
strategy and every process (``docs/configuration.md``). Each ``Params`` has a
``mode`` field; it is not a key of the strategy's table but the deployment's
``controller.mode``, which the controller's configuration fills in.
"""

from __future__ import annotations

import enum
import math
from dataclasses import fields
from typing import Final

from protocol.process.config import NOT_A_KEY, ConfigError

__all__ = [
    "BOUND",
    "MODE_FIELD",
    "NON_NEGATIVE",
    "POSITIVE",
    "Mode",
    "check_bounds",
    "require_finite",
]


class Mode(enum.StrEnum):
    """The UR5e paper's avoidance modes (§2.1-2.3); values are its numerals.

    Every strategy accepts them: the mode says what the avoidance may change
    (see each strategy for how it maps them). The loader takes a value
    (``"II"``) or a name (``"SCHOENFLIES"``), in any case.
    """

    SIX_DOF = "I"
    """§2.1, eq. 7: the perturbation may change position and orientation."""
    SCHOENFLIES = "II"
    """§2.2, eqs. 9-10: position and rotation about the vertical axis."""
    FIXED_ORIENTATION = "III"
    """§2.3, eqs. 11-12: position only; no perturbation of the orientation."""


MODE_FIELD: Final = {NOT_A_KEY: "controller.mode"}
"""Metadata of every ``Params.mode``: set from ``controller.mode``, not a key."""

BOUND: Final = "bound"
"""Field metadata key: the bound :func:`check_bounds` holds the value to."""
POSITIVE: Final = {BOUND: ">"}
"""Metadata of a number that must be > 0."""
NON_NEGATIVE: Final = {BOUND: ">="}
"""Metadata of a number that must be >= 0."""


def require_finite(params: object, table: str) -> None:
    """Refuse a float field that is infinite or NaN (TOML can write both).

    Args:
        params: A parameter dataclass instance.
        table: Its table, the prefix of the error's key.

    Raises:
        ConfigError: Naming ``<table>.<field>``.
    """
    for item in fields(params):  # type: ignore[arg-type]
        value = getattr(params, item.name)
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{table}.{item.name}", f"must be finite, got {value!r}")


def check_bounds(params: object, table: str) -> None:
    """Every float finite (:func:`require_finite`), every bounded field in bounds.

    The bounds are the fields' own metadata (:data:`POSITIVE`,
    :data:`NON_NEGATIVE`), so one rule checks every strategy's parameters; what
    ties two fields together stays in the strategy's ``__post_init__``.

    Args:
        params: A parameter dataclass instance.
        table: Its table, the prefix of the error's key.

    Raises:
        ConfigError: Naming ``<table>.<field>`` and its bound.
    """
    require_finite(params, table)
    for item in fields(params):  # type: ignore[arg-type]
        bound = item.metadata.get(BOUND)
        if bound is None:
            continue
        value = getattr(params, item.name)
        if not (value > 0.0 if bound == ">" else value >= 0.0):
            raise ConfigError(f"{table}.{item.name}", f"must be {bound} 0")
