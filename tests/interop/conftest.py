"""Fixtures for the interop tests: a real emulator process per test, on its own host.

SDU ur_rtde cannot be told other ports than UR's (30004, 29999, 30003), so every
test gets a fresh 127.0.0.x address with the standard ports. The emulator is a
real subprocess (``python -m robot_emulator``); at teardown it gets SIGTERM and
must exit with code 0 and without an internal error in its log.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Iterator

import pytest

from tests.interop.ur_clients import Clients
from tests.support.processes import EmulatorProcess, next_loopback_host
from tests.support.realtime import realtime_harness

START_ATTEMPTS = 5
"""Hosts tried when a 127.0.0.x address is taken (another pytest run uses it)."""

_INTERNAL_ERROR = re.compile(r"Traceback|error serving| ERROR | CRITICAL ")


def start_emulator(args: tuple[str, ...] = ()) -> EmulatorProcess:
    """Start an emulator on a fresh loopback host with UR's fixed ports."""
    last: Exception | None = None
    for _ in range(START_ATTEMPTS):
        host = next_loopback_host()
        try:
            return EmulatorProcess(args, host=host, fixed_ports=True)
        except RuntimeError as exc:
            if "already in use" not in str(exc):
                raise
            last = exc
    raise RuntimeError(f"no free loopback host after {START_ATTEMPTS} tries: {last}")


def stop_emulator(emu: EmulatorProcess) -> None:
    """SIGTERM the emulator; it must exit 0 and must not have logged an error."""
    try:
        code = emu.stop()
        log = emu.log_text()
        # Captured by pytest and shown only when the test fails.
        sys.stdout.write(f"--- emulator log ({emu.host}) ---\n{log}\n")
        assert code == 0, f"emulator exited with {code}:\n{log}"
        bad = [line for line in emu.lines if _INTERNAL_ERROR.search(line)]
        assert not bad, "emulator logged errors:\n" + "\n".join(bad)
    finally:
        emu.__exit__(None, None, None)


@pytest.fixture
def emulator(request: pytest.FixtureRequest) -> Iterator[EmulatorProcess]:
    """A started emulator on its own host; extra CLI args via indirect parametrize."""
    args = tuple(getattr(request, "param", ()))
    emu = start_emulator(args)
    yield emu
    stop_emulator(emu)


@pytest.fixture
def clients(emulator: EmulatorProcess) -> Iterator[Clients]:
    """ur_rtde client registry for ``emulator`` (disconnected before it stops)."""
    registry = Clients(emulator.host)
    yield registry
    registry.close_all()


# Every test here runs as a real-time client would (tests/support/realtime.py).
_realtime_harness = pytest.fixture(autouse=True, name="realtime_harness")(
    realtime_harness
)
