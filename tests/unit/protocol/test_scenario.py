"""Scenarios (protocol/world/scenario.py): shipped files, motions, tasks, cases."""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.wire.obstacles import Scene, Shape, decode_scene, encode_scene
from protocol.world.robots import get_description
from protocol.world.scenario import (
    MotionKind,
    ObstacleSpec,
    PeriodicMotion,
    Profile,
    Scenario,
    StaticMotion,
    Task,
    TaskKind,
    WaypointMotion,
)
from protocol.world.scenario_file import (
    list_scenarios,
    load_scenario,
    parse_scenario,
)
from robot_emulator.kinematics import capsule_segments_in_base, tcp_pose
from tests.unit.protocol.scenario_sets import COMPARISON_IIWA7, COMPARISON_UR5E

Vec3 = tuple[float, float, float]
SHIPPED = ["case1", "case2", "case3", "iiwa_case2", "iiwa_case3", "moving_crowd"]
ROBOT_OF = {"iiwa_case2": "iiwa7", "iiwa_case3": "iiwa7"}
"""Shipped scenarios for a robot other than the UR5e."""
FIXED_CAPSULES = {
    "ur5e": {"base", "shoulder", "upper_arm", "elbow"},
    "iiwa7": {"base", "link_1", "shoulder", "link_2", "link_3", "elbow"},
}
"""Capsules up to the elbow, which no shipped obstacle may reach at q0."""
FORMAT_MD = Path(__file__).resolve().parents[3] / "protocol/world/scenarios/FORMAT.md"
FD_STEP_S = 1e-6


def start_tcp(scenario: Scenario) -> Vec3:
    """The TCP position at q0 [m], base frame (what a controller computes)."""
    x, y, z = tcp_pose(get_description(scenario.robot), scenario.q0)[:3]
    return (float(x), float(y), float(z))


def finite_difference(
    f: Callable[[float], tuple[Vec3, Vec3]], t: float, h: float = FD_STEP_S
) -> np.ndarray:
    difference: np.ndarray = np.array(f(t + h)[0]) - np.array(f(t - h)[0])
    derivative: np.ndarray = difference / (2 * h)
    return derivative


def point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Distance from p to segment ab [m] and the segment parameter of the foot."""
    d = b - a
    s = float(np.clip((p - a) @ d / (d @ d), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + s * d))), s


# ------------------------------------------------------------------ shipped files
def test_list_scenarios_names_the_shipped_files() -> None:
    assert list_scenarios() == sorted([*SHIPPED, *COMPARISON_UR5E, *COMPARISON_IIWA7])


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_file_parses(name: str) -> None:
    scenario = load_scenario(name)
    assert scenario.name == name
    assert scenario.robot == ROBOT_OF.get(name, "ur5e")
    assert len(scenario.q0) == get_description(scenario.robot).dof
    assert scenario.duration_s > 0
    assert scenario.feed_rate_hz == 100.0
    assert scenario.source_path is not None
    assert scenario.source_path.endswith(f"{name}.toml")
    assert "upright" in scenario.description
    by_path = load_scenario(scenario.source_path)
    assert by_path == scenario
    for t in np.linspace(-1.0, scenario.duration_s + 1.0, 57):
        obstacles = scenario.obstacles_at(float(t))
        assert [o.id for o in obstacles] == [s.id for s in scenario.obstacles]
        scene = Scene(0, 1, float(t), obstacles, scenario.name)
        assert decode_scene(encode_scene(scene)) == scene


@pytest.mark.parametrize("name", SHIPPED)
def test_descriptions_state_the_tcp_at_q0(name: str) -> None:
    """The absolute coordinates in each description follow from q0."""
    scenario = load_scenario(name)
    x, y, z = start_tcp(scenario)
    assert f"({x:.4f}, {y:.4f}, {z:.4f})" in scenario.description


@pytest.mark.parametrize("name", SHIPPED)
def test_obstacles_keep_clear_of_the_base_and_arm_at_q0(name: str) -> None:
    """Obstacles may reach the wrist and TCP, never the base, shoulder or upper arm."""
    scenario = load_scenario(name)
    robot = get_description(scenario.robot)
    segments = capsule_segments_in_base(robot, scenario.q0)
    names = [c.name for c in robot.capsules]
    fixed = [
        s
        for s, n in zip(segments, names, strict=True)
        if n in FIXED_CAPSULES[robot.name]
    ]
    for t in np.arange(0.0, min(scenario.duration_s, 60.0), 0.05):
        for o in scenario.obstacles_at(float(t)):
            bound = math.hypot(*o.size)
            if o.shape is Shape.CAPSULE:
                bound = o.size[0] + o.size[1]
            for p0, p1, radius in fixed:
                d, _ = point_segment(np.array(o.position), p0, p1)
                assert d > radius + bound, (name, o.id, t)


def test_case1_is_a_clear_straight_line() -> None:
    scenario = load_scenario("case1")
    assert scenario.obstacles == ()
    task = scenario.task
    assert task.kind is TaskKind.LINE
    assert task.profile is Profile.QUINTIC
    assert task.duration_s == scenario.duration_s == 5.0
    start = start_tcp(scenario)
    length = float(np.linalg.norm(np.subtract(task.end_position(start), start)))
    assert length == pytest.approx(0.6)


def test_case2_sphere_sits_just_off_the_line_midway() -> None:
    scenario = load_scenario("case2")
    task = scenario.task
    start = np.array(start_tcp(scenario))
    end = np.array(task.end_position(tuple(start)))
    assert float(np.linalg.norm(end - start)) / task.duration_s == pytest.approx(0.12)
    (sphere,) = scenario.obstacles
    assert sphere.shape is Shape.SPHERE
    assert isinstance(sphere.motion, StaticMotion)
    radius = sphere.size[0]
    assert radius == pytest.approx(0.05)
    centre = np.array(sphere.motion.position)
    distance, s = point_segment(centre, start, end)
    assert distance < 0.03  # on the path, slightly off it
    assert distance > 0.005  # but not exactly on it: a preferred side
    assert distance < radius  # the TCP would go through it
    assert 0.3 < s < 0.7  # midway, not at an end
    assert centre[2] < start[2]  # below the line: avoidance goes up
    assert all(o.velocity == (0.0, 0.0, 0.0) for o in scenario.obstacles_at(2.0))


def test_case3_sphere_crosses_the_held_tcp_at_011_mps() -> None:
    scenario = load_scenario("case3")
    assert scenario.task.kind is TaskKind.HOLD
    held = np.array(start_tcp(scenario))
    reference = scenario.task.reference(2.5, tuple(held))
    assert np.allclose(reference.position, held)
    assert reference.linear_velocity == (0.0, 0.0, 0.0)
    (sphere,) = scenario.obstacles
    assert isinstance(sphere.motion, WaypointMotion)
    times = np.arange(0.0, scenario.duration_s, 0.001)
    states = [scenario.obstacles_at(float(t))[0] for t in times]
    speeds = [o.speed for o in states]
    assert speeds == pytest.approx([0.11] * len(speeds))
    distances = [float(np.linalg.norm(np.array(o.position) - held)) for o in states]
    closest = int(np.argmin(distances))
    assert distances[closest] < 0.06
    assert distances[closest] > sphere.size[0] * 0.5  # grazes, is not centred on it
    assert times[closest] == pytest.approx(scenario.duration_s / 2, abs=0.05)
    assert distances[0] > 0.25  # starts outside the paper's r_sup + radius
    assert scenario.obstacles_at(scenario.duration_s + 1)[0].speed == 0.0


def test_moving_crowd_has_every_shape_and_motion() -> None:
    scenario = load_scenario("moving_crowd")
    assert len(scenario.obstacles) >= 5
    assert {o.shape for o in scenario.obstacles} == set(Shape)
    kinds = {type(o.motion) for o in scenario.obstacles}
    assert kinds == {WaypointMotion, PeriodicMotion}
    waypoint_motions = [
        o.motion for o in scenario.obstacles if isinstance(o.motion, WaypointMotion)
    ]
    assert any(m.loop for m in waypoint_motions)
    assert any(m.ping_pong for m in waypoint_motions)
    for spec in scenario.obstacles:
        assert any(spec.at(t).speed > 0 for t in np.arange(0, 60, 0.5))
    late = scenario.obstacles_at(scenario.duration_s - 0.01)
    assert len(late) == len(scenario.obstacles)


def test_format_md_example_parses() -> None:
    text = FORMAT_MD.read_text(encoding="utf-8")
    section = text.split("## A complete example", 1)[1]
    block = re.search(r"```toml\n(.*?)```", section, re.S)
    assert block is not None
    scenario = parse_scenario(block.group(1), source="FORMAT.md", default_name="x")
    assert scenario.obstacles[0].shape is Shape.BOX
    assert scenario.task.duration_s == 6.0


# ------------------------------------------------------------------ motions
def test_static_motion() -> None:
    motion = StaticMotion((0.1, 0.2, 0.3))
    for t in (-1.0, 0.0, 3.0, 1e6):
        assert motion.state_at(t) == ((0.1, 0.2, 0.3), (0.0, 0.0, 0.0))


@pytest.mark.parametrize("t", [math.nan, math.inf, -math.inf])
def test_non_finite_time_is_refused(t: float) -> None:
    with pytest.raises(ValueError, match="finite"):
        StaticMotion((0.0, 0.0, 0.0)).state_at(t)
    with pytest.raises(ValueError, match="finite"):
        load_scenario("case1").task.reference(t, (0.0, 0.0, 0.0))


SQUARE = ((0.0, 0.0, 0.5), (0.2, 0.0, 0.5), (0.2, 0.1, 0.5))


def test_waypoints_run_at_speed_and_stop() -> None:
    motion = WaypointMotion(SQUARE, speed=0.1, start_time_s=1.0)
    assert motion.length == pytest.approx(0.3)
    assert not motion.repeats
    assert motion.state_at(-5.0) == (SQUARE[0], (0.0, 0.0, 0.0))
    assert motion.state_at(0.5) == (SQUARE[0], (0.0, 0.0, 0.0))
    position, velocity = motion.state_at(2.0)  # 0.1 m along the first leg
    assert position == pytest.approx((0.1, 0.0, 0.5))
    assert velocity == pytest.approx((0.1, 0.0, 0.0))
    position, velocity = motion.state_at(3.0)  # at the corner: the leaving leg
    assert position == pytest.approx(SQUARE[1])
    assert velocity == pytest.approx((0.0, 0.1, 0.0))
    position, velocity = motion.state_at(3.5)
    assert position == pytest.approx((0.2, 0.05, 0.5))
    assert velocity == pytest.approx((0.0, 0.1, 0.0))
    assert motion.state_at(4.0) == (SQUARE[2], (0.0, 0.0, 0.0))
    assert motion.state_at(100.0) == (SQUARE[2], (0.0, 0.0, 0.0))


def test_waypoints_loop_closes_the_polyline() -> None:
    motion = WaypointMotion(SQUARE, speed=0.2, loop=True)
    closing = math.hypot(0.2, 0.1)
    assert motion.length == pytest.approx(0.3 + closing)
    period = motion.length / 0.2
    for t in (0.0, 0.3, 1.1, 1.9):
        a, va = motion.state_at(t)
        b, vb = motion.state_at(t + 3 * period)
        assert a == pytest.approx(b, abs=1e-9)
        assert va == pytest.approx(vb)
    # on the closing leg it heads back to the first point
    position, velocity = motion.state_at((0.3 + closing / 2) / 0.2)
    assert position == pytest.approx((0.1, 0.05, 0.5))
    assert velocity == pytest.approx((-0.2 * 0.2 / closing, -0.2 * 0.1 / closing, 0.0))


def test_loop_with_a_closed_polyline_adds_no_leg() -> None:
    closed = (*SQUARE, SQUARE[0])
    assert WaypointMotion(closed, 0.1, loop=True).length == pytest.approx(
        WaypointMotion(SQUARE, 0.1, loop=True).length
    )


def test_waypoints_ping_pong_comes_back() -> None:
    motion = WaypointMotion(SQUARE, speed=0.1, ping_pong=True)
    assert motion.length == pytest.approx(0.6)
    assert motion.repeats
    forward = motion.state_at(1.0)
    back = motion.state_at(5.0)  # mirrored about t = 3 s (the far end)
    assert forward[0] == pytest.approx(back[0])
    assert forward[1] == pytest.approx(tuple(-v for v in back[1]))
    assert motion.state_at(6.0)[0] == pytest.approx(SQUARE[0])
    assert np.allclose(motion.state_at(7.0), motion.state_at(1.0))


def test_waypoint_motion_refuses_bad_input() -> None:
    with pytest.raises(ValueError, match="two points"):
        WaypointMotion(SQUARE[:1], 0.1)
    with pytest.raises(ValueError, match="speed"):
        WaypointMotion(SQUARE, 0.0)
    with pytest.raises(ValueError, match="exclude"):
        WaypointMotion(SQUARE, 0.1, loop=True, ping_pong=True)
    with pytest.raises(ValueError, match="start_time_s"):
        WaypointMotion(SQUARE, 0.1, start_time_s=-1.0)
    with pytest.raises(ValueError, match="differ"):
        WaypointMotion((SQUARE[0], SQUARE[0]), 0.1)
    with pytest.raises(ValueError, match="period_s"):
        PeriodicMotion((0.0, 0.0, 0.0), (0.1, 0.0, 0.0), 0.0)


def corner_times(motion: WaypointMotion, horizon_s: float) -> list[float]:
    arc = motion._arc
    period = motion.length / motion.speed
    times = []
    k = 0
    while k * period <= horizon_s:
        times += [motion.start_time_s + k * period + s / motion.speed for s in arc]
        k += 1
    return times


point = st.tuples(*[st.floats(-1.0, 1.0, allow_nan=False)] * 3)


@settings(max_examples=60, deadline=None)
@given(
    points=st.lists(point, min_size=2, max_size=6),
    speed=st.floats(0.01, 2.0),
    mode=st.sampled_from(["once", "loop", "ping_pong"]),
    start=st.floats(0.0, 2.0),
    t=st.floats(0.0, 20.0),
)
def test_waypoint_velocity_is_the_derivative(
    points: list[Vec3], speed: float, mode: str, start: float, t: float
) -> None:
    assume_distinct = all(math.dist(a, b) > 1e-3 for a, b in itertools.pairwise(points))
    if not assume_distinct or (
        mode == "loop" and math.dist(points[-1], points[0]) < 1e-3
    ):
        return
    motion = WaypointMotion(
        tuple(points), speed, mode == "loop", mode == "ping_pong", start
    )
    h = 1e-6
    if any(abs(t - c) < 10 * h for c in corner_times(motion, t + 1.0)) or t < 10 * h:
        return
    _position, velocity = motion.state_at(t)
    assert np.allclose(finite_difference(motion.state_at, t, h), velocity, atol=1e-5)
    moving = np.linalg.norm(velocity)
    assert moving == pytest.approx(speed) or moving == 0.0


@settings(max_examples=60, deadline=None)
@given(
    centre=point,
    amplitude=point,
    period=st.floats(0.2, 20.0),
    phase=point,
    t=st.floats(0.0, 100.0),
)
def test_periodic_velocity_is_the_derivative(
    centre: Vec3, amplitude: Vec3, period: float, phase: Vec3, t: float
) -> None:
    motion = PeriodicMotion(centre, amplitude, period, phase)
    if t < 1e-5:
        return
    _, velocity = motion.state_at(t)
    assert np.allclose(finite_difference(motion.state_at, t), velocity, atol=1e-5)
    assert float(np.linalg.norm(velocity)) <= motion.max_speed * (1 + 1e-9)
    again = motion.state_at(t + period)
    assert np.allclose(again[0], motion.state_at(t)[0], atol=1e-9)


def test_periodic_circle() -> None:
    motion = PeriodicMotion(
        (0.0, 0.0, 0.5), (0.1, 0.1, 0.0), 4.0, (0.0, math.pi / 2, 0.0)
    )
    for t in np.linspace(0, 4, 17):
        position, velocity = motion.state_at(float(t))
        assert math.hypot(position[0], position[1]) == pytest.approx(0.1)
        assert float(np.linalg.norm(velocity)) == pytest.approx(0.1 * math.tau / 4.0)
        assert position[2] == 0.5
    assert motion.state_at(-3.0) == motion.state_at(0.0)
    assert motion.state_at(1.0)[0] == pytest.approx((0.1, 0.0, 0.5))


def test_obstacle_spec_carries_shape_and_orientation() -> None:
    spec = ObstacleSpec(
        7,
        Shape.BOX,
        (0.1, 0.2, 0.3),
        (0.0, 0.0, 0.0, 1.0),
        StaticMotion((1.0, 2.0, 3.0)),
    )
    obstacle = spec.at(2.0)
    assert (obstacle.id, obstacle.shape, obstacle.size) == (
        7,
        Shape.BOX,
        (0.1, 0.2, 0.3),
    )
    assert obstacle.position == (1.0, 2.0, 3.0)
    assert obstacle.velocity == (0.0, 0.0, 0.0)
    assert MotionKind("periodic") is MotionKind.PERIODIC


# ------------------------------------------------------------------ task
START: Vec3 = (-0.35, -0.13, 0.46)


def line(profile: Profile = Profile.QUINTIC, **kw: object) -> Task:
    args: dict[str, object] = {"offset": (0.0, 0.6, 0.0), "profile": profile}
    args.update(kw)
    return Task(TaskKind.LINE, 5.0, **args)  # type: ignore[arg-type]


def test_quintic_starts_and_ends_at_rest() -> None:
    task = line()
    r0 = task.reference(0.0, START)
    assert r0.position == START
    assert r0.linear_velocity == (0.0, 0.0, 0.0)
    r1 = task.reference(5.0, START)
    assert r1.position == pytest.approx((-0.35, 0.47, 0.46))
    assert r1.linear_velocity == (0.0, 0.0, 0.0)
    assert task.reference(-1.0, START) == r0
    assert task.reference(99.0, START) == r1
    near_start = task.reference(1e-3, START).linear_velocity
    near_end = task.reference(5.0 - 1e-3, START).linear_velocity
    assert max(map(abs, near_start)) < 1e-6
    assert max(map(abs, near_end)) < 1e-6
    mid = task.reference(2.5, START)
    assert mid.position == pytest.approx((-0.35, 0.17, 0.46))
    assert mid.linear_velocity == pytest.approx((0.0, 1.875 * 0.12, 0.0))


@pytest.mark.parametrize("profile", list(Profile))
def test_profiles_have_the_mean_speed_and_derivative(profile: Profile) -> None:
    task = line(profile)
    times = np.linspace(0.0, 5.0, 20001)
    speeds = [
        np.linalg.norm(task.reference(float(t), START).linear_velocity)
        for t in times[:-1]
    ]
    mean_speed = float(np.mean(speeds))
    assert mean_speed == pytest.approx(0.12, rel=1e-3)
    for t in np.linspace(0.01, 4.99, 37):

        def position(s: float) -> tuple[Vec3, Vec3]:
            ref = task.reference(s, START)
            return ref.position, ref.linear_velocity

        assert np.allclose(
            finite_difference(position, float(t)), position(float(t))[1], atol=1e-6
        )
    ys = [task.reference(float(t), START).position[1] for t in times]
    assert all(b >= a for a, b in itertools.pairwise(ys))


def test_linear_profile_is_constant_speed() -> None:
    task = line(Profile.LINEAR)
    for t in (0.0, 1.0, 4.999):
        assert task.reference(t, START).linear_velocity == pytest.approx(
            (0.0, 0.12, 0.0)
        )
    assert task.reference(5.0, START).linear_velocity == (0.0, 0.0, 0.0)


def test_end_and_start_positions() -> None:
    assert line().end_position(START) == pytest.approx((-0.35, 0.47, 0.46))
    absolute = Task(TaskKind.LINE, 2.0, end=(0.0, 0.5, 0.5))
    assert absolute.end_position(START) == (0.0, 0.5, 0.5)
    assert absolute.start_position(START) == START
    given_start = line(start=(0.0, 0.0, 0.5))
    assert given_start.start_position(START) == (0.0, 0.0, 0.5)
    assert given_start.end_position(START) == pytest.approx((0.0, 0.6, 0.5))
    assert given_start.reference(0.0, START).position == (0.0, 0.0, 0.5)
    hold = Task(TaskKind.HOLD, 5.0)
    assert hold.end_position(START) == START
    assert hold.reference(1.0, START) == (START, (0.0, 0.0, 0.0))
    hold_there = Task(TaskKind.HOLD, 5.0, start=(0.1, 0.2, 0.3))
    assert hold_there.reference(1.0, START).position == (0.1, 0.2, 0.3)


def test_task_invariants() -> None:
    with pytest.raises(ValueError, match="duration_s"):
        Task(TaskKind.HOLD, 0.0)
    with pytest.raises(ValueError, match="exactly one"):
        Task(TaskKind.LINE, 1.0)
    with pytest.raises(ValueError, match="exactly one"):
        Task(TaskKind.LINE, 1.0, end=(0.0, 0.0, 0.0), offset=(0.0, 0.0, 0.1))
    with pytest.raises(ValueError, match="neither"):
        Task(TaskKind.HOLD, 1.0, offset=(0.0, 0.0, 0.1))
