"""The live view's status panel (viewer.scene.status_markdown)."""

from __future__ import annotations

from protocol.wire.debug import DebugFrame
from viewer.scene import status_markdown


def _frame(arm: str, status: dict[str, float | bool | None]) -> DebugFrame:
    return DebugFrame(
        arm=arm,
        seq=1,
        stamp_ns=0,
        t=1.25,
        q=(0.0,) * 6,
        capsules=(),
        tcp=(0.0, 0.0, 0.0),
        reference=(0.0, 0.0, 0.0),
        status=status,
    )


def test_the_status_panel_shows_every_arm_and_says_unknowns() -> None:
    left = _frame("left", {"hz": 499.6, "blocked": True, "clearance_m": 0.0834})
    right = _frame("right", {"hz": 350.0, "clearance_m": None})
    text = status_markdown([left, right], "case2, 1 obstacles")
    assert "| | left | right |" in text
    assert "| loop [Hz] | 500 | 350 |" in text
    assert "| clearance [mm] | 83 | - |" in text
    assert "| blocked | **YES** | - |" in text
    assert "feed: case2, 1 obstacles" in text
