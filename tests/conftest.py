"""Test-wide settings.

Hypothesis explores new examples on every local run (its database keeps the
failures it found), but CI must not turn red on an example no commit caused:
with ``CI`` set (``.ci/run`` sets it) every property test runs derandomised,
the same examples each time. ``HYPOTHESIS_PROFILE=explore`` overrides that.

``--cpu-hog`` (``make test-stress``) runs the session beside one busy process
per core, so a timing-dependent test that only holds on an idle machine fails.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator

import pytest
from hypothesis import settings

# No per-example deadline: it is a wall-clock check, and these tests must hold
# on a loaded 2-core machine (make test-stress, xdist workers side by side).
settings.register_profile(
    "ci", derandomize=True, database=None, print_blob=True, deadline=None
)
settings.register_profile("explore", print_blob=True, deadline=None)
settings.load_profile(
    os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "explore")
)


def pytest_addoption(parser: pytest.Parser) -> None:
    """``--cpu-hog``: run the session beside one busy process per core."""
    parser.addoption(
        "--cpu-hog",
        action="store_true",
        help="start one CPU-bound process per core for the whole session "
        "(make test-stress): timing-dependent tests must hold beside it",
    )


@pytest.fixture(scope="session", autouse=True)
def cpu_hog(request: pytest.FixtureRequest) -> Iterator[None]:
    """One spinning process per core at normal priority while ``--cpu-hog`` is set.

    The hogs are plain interpreters in a busy loop, as a build or a second
    simulation on the same PC would be; they are killed at the end of the
    session (and die with it: each one exits when its stdin closes).
    """
    if not request.config.getoption("--cpu-hog"):
        yield
        return
    # The watcher thread ends the hog (os._exit) as soon as its stdin closes.
    spin = (
        "import os, sys, threading\n"
        "threading.Thread(target=lambda: (sys.stdin.read(), os._exit(0)),"
        " daemon=True).start()\n"
        "while True: pass\n"
    )
    hogs = [
        subprocess.Popen([sys.executable, "-c", spin], stdin=subprocess.PIPE)
        for _ in range(os.cpu_count() or 1)
    ]
    try:
        yield
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
