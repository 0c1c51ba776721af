"""Cells (protocol/world/cell.py): loading, validation, frames, capsule obstacles."""

from __future__ import annotations

import math
import random
from pathlib import Path

import pytest

from protocol.wire.keys import arm_capsules_key, arm_truth_key
from protocol.wire.obstacles import Obstacle, ObstacleSchemaError, Shape
from protocol.world.cell import (
    ARM_OBSTACLE_ID_BASE,
    MAX_ARMS,
    MAX_CAPSULES_PER_ARM,
    BasePose,
    arm_obstacle_id,
    arm_source,
    capsule_obstacle,
    parse_arm_source,
    quaternion_multiply,
)
from protocol.world.scenario_file import CellError, load_cell, parse_cell

CELLS = Path(__file__).resolve().parents[3] / "protocol/world/scenarios/cells"
ARM = """
[[arms]]
name = "{name}"
scenario = "{scenario}"
base_position = [0.5, 0.0, 0.0]
base_rpy_deg = [0.0, 0.0, 90.0]
"""


def _cell(text: str) -> CellError:
    with pytest.raises(CellError) as info:
        parse_cell(text, source="t.toml", base_dir=CELLS)
    return info.value


def _two(extra: str = "") -> str:
    left = ARM.format(name="a", scenario="two_arm_left.toml")
    right = ARM.format(name="b", scenario="two_arm_right.toml")
    return extra + left + right


def _rotate_by_quaternion(
    q: tuple[float, float, float, float], v: tuple[float, float, float]
) -> tuple[float, float, float]:
    x, y, z, w = quaternion_multiply(
        quaternion_multiply(q, (v[0], v[1], v[2], 0.0)), (-q[0], -q[1], -q[2], q[3])
    )
    assert abs(w) < 1e-12
    return (x, y, z)


# ------------------------------------------------------------------ shipped
def test_the_shipped_cell_loads_by_name_and_by_path() -> None:
    cell = load_cell("two_arm_cell")
    assert cell.name == "two_arm_cell"
    assert [a.name for a in cell.arms] == ["left", "right"]
    assert [a.index for a in cell.arms] == [0, 1]
    assert cell.duration_s == 5.0
    assert "-0.090 m" in cell.description
    left, right = cell.arms
    assert left.base.position == (-0.55, 0.0, 0.0)
    assert left.base.rpy_deg == (0.0, 0.0, 180.0)
    assert right.base.position == (0.55, 0.0, 0.0)
    assert left.scenario.obstacles == right.scenario.obstacles == ()
    assert left.scenario_arg.endswith("cells/two_arm_left.toml")
    assert cell.peers("left") == (right,)
    assert cell.arm("right") is right
    assert load_cell(str(CELLS / "two_arm_cell.toml")) == cell


def test_the_arm_tasks_cross_the_middle_in_the_world_frame() -> None:
    """Both TCPs start 0.55 m in front of their bases, i.e. on the plane x = 0."""
    cell = load_cell("two_arm_cell")
    for arm, z, y0 in ((cell.arms[0], 0.50, -0.25), (cell.arms[1], 0.42, 0.25)):
        start = arm.scenario.task.start_position((-0.55, 0.25, z))
        end = arm.scenario.task.end_position(start)
        sx, sy, sz = arm.base.point_to_world(start)
        ex, ey, ez = arm.base.point_to_world(end)
        assert (sx, sy, sz) == pytest.approx((0.0, y0, z), abs=1e-12)
        assert (ex, ey, ez) == pytest.approx((0.0, -y0, z), abs=1e-12)


def test_an_unknown_arm_names_the_arms() -> None:
    cell = load_cell("two_arm_cell")
    with pytest.raises(KeyError, match="left, right"):
        cell.arm("middle")
    with pytest.raises(KeyError):
        cell.peers("middle")


def test_keys() -> None:
    assert arm_capsules_key("c", "left") == "swerve/c/arms/left/capsules"
    assert arm_truth_key("c", "left") == "swerve/c/arms/left/truth"
    for bad in ("", "a/b", "a*"):
        with pytest.raises(ValueError, match="arm name"):
            arm_capsules_key("c", bad)
    with pytest.raises(ValueError, match="cell name"):
        arm_truth_key("a/b", "left")


# ------------------------------------------------------------------ frames
def test_the_identity_pose_changes_nothing() -> None:
    pose = BasePose()
    assert pose.point_to_world((1.0, 2.0, 3.0)) == (1.0, 2.0, 3.0)
    assert pose.quaternion == (0.0, 0.0, 0.0, 1.0)


def test_yaw_180_turns_x_and_y() -> None:
    pose = BasePose((-0.55, 0.0, 0.0), (0.0, 0.0, 180.0))
    x, y, z = pose.point_to_world((-0.55, 0.25, 0.5))
    assert (x, y, z) == pytest.approx((0.0, -0.25, 0.5), abs=1e-12)
    assert pose.vector_to_world((1.0, 0.0, 0.0)) == pytest.approx(
        (-1.0, 0.0, 0.0), abs=1e-12
    )


def test_rpy_is_fixed_axes_x_then_y_then_z() -> None:
    """R = Rz(yaw) Ry(pitch) Rx(roll): roll 90 then yaw 90 maps y to z, z to -x."""
    pose = BasePose(rpy_deg=(90.0, 0.0, 90.0))
    assert pose.vector_to_world((0.0, 1.0, 0.0)) == pytest.approx(
        (0.0, 0.0, 1.0), abs=1e-12
    )
    assert pose.vector_to_world((0.0, 0.0, 1.0)) == pytest.approx(
        (1.0, 0.0, 0.0), abs=1e-12
    )
    pitch = BasePose(rpy_deg=(0.0, 90.0, 0.0))
    assert pitch.vector_to_world((1.0, 0.0, 0.0)) == pytest.approx(
        (0.0, 0.0, -1.0), abs=1e-12
    )


@pytest.mark.parametrize("seed", range(20))
def test_transforms_round_trip_and_agree(seed: int) -> None:
    rng = random.Random(seed)
    pose = BasePose(
        tuple(rng.uniform(-2, 2) for _ in range(3)),  # type: ignore[arg-type]
        tuple(rng.uniform(-180, 180) for _ in range(3)),  # type: ignore[arg-type]
    )
    p = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1))
    assert pose.point_to_base(pose.point_to_world(p)) == pytest.approx(p, abs=1e-12)
    assert pose.point_to_world(pose.point_to_base(p)) == pytest.approx(p, abs=1e-12)
    assert pose.vector_to_base(pose.vector_to_world(p)) == pytest.approx(p, abs=1e-12)
    # The quaternion and the matrix are the same rotation.
    assert _rotate_by_quaternion(pose.quaternion, p) == pytest.approx(
        pose.vector_to_world(p), abs=1e-12
    )
    assert math.fsum(c * c for c in pose.quaternion) == pytest.approx(1.0)
    q = quaternion_multiply(
        (math.sin(0.3), 0.0, 0.0, math.cos(0.3)),
        (0.0, math.sin(0.2), 0.0, math.cos(0.2)),
    )
    back = pose.quaternion_to_base(pose.quaternion_to_world(q))
    assert back == pytest.approx(q, abs=1e-12)
    # Turning an orientation turns the axes it carries.
    axis = _rotate_by_quaternion(pose.quaternion_to_world(q), (0.0, 0.0, 1.0))
    assert axis == pytest.approx(
        pose.vector_to_world(_rotate_by_quaternion(q, (0.0, 0.0, 1.0))), abs=1e-12
    )


def test_obstacles_round_trip_between_frames() -> None:
    pose = BasePose((0.3, -0.2, 0.1), (10.0, -20.0, 135.0))
    o = capsule_obstacle(7, (0.1, 0.2, 0.3), (0.4, 0.0, 0.5), 0.05, (0.1, 0.0, -0.2))
    world = pose.obstacle_to_world(o)
    assert world.id == 7 and world.shape is Shape.CAPSULE and world.size == o.size
    assert world.position == pytest.approx(pose.point_to_world(o.position))
    assert world.velocity == pytest.approx(pose.vector_to_world(o.velocity))
    back = pose.obstacle_to_base(world)
    assert back.position == pytest.approx(o.position, abs=1e-12)
    assert back.velocity == pytest.approx(o.velocity, abs=1e-12)
    assert back.orientation == pytest.approx(o.orientation, abs=1e-12)


def test_an_obstacle_turned_out_of_range_is_refused() -> None:
    far = BasePose((99.0, 0.0, 0.0))
    o = Obstacle(1, Shape.SPHERE, (99.0, 0.0, 0.0), size=(0.1,))
    with pytest.raises(ObstacleSchemaError):
        far.obstacle_to_world(o)


# ------------------------------------------------------------------ capsules
def test_a_capsule_obstacle_spans_its_segment() -> None:
    o = capsule_obstacle(3, (0.0, 0.0, 0.0), (0.0, 0.3, 0.4), 0.05, (1.0, 2.0, 3.0))
    assert o.shape is Shape.CAPSULE
    assert o.position == pytest.approx((0.0, 0.15, 0.2))
    assert o.size == pytest.approx((0.05, 0.25))
    assert o.velocity == (1.0, 2.0, 3.0)
    axis = _rotate_by_quaternion(o.orientation, (0.0, 0.0, 1.0))
    assert axis == pytest.approx((0.0, 0.6, 0.8), abs=1e-12)


def test_a_capsule_pointing_down_gets_a_half_turn() -> None:
    o = capsule_obstacle(3, (0.0, 0.0, 0.5), (0.0, 0.0, 0.1), 0.05)
    assert o.orientation == (1.0, 0.0, 0.0, 0.0)
    axis = _rotate_by_quaternion(o.orientation, (0.0, 0.0, 1.0))
    assert axis == pytest.approx((0.0, 0.0, -1.0))


def test_a_point_capsule_is_a_sphere() -> None:
    o = capsule_obstacle(3, (0.1, 0.2, 0.3), (0.1, 0.2, 0.3), 0.05)
    assert o.shape is Shape.SPHERE
    assert o.size == (0.05,)
    with pytest.raises(ObstacleSchemaError):
        capsule_obstacle(3, (math.nan, 0.0, 0.0), (0.1, 0.0, 0.0), 0.05)
    with pytest.raises(ObstacleSchemaError):
        capsule_obstacle(3, (0.0, 0.0, 0.0), (0.1, 0.0, 0.0), 0.0)


def test_arm_obstacle_ids() -> None:
    assert arm_obstacle_id(0, 0) == ARM_OBSTACLE_ID_BASE
    assert arm_obstacle_id(1, 2) == ARM_OBSTACLE_ID_BASE + MAX_CAPSULES_PER_ARM + 2
    assert arm_obstacle_id(MAX_ARMS - 1, MAX_CAPSULES_PER_ARM - 1) < 2**31
    for bad in ((-1, 0), (MAX_ARMS, 0), (0, -1), (0, MAX_CAPSULES_PER_ARM)):
        with pytest.raises(ValueError, match="index"):
            arm_obstacle_id(*bad)


def test_arm_sources() -> None:
    assert arm_source("left") == "left"
    assert arm_source("left", stopped=True) == "left:stopped"
    assert parse_arm_source("left:stopped") == ("left", True)
    assert parse_arm_source("left") == ("left", False)


# ------------------------------------------------------------------ validation
def test_a_minimal_cell_takes_defaults() -> None:
    text = '[[arms]]\nname = "solo"\nscenario = "case1"\n'
    cell = parse_cell(text)
    assert cell.name == "cell" and cell.description == ""
    assert cell.arms[0].base == BasePose()
    assert cell.peers("solo") == ()


def test_relative_scenarios_resolve_against_the_cell_file(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    scenario = (CELLS / "two_arm_left.toml").read_text()
    (tmp_path / "sub" / "mine.toml").write_text(scenario)
    path = tmp_path / "my_cell.toml"
    path.write_text('[[arms]]\nname = "a"\nscenario = "sub/mine.toml"\n')
    cell = load_cell(str(path))
    assert cell.name == "my_cell"
    assert cell.source_path == str(path)
    assert cell.arms[0].scenario_arg == str(tmp_path / "sub" / "mine.toml")
    absolute = tmp_path / "abs.toml"
    absolute.write_text(
        f'[[arms]]\nname = "a"\nscenario = "{CELLS}/two_arm_left.toml"\n'
    )
    assert load_cell(str(absolute)).arms[0].scenario.name == "two_arm_left"


@pytest.mark.parametrize(
    ("text", "key", "reason"),
    [
        ('name = "x"', "arms", "missing"),
        ("arms = []", "arms", "one or more"),
        ("arms = 3", "arms", "one or more"),
        ("arms = [1]", "arms[0]", "must be a table"),
        ('nmae = "x"\n' + _two(), "nmae", "did you mean 'name'"),
        ("colour = 1\n" + _two(), "colour", "unknown key"),
        ('name = "a b"\n' + _two(), "name", "zenoh key chunk"),
        ("name = 3\n" + _two(), "name", "must be a string"),
        ("description = 3\n" + _two(), "description", "must be a string"),
        ('[[arms]]\nscenario = "case1"', "arms[0].name", "missing"),
        ('[[arms]]\nname = "a"', "arms[0].scenario", "missing"),
        ('[[arms]]\nname = "a/b"\nscenario = "case1"', "arms[0].name", "key chunk"),
        ('[[arms]]\nname = ""\nscenario = "case1"', "arms[0].name", "key chunk"),
        ('[[arms]]\nname = "a"\nscenario = "case1"\nbase = 1', "arms[0].base", "known"),
        ('[[arms]]\nname = "a"\nscenario = 1', "arms[0].scenario", "string"),
        ('[[arms]]\nname = "a"\nscenario = "nope"', "arms[0].scenario", "no shipped"),
        ('[[arms]]\nname = "a"\nscenario = "case2"', "arms[0].scenario", "obstacles"),
        (
            '[[arms]]\nname = "a"\nscenario = "missing.toml"',
            "arms[0].scenario",
            "cannot read",
        ),
    ],
)
def test_errors_name_the_key(text: str, key: str, reason: str) -> None:
    error = _cell(text)
    assert error.key == key
    assert reason in error.reason
    assert str(error).startswith(f"t.toml: {key}: ")


def test_duplicate_arm_names_are_refused() -> None:
    text = ARM.format(name="a", scenario="case1") + ARM.format(
        name="a", scenario="case1"
    )
    error = _cell(text)
    assert error.key == "arms[1].name"
    assert "arms[0]" in error.reason


@pytest.mark.parametrize(
    ("value", "key", "reason"),
    [
        ("[1.0, 2.0]", "arms[0].base_position", "3 numbers"),
        ('"here"', "arms[0].base_position", "3 numbers"),
        ("[1.0, true, 2.0]", "arms[0].base_position[1]", "must be a number"),
        ('[1.0, "x", 2.0]', "arms[0].base_position[1]", "must be a number"),
        ("[1.0, 2.0, 200.0]", "arms[0].base_position[2]", "within ±100 m"),
        ("[1.0, 2.0, nan]", "arms[0].base_position[2]", "finite"),
    ],
)
def test_bad_base_positions(value: str, key: str, reason: str) -> None:
    text = f'[[arms]]\nname = "a"\nscenario = "case1"\nbase_position = {value}\n'
    error = _cell(text)
    assert (error.key, reason in error.reason) == (key, True)


def test_bad_base_angles() -> None:
    text = '[[arms]]\nname = "a"\nscenario = "case1"\nbase_rpy_deg = [0, 0, 400]\n'
    error = _cell(text)
    assert error.key == "arms[0].base_rpy_deg[2]"
    assert "±360 deg" in error.reason


def test_too_many_arms() -> None:
    text = "".join(
        ARM.format(name=f"a{i}", scenario="case1") for i in range(MAX_ARMS + 1)
    )
    error = _cell(text)
    assert error.key == "arms" and "exceed" in error.reason


def test_whole_file_errors(tmp_path: Path) -> None:
    with pytest.raises(CellError, match="not valid TOML") as info:
        parse_cell("[[arms", source="t.toml")
    assert info.value.key is None
    with pytest.raises(CellError, match="no shipped cell"):
        load_cell("no_such_cell")
    with pytest.raises(CellError, match="cannot read"):
        load_cell(str(tmp_path / "missing.toml"))
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b"\xff\xfe")
    with pytest.raises(CellError, match="not UTF-8"):
        load_cell(str(bad))
