"""The soak's /proc readers on this process and on files given, without children."""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace

import pytest

from deploy.soak.sampling import (
    CPU_PRESSURE_PATH,
    Sampler,
    count_fds,
    read_cpu_pressure_us,
    read_loadavg,
    read_rss_kib,
    read_schedstat,
)

# Above Linux's largest pid_max (2**22): never a live process.
NO_SUCH_PID = 2**22 + 12345


def test_rss_fds_and_schedstat_of_this_process() -> None:
    rss = read_rss_kib(os.getpid())
    fds = count_fds(os.getpid())
    sched = read_schedstat(os.getpid())
    assert rss is not None and rss > 1000  # an interpreter with numpy: > 1 MiB
    assert fds is not None and fds >= 3  # stdin, stdout, stderr
    assert sched is not None
    sum(range(2_000_000))  # tens of ms of CPU: several scheduler ticks
    later = read_schedstat(os.getpid())
    assert later is not None
    assert sched[0] > 0
    assert later[0] > sched[0]  # cumulative CPU time of this thread
    assert later[1] >= sched[1]  # cumulative run-queue wait


def test_readers_answer_none_for_a_process_that_is_gone() -> None:
    assert read_rss_kib(NO_SUCH_PID) is None
    assert count_fds(NO_SUCH_PID) is None
    assert read_schedstat(NO_SUCH_PID) is None


def test_cpu_pressure_is_the_some_lines_total(tmp_path: Path) -> None:
    psi = tmp_path / "cpu"
    psi.write_text(
        "some avg10=1.50 avg60=0.80 avg300=0.20 total=123456789\n"
        "full avg10=0.00 avg60=0.00 avg300=0.00 total=42\n"
    )
    assert read_cpu_pressure_us(str(psi)) == 123456789
    psi.write_text("some avg10=1.50 total=x\n")
    assert read_cpu_pressure_us(str(psi)) is None
    assert read_cpu_pressure_us(str(tmp_path / "missing")) is None


def test_cpu_pressure_of_this_machine_when_it_has_psi() -> None:
    pressure = read_cpu_pressure_us()
    if Path(CPU_PRESSURE_PATH).exists():
        assert isinstance(pressure, int) and pressure >= 0
    else:
        assert pressure is None


def test_loadavg_of_this_machine() -> None:
    load = read_loadavg()
    assert load is not None and load >= 0.0


def test_sampler_needs_the_start_instant() -> None:
    controller = SimpleNamespace(args=["controller", "--mode", "I"], pid=os.getpid())
    with pytest.raises(RuntimeError, match="start-at-ns"):
        Sampler(1.0, 1.0, 0.1, {})({"controller": controller})  # type: ignore[arg-type]
