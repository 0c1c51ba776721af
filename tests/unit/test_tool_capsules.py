"""Tool capsules: on the flange, seen by the controller and by the emulator's truth."""

from __future__ import annotations

import numpy as np
import pytest

from controller.config import ControllerConfig
from controller.geometry import compute_scene
from controller.model import RobotModel
from protocol.process.config import ConfigError
from protocol.wire.obstacles import Obstacle, Shape
from protocol.world.robots import UR5E, with_tool
from robot_emulator.clearance import ClearanceMonitor
from robot_emulator.config import EmulatorConfig
from robot_emulator.kinematics import Kinematics

GRIPPER = ((0.0, 0.0, 0.0, 0.0, 0.0, 0.15, 0.04),)
"""A 150 mm gripper of radius 40 mm along the tool axis."""
Q = np.array([0.0, -1.9, 1.9, -1.57, -1.57, 0.0])


def _beyond_the_flange(model: RobotModel, distance: float) -> Obstacle:
    """A 20 mm sphere on the tool axis, ``distance`` past the flange."""
    model.update(Q)
    axis = model.tcp_rotation()[:, 2]
    centre = model.tcp_position() + distance * axis
    return Obstacle(7, Shape.SPHERE, tuple(centre.tolist()), size=(0.02,))


def test_a_tool_is_capsules_on_the_flange_frame() -> None:
    assert with_tool(UR5E, ()) is UR5E
    tooled = with_tool(UR5E, GRIPPER)
    tool = tooled.capsules[-1]
    assert tool.name == "tool_0" and tool.link == UR5E.dof
    assert tool.p1 == (0.0, 0.0, 0.15) and tool.radius == 0.04
    assert tooled.capsules[:-1] == UR5E.capsules
    with pytest.raises(ValueError, match="tool capsule 0: need 7 finite numbers"):
        with_tool(UR5E, [(0.0, 0.0, 0.0, 0.0, 0.0, 0.1)])
    with pytest.raises(ValueError, match="radius must be finite and > 0"):
        with_tool(UR5E, [(0.0, 0.0, 0.0, 0.0, 0.0, 0.1, 0.0)])


def test_the_controller_sees_an_obstacle_at_the_tool_the_bare_arm_misses() -> None:
    bare = RobotModel.from_description(UR5E)
    tooled = RobotModel.from_description(with_tool(UR5E, GRIPPER))
    sphere = _beyond_the_flange(bare, 0.17)  # 20 mm past the gripper's tip
    bare.update(Q)
    tooled.update(Q)
    bare_scene = compute_scene(bare, [sphere])
    tooled_scene = compute_scene(tooled, [sphere])
    assert bare_scene[bare_scene.argmin()].d > 0.1
    nearest = tooled_scene[tooled_scene.argmin()]
    assert tooled.capsule_names[nearest.capsule_index] == "tool_0"
    # The cap reaches 0.15 + 0.04, the sphere's surface begins at 0.17 - 0.02.
    assert nearest.d == pytest.approx(0.15 - 0.19, abs=1e-6)


def test_the_emulators_truth_includes_the_tool() -> None:
    description = with_tool(UR5E, GRIPPER)
    sphere = _beyond_the_flange(RobotModel.from_description(UR5E), 0.25)
    truth = ClearanceMonitor(description).update(
        Kinematics(description).capsule_segments_in_base(Q), [sphere]
    )
    assert truth.capsule_name == "tool_0"
    assert truth.min_distance_m == pytest.approx(0.25 - 0.02 - 0.15 - 0.04, abs=1e-6)


def test_both_processes_refuse_a_malformed_tool_by_key() -> None:
    bad = ((0.0, 0.0, 0.0, 0.1),)
    with pytest.raises(ConfigError, match=r"controller\.tool_capsules"):
        ControllerConfig(tool_capsules=bad)
    with pytest.raises(ConfigError, match=r"robot_emulator\.tool_capsules"):
        EmulatorConfig(tool_capsules=bad)
