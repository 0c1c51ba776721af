"""The safety layer's compiled kernels, as the controller runs them.

:mod:`controller.kernels` is their source, compiled by numba when imported.
Importing numba and loading its cache costs each controller start seconds
(docs/performance.md, "Compiled ahead of time"), so ``make run`` and ``make
test`` also compile the same functions ahead of time
(:mod:`controller.native_build`) into an extension module beside this file,
``_kernels_native`` (a build product, not in git), and write the digest of what
it was built from beside it (``_kernels_native.digest``). Loading that module
never imports numba.

This module loads the ahead-of-time build when its digest matches today's
sources (:mod:`controller.kernels`, :mod:`controller.kernel_codes`), numba,
numpy and Python. Otherwise (not built, :mod:`controller.kernels` edited since,
a package upgraded, or ``SWERVE_KERNELS=jit`` set, e.g. to step through the
kernels with ``NUMBA_DISABLE_JIT=1``) it imports :mod:`controller.kernels` and
:data:`REASON` says why. Both are numba's code from the same source; the unit
tests hold them to each other (``tests/unit/controller/test_native.py``).

The functions keep :mod:`controller.kernels`' signatures and documentation.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.metadata
import importlib.util
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Final, Literal

__all__ = [
    "BACKEND",
    "DIRECTORY",
    "EXPORTS",
    "MODULE",
    "REASON",
    "Kernels",
    "box_pairs",
    "box_qp",
    "capsule_ends",
    "clik_step",
    "digest_path",
    "gram_solve",
    "guard_clamp",
    "layer_cycle",
    "layer_filter",
    "layer_problem",
    "load",
    "native_path",
    "obstacle_pairs",
    "obstacle_rows",
    "obstacle_table",
    "progress_ratio",
    "rate_basis",
    "segment_pairs",
    "self_pairs",
    "source_digest",
]

DIRECTORY: Final = Path(__file__).resolve().parent
"""Where the ahead-of-time build lives: beside its sources."""
MODULE: Final = "_kernels_native"
"""The extension module's name (``controller/_kernels_native.<abi>.so``)."""
EXPORTS: Final = (
    "segment_pairs",
    "box_pairs",
    "gram_solve",
    "clik_step",
    "obstacle_rows",
    "self_pairs",
    "layer_problem",
    "box_qp",
    "layer_filter",
    "guard_clamp",
    "layer_cycle",
    "capsule_ends",
    "obstacle_table",
    "obstacle_pairs",
    "progress_ratio",
    "rate_basis",
)
"""The kernels Python calls (the rest are inlined into them)."""
_SOURCES: Final = ("kernels.py", "kernel_codes.py")
_PACKAGES: Final = ("numba", "llvmlite", "numpy")
_ENV: Final = "SWERVE_KERNELS"
"""``jit`` makes the controller use numba at run time even when built."""

Backend = Literal["native", "jit"]


def native_path(directory: Path = DIRECTORY) -> Path:
    """The extension module's file for this interpreter's ABI."""
    return directory / f"{MODULE}{importlib.machinery.EXTENSION_SUFFIXES[0]}"


def digest_path(directory: Path = DIRECTORY) -> Path:
    """The file that records what the extension module was built from."""
    return directory / f"{MODULE}.digest"


def source_digest(directory: Path = DIRECTORY) -> str:
    """SHA-256 of the kernels' sources, the compiler and numpy's versions, Python's.

    A change to any of them makes an existing build stale.
    """
    h = hashlib.sha256()
    for name in _SOURCES:
        h.update(name.encode())
        h.update((directory / name).read_bytes())
    for package in _PACKAGES:
        h.update(f"{package}=={importlib.metadata.version(package)}".encode())
    h.update(sys.version.encode())
    return h.hexdigest()


@dataclass(frozen=True)
class Kernels:
    """The loaded kernels and where they came from."""

    backend: Backend
    reason: str
    """Why ``jit`` (empty for ``native``)."""
    segment_pairs: Callable[..., None]
    box_pairs: Callable[..., int]
    gram_solve: Callable[..., int]
    clik_step: Callable[..., int]
    obstacle_rows: Callable[..., int]
    self_pairs: Callable[..., tuple[int, float]]
    layer_problem: Callable[..., int]
    box_qp: Callable[..., int]
    layer_filter: Callable[..., tuple[int, int, float, float, float]]
    guard_clamp: Callable[..., int]
    layer_cycle: Callable[..., tuple[int, int, int]]
    capsule_ends: Callable[..., None]
    obstacle_table: Callable[..., bool]
    obstacle_pairs: Callable[..., None]
    progress_ratio: Callable[..., float]
    rate_basis: Callable[..., None]


def _kernels(module: ModuleType, backend: Backend, reason: str) -> Kernels:
    return Kernels(backend, reason, *(getattr(module, name) for name in EXPORTS))


def _native_module(directory: Path) -> ModuleType | str:
    """The built module, or why it cannot be used."""
    path = native_path(directory)
    if not path.exists():
        return (
            f"no ahead-of-time build ({path.name}): "
            "run python -m controller.native_build"
        )
    try:
        recorded = digest_path(directory).read_text(encoding="utf-8").strip()
    except OSError:
        return "the ahead-of-time build has no digest (interrupted build?)"
    if recorded != source_digest(directory):
        return (
            "the ahead-of-time build is stale (kernels edited or packages changed "
            "since): run python -m controller.native_build"
        )
    spec = importlib.util.spec_from_file_location(f"controller.{MODULE}", path)
    if spec is None or spec.loader is None:
        return f"cannot load {path.name}"
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except ImportError as exc:
        return f"cannot load {path.name}: {exc}"
    return module


def load(directory: Path = DIRECTORY, *, native: bool = True) -> Kernels:
    """The ahead-of-time build if usable, else :mod:`controller.kernels` (numba JIT).

    Args:
        directory: Where the sources and the build are.
        native: False to go straight to numba.
    """
    if not native:
        reason = f"{_ENV}=jit"
    else:
        found = _native_module(directory)
        if isinstance(found, ModuleType):
            return _kernels(found, "native", "")
        reason = found
    from controller import kernels  # noqa: PLC0415 (numba only when needed)

    return _kernels(kernels, "jit", reason)


_LOADED: Final = load(native=os.environ.get(_ENV, "").lower() != "jit")
BACKEND: Final = _LOADED.backend
"""``native`` (the ahead-of-time build) or ``jit`` (numba at run time)."""
REASON: Final = _LOADED.reason
"""Why the kernels are numba's JIT ones (empty when native)."""
segment_pairs: Final = _LOADED.segment_pairs
box_pairs: Final = _LOADED.box_pairs
gram_solve: Final = _LOADED.gram_solve
clik_step: Final = _LOADED.clik_step
obstacle_rows: Final = _LOADED.obstacle_rows
self_pairs: Final = _LOADED.self_pairs
layer_problem: Final = _LOADED.layer_problem
box_qp: Final = _LOADED.box_qp
layer_filter: Final = _LOADED.layer_filter
guard_clamp: Final = _LOADED.guard_clamp
layer_cycle: Final = _LOADED.layer_cycle
capsule_ends: Final = _LOADED.capsule_ends
obstacle_table: Final = _LOADED.obstacle_table
obstacle_pairs: Final = _LOADED.obstacle_pairs
progress_ratio: Final = _LOADED.progress_ratio
rate_basis: Final = _LOADED.rate_basis
