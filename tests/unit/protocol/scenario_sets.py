"""The shipped comparison scenarios by robot, for the scenario tests.

``test_scenario.py`` checks that these and the paper's cases are all that
ships; ``test_comparison_scenarios.py`` (UR5e) and ``test_iiwa_scenarios.py``
check their geometry. They reach the elbow or block the path on purpose, so
``test_scenario.py``'s keep-clear tests leave them out.
"""

from __future__ import annotations

COMPARISON_UR5E = [
    "blocked_path",
    "elbow_approach",
    "elbow_axis_approach",
    "fast_crossing",
    "frozen_crossing",
    "pinch",
    "self_collision",
]
"""The UR5e comparison set."""
COMPARISON_IIWA7 = [
    "iiwa_blocked_path",
    "iiwa_elbow_approach",
    "iiwa_fast_crossing",
    "iiwa_frozen_crossing",
]
"""The iiwa 7 comparison set."""
