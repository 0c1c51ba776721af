"""Whether the host gave a run its time: the witness for rate and lateness bounds.

This machine is a 2-vCPU VM whose host deschedules the vCPUs now and then, at
any guest priority (docs/testing.md: once 31 % of the CPU time for two
minutes, the emulator missing a third of its cycles while the controller's own
compute stayed at 0.7-1.1 ms). A bound on a rate or on late commands then
measures the host, not swerve. The emulator is the witness: it is the
highest-priority process of a run and counts every 2 ms tick it could not
serve on time (``missed_ticks``). Where it missed more than
:data:`ROBOT_MISSED_SHARE` of its ticks, the host took the time, and the tests
judge only what does not depend on it (counts that must match, the
controller's own cycle time).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["ROBOT_MISSED_SHARE", "host_kept_time"]

ROBOT_MISSED_SHARE = 0.05
"""Above this share of the emulator's own ticks missed, the host took them."""


def host_kept_time(summary: Mapping[str, Any]) -> bool:
    """True when the emulator kept its 2 ms cycle through the run.

    Args:
        summary: A run's ``summary.json`` (``robot_ticks``,
            ``robot_missed_ticks``) or the emulator's own summary (``ticks``,
            ``missed_ticks``).
    """
    if "robot_ticks" in summary:
        ticks, missed = summary["robot_ticks"], summary["robot_missed_ticks"]
    else:
        ticks, missed = summary["ticks"], summary["missed_ticks"]
    return bool(missed <= ROBOT_MISSED_SHARE * (ticks + missed))
