"""The arm link's configuration and its pure parts (no zenoh session)."""

from __future__ import annotations

import numpy as np
import pytest

from controller.arm_link import ArmLink, arm_scene
from controller.config import ControllerConfig, load_config
from controller.errors import ControllerError
from controller.model import RobotModel
from protocol.process.config import ConfigError
from protocol.world.cell import ARM_OBSTACLE_ID_BASE
from protocol.world.peer_table import obstacles_in_base
from protocol.world.robots import get_description
from protocol.world.scenario_file import load_cell
from robot_emulator.config import load_config as load_emulator_config
from robot_emulator.kinematics import capsule_segments_in_base

UR5E = get_description("ur5e")


def test_no_cell_no_link() -> None:
    assert ArmLink.from_config(ControllerConfig(), UR5E) is None


def test_a_cell_and_an_arm_make_a_link() -> None:
    config = load_config(
        sets=[
            ("cell_file", "two_arm_cell"),
            ("arm", "right"),
            ("arm_listen", "tcp/127.0.0.1:7450"),
            ("arm_connect", "tcp/127.0.0.1:7451"),
            ("avoid_arms", "false"),
        ],
    )
    link = ArmLink.from_config(config, UR5E)
    assert link is not None
    assert link.arm.name == "right" and not link.avoid
    assert link.listen == ("tcp/127.0.0.1:7450",)
    assert link.connect == ("tcp/127.0.0.1:7451",)
    assert link.publish_every == 5
    assert [p.arm.name for p in link.peers] == ["left"]
    link.close()  # never opened: nothing to do


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        ({"cell_file": "two_arm_cell"}, "controller.arm"),
        ({"arm": "left"}, "controller.arm"),
        ({"arm_publish_every": 0}, "controller.arm_publish_every"),
        ({"arm_connect": ("nope",)}, "controller.arm_connect"),
    ],
)
def test_bad_settings_name_the_key(overrides: dict[str, object], key: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(None, overrides)
    assert info.value.key == key


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        ({"cell_file": "two_arm_cell"}, "robot_emulator.arm"),
        ({"arm_truth_every": 0}, "robot_emulator.arm_truth_every"),
        ({"arm_listen": ("nope",)}, "robot_emulator.arm_connect"),
    ],
)
def test_bad_emulator_settings_name_the_key(
    overrides: dict[str, object], key: str
) -> None:
    with pytest.raises(ConfigError) as info:
        load_emulator_config(None, overrides)
    assert info.value.key == key


@pytest.mark.parametrize(
    ("cell", "arm", "match"),
    [("no_such_cell", "left", "no shipped cell"), ("two_arm_cell", "x", "no arm")],
)
def test_a_bad_cell_or_arm_is_a_controller_error(
    cell: str, arm: str, match: str
) -> None:
    config = ControllerConfig(cell_file=cell, arm=arm)
    with pytest.raises(ControllerError, match=match):
        ArmLink.from_config(config, UR5E)


def test_the_scene_matches_the_emulators_kinematics_in_the_world() -> None:
    cell = load_cell("two_arm_cell")
    left = cell.arms[0]
    q = np.array(left.scenario.q0)
    model = RobotModel.from_description(UR5E)
    model.update(q)
    scene = arm_scene(model, np.zeros(6), left, seq=3, stamp_ns=9, stopped=True)
    assert (scene.seq, scene.stamp_ns, scene.source) == (3, 9, "left:stopped")
    truth = capsule_segments_in_base(UR5E, q)
    for k, (o, (p0, p1, radius)) in enumerate(zip(scene.obstacles, truth, strict=True)):
        assert o.id == ARM_OBSTACLE_ID_BASE + k
        centre = left.base.point_to_world(tuple(0.5 * (p0 + p1)))
        assert np.allclose(o.position, centre, atol=1e-9)
        assert o.size[0] == radius
        assert o.velocity == (0.0, 0.0, 0.0)
    # In its own base frame the capsules are where the model has them.
    back = obstacles_in_base(scene, left.base)
    for o, (p0, p1, _r) in zip(back, truth, strict=True):
        assert np.allclose(o.position, 0.5 * (p0 + p1), atol=1e-9)
