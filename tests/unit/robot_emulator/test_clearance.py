"""Ground-truth clearance: distances against independent references, statistics,
the robot hook and the scenario obstacle source (the feed source, which opens
zenoh, is tested in tests/integration/test_feed_source.py).

References are independent of :mod:`robot_emulator.clearance`: dense sampling of
the segments with a plain point-to-shape distance (the sampled minimum exceeds
the true one by at most half the sample spacing, so the computed value must lie
in ``[brute - spacing / 2, brute]``), closed forms for hand-built cases, and
coal's GJK for capsule-box pairs.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import coal
import numpy as np
import numpy.typing as npt
import pytest

from protocol.rtde.command_channel import CLEARANCE_REGISTER
from protocol.wire.obstacles import Obstacle, Shape
from protocol.world.robots import UR5E
from robot_emulator.clearance import (
    NO_OBSTACLES,
    NO_OBSTACLES_REGISTER_M,
    ClearanceMonitor,
    capsule_clearances,
    segment_box_signed_distances,
    segment_point_distances,
    segment_segment_distances,
)
from robot_emulator.kinematics import Kinematics
from robot_emulator.obstacle_source import (
    ScenarioSource,
    start_tick_for,
)
from robot_emulator.robot import Robot, RobotIdentity

Array = npt.NDArray[np.float64]
SAMPLES = 4001
HOME = np.array(UR5E.home_q)


# ------------------------------------------------------------- references
def _sample(p0: Array, p1: Array, n: int = SAMPLES) -> Array:
    t = np.linspace(0.0, 1.0, n)[:, None]
    return p0 + t * (p1 - p0)


def _spacing(p0: Array, p1: Array, n: int = SAMPLES) -> float:
    return float(np.linalg.norm(p1 - p0)) / (n - 1)


def brute_segment_point(p0: Array, p1: Array, c: Array) -> tuple[float, float]:
    """Sampled min distance and its resolution bound."""
    d = np.linalg.norm(_sample(p0, p1) - c, axis=1).min()
    return float(d), _spacing(p0, p1) / 2


def brute_segment_segment(
    p0: Array, p1: Array, q0: Array, q1: Array
) -> tuple[float, float]:
    n = 1201
    a = _sample(p0, p1, n)
    b = _sample(q0, q1, n)
    d = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)).min()
    return float(d), (_spacing(p0, p1, n) + _spacing(q0, q1, n)) / 2


def point_box_sdf(x: Array, h: Array) -> Array:
    """Signed distance of points (N, 3) in box coordinates: outside the
    Euclidean distance to the clamped point, inside minus the distance to the
    nearest face."""
    clamped = np.clip(x, -h, h)
    outside = np.linalg.norm(x - clamped, axis=-1)
    inside = -np.min(h - np.abs(x), axis=-1)
    out: Array = np.where(outside > 0.0, outside, np.minimum(inside, 0.0))
    return out


def quat_matrix(q: Sequence[float]) -> Array:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def brute_segment_box(
    p0: Array, p1: Array, c: Array, rot: Array, h: Array
) -> tuple[float, float]:
    x = (_sample(p0, p1, 20001) - c) @ rot  # rows: R^T (p - c)
    return float(point_box_sdf(x, h).min()), _spacing(p0, p1, 20001) / 2


def coal_capsule_box(
    p0: Array, p1: Array, r: float, *, c: Array, rot: Array, h: Array
) -> float:
    length = float(np.linalg.norm(p1 - p0))
    z = (p1 - p0) / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    request, result = coal.DistanceRequest(), coal.DistanceResult()
    return float(
        coal.distance(
            coal.Capsule(r, length),
            coal.Transform3s(np.stack([x, y, z], axis=1), (p0 + p1) / 2),
            coal.Box(*(2 * h)),
            coal.Transform3s(rot, c),
            request,
            result,
        )
    )


def random_quaternion(rng: np.random.Generator) -> tuple[float, float, float, float]:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def home_segments() -> list[tuple[Array, Array, float]]:
    return Kinematics(UR5E).capsule_segments_in_base(HOME)


def sphere(oid: int, position: Sequence[float], radius: float = 0.05) -> Obstacle:
    return Obstacle(
        oid, Shape.SPHERE, (position[0], position[1], position[2]), size=(radius,)
    )


# ------------------------------------------------------------- distances
@pytest.mark.parametrize("seed", range(40))
def test_segment_point_matches_dense_sampling(seed: int) -> None:
    rng = np.random.default_rng(seed)
    p0, p1 = rng.normal(size=(2, 4, 3)) * 0.4
    points = rng.normal(size=(5, 3)) * 0.5
    got = segment_point_distances(p0, p1, points)
    for k in range(4):
        for j in range(5):
            brute, tol = brute_segment_point(p0[k], p1[k], points[j])
            assert brute - tol - 1e-12 <= got[k, j] <= brute + 1e-12


@pytest.mark.parametrize("seed", range(40))
def test_segment_segment_matches_dense_sampling(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    p0, p1 = rng.normal(size=(2, 3, 3)) * 0.4
    q0, q1 = rng.normal(size=(2, 3, 3)) * 0.4
    if seed % 4 == 0:  # exactly parallel, overlapping or not
        q1[0] = q0[0] + (p1[0] - p0[0]) * rng.uniform(-1.5, 1.5)
    if seed % 4 == 1:  # nearly parallel
        q1[1] = q0[1] + (p1[1] - p0[1]) * (1 + 1e-9) + 1e-10
    if seed % 4 == 2:  # collinear
        q0[2] = p0[2] + 0.3 * (p1[2] - p0[2])
        q1[2] = p0[2] + 1.7 * (p1[2] - p0[2])
    got = segment_segment_distances(p0, p1, q0, q1)
    for k in range(3):
        for j in range(3):
            brute, tol = brute_segment_segment(p0[k], p1[k], q0[j], q1[j])
            assert brute - tol - 1e-12 <= got[k, j] <= brute + 1e-12


def test_segment_segment_closed_forms() -> None:
    # Skew perpendicular segments, closest points interior: distance 0.3.
    p0, p1 = np.array([[-1.0, 0, 0]]), np.array([[1.0, 0, 0]])
    q0, q1 = np.array([[0.2, -1, 0.3]]), np.array([[0.2, 1, 0.3]])
    assert segment_segment_distances(p0, p1, q0, q1)[0, 0] == pytest.approx(
        0.3, abs=1e-15
    )
    # Crossing: 0.
    q0, q1 = np.array([[0.2, -1, 0.0]]), np.array([[0.2, 1, 0.0]])
    assert segment_segment_distances(p0, p1, q0, q1)[0, 0] == 0.0
    # A point (q1 == q0) reduces to segment-point.
    q = np.array([[3.0, 4.0, 0.0]])
    assert segment_segment_distances(p0, p1, q, q)[0, 0] == pytest.approx(
        math.hypot(2.0, 4.0), abs=1e-15
    )
    # Parallel, disjoint along the axis: endpoint to endpoint.
    q0, q1 = np.array([[2.0, 0.1, 0.0]]), np.array([[3.0, 0.1, 0.0]])
    assert segment_segment_distances(p0, p1, q0, q1)[0, 0] == pytest.approx(
        math.hypot(1.0, 0.1), abs=1e-15
    )


@pytest.mark.parametrize("seed", range(60))
def test_segment_box_matches_dense_sampling(seed: int) -> None:
    rng = np.random.default_rng(200 + seed)
    h = rng.uniform(0.03, 0.25, size=3)
    c = rng.normal(size=3) * 0.2
    rot = np.eye(3) if seed % 3 == 0 else quat_matrix(random_quaternion(rng))
    scale = 1.6 if seed % 2 else 4.0  # half the cases start or end inside
    p0 = c + rot @ (rng.uniform(-1, 1, 3) * h * scale)
    p1 = c + rot @ (rng.uniform(-1, 1, 3) * h * scale)
    if seed % 5 == 0:  # parallel to a face
        p1 = p0 + rot @ np.array([0.3, 0.0, 0.0])
    got = segment_box_signed_distances(p0[None], p1[None], c[None], rot[None], h[None])[
        0, 0
    ]
    brute, tol = brute_segment_box(p0, p1, c, rot, h)
    assert brute - tol - 1e-12 <= got <= brute + 1e-12


@pytest.mark.parametrize("seed", range(40))
def test_capsule_box_matches_coal_when_apart(seed: int) -> None:
    rng = np.random.default_rng(300 + seed)
    h = rng.uniform(0.03, 0.25, size=3)
    c = rng.normal(size=3) * 0.3
    rot = quat_matrix(random_quaternion(rng))
    p0, p1 = rng.normal(size=(2, 3)) * 0.5
    r = float(rng.uniform(0.01, 0.08))
    ours = (
        segment_box_signed_distances(p0[None], p1[None], c[None], rot[None], h[None])[
            0, 0
        ]
        - r
    )
    theirs = coal_capsule_box(p0, p1, r, c=c, rot=rot, h=h)
    if theirs > 1e-6:
        assert ours == pytest.approx(theirs, abs=1e-9)
    else:
        assert ours <= 1e-9


def test_box_depth_closed_forms() -> None:
    h = np.array([[0.1, 0.2, 0.3]])
    c = np.zeros((1, 3))
    rot = np.eye(3)[None]
    # A segment through the centre along x: deepest point 0.1 inside.
    d = segment_box_signed_distances(
        np.array([[-1.0, 0, 0]]), np.array([[1.0, 0, 0]]), c, rot, h
    )
    assert d[0, 0] == pytest.approx(-0.1, abs=1e-15)
    # Touching a face from outside: 0; a gap of 0.05 above the top face.
    d = segment_box_signed_distances(
        np.array([[-1.0, 0, 0.35]]), np.array([[1.0, 0, 0.35]]), c, rot, h
    )
    assert d[0, 0] == pytest.approx(0.05, abs=1e-15)
    # Beside an edge: distance to the edge (x = 0.1, y = 0.2).
    d = segment_box_signed_distances(
        np.array([[0.13, 0.24, -1.0]]), np.array([[0.13, 0.24, 1.0]]), c, rot, h
    )
    assert d[0, 0] == pytest.approx(0.05, abs=1e-15)


def test_clearance_subtracts_radii_and_penetration_is_negative() -> None:
    p0, p1 = np.array([[0.0, 0, 0]]), np.array([[1.0, 0, 0]])
    radii = np.array([0.1])
    obstacles = [
        sphere(1, (0.5, 0.5, 0.0), 0.05),  # 0.5 - 0.1 - 0.05
        sphere(2, (0.5, 0.0, 0.0), 0.05),  # centred on the axis: -0.15
        Obstacle(3, Shape.CAPSULE, (0.5, 0.0, 0.3), size=(0.02, 1.0)),  # axis along z
        Obstacle(4, Shape.BOX, (0.5, 0.0, -0.4), size=(0.1, 0.1, 0.1)),
        Obstacle(5, Shape.BOX, (0.5, 0.0, 0.0), size=(0.1, 0.1, 0.1)),
    ]
    got = capsule_clearances((p0, p1, radii), obstacles)[0]
    assert got == pytest.approx([0.35, -0.15, -0.12, 0.2, -0.2], abs=1e-15)


def test_capsule_obstacle_axis_follows_its_quaternion() -> None:
    # Lying along base x (90 degrees about y), centre 0.2 above the x axis.
    s = math.sqrt(0.5)
    lying = Obstacle(1, Shape.CAPSULE, (5.0, 0.0, 0.2), (0.0, s, 0.0, s), (0.01, 5.0))
    p0, p1 = np.array([[0.0, 0, 0]]), np.array([[0.0, 0, 0.1]])
    got = capsule_clearances((p0, p1, np.array([0.0])), [lying])[0, 0]
    assert got == pytest.approx(0.1 - 0.01, abs=1e-12)


def test_mixed_shapes_keep_input_order() -> None:
    rng = np.random.default_rng(7)
    segments = home_segments()
    p0 = np.array([s[0] for s in segments])
    p1 = np.array([s[1] for s in segments])
    radii = np.array([s[2] for s in segments])
    shapes = [Shape.BOX, Shape.SPHERE, Shape.BOX, Shape.CAPSULE, Shape.SPHERE]
    sizes = {
        Shape.SPHERE: (0.04,),
        Shape.CAPSULE: (0.03, 0.1),
        Shape.BOX: (0.05, 0.06, 0.07),
    }
    obstacles = [
        Obstacle(
            10 + i,
            shape,
            tuple(rng.uniform(-0.7, 0.7, 3)),
            random_quaternion(rng),
            sizes[shape],
        )
        for i, shape in enumerate(shapes)
    ]
    together = capsule_clearances((p0, p1, radii), obstacles)
    for j, o in enumerate(obstacles):
        alone = capsule_clearances((p0, p1, radii), [o])[:, 0]
        np.testing.assert_array_equal(together[:, j], alone)


# ------------------------------------------------------------- monitor
def analytic_home_clearance(centre: Sequence[float], radius: float) -> float:
    """Independent segment-point distance to the home pose's capsules."""
    best = math.inf
    c = np.asarray(centre, dtype=float)
    for p0, p1, r in home_segments():
        d = p1 - p0
        t = min(max(float(np.dot(c - p0, d) / np.dot(d, d)), 0.0), 1.0)
        best = min(best, float(np.linalg.norm(c - (p0 + t * d))) - r - radius)
    return best


def test_update_reports_pair_and_per_obstacle_minimum() -> None:
    monitor = ClearanceMonitor(UR5E)
    far = sphere(3, (1.0, 1.0, 1.0), 0.1)
    near = sphere(9, (-0.3, -0.2, 0.6), 0.05)
    result = monitor.update(home_segments(), (far, near), t_s=1.5)
    assert result.min_distance_m == pytest.approx(
        analytic_home_clearance(near.position, 0.05), abs=1e-12
    )
    assert result.obstacle_id == 9
    assert result.capsule is not None
    assert result.capsule_name == UR5E.capsules[result.capsule].name
    assert result.obstacle_ids == (3, 9)
    assert result.obstacle_min_m[0] == pytest.approx(
        analytic_home_clearance(far.position, 0.1), abs=1e-12
    )
    assert not result.contact


def test_no_obstacles_is_infinite_and_skips_segments() -> None:
    monitor = ClearanceMonitor(UR5E)
    result = monitor.update((), ())
    assert result is NO_OBSTACLES
    assert result.min_distance_m == math.inf and not result.contact
    assert monitor.stats.ticks == 1 and monitor.stats.ticks_with_obstacles == 0


def test_statistics_count_ticks_and_episodes(caplog: pytest.LogCaptureFixture) -> None:
    monitor = ClearanceMonitor(UR5E)
    segments = home_segments()
    p0, p1, _ = segments[2]  # upper arm
    inside = sphere(4, tuple((p0 + p1) / 2), 0.05)  # on the axis
    outside = sphere(4, (2.0, 2.0, 2.0), 0.05)
    plan = [outside, inside, inside, outside, None, inside, outside]
    caplog.set_level(logging.INFO, logger="robot_emulator.clearance")
    results = []
    for i, o in enumerate(plan):
        results.append(monitor.update(segments, () if o is None else (o,), t_s=0.1 * i))
    stats = monitor.stats
    assert stats.contact_ticks == 3
    assert stats.contacts == 2
    assert stats.first_contact_s == pytest.approx(0.1)
    assert stats.ticks == 7 and stats.ticks_with_obstacles == 6
    assert stats.min_distance_m == pytest.approx(-(0.055 + 0.05), abs=1e-12)
    assert stats.min_capsule == "upper_arm" and stats.min_obstacle_id == 4
    assert [r.contact_started for r in results] == [
        False,
        True,
        False,
        False,
        False,
        True,
        False,
    ]
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 2
    assert "contact: capsule upper_arm with obstacle 4, penetration 105.0 mm" in (
        warnings[0].getMessage()
    )


def test_same_sequence_object_is_converted_once() -> None:
    monitor = ClearanceMonitor(UR5E)
    obstacles = (sphere(1, (-0.3, -0.2, 0.6)),)  # nearest the forearm
    first = monitor.update(home_segments(), obstacles)
    # A changed arm with the same obstacles object: distances follow the arm.
    moved = Kinematics(UR5E).capsule_segments_in_base(HOME + 0.3)
    second = monitor.update(moved, obstacles)
    assert first.min_distance_m != second.min_distance_m
    fresh = ClearanceMonitor(UR5E).update(moved, (sphere(1, (-0.3, -0.2, 0.6)),))
    assert second.min_distance_m == fresh.min_distance_m


# ------------------------------------------------------------- robot hook
def test_robot_writes_clearance_of_this_ticks_actual_q() -> None:
    robot = Robot(UR5E, RobotIdentity())
    assert robot.values[CLEARANCE_REGISTER] == NO_OBSTACLES_REGISTER_M
    robot.arm.speedj(np.full(6, 0.5), 10.0)
    near = (sphere(1, (-0.3, -0.2, 0.6), 0.05),)
    for tick in range(20):
        robot.set_obstacles(near, tick * robot.dt)
        robot.tick(tick * 2_000_000)
        q = np.array(robot.values["actual_q"])
        expected = ClearanceMonitor(UR5E).update(
            Kinematics(UR5E).capsule_segments_in_base(q), near
        )
        assert robot.values[CLEARANCE_REGISTER] == expected.min_distance_m
    assert robot.clearance_monitor.stats.ticks_with_obstacles == 20
    robot.set_obstacles((), 1.0)
    robot.tick(50_000_000)
    assert robot.values[CLEARANCE_REGISTER] == NO_OBSTACLES_REGISTER_M


def test_robot_without_the_register_still_measures() -> None:
    robot = Robot(UR5E, RobotIdentity(version=(3, 3, 0, 0)))  # before 3.9: no register
    assert CLEARANCE_REGISTER not in robot.values
    robot.set_obstacles((sphere(1, (0.0, 0.0, 0.1)),), 0.0)
    robot.tick(0)
    assert robot.clearance.contact
    assert robot.clearance_monitor.stats.contacts == 1


# ------------------------------------------------------------- sources
class StandInScenario:
    """A scenario stand-in: a sphere moving along x at 1 m/s from x = 0."""

    def __init__(self) -> None:
        self.asked: list[float] = []

    def obstacles_at(self, t: float) -> tuple[Obstacle, ...]:
        self.asked.append(t)
        if t > 10.0:
            raise ValueError("beyond the end")
        return (sphere(1, (max(t, 0.0), 0.0, 0.0)),)


def test_start_tick_is_first_tick_at_or_after_the_start() -> None:
    period = 2_000_000
    now = 10_000_000_000
    # Tick 1 runs one period from now.
    assert start_tick_for(now + period, now, period) == 1
    assert start_tick_for(now + period + 1, now, period) == 2
    assert start_tick_for(now + 3 * period, now, period) == 3
    assert start_tick_for(now + 3 * period - 1, now, period) == 3
    # A past start joins the scenario in progress.
    assert start_tick_for(now - 10 * period, now, period) == -10
    assert start_tick_for(now + period, now, period, next_tick=100) == 100


def test_scenario_source_runs_on_the_cycle_clock() -> None:
    scenario = StandInScenario()
    source = ScenarioSource(scenario, start_tick=11, dt=0.002)
    assert source.poll(1)[0].position == (0.0, 0.0, 0.0)  # before the start
    assert scenario.asked[-1] == pytest.approx(-0.02)
    assert source.time_s(11) == 0.0
    assert source.poll(511)[0].position[0] == pytest.approx(1.0)
    assert source.kind == "scenario"


def test_scenario_source_survives_a_failing_scenario(
    caplog: pytest.LogCaptureFixture,
) -> None:
    source = ScenarioSource(StandInScenario(), start_tick=0, dt=0.002)
    good = source.poll(4000)
    caplog.set_level(logging.ERROR)
    for tick in range(5001, 5101):  # t > 10 s: the stand-in raises
        assert source.poll(tick) is good
    assert source.errors == 100
    assert len([r for r in caplog.records if "scenario failed" in r.message]) == 1
    assert source.summary() == {"scenario_errors": 100}
