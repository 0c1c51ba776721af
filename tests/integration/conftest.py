from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.support.host import StealMeter
from tests.support.processes import EmulatorProcess
from tests.support.realtime import realtime_harness


@pytest.fixture
def emulator() -> Iterator[EmulatorProcess]:
    """A fresh emulator on 127.0.0.1 with free ports; must exit 0 on SIGTERM."""
    with EmulatorProcess() as emu:
        yield emu
        assert emu.stop() == 0, emu.log_text()


@pytest.fixture
def host() -> Iterator[StealMeter]:
    """The host's steal over the test: the witness of its timing bounds."""
    with StealMeter() as meter:
        yield meter


# Every test here runs as a real-time client would (tests/support/realtime.py).
_realtime_harness = pytest.fixture(autouse=True, name="realtime_harness")(
    realtime_harness
)
