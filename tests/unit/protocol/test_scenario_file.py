"""Scenario files (protocol/world/scenario_file.py): errors name the file and key."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from protocol.world.scenario import (
    PeriodicMotion,
    Profile,
    Task,
    TaskKind,
)
from protocol.world.scenario_file import (
    ScenarioError,
    list_scenarios,
    load_scenario,
    parse_scenario,
)

# ------------------------------------------------------------------ loading errors
VALID = """\
q0 = [0.0, -1.9, 1.9, -1.57, -1.57, 0.0]
duration_s = 5.0
{top}
[task]
{task}
{obstacles}
"""
LINE = 'kind = "line"\noffset = [0.0, 0.6, 0.0]'
SPHERE = """
[[obstacles]]
id = 1
shape = "sphere"
radius = 0.05
motion = "static"
position = [-0.35, 0.17, 0.44]
"""
WAYPOINTS = """
[[obstacles]]
id = 1
shape = "sphere"
radius = 0.05
motion = "waypoints"
points = [[0.0, 0.0, 0.5], [0.1, 0.0, 0.5]]
speed = 0.1
"""
PERIODIC = """
[[obstacles]]
id = 1
shape = "sphere"
radius = 0.05
motion = "periodic"
centre = [-0.4, 0.0, 0.4]
amplitude = [0.0, 0.1, 0.0]
period_s = 2.0
"""


def make(
    top: str = "",
    task: str = LINE,
    obstacles: str = SPHERE,
    replace: dict[str, str] | None = None,
) -> str:
    text = VALID.format(top=top, task=task, obstacles=obstacles)
    for old, new in (replace or {}).items():
        assert old in text, old
        text = text.replace(old, new)
    return text


def test_the_error_template_is_valid() -> None:
    for obstacles in (SPHERE, WAYPOINTS, PERIODIC):
        parse_scenario(make(obstacles=obstacles))


BAD: list[tuple[str, str, str | None, str]] = [
    ("not toml", "q0 = [", None, "not valid TOML"),
    (
        "unknown top key",
        make(top="durration_s = 4.0"),
        "durration_s",
        "did you mean 'duration_s'",
    ),
    (
        "missing q0",
        make(replace={"q0 = [0.0, -1.9, 1.9, -1.57, -1.57, 0.0]\n": ""}),
        "q0",
        "missing",
    ),
    ("q0 length", make(replace={"-1.57, 0.0]": "-1.57]"}), "q0", "the ur5e has 6"),
    ("q0 not numbers", make(replace={"[0.0, -1.9,": '["a", -1.9,'}), "q0[0]", "number"),
    ("q0 bool", make(replace={"[0.0, -1.9,": "[true, -1.9,"}), "q0[0]", "number"),
    ("q0 nan", make(replace={"[0.0, -1.9,": "[nan, -1.9,"}), "q0[0]", "finite"),
    (
        "q0 not an array",
        make(replace={"q0 = [0.0, -1.9, 1.9, -1.57, -1.57, 0.0]": "q0 = 0.0"}),
        "q0",
        "array",
    ),
    (
        "q0 past limit",
        make(replace={"[0.0, -1.9,": "[7.0, -1.9,"}),
        "q0[0]",
        "outside the limits",
    ),
    (
        "missing duration",
        make(replace={"duration_s = 5.0\n": ""}),
        "duration_s",
        "missing",
    ),
    (
        "zero duration",
        make(replace={"duration_s = 5.0": "duration_s = 0.0"}),
        "duration_s",
        "> 0",
    ),
    (
        "inf duration",
        make(replace={"duration_s = 5.0": "duration_s = inf"}),
        "duration_s",
        "finite",
    ),
    ("rate too high", make(top="feed_rate_hz = 1000.0"), "feed_rate_hz", "<= 500"),
    ("rate too low", make(top="feed_rate_hz = 0.5"), "feed_rate_hz", ">= 1"),
    (
        "freeze after the end",
        make(top="feed_freeze = [5.0, 1.0]"),
        "feed_freeze",
        "at_s",
    ),
    (
        "freeze of no time",
        make(top="feed_freeze = [1.0, 0.0]"),
        "feed_freeze",
        "for_s > 0",
    ),
    (
        "freeze of one number",
        make(top="feed_freeze = [1.0]"),
        "feed_freeze",
        "2 numbers",
    ),
    (
        "unknown robot",
        make(top='robot = "ur10"'),
        "robot",
        "no robot description named 'ur10'",
    ),
    ("name not a string", make(top="name = 3"), "name", "string"),
    ("name too long", make(top=f'name = "{"x" * 65}"'), "name", "1 to 64"),
    ("description not a string", make(top="description = 1"), "description", "string"),
    (
        "task not a table",
        make(top="task = 3", task="", replace={"[task]\n": ""}),
        "task",
        "table",
    ),
    (
        "task without kind",
        make(task="offset = [0.0, 0.6, 0.0]"),
        "task.kind",
        "missing",
    ),
    ("unknown task kind", make(task='kind = "circle"'), "task.kind", '"line", "hold"'),
    (
        "line end and offset",
        make(task=LINE + "\nend = [0.0, 0.0, 0.5]"),
        "task.end",
        "exactly one",
    ),
    ("line without end", make(task='kind = "line"'), "task.end", "exactly one"),
    (
        "zero offset",
        make(task='kind = "line"\noffset = [0.0, 0.0, 0.0]'),
        "task.offset",
        "zero length",
    ),
    (
        "zero-length absolute line",
        make(task='kind = "line"\nstart = [0.0, 0.0, 0.5]\nend = [0.0, 0.0, 0.5]'),
        "task.end",
        "zero length",
    ),
    (
        "bad start string",
        make(task=LINE + '\nstart = "home"'),
        "task.start",
        '"start" or [x, y, z]',
    ),
    (
        "start of two numbers",
        make(task=LINE + "\nstart = [0.0, 0.5]"),
        "task.start",
        "3 numbers",
    ),
    (
        "unknown profile",
        make(task=LINE + '\nprofile = "cubic"'),
        "task.profile",
        '"quintic", "linear"',
    ),
    (
        "negative line duration",
        make(task=LINE + "\nduration_s = -1.0"),
        "task.duration_s",
        "> 0",
    ),
    (
        "unknown task key",
        make(task=LINE + "\nspeed = 0.1"),
        "task.speed",
        "unknown key",
    ),
    (
        "hold with offset",
        make(task='kind = "hold"\noffset = [0.0, 0.1, 0.0]'),
        "task.offset",
        "unknown key",
    ),
    (
        "hold position",
        make(task='kind = "hold"\nposition = [1.0, 2.0]'),
        "task.position",
        "3 numbers",
    ),
    (
        "obstacles not an array",
        make(top="obstacles = 3", obstacles=""),
        "obstacles",
        "array of tables",
    ),
    (
        "obstacle not a table",
        make(top="obstacles = [3]", obstacles=""),
        "obstacles[0]",
        "table",
    ),
    ("missing id", make(replace={"id = 1\n": ""}), "obstacles[0].id", "missing"),
    (
        "negative id",
        make(replace={"id = 1": "id = -1"}),
        "obstacles[0].id",
        "[0, 2147483648)",
    ),
    ("float id", make(replace={"id = 1": "id = 1.5"}), "obstacles[0].id", "integer"),
    ("bool id", make(replace={"id = 1": "id = true"}), "obstacles[0].id", "integer"),
    (
        "duplicate id",
        make(obstacles=SPHERE + SPHERE),
        "obstacles[1].id",
        "already used by obstacles[0]",
    ),
    (
        "unknown shape",
        make(replace={'"sphere"': '"cone"'}),
        "obstacles[0].shape",
        '"sphere", "capsule", "box"',
    ),
    (
        "missing shape",
        make(replace={'shape = "sphere"\n': ""}),
        "obstacles[0].shape",
        "missing",
    ),
    (
        "zero radius",
        make(replace={"radius = 0.05": "radius = 0.0"}),
        "obstacles[0].radius",
        "> 0",
    ),
    (
        "missing radius",
        make(replace={"radius = 0.05\n": ""}),
        "obstacles[0].radius",
        "missing",
    ),
    (
        "capsule without half_length",
        make(replace={'"sphere"': '"capsule"'}),
        "obstacles[0].half_length",
        "missing",
    ),
    (
        "box with a radius",
        make(replace={'"sphere"': '"box"'}),
        "obstacles[0].radius",
        "unknown key",
    ),
    (
        "size as a string",
        make(replace={"radius = 0.05": 'radius = "5 cm"'}),
        "obstacles[0].radius",
        "number",
    ),
    (
        "huge size",
        make(replace={"radius = 0.05": "radius = 500.0"}),
        "obstacles[0].radius",
        "<= 100",
    ),
    (
        "non-unit quaternion",
        make(
            replace={
                "radius = 0.05": "radius = 0.05\norientation = [0.0, 0.0, 1.0, 1.0]"
            }
        ),
        "obstacles[0].orientation",
        "unit quaternion",
    ),
    (
        "three-number quaternion",
        make(replace={"radius = 0.05": "radius = 0.05\norientation = [0.0, 0.0, 1.0]"}),
        "obstacles[0].orientation",
        "4 numbers",
    ),
    (
        "missing motion",
        make(replace={'motion = "static"\n': ""}),
        "obstacles[0].motion",
        "missing",
    ),
    (
        "unknown motion",
        make(replace={'"static"': '"teleport"'}),
        "obstacles[0].motion",
        '"static", "waypoints", "periodic"',
    ),
    (
        "static without position",
        make(replace={"position = [-0.35, 0.17, 0.44]\n": ""}),
        "obstacles[0].position",
        "missing",
    ),
    (
        "position of two",
        make(replace={"[-0.35, 0.17, 0.44]": "[-0.35, 0.17]"}),
        "obstacles[0].position",
        "3 numbers",
    ),
    (
        "position far away",
        make(replace={"[-0.35, 0.17, 0.44]": "[-350.0, 0.17, 0.44]"}),
        "obstacles[0].position[0]",
        "beyond 100 m",
    ),
    (
        "position nan",
        make(replace={"[-0.35, 0.17, 0.44]": "[-0.35, nan, 0.44]"}),
        "obstacles[0].position[1]",
        "finite",
    ),
    (
        "static with a speed",
        make(replace={"position = [": "speed = 1.0\nposition = ["}),
        "obstacles[0].speed",
        "unknown key",
    ),
    (
        "zero speed",
        make(obstacles=WAYPOINTS.replace("speed = 0.1", "speed = 0.0")),
        "obstacles[0].speed",
        "> 0",
    ),
    (
        "negative speed",
        make(obstacles=WAYPOINTS.replace("speed = 0.1", "speed = -0.1")),
        "obstacles[0].speed",
        "> 0",
    ),
    (
        "missing speed",
        make(obstacles=WAYPOINTS.replace("speed = 0.1\n", "")),
        "obstacles[0].speed",
        "missing",
    ),
    (
        "one point",
        make(obstacles=WAYPOINTS.replace(", [0.1, 0.0, 0.5]]", "]")),
        "obstacles[0].points",
        "at least two",
    ),
    (
        "points not an array",
        make(
            obstacles=WAYPOINTS.replace(
                "points = [[0.0, 0.0, 0.5], [0.1, 0.0, 0.5]]", "points = 3"
            )
        ),
        "obstacles[0].points",
        "at least two",
    ),
    (
        "repeated point",
        make(obstacles=WAYPOINTS.replace("[0.1, 0.0, 0.5]", "[0.0, 0.0, 0.5]")),
        "obstacles[0].points[1]",
        "repeats",
    ),
    (
        "bad point",
        make(obstacles=WAYPOINTS.replace("[0.1, 0.0, 0.5]", "[0.1, 0.0]")),
        "obstacles[0].points[1]",
        "3 numbers",
    ),
    (
        "loop and ping_pong",
        make(obstacles=WAYPOINTS + "loop = true\nping_pong = true\n"),
        "obstacles[0].ping_pong",
        "exclude",
    ),
    (
        "loop not a bool",
        make(obstacles=WAYPOINTS + "loop = 1\n"),
        "obstacles[0].loop",
        "true or false",
    ),
    (
        "negative start time",
        make(obstacles=WAYPOINTS + "start_time_s = -1.0\n"),
        "obstacles[0].start_time_s",
        ">= 0",
    ),
    (
        "zero period",
        make(obstacles=PERIODIC.replace("period_s = 2.0", "period_s = 0.0")),
        "obstacles[0].period_s",
        "> 0",
    ),
    (
        "missing period",
        make(obstacles=PERIODIC.replace("period_s = 2.0\n", "")),
        "obstacles[0].period_s",
        "missing",
    ),
    (
        "amplitude of two",
        make(obstacles=PERIODIC.replace("[0.0, 0.1, 0.0]", "[0.0, 0.1]")),
        "obstacles[0].amplitude",
        "3 numbers",
    ),
    (
        "center spelled the US way",
        make(obstacles=PERIODIC.replace("centre", "center")),
        "obstacles[0].center",
        "did you mean 'centre'",
    ),
    (
        "phase of two",
        make(obstacles=PERIODIC + "phase = [0.0, 1.0]\n"),
        "obstacles[0].phase",
        "3 numbers",
    ),
    (
        "phase a string",
        make(obstacles=PERIODIC + 'phase = "quarter"\n'),
        "obstacles[0].phase",
        "number",
    ),
    (
        "amplitude out of range",
        make(obstacles=PERIODIC.replace("[0.0, 0.1, 0.0]", "[0.0, 0.0, 99.9]")),
        "obstacles[0].amplitude[2]",
        "beyond 100 m",
    ),
    (
        "absurd speed",
        make(obstacles=PERIODIC.replace("period_s = 2.0", "period_s = 0.001")),
        "obstacles[0].period_s",
        "m/s",
    ),
]


@pytest.mark.parametrize(
    ("text", "key", "reason"),
    [pytest.param(text, key, reason, id=name) for name, text, key, reason in BAD],
)
def test_bad_files_name_file_and_key(
    tmp_path: Path, text: str, key: str | None, reason: str
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(path))
    error = info.value
    assert isinstance(error, ValueError)
    assert error.source == str(path)
    assert error.key == key
    assert str(path) in str(error)
    if key is not None:
        assert f": {key}: " in str(error)
    assert reason in error.reason, error.reason


def test_unknown_shipped_name_lists_the_shipped_ones() -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario("case9")
    assert info.value.key is None
    assert ", ".join(list_scenarios()) in str(info.value)
    assert "case1, case2, case3" in str(info.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(str(tmp_path / "nope.toml"))


def test_not_utf8(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'description = "caf\xe9"\n')
    with pytest.raises(ScenarioError, match="not UTF-8"):
        load_scenario(str(path))


def test_defaults_and_name_from_the_file(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text("q0 = [0.0, -1.9, 1.9, -1.57, -1.57, 0.0]\nduration_s = 3\n")
    scenario = load_scenario(str(path))
    assert scenario.name == "mine"
    assert scenario.description == ""
    assert scenario.robot == "ur5e"
    assert scenario.duration_s == 3.0
    assert scenario.feed_rate_hz == 100.0
    assert scenario.feed_freeze is None
    assert scenario.task == Task(TaskKind.HOLD, 3.0)
    assert scenario.obstacles == ()
    assert scenario.obstacles_at(1.0) == ()
    named = parse_scenario(make(top='name = "other"\nrobot = "UR5e"'))
    assert named.name == "other"
    frozen = parse_scenario(make(top="feed_freeze = [1.5, 0.5]"))
    assert frozen.feed_freeze == (1.5, 0.5)
    assert named.robot == "ur5e"
    assert named.source_path is None


def test_orientation_is_normalised() -> None:
    text = make(
        replace={
            "radius = 0.05": "radius = 0.05\norientation = [0.0, 0.0, 0.7071, 0.7071]"
        }
    )
    (spec,) = parse_scenario(text).obstacles
    assert math.fsum(q * q for q in spec.orientation) == pytest.approx(1.0, abs=1e-12)
    assert spec.at(0.0).orientation == spec.orientation


def test_scalar_phase_applies_to_every_axis() -> None:
    (spec,) = parse_scenario(make(obstacles=PERIODIC + "phase = 0.5\n")).obstacles
    assert isinstance(spec.motion, PeriodicMotion)
    assert spec.motion.phase == (0.5, 0.5, 0.5)


def test_file_start_position_and_absolute_end() -> None:
    text = make(
        task='kind = "line"\nstart = [-0.4, 0.0, 0.4]\nend = [-0.4, 0.3, 0.4]\n'
        'profile = "linear"\nduration_s = 3.0'
    )
    task = parse_scenario(text).task
    assert task == Task(
        TaskKind.LINE, 3.0, (-0.4, 0.0, 0.4), (-0.4, 0.3, 0.4), None, Profile.LINEAR
    )
    hold = parse_scenario(make(task='kind = "hold"\nposition = [-0.4, 0.0, 0.4]')).task
    assert hold == Task(TaskKind.HOLD, 5.0, start=(-0.4, 0.0, 0.4))
