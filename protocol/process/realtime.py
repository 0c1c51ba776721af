"""Real-time scheduling for the 500 Hz processes: Linux ``SCHED_FIFO``, best effort.

A real UR controller runs its 500 Hz cycle on a real-time kernel, and so should
the PC side of the loop: under the default scheduler a busy neighbour (a build,
a second simulation, a browser) delays every wake-up by up to the scheduler's
time slice, and the loop misses its 2 ms deadline. With ``SCHED_FIFO`` a thread
runs as soon as it is ready, ahead of every ordinary (``SCHED_OTHER``) thread.

The emulator, the controller and the feed each ask for a priority at start
(their ``rt_priority`` setting; 0 is the ordinary scheduler). Asking can fail:
without root or ``CAP_SYS_NICE`` and with an ``rtprio`` limit of 0
(``ulimit -r``) the kernel refuses, and the process runs on, under the default
scheduler, saying so. Linux keeps 5 % of each second for ordinary threads
(``/proc/sys/kernel/sched_rt_runtime_us``), so a runaway real-time thread cannot
lock the machine.

The priority is set on every thread the process has (``/proc/self/task``) and
is inherited by the threads it starts later, zenoh's among them; the call
belongs at the start of ``main``, before sessions and sockets are opened.

The same call can pin the process to CPUs (their ``cpus`` setting, empty by
default: the kernel places them). On a machine with few cores, the emulator
on one core and the controller on another keep each one's caches warm and
stop them from preempting each other (``swerve run --pin``); the pinning is
set on every thread and inherited by later ones too. A CPU the process may
not use is refused in words, and the process runs on where the kernel puts it.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, replace

__all__ = [
    "MAX_PRIORITY",
    "Scheduling",
    "cpus_problem",
    "current_scheduling",
    "enter_realtime",
    "request_cpus",
    "request_realtime",
]

log = logging.getLogger(__name__)

MAX_PRIORITY = 99
"""Highest ``SCHED_FIFO`` priority Linux accepts (1 is the lowest)."""

_POLICY_NAMES = {
    getattr(os, "SCHED_OTHER", 0): "SCHED_OTHER",
    getattr(os, "SCHED_FIFO", 1): "SCHED_FIFO",
    getattr(os, "SCHED_RR", 2): "SCHED_RR",
}


@dataclass(frozen=True, slots=True)
class Scheduling:
    """How the calling thread is scheduled, and why it is not real-time if not.

    Attributes:
        policy: ``SCHED_FIFO``, ``SCHED_OTHER``, ... or ``unsupported``.
        priority: The real-time priority, 1-99; 0 for ordinary policies.
        requested: The priority asked for; 0 when none was.
        reason: Why the request failed, with the fix; empty when it did not.
        cpus: The CPUs the process may run on (empty where unknown).
        cpus_requested: The CPUs asked for; empty when none were.
        cpu_reason: Why the pinning failed; empty when it did not.
    """

    policy: str
    priority: int
    requested: int = 0
    reason: str = ""
    cpus: tuple[int, ...] = ()
    cpus_requested: tuple[int, ...] = ()
    cpu_reason: str = ""

    @property
    def realtime(self) -> bool:
        """True when the thread runs under a real-time policy."""
        return self.policy in ("SCHED_FIFO", "SCHED_RR")

    def describe(self) -> str:
        """One line for the log: ``SCHED_FIFO 80`` or the refusal and its fix."""
        if self.realtime:
            return f"{self.policy} priority {self.priority}"
        if self.reason:
            return f"{self.policy}: real-time priority {self.requested} {self.reason}"
        return self.policy

    def as_dict(self) -> dict[str, object]:
        """The fields for ``summary.json``."""
        return {
            "policy": self.policy,
            "priority": self.priority,
            "requested": self.requested,
            "reason": self.reason,
            "cpus": list(self.cpus),
            "cpus_requested": list(self.cpus_requested),
            "cpu_reason": self.cpu_reason,
        }


def _cpus_now() -> tuple[int, ...]:
    """The CPUs the calling thread may run on (empty where the OS cannot say)."""
    if not hasattr(os, "sched_getaffinity"):
        return ()
    return tuple(sorted(os.sched_getaffinity(0)))


def current_scheduling() -> Scheduling:
    """The calling thread's policy and priority (:func:`enter_realtime` adds CPUs)."""
    if not hasattr(os, "sched_getscheduler"):
        return Scheduling("unsupported", 0)
    policy = os.sched_getscheduler(0)
    priority = os.sched_getparam(0).sched_priority
    return Scheduling(_POLICY_NAMES.get(policy, f"policy {policy}"), priority)


def cpus_problem(cpus: tuple[int, ...]) -> str:
    """What is wrong with a ``cpus`` setting as written (empty: nothing)."""
    if any(c < 0 for c in cpus):
        return f"CPU numbers are >= 0, got {list(cpus)}"
    if len(set(cpus)) != len(cpus):
        return f"each CPU once, got {list(cpus)}"
    return ""


def request_cpus(cpus: tuple[int, ...]) -> str:
    """Pin every thread of this process to ``cpus`` (empty: leave it as it is).

    Args:
        cpus: CPU numbers, each one the process may use now.

    Returns:
        Why the pinning was refused, in words; empty when it was done.
    """
    if not cpus:
        return ""
    if not hasattr(os, "sched_setaffinity"):
        return "CPU pinning is not supported on this OS"
    allowed = os.sched_getaffinity(0)
    missing = sorted(set(cpus) - allowed)
    if missing:
        return (
            f"CPU {', '.join(map(str, missing))} is not available to this process "
            f"(it may use {', '.join(map(str, sorted(allowed)))}): check the cpus "
            "setting against nproc and the process's cgroup"
        )
    try:
        for tid in _thread_ids():
            try:
                os.sched_setaffinity(tid, cpus)
            except ProcessLookupError:
                continue  # the thread ended since the listing
    except OSError as exc:
        return f"pinning to CPUs {cpus} failed: {exc.strerror}"
    return ""


def _thread_ids() -> list[int]:
    """Every thread of this process (the calling one alone where /proc is missing)."""
    try:
        return [int(tid) for tid in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def request_realtime(priority: int) -> Scheduling:
    """Put every thread of this process under ``SCHED_FIFO`` at ``priority`` (or 0).

    Args:
        priority: 1-99 (higher runs first); 0 puts every thread under the
            ordinary scheduler (``SCHED_OTHER``), whatever it inherited.

    Returns:
        The scheduling now in force; when the kernel refused, the ordinary
        policy with the reason and the fix in ``reason``.

    Raises:
        ValueError: ``priority`` outside 0-99.
    """
    if not 0 <= priority <= MAX_PRIORITY:
        raise ValueError(f"real-time priority must be 0-{MAX_PRIORITY}, got {priority}")
    if not hasattr(os, "sched_setscheduler"):
        if priority == 0:
            return Scheduling("unsupported", 0)
        return Scheduling("unsupported", 0, priority, "is not supported on this OS")
    # 0 is the ordinary scheduler, set explicitly: a process started by a
    # real-time parent (a launcher, the test harness) would inherit its policy.
    policy = os.SCHED_FIFO if priority else os.SCHED_OTHER
    param = os.sched_param(priority)
    try:
        for tid in _thread_ids():
            try:
                os.sched_setscheduler(tid, policy, param)
            except ProcessLookupError:
                continue  # the thread ended since the listing
    except PermissionError:
        return Scheduling(
            current_scheduling().policy,
            0,
            priority,
            "was refused: run as root, grant CAP_SYS_NICE "
            "(setcap cap_sys_nice+ep on the interpreter) or raise the rtprio "
            "limit (/etc/security/limits.conf, ulimit -r)",
        )
    except OSError as exc:
        return Scheduling(
            current_scheduling().policy, 0, priority, f"failed: {exc.strerror}"
        )
    return replace(current_scheduling(), requested=priority)


def enter_realtime(
    priority: int, logger: logging.Logger | None = None, cpus: tuple[int, ...] = ()
) -> Scheduling:
    """:func:`request_realtime` and :func:`request_cpus`, each with a log line.

    A refusal is a warning, not an error: the process runs on, but a loaded
    machine will make it miss deadlines, and the user should know why.
    """
    cpu_reason = request_cpus(cpus)
    result = replace(
        request_realtime(priority),
        cpus=_cpus_now(),
        cpus_requested=cpus,
        cpu_reason=cpu_reason,
    )
    out = logger or log
    if cpu_reason:
        out.warning("cpus: %s; running where the kernel places it", cpu_reason)
    elif cpus:
        out.info("cpus: pinned to %s", ", ".join(map(str, result.cpus)))
    if result.realtime:
        out.info("scheduling: %s", result.describe())
    elif result.requested:
        out.warning(
            "scheduling: %s; deadlines will be missed when other work loads the "
            "cores (rt_priority = 0 runs under the ordinary scheduler)",
            result.describe(),
        )
    return result
