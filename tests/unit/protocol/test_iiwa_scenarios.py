"""The iiwa comparison set: each scenario's geometry does what its description says.

The iiwa versions of ``case3``, ``blocked_path``, ``elbow_approach`` and
``fast_crossing`` (see ``test_comparison_scenarios.py`` for the UR5e ones).
The arm's motion along a straight-line task is computed the way an ideal
controller without avoidance would follow it: the TCP exactly on the line, the
orientation held at q0, resolved by Newton steps with the pseudo-inverse of
the emulator's own 6 x 7 Jacobian (the minimum-norm joint step, as a CLIK
without null-space task does), warm-started along the line. Clearances are
the emulator's ground truth (:mod:`robot_emulator.clearance`).
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from protocol.wire.obstacles import Obstacle
from protocol.world.robots import IIWA7
from protocol.world.scenario import (
    Scenario,
    StaticMotion,
    TaskKind,
    WaypointMotion,
)
from protocol.world.scenario_file import list_scenarios, load_scenario
from robot_emulator.clearance import capsule_clearances, segment_segment_distances
from robot_emulator.kinematics import (
    capsule_segments_in_base,
    geometric_jacobian,
    link_transforms,
    tcp_pose,
    tcp_transform,
)

Array = npt.NDArray[np.float64]
Vec3 = tuple[float, float, float]
IIWA_SET = [
    "iiwa_case3",
    "iiwa_blocked_path",
    "iiwa_elbow_approach",
    "iiwa_fast_crossing",
]
COMPARISON = ["iiwa_blocked_path", "iiwa_elbow_approach", "iiwa_fast_crossing"]
FORMAT_MD = Path(__file__).resolve().parents[3] / "protocol/world/scenarios/FORMAT.md"
NAMES = [c.name for c in IIWA7.capsules]
Q_MIN = np.array(IIWA7.q_min)
Q_MAX = np.array(IIWA7.q_max)
SELF_FRAME_GAP = 3
"""Capsule pairs at least this many frames apart may meet (closer ones overlap
by construction at the joints: the flange housing sits in link_5's cap)."""
DT_S = 0.02
IIWA_CASE2_Q0 = (-0.5812, 0.5236, 0.0, -1.5708, 0.0, 1.0472, 0.0)


def start_tcp(scenario: Scenario) -> Vec3:
    x, y, z = tcp_pose(IIWA7, scenario.q0)[:3]
    return (float(x), float(y), float(z))


def _solve(q: Array, p: Array, rotation: Array) -> Array:
    """Joints putting the TCP at ``p`` with ``rotation``, Newton from ``q``."""
    for _ in range(60):
        transform = tcp_transform(IIWA7, q)
        current = transform[:3, :3]
        e_r = 0.5 * sum(np.cross(current[:, i], rotation[:, i]) for i in range(3))
        error = np.concatenate([p - transform[:3, 3], e_r])
        if float(np.linalg.norm(error)) < 1e-10:
            break
        q = q + np.linalg.pinv(geometric_jacobian(IIWA7, q)) @ error
    return q


def follow(scenario: Scenario) -> Array:
    """Joints (K, 7) every DT_S of the task followed exactly (no avoidance)."""
    q = np.array(scenario.q0)
    start = start_tcp(scenario)
    rotation = tcp_transform(IIWA7, q)[:3, :3]
    rows = []
    for t in np.arange(0.0, scenario.duration_s + DT_S / 2, DT_S):
        p = np.array(scenario.task.reference(float(t), start).position)
        q = _solve(q, p, rotation)
        rows.append(q)
    return np.array(rows)


def clearances(q: Array, obstacles: Sequence[Obstacle]) -> Array:
    """Ground-truth clearance (capsules, obstacles) of the arm at ``q`` [m]."""
    segments = capsule_segments_in_base(IIWA7, q)
    arrays = tuple(np.array(column) for column in zip(*segments, strict=True))
    return capsule_clearances((arrays[0], arrays[1], arrays[2]), obstacles)


def self_clearances(q: Array) -> dict[tuple[str, str], float]:
    """Clearance of every pair of capsules that may meet [m]."""
    segments = capsule_segments_in_base(IIWA7, q)
    p0 = np.array([s[0] for s in segments])
    p1 = np.array([s[1] for s in segments])
    radii = np.array([s[2] for s in segments])
    table = segment_segment_distances(p0, p1, p0, p1) - radii[:, None] - radii
    links = [c.link for c in IIWA7.capsules]
    return {
        (NAMES[i], NAMES[j]): float(table[i, j])
        for i in range(len(links))
        for j in range(i + 1, len(links))
        if abs(links[i] - links[j]) >= SELF_FRAME_GAP
    }


def first_contact(scenario: Scenario, qs: Array, oid: int) -> tuple[float, str]:
    """First time [s] the arm touches obstacle ``oid`` along ``qs``, and where."""
    j = [o.id for o in scenario.obstacles].index(oid)
    for step, q in enumerate(qs):
        column = clearances(q, scenario.obstacles_at(step * DT_S))[:, j]
        if float(column.min()) <= 0.0:
            return step * DT_S, NAMES[int(np.argmin(column))]
    return math.inf, ""


def within_limits(qs: Array) -> bool:
    return bool(np.all(qs >= Q_MIN) and np.all(qs <= Q_MAX))


def fmt(p: Sequence[float]) -> str:
    return f"({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f})"


# ------------------------------------------------------------------ all of them
def test_the_set_is_shipped_and_listed_in_format_md() -> None:
    assert set(IIWA_SET) <= set(list_scenarios())
    text = FORMAT_MD.read_text(encoding="utf-8")
    assert "| `iiwa_case3` | test case 3 on the" in text
    for name in COMPARISON:
        assert f"| `{name}` | comparison set on the iiwa" in text


@pytest.mark.parametrize("name", IIWA_SET)
def test_loads_and_states_its_coordinates(name: str) -> None:
    scenario = load_scenario(name)
    assert scenario.name == name
    assert scenario.robot == "iiwa7"
    assert len(scenario.q0) == IIWA7.dof
    assert scenario.feed_rate_hz == 100.0
    assert "upright" in scenario.description
    assert "iiwa 7 R800" in scenario.description
    if name in COMPARISON:
        assert "Comparison set" in scenario.description
    start = start_tcp(scenario)
    assert fmt(start) in scenario.description
    for spec in scenario.obstacles:
        motion = spec.motion
        points = (
            [motion.position]
            if isinstance(motion, StaticMotion)
            else list(motion.points)
            if isinstance(motion, WaypointMotion)
            else []
        )
        assert points
        for p in points:
            assert fmt(p) in scenario.description
            assert p[2] - spec.size[0] > 0.0  # above the mounting plane
    if scenario.task.kind is TaskKind.LINE:
        assert fmt(scenario.task.end_position(start)) in scenario.description
    match = re.search(r"q0 = \(([^)]+)\) deg", scenario.description)
    assert match is not None
    stated = [float(v) for v in match.group(1).split(",")]
    assert np.degrees(scenario.q0) == pytest.approx(stated, abs=0.06)


@pytest.mark.parametrize("name", IIWA_SET)
def test_starts_contact_free_and_stays_within_joint_limits(name: str) -> None:
    scenario = load_scenario(name)
    q0 = np.array(scenario.q0)
    assert within_limits(q0[None])
    # Outside rho_0 = r_inf = 0.15 m of every obstacle at the start.
    assert float(clearances(q0, scenario.obstacles_at(0.0)).min()) > 0.15
    assert min(self_clearances(q0).values()) > 0.05
    qs = follow(scenario)
    assert within_limits(qs)
    assert min(min(self_clearances(q).values()) for q in qs) > 0.0
    # The task is followed: the line is reachable without a singularity.
    assert max(np.linalg.cond(geometric_jacobian(IIWA7, q)) for q in qs) < 100.0


# ------------------------------------------------------------------ case 3
def test_iiwa_case3_passes_the_held_tcp_as_case3() -> None:
    scenario = load_scenario("iiwa_case3")
    reference = load_scenario("case3")
    assert scenario.q0 == IIWA_CASE2_Q0
    assert scenario.task.kind is TaskKind.HOLD
    assert scenario.duration_s == reference.duration_s == 5.0
    (sphere,) = scenario.obstacles
    assert isinstance(sphere.motion, WaypointMotion)
    assert isinstance(reference.obstacles[0].motion, WaypointMotion)
    assert sphere.motion.speed == reference.obstacles[0].motion.speed == 0.11
    assert sphere.size == reference.obstacles[0].size == (0.05,)
    tcp = np.array(start_tcp(scenario))
    times = np.arange(0.0, scenario.duration_s + 1e-9, 0.01)
    centres = np.array([scenario.obstacles_at(float(t))[0].position for t in times])
    gaps = np.linalg.norm(centres - tcp, axis=1)
    closest = int(np.argmin(gaps))
    assert times[closest] == pytest.approx(2.5, abs=0.01)
    assert gaps[closest] == pytest.approx(0.045, abs=1e-3)
    # 0.04 m below the TCP, 0.02 m further out along +x, moving along +y.
    assert centres[closest] - tcp == pytest.approx([0.02, 0.0, -0.04], abs=1e-3)
    # A held arm is touched at the flange only, as case 3's UR5e at wrist 3.
    q0 = np.array(scenario.q0)
    tables = np.array([clearances(q0, scenario.obstacles_at(t))[:, 0] for t in times])
    worst = tables.min(axis=0)
    assert NAMES[int(np.argmin(worst))] == "flange"
    assert -0.04 < worst.min() < 0.0
    assert sorted(NAMES[i] for i in np.flatnonzero(worst <= 0.0)) == ["flange"]
    for name in ("base", "link_1", "shoulder", "link_2", "link_3", "elbow"):
        assert worst[NAMES.index(name)] > 0.3


# ------------------------------------------------------------------ blocked path
def test_iiwa_blocked_path_blocks_the_tool_and_the_forearm() -> None:
    scenario = load_scenario("iiwa_blocked_path")
    start = np.array(start_tcp(scenario))
    end = np.array(scenario.task.end_position(tuple(start)))
    assert float(np.linalg.norm(end - start)) == pytest.approx(1.0, abs=1e-4)
    tool, forearm = scenario.obstacles
    assert all(isinstance(o.motion, StaticMotion) for o in scenario.obstacles)
    # The straight TCP path goes through the tool sphere's centre, at the midpoint.
    centre = np.array(tool.at(0.0).position)
    s = float((centre - start) @ (end - start) / ((end - start) @ (end - start)))
    assert float(np.linalg.norm(centre - (start + s * (end - start)))) < 1e-3
    assert s == pytest.approx(0.5, abs=1e-3)
    # The forearm sphere stands 0.14 m above it, 0.02 m nearer the base.
    offset = np.subtract(forearm.at(0.0).position, tool.at(0.0).position)
    assert offset == pytest.approx([-0.02, 0.02, 0.14], abs=1e-9)
    # Followed exactly, the forearm (A6 housing, then link_5) meets the upper
    # sphere and the flange the one on the line, both around 2.6-2.7 s.
    qs = follow(scenario)
    t_tool, where_tool = first_contact(scenario, qs, tool.id)
    t_forearm, where_forearm = first_contact(scenario, qs, forearm.id)
    assert where_tool == "flange"
    assert where_forearm == "wrist"
    assert 2.5 < t_forearm < t_tool < 2.8
    deepest = min(
        (clearances(q, scenario.obstacles_at(0.0))[:, 1] for q in qs),
        key=lambda c: float(c.min()),
    )
    assert NAMES[int(np.argmin(deepest))] == "link_5"
    assert float(deepest.min()) < -0.1  # through the forearm's axis, nearly
    # Start and goal poses are clear: outside rho_0 = 0.15 m at the start,
    # more than 0.06 m at the goal.
    assert float(clearances(qs[0], scenario.obstacles_at(0.0)).min()) > 0.16
    assert float(clearances(qs[-1], scenario.obstacles_at(0.0)).min()) > 0.06


def test_iiwa_blocked_path_can_be_got_around_over_the_top() -> None:
    """Up 0.25 m over both spheres between y = -0.25 and 0.25 m: no contact."""
    scenario = load_scenario("iiwa_blocked_path")
    start = np.array(start_tcp(scenario))
    end = np.array(scenario.task.end_position(tuple(start)))
    x, _, z = start
    corners = [
        start,
        np.array([x, -0.25, z]),
        np.array([x, -0.20, z + 0.25]),
        np.array([x, 0.20, z + 0.25]),
        np.array([x, 0.25, z]),
        end,
    ]
    q = np.array(scenario.q0)
    rotation = tcp_transform(IIWA7, q)[:3, :3]
    worst = math.inf
    for a, b in itertools.pairwise(corners):
        for s in np.linspace(0.0, 1.0, 40):
            q = _solve(q, a + s * (b - a), rotation)
            assert within_limits(q[None])
            assert np.linalg.cond(geometric_jacobian(IIWA7, q)) < 100.0
            worst = min(worst, float(clearances(q, scenario.obstacles_at(0)).min()))
            assert min(self_clearances(q).values()) > 0.0
    assert np.allclose(tcp_pose(IIWA7, q)[:3], end, atol=1e-6)
    assert worst > 0.03


# ------------------------------------------------------------------ elbow
def test_iiwa_elbow_approach_reaches_the_elbow_not_the_tool() -> None:
    scenario = load_scenario("iiwa_elbow_approach")
    assert scenario.q0 == IIWA_CASE2_Q0
    assert scenario.task.kind is TaskKind.HOLD
    (sphere,) = scenario.obstacles
    assert isinstance(sphere.motion, WaypointMotion)
    q0 = np.array(scenario.q0)
    times = np.arange(0.0, scenario.duration_s, 0.01)
    tables = [clearances(q0, scenario.obstacles_at(float(t)))[:, 0] for t in times]
    minima = [float(c.min()) for c in tables]
    closest = int(np.argmin(minima))
    assert NAMES[int(np.argmin(tables[closest]))] == "elbow"
    assert minima[closest] == pytest.approx(-0.011, abs=1e-3)  # a held arm is touched
    assert times[closest] == pytest.approx(4.0, abs=0.02)
    # ... at the A4 housing only: the links meeting it stay clear, the wrist
    # and tool far away.
    for name in ("link_3", "link_4"):
        assert tables[closest][NAMES.index(name)] == pytest.approx(0.014, abs=2e-3)
    for name in ("wrist", "link_6", "flange"):
        assert min(float(c[NAMES.index(name)]) for c in tables) > 0.35
    assert minima[0] > 0.3  # starts outside every influence radius
    speeds = [scenario.obstacles_at(float(t))[0].speed for t in times[:390]]
    assert speeds == pytest.approx([0.1] * len(speeds))
    # The elbow point and A4 axis the description gives.
    frame = link_transforms(IIWA7, q0)[IIWA7.elbow_frame]
    assert fmt([float(v) for v in frame[:3, 3]]) in scenario.description
    assert frame[:3, 2] == pytest.approx([-0.549, -0.836, 0.0], abs=1e-3)


def test_iiwa_elbow_approach_can_be_cleared_in_the_null_space() -> None:
    """The redundant iiwa can swing its elbow clear with the TCP pose held."""
    scenario = load_scenario("iiwa_elbow_approach")
    obstacles = scenario.obstacles_at(scenario.duration_s)
    q = np.array(scenario.q0)
    target = tcp_transform(IIWA7, q)
    h = 1e-6
    for _ in range(200):
        if float(clearances(q, obstacles).min()) > 0.02:
            break
        base = float(clearances(q, obstacles).min())
        gradient = np.array(
            [
                (float(clearances(q + h * e, obstacles).min()) - base) / h
                for e in np.eye(IIWA7.dof)
            ]
        )
        jacobian = geometric_jacobian(IIWA7, q)
        null = np.eye(IIWA7.dof) - np.linalg.pinv(jacobian) @ jacobian
        step = null @ gradient
        q = _solve(
            q + 0.01 * step / float(np.linalg.norm(step)), target[:3, 3], target[:3, :3]
        )
    assert float(clearances(q, obstacles).min()) > 0.02
    assert np.allclose(tcp_transform(IIWA7, q), target, atol=1e-8)
    assert within_limits(q[None])
    assert min(self_clearances(q).values()) > 0.0


# ------------------------------------------------------------------ fast crossing
def test_iiwa_fast_crossing_passes_under_the_tcp_at_half_a_metre_per_second() -> None:
    scenario = load_scenario("iiwa_fast_crossing")
    assert scenario.q0 == IIWA_CASE2_Q0
    (sphere,) = scenario.obstacles
    assert isinstance(sphere.motion, WaypointMotion)
    start = np.array(start_tcp(scenario))
    end = np.array(scenario.task.end_position(tuple(start)))
    assert end - start == pytest.approx([0.0, 0.6, 0.0])
    assert sphere.motion.speed == 0.5
    times = np.arange(0.0, scenario.duration_s, 0.01)
    states = [scenario.obstacles_at(float(t))[0] for t in times]
    moving = [o.speed for o in states if o.speed > 0.0]
    assert moving == pytest.approx([0.5] * len(moving))
    assert len(moving) * 0.01 == pytest.approx(2.0, abs=0.02)
    # Perpendicular to the line, towards the base, and it passes the TCP
    # closest at the midpoint.
    velocity = np.array(states[250].velocity)
    assert float(velocity @ (end - start)) == pytest.approx(0.0, abs=1e-12)
    assert velocity == pytest.approx([-0.5, 0.0, 0.0])
    gaps = [
        float(
            np.linalg.norm(
                np.subtract(
                    o.position, scenario.task.reference(t, tuple(start)).position
                )
            )
        )
        for o, t in zip(states, times, strict=True)
    ]
    closest = int(np.argmin(gaps))
    assert times[closest] == pytest.approx(2.5, abs=0.02)
    assert gaps[closest] == pytest.approx(0.065, abs=1e-3)
    # A passive arm on the line is hit at the flange; the rest of it is not,
    # and the sphere stops clear of the base and lower arm.
    qs = follow(scenario)
    tables = [
        clearances(q, scenario.obstacles_at(k * DT_S))[:, 0] for k, q in enumerate(qs)
    ]
    worst = int(np.argmin([t.min() for t in tables]))
    assert NAMES[int(np.argmin(tables[worst]))] == "flange"
    assert float(tables[worst].min()) == pytest.approx(-0.010, abs=2e-3)
    assert worst * DT_S == pytest.approx(2.5, abs=0.05)
    for name in ("base", "link_1", "shoulder", "link_2", "link_3", "elbow", "link_4"):
        assert min(float(t[NAMES.index(name)]) for t in tables) > 0.05
    for name in ("link_5", "wrist", "link_6"):
        assert min(float(t[NAMES.index(name)]) for t in tables) > 0.0
    # It stops at 2.8 s, 0.15 m past the line; the goal pose is outside rho_0.
    assert states[280].speed == 0.0 < states[279].speed
    assert np.subtract(states[-1].position, states[250].position) == pytest.approx(
        [-0.15, 0.0, 0.0]
    )
    assert min(float(t.min()) for t in tables[round(2.8 / DT_S) :]) > 0.08
    assert float(tables[-1].min()) > 0.15
    assert float(tables[0].min()) > 0.2  # starts outside r_sup = 0.2 m
