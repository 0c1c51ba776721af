"""Compile the safety layer's kernels ahead of time (``make kernels``).

``python -m controller.native_build``: ``make run`` and ``make test`` run it in
their set-up step. It returns at once while the build matches its sources and
packages (:func:`controller.native.source_digest`), and otherwise does two things:

1. imports :mod:`controller.kernels`, which compiles numba's JIT cache (for the
   unit tests, which test the kernels themselves, and for the fallback);
2. compiles the kernels :data:`controller.native.EXPORTS` with their explicit
   signatures, with numba's ahead-of-time compiler (``numba.pycc``, which needs
   a C compiler: gcc on Debian), into ``controller/_kernels_native.<abi>.so``,
   then writes the digest :mod:`controller.native` checks before it loads it.

The build targets a generic CPU of this architecture (numba's default for
``pycc``), so a build copied to another x86-64 machine still runs. ``numba.pycc``
is pending deprecation (numba 0.57 and later say so, and name no removal release);
should it go, :mod:`controller.native` falls back to the JIT kernels, which
cost numba's import at each controller start and nothing per cycle.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

from controller import native

__all__ = ["build", "main"]


def build(directory: Path = native.DIRECTORY) -> Path:
    """Compile :data:`controller.native.EXPORTS` into ``directory``; returns the module.

    The old digest is removed first and the new one written last, so an
    interrupted build is never loaded.
    """
    from numba.core.errors import NumbaPendingDeprecationWarning  # noqa: PLC0415

    from controller import kernels  # noqa: PLC0415 (compiles the JIT cache)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NumbaPendingDeprecationWarning)
        from numba.pycc.cc import CC  # noqa: PLC0415

    native.digest_path(directory).unlink(missing_ok=True)
    cc = CC(native.MODULE)  # type: ignore[no-untyped-call]
    cc.output_dir = str(directory)
    for name in native.EXPORTS:
        dispatcher = getattr(kernels, name)
        # One explicit signature per kernel (controller.kernels): export that.
        (signature,) = dispatcher.nopython_signatures
        cc.export(name, signature)(dispatcher.py_func)  # type: ignore[no-untyped-call]
    cc.compile()
    native.digest_path(directory).write_text(
        native.source_digest(directory) + "\n", encoding="utf-8"
    )
    return native.native_path(directory)


def main(argv: Sequence[str] | None = None) -> int:
    """Build unless the build is current (``--force`` builds anyway)."""
    parser = argparse.ArgumentParser(
        prog="python -m controller.native_build",
        description="Compile the safety layer's kernels (numba JIT cache, then "
        "ahead of time into controller/_kernels_native).",
    )
    parser.add_argument("--force", action="store_true", help="rebuild even if current")
    args = parser.parse_args(argv)
    if not args.force and native.BACKEND == "native":
        sys.stdout.write(f"{native.native_path().name} is current\n")
        return 0
    start = time.monotonic()
    try:
        path = build()
    except Exception as exc:  # distutils' compile and link errors, among others
        # Not fatal: the controller then runs numba's JIT kernels (same code,
        # numba's import more at each start) and logs why.
        sys.stderr.write(
            f"warning: the ahead-of-time build failed ({type(exc).__name__}: {exc}); "
            "the controller will use numba's JIT kernels. It needs a C compiler "
            "(Debian: apt install gcc python3-dev).\n"
        )
        return 0
    sys.stdout.write(f"built {path.name} in {time.monotonic() - start:.1f} s\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
