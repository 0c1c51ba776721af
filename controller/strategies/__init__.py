"""Avoidance strategies side by side: one module per method, one registry.

Every strategy implements :class:`~controller.strategies.base.AvoidanceStrategy`
and is listed in :data:`REGISTRY` under its ``name``. The configuration picks
one by that name (``controller.strategy``, or ``name`` of the table
``[controller.strategy]``) and its parameters are the table
``[controller.strategy.<name>]``, loaded into the strategy's frozen ``Params``
dataclass by the one loader (:func:`load_strategy_params`, the rules of
:mod:`protocol.process.config`; reference: ``docs/configuration.md``). The registry is
an explicit literal: no entry points, no import-time discovery.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import replace
from typing import Any, Final

from controller.model import RobotModel
from controller.strategies.base import (
    AvoidanceStrategy,
    KinematicState,
    StepResult,
    StrategyParams,
    TaskReference,
)
from controller.strategies.clik_repulsive import ClikRepulsive
from controller.strategies.configuration_control import ConfigurationControl
from controller.strategies.null_space import NullSpace
from controller.strategies.orthogonal_qp import OrthogonalQp
from controller.strategies.params import Mode
from controller.strategies.potential_field import PotentialField
from controller.strategies.task_switching import TaskSwitching
from protocol.process.config import ConfigError, Layer, build, convert

__all__ = [
    "REGISTRY",
    "AvoidanceStrategy",
    "KinematicState",
    "StepResult",
    "StrategyParams",
    "TaskReference",
    "build_strategy",
    "load_strategy_params",
    "strategy_class",
]

REGISTRY: Final[dict[str, type[AvoidanceStrategy]]] = {
    ClikRepulsive.name: ClikRepulsive,
    NullSpace.name: NullSpace,
    PotentialField.name: PotentialField,
    ConfigurationControl.name: ConfigurationControl,
    OrthogonalQp.name: OrthogonalQp,
    TaskSwitching.name: TaskSwitching,
}
"""Every strategy by its ``name``."""


STRATEGY_KEY: Final = "controller.strategy"


def strategy_class(name: str, source: str | None = None) -> type[AvoidanceStrategy]:
    """The registered strategy called ``name``.

    Raises:
        protocol.process.config.ConfigError: On an unknown name (key
            ``controller.strategy``, with ``source``).
    """
    try:
        return REGISTRY[name]
    except KeyError:
        known = ", ".join(sorted(REGISTRY))
        raise ConfigError(
            STRATEGY_KEY, f"unknown strategy {name!r} (known: {known})", source
        ) from None


def load_strategy_params(
    name: str, layers: Iterable[Layer], *, mode: Mode = Mode.SIX_DOF
) -> StrategyParams:
    """The parameters of strategy ``name``: its defaults, then each layer's table.

    Args:
        name: A key of :data:`REGISTRY`.
        layers: Tables of ``[controller.strategy.<name>]`` keys, later winning.
        mode: The deployment's ``controller.mode``; a ``mode`` key in a layer
            is refused (the mode is set in one place).

    Returns:
        An instance of the strategy's ``Params``.

    Raises:
        protocol.process.config.ConfigError: On an unknown name, key or bad value,
            naming ``controller.strategy.<name>.<key>`` and the layer's source.
    """
    cls = strategy_class(name)
    table = f"{STRATEGY_KEY}.{name}"
    layers = list(layers)
    for layer in layers:
        if "mode" in layer.values:
            raise ConfigError(
                f"{table}.mode",
                "the mode is controller.mode (--mode), not a strategy parameter",
                layer.source,
            )
    params: StrategyParams = build(cls.Params, table, layers)
    return replace(params, mode=mode)  # type: ignore[type-var]


def build_strategy(
    name: str,
    model: RobotModel,
    *,
    mode: Mode | str = Mode.SIX_DOF,
    params: Mapping[str, Any] | None = None,
) -> AvoidanceStrategy:
    """Look a strategy up by name and build it from a parameter table.

    The controller builds its strategy from the typed parameters of its
    configuration; this is the shortcut for benchmarks and tests.

    Args:
        name: A key of :data:`REGISTRY` (``controller.strategy``).
        model: The robot model the strategy runs on.
        mode: The paper's avoidance mode (``controller.mode``).
        params: Keys of ``[controller.strategy.<name>]`` with typed (TOML)
            values; ``None`` or empty for the strategy's defaults.

    Returns:
        The strategy.

    Raises:
        protocol.process.config.ConfigError: On an unknown name, or a bad parameter
            (naming the dotted key).
    """
    try:
        chosen: Mode = convert(mode, Mode)
    except ValueError as exc:
        raise ConfigError("controller.mode", str(exc)) from None
    layers = [Layer("build_strategy", params)] if params else []
    return strategy_class(name)(model, load_strategy_params(name, layers, mode=chosen))
