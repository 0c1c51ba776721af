"""The UR5e comparison set: each scenario's geometry does what its description says.

The arm's motion along a straight-line task is computed here the way an ideal
controller without avoidance would follow it: the TCP exactly on the line, the
orientation held at q0 (resolved by Newton steps on the emulator's own
kinematics, warm-started along the line). Clearances are the emulator's ground
truth (:mod:`robot_emulator.clearance`).
"""

from __future__ import annotations

import itertools
import math
import re
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from protocol.wire.obstacles import Obstacle
from protocol.world.robots import UR5E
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
    tcp_pose,
    tcp_transform,
)
from tests.unit.protocol.scenario_sets import COMPARISON_UR5E as COMPARISON

Array = npt.NDArray[np.float64]
FORMAT_MD = Path(__file__).resolve().parents[3] / "protocol/world/scenarios/FORMAT.md"
NAMES = [c.name for c in UR5E.capsules]
STRUCTURAL_PAIRS = {("base", "upper_arm"), ("wrist_1", "wrist_3")}
"""Non-adjacent capsule pairs the structure holds at a fixed small distance."""
DT_S = 0.02


def start_tcp(scenario: Scenario) -> tuple[float, float, float]:
    x, y, z = tcp_pose(UR5E, scenario.q0)[:3]
    return (float(x), float(y), float(z))


def _solve(q: Array, p: Array, rotation: Array) -> Array:
    """Joints putting the TCP at ``p`` with ``rotation``, Newton from ``q``."""
    for _ in range(50):
        transform = tcp_transform(UR5E, q)
        current = transform[:3, :3]
        e_r = 0.5 * sum(np.cross(current[:, i], rotation[:, i]) for i in range(3))
        error = np.concatenate([p - transform[:3, 3], e_r])
        if float(np.linalg.norm(error)) < 1e-10:
            break
        q = q + np.linalg.solve(geometric_jacobian(UR5E, q), error)
    return q


def follow(scenario: Scenario, offset: tuple[float, float, float] = (0, 0, 0)) -> Array:
    """Joints (K, 6) every DT_S of the task followed exactly (no avoidance)."""
    q = np.array(scenario.q0)
    start = start_tcp(scenario)
    rotation = tcp_transform(UR5E, q)[:3, :3]
    rows = []
    for t in np.arange(0.0, scenario.duration_s + DT_S / 2, DT_S):
        p = np.array(scenario.task.reference(float(t), start).position)
        q = _solve(q, p + np.array(offset), rotation)
        rows.append(q)
    return np.array(rows)


def clearances(q: Array, obstacles: tuple[Obstacle, ...]) -> Array:
    """Ground-truth clearance (capsules, obstacles) of the arm at ``q`` [m]."""
    segments = capsule_segments_in_base(UR5E, q)
    arrays = tuple(np.array(column) for column in zip(*segments, strict=True))
    return capsule_clearances((arrays[0], arrays[1], arrays[2]), obstacles)


def self_clearances(q: Array) -> dict[tuple[str, str], float]:
    """Clearance of every pair of capsules that may meet [m].

    Excluded: pairs on the same or adjacent bodies (consecutive capsule-bearing
    frames) and :data:`STRUCTURAL_PAIRS`.
    """
    segments = capsule_segments_in_base(UR5E, q)
    p0 = np.array([s[0] for s in segments])
    p1 = np.array([s[1] for s in segments])
    radii = np.array([s[2] for s in segments])
    table = segment_segment_distances(p0, p1, p0, p1) - radii[:, None] - radii
    links = [c.link for c in UR5E.capsules]
    rank = {link: i for i, link in enumerate(sorted(set(links)))}
    out = {}
    for i in range(len(links)):
        for j in range(i + 1, len(links)):
            pair = (NAMES[i], NAMES[j])
            if (
                abs(rank[links[i]] - rank[links[j]]) > 1
                and pair not in STRUCTURAL_PAIRS
            ):
                out[pair] = float(table[i, j])
    return out


def first_contact(scenario: Scenario, qs: Array, capsule: str, oid: int) -> float:
    """First time [s] ``capsule`` touches obstacle ``oid`` along ``qs`` (inf: never)."""
    k = NAMES.index(capsule)
    j = [o.id for o in scenario.obstacles].index(oid)
    for step, q in enumerate(qs):
        t = step * DT_S
        if clearances(q, scenario.obstacles_at(t))[k, j] <= 0.0:
            return t
    return math.inf


# ------------------------------------------------------------------ all of them
def test_the_set_is_shipped_and_listed_in_format_md() -> None:
    assert set(COMPARISON) <= set(list_scenarios())
    text = FORMAT_MD.read_text(encoding="utf-8")
    for name in COMPARISON:
        assert f"| `{name}` | comparison set:" in text


@pytest.mark.parametrize("name", COMPARISON)
def test_loads_and_states_its_coordinates(name: str) -> None:
    scenario = load_scenario(name)
    assert scenario.name == name
    assert scenario.robot == "ur5e"
    assert "upright" in scenario.description
    assert "Comparison set" in scenario.description
    x, y, z = start_tcp(scenario)
    assert f"({x:.4f}, {y:.4f}, {z:.4f})" in scenario.description
    for spec in scenario.obstacles:
        motion = spec.motion
        points = (
            [motion.position]
            if isinstance(motion, StaticMotion)
            else list(motion.points)
            if isinstance(motion, WaypointMotion)
            else []
        )
        for p in points:
            assert f"({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f})" in scenario.description
    if scenario.task.kind is TaskKind.LINE:
        end = scenario.task.end_position((x, y, z))
        assert f"({end[0]:.4f}, {end[1]:.4f}, {end[2]:.4f})" in scenario.description


@pytest.mark.parametrize("name", COMPARISON)
def test_starts_contact_free_and_stays_within_joint_limits(name: str) -> None:
    scenario = load_scenario(name)
    q0 = np.array(scenario.q0)
    if scenario.obstacles:
        assert float(clearances(q0, scenario.obstacles_at(0.0)).min()) > 0.1
    assert min(self_clearances(q0).values()) > 0.05
    qs = follow(scenario)
    assert np.all(qs >= np.array(UR5E.q_min)) and np.all(qs <= np.array(UR5E.q_max))
    # The task is followed: the line is reachable without a singularity.
    assert max(np.linalg.cond(geometric_jacobian(UR5E, q)) for q in qs) < 100.0


def test_structural_pairs_never_change() -> None:
    """The excluded pairs keep their distance in any configuration."""
    rng = np.random.default_rng(3)
    segments_home = capsule_segments_in_base(UR5E, UR5E.home_q)
    for q in rng.uniform(-math.pi, math.pi, (50, 6)):
        segments = capsule_segments_in_base(UR5E, q)
        for a, b in STRUCTURAL_PAIRS:
            i, j = NAMES.index(a), NAMES.index(b)

            def gap(
                s: list[tuple[Array, Array, float]], i: int = i, j: int = j
            ) -> float:
                d = segment_segment_distances(
                    s[i][0][None], s[i][1][None], s[j][0][None], s[j][1][None]
                )
                return float(d[0, 0]) - s[i][2] - s[j][2]

            assert gap(segments) == pytest.approx(gap(segments_home), abs=1e-9)
            assert 0.0 < gap(segments) < 0.02


# ------------------------------------------------------------------ blocked path
def test_blocked_path_blocks_the_tool_and_the_forearm() -> None:
    scenario = load_scenario("blocked_path")
    start = np.array(start_tcp(scenario))
    end = np.array(scenario.task.end_position(tuple(start)))
    assert float(np.linalg.norm(end - start)) == pytest.approx(1.0)
    tool, forearm = scenario.obstacles
    assert all(isinstance(o.motion, StaticMotion) for o in scenario.obstacles)
    # The straight TCP path goes through the tool sphere inflated by the
    # wrist-3 capsule radius (here: through its centre, at the midpoint).
    centre = np.array(tool.at(0.0).position)
    s = float((centre - start) @ (end - start) / ((end - start) @ (end - start)))
    foot = start + s * (end - start)
    assert float(np.linalg.norm(centre - foot)) < tool.size[0] + 0.045
    assert s == pytest.approx(0.5, abs=1e-3)
    # Followed exactly, the tool meets the first sphere, then the forearm the
    # second, with the forearm sphere at the height of the forearm axis.
    qs = follow(scenario)
    t_tool = first_contact(scenario, qs, "wrist_3", tool.id)
    t_forearm = first_contact(scenario, qs, "forearm", forearm.id)
    assert 2.5 < t_tool < t_forearm < 3.7
    segments = capsule_segments_in_base(UR5E, scenario.q0)
    forearm_z = segments[NAMES.index("forearm")][1][2]
    assert forearm.at(0.0).position[2] == pytest.approx(forearm_z, abs=1e-3)
    # Start and goal poses are clear: outside r_inf = 0.15 m at the start,
    # more than 0.07 m at the goal.
    assert float(clearances(qs[0], scenario.obstacles_at(0.0)).min()) > 0.15
    assert float(clearances(qs[-1], scenario.obstacles_at(0.0)).min()) > 0.07


def test_blocked_path_can_be_got_around_over_the_top() -> None:
    """Up 0.2 m, along the line lifted, down to the goal: no contact."""
    scenario = load_scenario("blocked_path")
    start = np.array(start_tcp(scenario))
    end = np.array(scenario.task.end_position(tuple(start)))
    lift = np.array([0.0, 0.0, 0.2])
    corners = [start, start + lift, end + lift, end]
    q = np.array(scenario.q0)
    rotation = tcp_transform(UR5E, q)[:3, :3]
    worst = math.inf
    for a, b in itertools.pairwise(corners):
        for s in np.linspace(0.0, 1.0, 40):
            q = _solve(q, a + s * (b - a), rotation)
            worst = min(worst, float(clearances(q, scenario.obstacles_at(0)).min()))
            assert min(self_clearances(q).values()) > 0.0
    assert np.allclose(tcp_pose(UR5E, q)[:3], end, atol=1e-6)
    assert worst > 0.01


# ------------------------------------------------------------------ elbow
def test_elbow_approach_reaches_the_elbow_not_the_tool() -> None:
    scenario = load_scenario("elbow_approach")
    assert scenario.task.kind is TaskKind.HOLD
    (sphere,) = scenario.obstacles
    assert isinstance(sphere.motion, WaypointMotion)
    q0 = np.array(scenario.q0)
    times = np.arange(0.0, scenario.duration_s, 0.01)
    tables = [clearances(q0, scenario.obstacles_at(float(t)))[:, 0] for t in times]
    minima = [float(c.min()) for c in tables]
    closest = int(np.argmin(minima))
    assert NAMES[int(np.argmin(tables[closest]))] == "elbow"
    assert -0.02 < minima[closest] < 0.0  # a held arm would be touched
    assert times[closest] == pytest.approx(3.86, abs=0.02)
    # ... at the elbow only: the wrist and tool stay far away.
    for name in ("wrist_1", "wrist_2", "wrist_3"):
        assert min(float(c[NAMES.index(name)]) for c in tables) > 0.35
    assert minima[0] > 0.3  # starts outside every influence radius
    speeds = [scenario.obstacles_at(float(t))[0].speed for t in times[:300]]
    assert speeds == pytest.approx([0.1] * len(speeds))


# ------------------------------------------------------------------ fast crossing
def test_fast_crossing_passes_under_the_tcp_at_half_a_metre_per_second() -> None:
    scenario = load_scenario("fast_crossing")
    (sphere,) = scenario.obstacles
    assert isinstance(sphere.motion, WaypointMotion)
    start = np.array(start_tcp(scenario))
    end = np.array(scenario.task.end_position(tuple(start)))
    assert sphere.motion.speed == 0.5
    times = np.arange(0.0, scenario.duration_s, 0.01)
    states = [scenario.obstacles_at(float(t))[0] for t in times]
    moving = [o.speed for o in states if o.speed > 0.0]
    assert moving == pytest.approx([0.5] * len(moving))
    assert len(moving) * 0.01 == pytest.approx(2.0, abs=0.02)
    # Perpendicular to the line, and it passes the TCP closest at the midpoint.
    velocity = np.array(states[250].velocity)
    assert float(velocity @ (end - start)) == pytest.approx(0.0, abs=1e-12)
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
    # A passive arm on the line is hit at the wrist; the rest of it is not.
    qs = follow(scenario)
    tables = [
        clearances(q, scenario.obstacles_at(k * DT_S))[:, 0] for k, q in enumerate(qs)
    ]
    worst = int(np.argmin([t.min() for t in tables]))
    assert NAMES[int(np.argmin(tables[worst]))] == "wrist_3"
    assert tables[worst].min() < 0.0
    for name in ("base", "shoulder", "upper_arm", "elbow", "forearm"):
        assert min(float(t[NAMES.index(name)]) for t in tables) > 0.05
    assert float(tables[0].min()) > 0.2  # starts outside r_sup = 0.2 m


# ------------------------------------------------------------------ self collision
def test_self_collision_drives_the_wrist_onto_the_shoulder() -> None:
    scenario = load_scenario("self_collision")
    assert scenario.obstacles == ()
    qs = follow(scenario)
    start = self_clearances(qs[0])
    assert min(start.values()) > 0.05
    ends = self_clearances(qs[-1])
    pair = min(ends, key=ends.__getitem__)
    assert pair == ("shoulder", "wrist_3")
    assert ends[pair] == pytest.approx(-0.034, abs=2e-3)
    assert ends[("upper_arm", "wrist_3")] == pytest.approx(-0.024, abs=2e-3)
    # Only the wrist meets the shoulder and upper arm, from about 3.9 s.
    touching = {p for q in qs for p, d in self_clearances(q).items() if d <= 0.0}
    assert touching == {("shoulder", "wrist_3"), ("upper_arm", "wrist_3")}
    first = next(k for k, q in enumerate(qs) if min(self_clearances(q).values()) <= 0)
    assert first * DT_S == pytest.approx(3.9, abs=0.1)
    match = re.search(r"q about \[([^\]]+)\]", scenario.description)
    assert match is not None
    stated = [float(v) for v in match.group(1).split(",")]
    assert np.allclose(stated, qs[-1], atol=0.01)


# ------------------------------------------------------------------ pinch
def test_pinch_leaves_a_narrow_open_path_between_two_influence_zones() -> None:
    scenario = load_scenario("pinch")
    near, far = sorted(
        scenario.obstacles_at(0.0), key=lambda o: abs(o.position[0] + 0.4919)
    )
    gap = abs(near.position[0] - far.position[0]) - near.size[0] - far.size[0]
    assert gap == pytest.approx(0.2)  # < 2 x 0.15 m, any strategy's margin
    qs = follow(scenario)
    closest = min(float(clearances(q, scenario.obstacles_at(0.0)).min()) for q in qs)
    # Open for a layer that keeps 0.02 m, but only just.
    assert 0.02 < closest < 0.04
    assert f"{closest:.3f} m between the arm" in scenario.description


# ------------------------------------------------------------------ frozen crossing
def test_frozen_crossing_hits_an_arm_stopped_when_the_feed_froze() -> None:
    scenario = load_scenario("frozen_crossing")
    assert scenario.feed_freeze == (1.0, 1.5)
    q0 = np.array(scenario.q0)

    def at_rest(t: float) -> float:
        return float(clearances(q0, scenario.obstacles_at(t)).min())

    assert at_rest(1.0) == pytest.approx(0.202, abs=1e-3)  # when it freezes
    times = np.arange(0.0, scenario.duration_s, 0.01)
    first = next(t for t in times if at_rest(float(t)) <= 0.0)
    assert first == pytest.approx(2.35, abs=0.011)  # inside the freeze
    assert at_rest(2.5) < 0.0  # still inside when the feed comes back
    assert min(at_rest(float(t)) for t in times) < -0.1  # swept through
