"""deploy.ports: the ports a launcher hands out stay clear of bind(0)."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from deploy import ports
from deploy.ports import LOWEST_PORT, ephemeral_low, spare_port


def test_ports_lie_below_the_ephemeral_range_and_never_repeat() -> None:
    high = ephemeral_low()
    got = [spare_port() for _ in range(300)]
    assert all(LOWEST_PORT <= p < high for p in got)
    assert len(set(got)) == len(got)


def test_a_port_bound_to_zero_is_never_one_handed_out() -> None:
    # The race this module exists for: a process binding port 0 right after
    # the launcher picked a port must not get that port.
    handed = {spare_port() for _ in range(50)}
    held = []
    try:
        for _ in range(200):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind(("127.0.0.1", 0))
            held.append(s)
        assert not handed & {s.getsockname()[1] for s in held}
    finally:
        for s in held:
            s.close()


def test_a_port_in_use_is_skipped(monkeypatch: pytest.MonkeyPatch) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.bind(("127.0.0.1", 0))
        taken = busy.getsockname()[1]
        busy.listen()
        picks = iter([taken, taken, taken + 1])
        monkeypatch.setattr(ports, "ephemeral_low", lambda: taken + 2)
        monkeypatch.setattr(ports, "LOWEST_PORT", min(taken, LOWEST_PORT))
        monkeypatch.setattr(ports._random, "randrange", lambda lo, hi: next(picks))
        monkeypatch.setattr(ports, "_handed_out", set())
        assert spare_port() == taken + 1


def test_the_range_is_read_from_the_kernel(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    f = tmp_path / "range"
    f.write_text("40000\t60999\n", encoding="ascii")
    monkeypatch.setattr(ports, "_RANGE_FILE", f)
    assert ephemeral_low() == 40000
    f.write_text("garbage", encoding="ascii")
    assert ephemeral_low() == 32768
    monkeypatch.setattr(ports, "_RANGE_FILE", tmp_path / "missing")
    assert ephemeral_low() == 32768


def test_a_range_with_no_room_below_is_a_clear_error(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(ports, "ephemeral_low", lambda: 1024)
    with pytest.raises(RuntimeError, match="ephemeral port range starts at 1024"):
        spare_port()
