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
def _realtime_harness() -> Iterator[None]:
    """Every test here runs as a real-time client would (tests/support/realtime.py)."""
    with realtime_test_thread():
        yield
