"""A tool on the flange, end to end: both processes carry it, the run stays clear.

Case 2 with a 120 mm gripper (radius 40 mm) along the tool axis on the
emulator (its ground truth) and the controller (its distance scene and safety
layer): the arm passes the sphere with the gripper clear of it.
"""

from __future__ import annotations

from pathlib import Path

from tests.support.cell import CASE2, Cell
from tests.support.processes import EmulatorProcess

GRIPPER = "tool_capsules=[[0.0, 0.0, 0.0, 0.0, 0.0, 0.12, 0.04]]"


def test_case2_with_a_gripper_keeps_the_gripper_clear(tmp_path: Path) -> None:
    with EmulatorProcess([*CASE2, "--set", GRIPPER]) as emu:
        cell = Cell(tmp_path, emu)
        try:
            controller = cell.start_controller("--set", GRIPPER)
            assert controller.wait(60.0) == 0, controller.text()
        finally:
            cell.close()
        assert emu.stop() == 0
        truth = emu.summary()
    s = cell.summary()
    assert s["config"]["controller"]["tool_capsules"] == [
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.12, 0.04]
    ]
    assert s["goal_reached"], s["final_position_error_m"]
    assert truth["contacts"] == 0 and truth["self_contacts"] == 0, truth
    assert truth["min_clearance_m"] > 0.0
    print(  # noqa: T201
        f"\nmin clearance {truth['min_clearance_m'] * 1e3:.1f} mm at "
        f"{truth['min_clearance_capsule']}"
    )
