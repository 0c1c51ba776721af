"""One typed configuration path for every process: defaults, a file, the command line.

Each process keeps its settings in a frozen dataclass (the defaults are in code)
and loads it with :func:`load_config` from its table of a deployment file
(``[robot_emulator]``, ``[obstacle_feed]``, ``[controller]`` of
``deploy/config/<env>.toml``), so shared facts are written once. The layers,
later ones winning: the dataclass defaults, the file's table, the ``--set
KEY=VALUE`` items in their order, then the process's named flags
(``--scenario``, ``--mode``, ...).

One rule converts every value, whatever its layer, to the type of its field
(resolved with :func:`typing.get_type_hints`, never read from annotation text):

* A file's values are TOML's: ``bool`` takes only ``true``/``false``; ``int``
  takes an integer, never a bool or a float; ``float`` takes a float or an
  integer, never a bool; ``str`` a string; an :class:`enum.Enum` its value or
  name (any case); a ``tuple`` an array, each item by the same rule.
* Command-line text (``--set``) is read as a TOML value (``tomllib.loads("v = "
  + text)``); text that is not one is the bare string, as is any text for a
  string field (``--set scenario=case2``). A tuple field also takes a comma
  list (``--set q0=0,-1.57,1.57``), its items read by the same rule; ``none``
  or nothing sets an optional field to None.

Errors (:class:`ConfigError`) name the dotted key as the user wrote it, with
the table (``controller.stale_after_s``), and where the value came from: the
file's path, ``--set`` or ``command line``. ``docs/configuration.md`` is the
reference of every table and key.
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import importlib.metadata
import logging
import sys
import tomllib
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

__all__ = [
    "COMMAND_LINE",
    "NOT_A_KEY",
    "ConfigError",
    "Layer",
    "add_config_arguments",
    "build",
    "configure_logging",
    "convert",
    "describe",
    "file_layer",
    "load_config",
    "parse_version",
    "project_version",
    "read_text",
    "setting",
    "to_table",
]

T = TypeVar("T")

NOT_A_KEY = "swerve.not_a_key"
"""Field metadata: the field is set by code, not a key of the table (the reason)."""
COMMAND_LINE = "command line"
"""Source of the values of a process's named flags (and of Python callers)."""


class ConfigError(ValueError):
    """A configuration value is invalid.

    Attributes:
        key: The dotted key at fault, e.g. ``robot_emulator.port``.
        reason: What is wrong with it.
        source: Where the value came from (a file's path, ``--set``, ...), or
            None when unknown (a default, or a rule between several keys).
    """

    def __init__(self, key: str, reason: str, source: str | None = None) -> None:
        where = f" ({source})" if source else ""
        super().__init__(f"{key}: {reason}{where}")
        self.key = key
        self.reason = reason
        self.source = source


@dataclasses.dataclass(frozen=True, slots=True)
class Layer:
    """One layer of settings and where it came from.

    Attributes:
        source: Named in errors: the file's path, ``--set``, ``command line``.
        values: Field values by key, the keys as the user wrote them.
        text: The values are command-line text, read by :func:`read_text`;
            otherwise they are typed (TOML's, or argparse's).
    """

    source: str
    values: Mapping[str, Any]
    text: bool = False


def parse_version(text: str) -> tuple[int, int, int, int]:
    """``"5.11.1.108318"`` → ``(5, 11, 1, 108318)``; missing fields are 0."""
    parts = [int(p) for p in text.split(".")]
    if not 1 <= len(parts) <= 4 or any(p < 0 for p in parts):  # noqa: PLR2004
        raise ValueError(f"not a version: {text!r}")
    return (*parts, 0, 0, 0)[:4]  # type: ignore[return-value]


def setting(item: str) -> tuple[str, str]:
    """``"a.b = 1"`` → ``("a.b", "1")``: the argparse type of ``--set``.

    Raises:
        argparse.ArgumentTypeError: The item has no ``=`` or no key.
    """
    key, sep, value = item.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"needs KEY=VALUE, got {item!r}")
    return key.strip(), value.strip()


# ------------------------------------------------------------ the one rule
class _MismatchError(Exception):
    """A value does not fit a type (the caller names the key)."""


def _optional(kind: Any) -> tuple[Any, bool]:
    """``X | None`` → ``(X, True)``; any other type → ``(kind, False)``."""
    if typing.get_origin(kind) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(kind) if a is not type(None)]
        if len(args) == 1:
            return args[0], len(args) < len(typing.get_args(kind))
    return kind, False


def describe(kind: Any) -> str:
    """A type as the documentation and the errors name it (``list of float``)."""
    base, optional = _optional(kind)
    tail = " or none" if optional else ""
    if isinstance(base, type) and issubclass(base, enum.Enum):
        return f"one of {', '.join(str(m.value) for m in base)}{tail}"
    if typing.get_origin(base) is tuple:
        args = typing.get_args(base)
        if len(args) == 2 and args[1] is Ellipsis:  # noqa: PLR2004
            return f"list of {describe(args[0])}{tail}"
        return f"list of {len(args)} {describe(args[0])}{tail}"
    if base is bool:
        return f"bool (true or false){tail}"
    return f"{getattr(base, '__name__', str(base))}{tail}"


def _show(value: Any) -> str:
    """A value as the user wrote it: TOML's ``true``, strings quoted."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict):
        return "a table"
    return repr(value)


def _convert(value: Any, kind: Any) -> Any:
    """A typed value as a value of ``kind``; raises :class:`_MismatchError`."""
    base, optional = _optional(kind)
    if value is None:
        if optional:
            return None
        raise _MismatchError
    if base is bool:
        if isinstance(value, bool):
            return value
    elif base is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif base is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
    elif base is str:
        if isinstance(value, str):
            return value
    elif isinstance(base, type) and issubclass(base, enum.Enum):
        if isinstance(value, base):
            return value
        if isinstance(value, str):
            folded = value.strip().casefold()
            for member in base:
                if folded in (str(member.value).casefold(), member.name.casefold()):
                    return member
    elif typing.get_origin(base) is tuple and isinstance(value, list | tuple):
        args = typing.get_args(base)
        if len(args) == 2 and args[1] is Ellipsis:  # noqa: PLR2004
            return tuple(_convert(item, args[0]) for item in value)
        if len(args) == len(value):
            return tuple(_convert(v, k) for v, k in zip(value, args, strict=True))
    raise _MismatchError


def _toml_value(text: str) -> tuple[bool, Any]:
    """``(True, value)`` if ``text`` is one TOML value, else ``(False, text)``."""
    try:
        return True, tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return False, text


def read_text(text: str, kind: Any) -> Any:
    """Command-line text as a value of ``kind``, by the rule of the module docstring.

    Raises:
        ValueError: The text cannot be read as ``kind``.
    """
    base, optional = _optional(kind)
    text = text.strip()
    if optional and text.casefold() in ("", "none"):
        return None
    try:
        if base is str:
            parsed, value = _toml_value(text)
            return _convert(value if parsed and isinstance(value, str) else text, base)
        if typing.get_origin(base) is tuple:
            parsed, value = _toml_value(text)
            if parsed and isinstance(value, list):
                return _convert(value, base)
            args = typing.get_args(base)
            items = [x for x in text.split(",") if x.strip()]
            kinds = [args[0]] * len(items) if args[-1] is Ellipsis else list(args)
            if len(kinds) != len(items):
                raise _MismatchError
            return tuple(read_text(x, k) for x, k in zip(items, kinds, strict=True))
        parsed, value = _toml_value(text)
        return _convert(value, base)
    except (_MismatchError, ValueError):
        raise ValueError(f"cannot read {text!r} as {describe(kind)}") from None


def convert(value: Any, kind: Any, *, text: bool = False) -> Any:
    """``value`` as a value of ``kind``: typed (TOML's rule), or text (``--set``'s).

    Raises:
        ValueError: Naming the value and the type.
    """
    if text and isinstance(value, str):
        return read_text(value, kind)
    try:
        return _convert(value, kind)
    except _MismatchError:
        if value is None:
            raise ValueError("must not be none") from None
        raise ValueError(f"cannot read {_show(value)} as {describe(kind)}") from None


# ------------------------------------------------------------ the loader
def file_layer(path: str | Path, table: str) -> Layer:
    """The ``[table]`` of a TOML file (empty if the file has none).

    Raises:
        ConfigError: The file cannot be read, or ``table`` is not a table.
    """
    try:
        with open(path, "rb") as fh:
            document = tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(str(path), f"cannot read: {exc}") from None
    section = document.get(table, {})
    if not isinstance(section, dict):
        raise ConfigError(table, "must be a table", str(path))
    return Layer(str(path), section)


def build(cls: type[T], table: str, layers: Iterable[Layer]) -> T:
    """The dataclass ``cls``: its defaults, then each layer's values in order.

    Args:
        cls: A dataclass whose fields are the keys of ``table`` (but those
            whose metadata holds :data:`NOT_A_KEY`, which code sets).
        table: Dotted name of the table, the prefix of every error's key.
        layers: The values; a later layer wins.

    Returns:
        The instance (its ``__post_init__`` validates across fields).

    Raises:
        ConfigError: An unknown key, a value of the wrong type, or one its
            ``__post_init__`` refuses; naming the key and the layer's source.
    """
    fields = {
        f.name: f
        for f in dataclasses.fields(cls)  # type: ignore[arg-type]
        if f.init and f.metadata.get(NOT_A_KEY) is None
    }
    hints = typing.get_type_hints(cls)
    values: dict[str, Any] = {}
    sources: dict[str, str] = {}
    for layer in layers:
        for key, raw in layer.values.items():
            dotted = f"{table}.{key}"
            if key not in fields:
                known = ", ".join(sorted(fields))
                raise ConfigError(
                    dotted, f"unknown key {key!r} (known: {known})", layer.source
                )
            try:
                values[key] = convert(raw, hints[key], text=layer.text)
            except ValueError as exc:
                raise ConfigError(dotted, str(exc), layer.source) from None
            sources[dotted] = layer.source
    try:
        return cls(**values)
    except ConfigError as exc:
        if exc.source is None and exc.key in sources:
            raise ConfigError(exc.key, exc.reason, sources[exc.key]) from None
        raise


def load_config(
    cls: type[T],
    table: str,
    path: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
    *,
    sets: Sequence[tuple[str, str]] = (),
) -> T:
    """Defaults of ``cls``, then ``[table]`` of the file, ``--set`` items, overrides.

    Args:
        cls: The process's configuration dataclass.
        table: Its table name (``controller``).
        path: A deployment TOML file, or None.
        overrides: Typed values of the named flags (source ``command line``).
        sets: ``--set`` items as ``(key, text)`` (see :func:`setting`).

    Raises:
        ConfigError: Naming the dotted key and its source.
    """
    layers = []
    if path is not None:
        layers.append(file_layer(path, table))
    if sets:
        layers.append(Layer("--set", dict(sets), text=True))
    if overrides:
        layers.append(Layer(COMMAND_LINE, overrides))
    return build(cls, table, layers)


def to_table(instance: Any) -> dict[str, Any]:
    """A config dataclass as a JSON-ready table of its keys.

    Tuples become lists, Enums their values; None stays (JSON ``null``);
    fields marked :data:`NOT_A_KEY` are left out.
    """

    def plain(value: Any) -> Any:
        if isinstance(value, enum.Enum):
            return value.value
        if isinstance(value, tuple | list):
            return [plain(v) for v in value]
        return value

    return {
        f.name: plain(getattr(instance, f.name))
        for f in dataclasses.fields(instance)
        if f.metadata.get(NOT_A_KEY) is None
    }


def project_version() -> str:
    """The installed ``swerve`` distribution's version, for run summaries.

    ``"unknown"`` when the code runs from a source tree that was never
    installed (``pip install -e .`` records it; ``make`` does that).
    """
    try:
        return importlib.metadata.version("swerve")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


# ------------------------------------------------------------ command line
LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def add_config_arguments(parser: argparse.ArgumentParser, example: str) -> None:
    """The flags every process shares: ``--config``, ``--set`` and ``--log-level``.

    Args:
        parser: The process's parser.
        example: A ``KEY=VALUE`` shown in the help of ``--set``.
    """
    parser.add_argument("--config", metavar="FILE", help="deployment TOML file")
    parser.add_argument(
        "--set",
        action="append",
        type=setting,
        default=[],
        metavar="KEY=VALUE",
        help=f"set any config field, the value read as TOML, e.g. --set {example} "
        "(repeatable; named flags win)",
    )
    parser.add_argument(
        "--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"]
    )


def configure_logging(level: str) -> None:
    """One log format for every process, on standard error."""
    logging.basicConfig(level=level, format=LOG_FORMAT, stream=sys.stderr)
