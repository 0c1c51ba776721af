"""The test process as a real-time RTDE client, as a PC-side client would run.

Integration and interop tests often *are* the PC side of the loop: an RTDE
client in the test process that sends a command per state at 500 Hz, or SDU
ur_rtde's receive thread (which ur_rtde itself puts under ``SCHED_FIFO`` when
given ``rt_priority``). Beside a CPU hog (``make test-stress``) an ordinary
thread misses its deadlines and the test would measure the hog, not swerve.

:func:`realtime_test_thread` puts the test's thread under ``SCHED_FIFO`` at
:data:`TEST_PRIORITY`, below the processes under test (emulator 80, controller
70: their ``rt_priority`` defaults), so the harness never preempts
them. Threads and processes it starts inherit the policy; the processes then
set their own. Where the kernel refuses, the test runs as it is.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

from protocol.process.realtime import request_realtime

__all__ = ["TEST_PRIORITY", "realtime_harness", "realtime_test_thread"]

TEST_PRIORITY = 50
"""SCHED_FIFO priority of the test process: under every swerve process's."""


@contextmanager
def realtime_test_thread(priority: int = TEST_PRIORITY) -> Iterator[bool]:
    """Run the block under ``SCHED_FIFO``; yields whether the kernel allowed it."""
    if not hasattr(os, "sched_getscheduler"):
        yield False
        return
    policy = os.sched_getscheduler(0)
    param = os.sched_getparam(0)
    granted = request_realtime(priority).realtime
    try:
        yield granted
    finally:
        # Every thread back to what it was (request_realtime set them all).
        for tid in os.listdir("/proc/self/task"):
            try:
                os.sched_setscheduler(int(tid), policy, param)
            except (ProcessLookupError, PermissionError):
                continue


def realtime_harness(request: pytest.FixtureRequest) -> Iterator[None]:
    """The autouse fixture of the integration and interop conftests.

    ``@pytest.mark.ordinary_scheduling`` opts a test out: it and what it
    starts run under the scheduler they found.
    """
    if request.node.get_closest_marker("ordinary_scheduling"):
        yield
        return
    with realtime_test_thread():
        yield
