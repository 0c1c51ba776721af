"""The soak's sampler and run-queue sampler against live child processes."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from deploy.soak.sampling import RunqueueSampler, Sampler, count_fds, read_rss_kib

pytestmark = pytest.mark.timeout(60)

SCHEDULING_SLACK_S = 0.2
"""How late a sample may be taken after it is due under load [s]."""


def test_readers_answer_none_once_a_child_has_exited() -> None:
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        assert read_rss_kib(child.pid) is not None
        assert count_fds(child.pid) is not None
    finally:
        child.kill()
        child.wait()
    assert read_rss_kib(child.pid) is None
    assert count_fds(child.pid) is None


def test_sampler_samples_start_periodically_and_end_until_the_controller_exits() -> (
    None
):
    start_at = time.time_ns() + int(0.3e9)
    controller = subprocess.Popen(
        [sys.executable, "-c", "import time; time.sleep(2.0)",
         "--start-at-ns", str(start_at)],
        text=True,
    )  # fmt: skip
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(5)"])
    try:
        sampler = Sampler(duration_s=1.5, interval_s=0.25, warmup_s=0.1,
                          extra={"other": other.pid})  # fmt: skip
        sampler({"controller": controller})  # type: ignore[arg-type]
    finally:
        other.kill()
        other.wait()
    assert controller.poll() == 0, "the sampler waits for the controller to exit"
    # Due at warmup (0.1 s), every 0.25 s after it, and at duration - 1 s.
    labels = [s["label"] for s in sampler.samples]
    assert labels == ["launch", "start", "sample", "end"]
    for sample, due_s in zip(sampler.samples[1:], (0.1, 0.35, 0.5), strict=True):
        assert due_s <= sample["t_s"] <= due_s + SCHEDULING_SLACK_S, sample
    for s in sampler.samples:
        assert s["controller"]["rss_kib"] > 0
        assert s["other"]["fds"] >= 3
    assert sampler.start_at_ns == start_at
    assert (
        abs(sampler.wall_minus_mono_ns - (time.time_ns() - time.monotonic_ns())) < 1e7
    )


def test_runqueue_sampler_keeps_only_changes_of_a_live_process() -> None:
    busy = subprocess.Popen(
        [sys.executable, "-c", "import time\nwhile True: time.sleep(0.0005)"]
    )
    try:
        sampler = RunqueueSampler(busy.pid)
        sampler.start()
        time.sleep(0.5)
    finally:
        sampler.halt.set()
        sampler.join(2.0)
        busy.kill()
        busy.wait()
    mono, wait = sampler.arrays()
    assert mono.size >= 1
    assert np.all(np.diff(mono) > 0)
    assert np.all(np.diff(wait) > 0)  # kept only when it changed
    gone = RunqueueSampler(busy.pid)
    gone.run()  # returns at once for a dead process
    assert gone.arrays()[0].size == 0
