from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.support.processes import EmulatorProcess
from tests.support.realtime import realtime_test_thread


@pytest.fixture
def emulator() -> Iterator[EmulatorProcess]:
    """A fresh emulator on 127.0.0.1 with free ports; must exit 0 on SIGTERM."""
    with EmulatorProcess() as emu:
        yield emu
        assert emu.stop() == 0, emu.log_text()


@pytest.fixture(autouse=True)
def _realtime_harness(request: pytest.FixtureRequest) -> Iterator[None]:
    """Every test here runs as a real-time client would (tests/support/realtime.py).

    ``@pytest.mark.ordinary_scheduling`` opts out: the test and what it starts
    run under the scheduler it found.
    """
    if request.node.get_closest_marker("ordinary_scheduling"):
        yield
        return
    with realtime_test_thread():
        yield
