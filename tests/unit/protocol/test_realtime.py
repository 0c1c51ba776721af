"""protocol.process.realtime: the SCHED_FIFO request, its refusal and the reason given.

The kernel is replaced by a fake here (a unit test must not change the
scheduling of the worker it runs in); tests/integration checks the real call
through the processes' summaries.
"""

from __future__ import annotations

import logging
import os

import pytest

from protocol.process import realtime
from protocol.process.realtime import Scheduling, request_realtime


class FakeKernel:
    """os.sched_* over a table of threads, refusing when told to."""

    def __init__(self, tids: list[int], refuse: OSError | None = None) -> None:
        self.policy = {tid: os.SCHED_OTHER for tid in [0, *tids]}
        self.priority = dict.fromkeys(self.policy, 0)
        self.refuse = refuse
        self.tids = tids

    def setscheduler(self, tid: int, policy: int, param: os.sched_param) -> None:
        if self.refuse is not None:
            raise self.refuse
        if tid not in self.policy:
            raise ProcessLookupError(3, "No such process")
        self.policy[tid] = policy
        self.priority[tid] = param.sched_priority
        if tid == self.tids[0]:
            self.policy[0], self.priority[0] = policy, param.sched_priority

    def install(self, monkeypatch: pytest.MonkeyPatch, listed: list[int]) -> None:
        monkeypatch.setattr(os, "sched_setscheduler", self.setscheduler)
        monkeypatch.setattr(os, "sched_getscheduler", lambda tid: self.policy[tid])
        monkeypatch.setattr(
            os, "sched_getparam", lambda tid: os.sched_param(self.priority[tid])
        )
        monkeypatch.setattr(realtime, "_thread_ids", lambda: listed)


def test_every_listed_thread_gets_the_priority_and_a_vanished_one_is_skipped(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    kernel = FakeKernel([101, 102])
    kernel.install(monkeypatch, listed=[101, 999, 102])  # 999 ended meanwhile
    result = request_realtime(80)
    assert result == Scheduling("SCHED_FIFO", 80, requested=80)
    assert result.realtime
    assert kernel.policy[101] == kernel.policy[102] == os.SCHED_FIFO
    assert kernel.priority[101] == kernel.priority[102] == 80
    assert result.describe() == "SCHED_FIFO priority 80"


def test_a_refusal_keeps_the_ordinary_policy_and_names_the_fix(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    kernel = FakeKernel([101], refuse=PermissionError(1, "Operation not permitted"))
    kernel.install(monkeypatch, listed=[101])
    result = request_realtime(70)
    assert not result.realtime
    assert (result.policy, result.priority, result.requested) == ("SCHED_OTHER", 0, 70)
    assert "CAP_SYS_NICE" in result.reason
    assert result.describe().startswith(
        "SCHED_OTHER: real-time priority 70 was refused"
    )
    assert result.as_dict()["requested"] == 70


def test_another_os_error_is_reported_with_its_message(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    kernel = FakeKernel([101], refuse=OSError(22, "Invalid argument"))
    kernel.install(monkeypatch, listed=[101])
    result = request_realtime(60)
    assert result.reason == "failed: Invalid argument"
    assert not result.realtime


def test_zero_puts_an_inherited_real_time_thread_back_under_the_ordinary_scheduler(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    kernel = FakeKernel([101, 102])
    kernel.install(monkeypatch, listed=[101, 102])
    assert request_realtime(50).realtime  # as a real-time parent would leave it
    result = request_realtime(0)
    assert result == Scheduling("SCHED_OTHER", 0)
    assert kernel.policy[101] == kernel.policy[102] == os.SCHED_OTHER
    assert kernel.priority[101] == kernel.priority[102] == 0
    assert result.describe() == "SCHED_OTHER"


@pytest.mark.parametrize("priority", [-1, 100])
def test_a_priority_outside_1_to_99_is_refused(priority: int) -> None:
    with pytest.raises(ValueError, match="0-99"):
        request_realtime(priority)


def test_without_the_calls_the_platform_is_named(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delattr(os, "sched_setscheduler")
    monkeypatch.delattr(os, "sched_getscheduler")
    result = request_realtime(50)
    assert result == Scheduling("unsupported", 0, 50, "is not supported on this OS")
    assert request_realtime(0) == Scheduling("unsupported", 0)
    assert realtime.current_scheduling() == Scheduling("unsupported", 0)


def test_the_thread_listing_includes_the_caller() -> None:
    assert len(realtime._thread_ids()) >= 1


def test_enter_realtime_logs_the_grant_and_warns_of_a_refusal(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    granting = FakeKernel([101])
    granting.install(monkeypatch, listed=[101])
    with caplog.at_level("INFO", logger="protocol.process.realtime"):
        assert realtime.enter_realtime(80).realtime
    assert caplog.records[-1].levelname == "INFO"
    assert caplog.records[-1].getMessage() == "scheduling: SCHED_FIFO priority 80"

    refusing = FakeKernel([101], refuse=PermissionError(1, "Operation not permitted"))
    refusing.install(monkeypatch, listed=[101])
    caplog.clear()
    with caplog.at_level("INFO", logger="protocol.process.realtime"):
        assert not realtime.enter_realtime(70).realtime
    (record,) = caplog.records
    assert record.levelname == "WARNING"
    assert "priority 70 was refused" in record.getMessage()
    assert "rt_priority = 0 runs under the ordinary scheduler" in record.getMessage()

    caplog.clear()
    with caplog.at_level("INFO", logger="protocol.process.realtime"):
        realtime.enter_realtime(0)
    assert not caplog.records, "nothing asked, nothing said"


def test_cpus_as_written_are_checked() -> None:
    assert realtime.cpus_problem(()) == ""
    assert realtime.cpus_problem((0, 1)) == ""
    assert "each CPU once" in realtime.cpus_problem((1, 1))
    assert ">= 0" in realtime.cpus_problem((-1,))


def test_pinning_to_a_cpu_the_process_may_use_takes_effect() -> None:
    before = os.sched_getaffinity(0)
    one = min(before)
    try:
        assert realtime.request_cpus((one,)) == ""
        assert os.sched_getaffinity(0) == {one}
        assert realtime.enter_realtime(0).cpus == (one,)
    finally:
        os.sched_setaffinity(0, before)


def test_a_cpu_the_process_may_not_use_is_refused_in_words_and_nothing_moves(
    caplog: pytest.LogCaptureFixture,
) -> None:
    before = os.sched_getaffinity(0)
    missing = max(before) + 64
    reason = realtime.request_cpus((missing,))
    assert f"CPU {missing} is not available to this process" in reason
    assert os.sched_getaffinity(0) == before
    with caplog.at_level(logging.WARNING):
        result = realtime.enter_realtime(0, cpus=(missing,))
    assert result.cpu_reason == reason
    assert result.cpus_requested == (missing,)
    assert result.as_dict()["cpus"] == sorted(before)
    assert "running where the kernel places it" in caplog.text
