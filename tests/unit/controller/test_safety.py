"""The safety layer (controller.safety): constraints, one-step safety, least violation.

The references are written here from the formulas of the module docstring
(box, dampers, cap), and the one-step check recomputes the distances with
the scene builder at ``q + qd dt`` (exact kinematics, obstacles moved by
their velocity), not with the layer's linearisation.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.command_guard import CommandGuard, GuardVerdict
from controller.geometry import SceneBuilder, StaleSceneError, compute_scene
from controller.model import RobotModel
from controller.safety import (
    PairRows,
    SafetyLayer,
    SafetyParams,
    layer_rows,
    rows_from_scene,
    rows_from_self,
    stack,
)
from controller.self_collision import SelfCollision, self_obstacle_id
from protocol.process.config import ConfigError
from protocol.rtde import command_channel as cc
from protocol.wire.obstacles import Obstacle, Shape
from protocol.world.robots import IIWA7, UR5E, RobotDescription, get_description
from tests.unit.controller.controller_cases import Array

DT = 0.002
H = (1 + cc.DEFAULT_WATCHDOG_CYCLES) * DT
"""How far ahead the speed cap looks [s]: the watchdog window."""
TOL = 1e-9
REACH = 1.0
"""[m] bounds the distance of any capsule point from any joint axis (both robots)."""
ONE_STEP_EPS = 0.5 * (6 * 0.5 * DT) ** 2 * REACH
"""[m] the second-order bound at ``cap_min`` on six joints (closed-loop tests)."""
ROBOTS = ("ur5e", "iiwa7")
EXAMPLES = settings(max_examples=25)
D_SAFE = SafetyParams().d_safe
_TRIES = 20


@lru_cache(maxsize=4)
def _model(name: str) -> RobotModel:
    return RobotModel.from_description(get_description(name))


@lru_cache(maxsize=4)
def _self_collision(name: str) -> SelfCollision:
    return SelfCollision.for_model(_model(name))


def _layer(desc: RobotDescription, params: SafetyParams | None = None) -> SafetyLayer:
    return SafetyLayer(desc.qd_max, desc.qdd_max, desc.q_min, desc.q_max, DT, params)


def _vec3(a: Array) -> tuple[float, float, float]:
    return float(a[0]), float(a[1]), float(a[2])


# ------------------------------------------------------------ references
def _box(layer: SafetyLayer, prev: Array, cap: float) -> tuple[Array, Array]:
    """Speed interval meets the acceleration window; else the window's near end."""
    v = np.minimum(layer.qd_max, cap)
    a = layer.qdd_max * DT
    prev = np.clip(prev, -layer.qd_max, layer.qd_max)
    lo = np.maximum(-v, prev - a)
    hi = np.minimum(v, prev + a)
    below = prev + a < -v  # the window lies under the speed interval
    above = prev - a > v
    lo = np.where(below, prev + a, np.where(above, prev - a, lo))
    hi = np.where(below, prev + a, np.where(above, prev - a, hi))
    return lo, hi


def _cap(layer: SafetyLayer, rows: PairRows, prev: Array) -> float:
    """The cap at the capping rows' distance ``H`` ahead at ``prev``'s rate."""
    p = layer.params
    top = float(layer.qd_max.max())
    if not rows.capped.any():
        return top
    rate = rows.gradient[rows.capped] @ prev + rows.drift[rows.capped]
    d = float(np.min(rows.d[rows.capped] + H * np.minimum(rate, 0.0)))
    ramp = min(max((d - p.d_safe) / (p.cap_distance - p.d_safe), 0.0), 1.0)
    return p.cap_min + (top - p.cap_min) * ramp


def _damper_margins(layer: SafetyLayer, q: Array, qd: Array, rows: PairRows) -> Array:
    """``d_dot - bound`` of every damper row (obstacle, self, joint limits)."""
    p = layer.params
    near = rows.d < layer.d_influence
    d_dot = rows.gradient[near] @ qd + rows.drift[near]
    span = layer.d_influence - p.d_safe
    pairs = d_dot + layer.xi * (rows.d[near] - p.d_safe) / span
    out = [pairs]
    for margin, rate in ((q - layer.q_min, qd), (layer.q_max - q, -qd)):
        inside = margin < layer.joint_influence
        rho = layer.joint_influence[inside] - p.joint_margin
        bound = -layer.joint_xi[inside] * (margin[inside] - p.joint_margin) / rho
        out.append(rate[inside] - bound)
    return np.concatenate(out)


def _in_box(layer: SafetyLayer, qd: Array, prev: Array, rows: PairRows) -> bool:
    """The speed and cap limits, and the guard's own acceleration test."""
    v = np.minimum(layer.qd_max, _cap(layer, rows, prev))
    step = np.abs(qd - prev) / (layer.qdd_max * DT)
    return bool(np.all(np.abs(qd) <= v) and float(np.max(step)) <= 1.0)


# ------------------------------------------------------------ scenes
@st.composite
def _situation(
    draw: st.DrawFn, names: tuple[str, ...] = ROBOTS, speed_max: float = 0.5
) -> tuple[str, Array, list[Obstacle], Array, Array]:
    """Robot, ``q``, spheres near random capsules, desired and previous commands.

    The start is clear: no self or obstacle distance under ``d_s`` (the
    configuration and each sphere are drawn again until so); obstacles close
    in at up to ``speed_max``. The previous command is rest, random, or
    within one step of the desired one.
    """
    name = draw(st.sampled_from(names))
    desc = get_description(name)
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    lo = np.maximum(np.array(desc.q_min), -math.pi)
    hi = np.minimum(np.array(desc.q_max), math.pi)
    model = _model(name)
    for _ in range(_TRIES):
        q = rng.uniform(lo, hi)
        model.update(q)
        if _self_collision(name).scene().d_min >= D_SAFE:
            break
    seg = model.capsule_segments()
    obstacles: list[Obstacle] = []
    for i in range(draw(st.integers(1, 4))):
        for _ in range(_TRIES):
            k = int(rng.integers(len(seg.radius)))
            on_axis = seg.p0[k] + rng.uniform() * seg.d_l[k]
            direction = rng.normal(size=3)
            direction /= np.linalg.norm(direction)
            radius = float(rng.uniform(0.03, 0.1))
            gap = D_SAFE + (0.2 - D_SAFE) * float(rng.uniform()) ** 3
            centre = on_axis + direction * (seg.radius[k] + radius + gap)
            velocity = rng.normal(size=3)
            velocity *= rng.uniform(0.0, speed_max) / np.linalg.norm(velocity)
            obstacle = Obstacle(
                i,
                Shape.SPHERE,
                _vec3(centre),
                size=(radius,),
                velocity=_vec3(velocity),
            )
            if compute_scene(model, [obstacle]).d_min >= D_SAFE:
                obstacles.append(obstacle)
                break
    qd_max = np.array(desc.qd_max)
    desired = rng.uniform(-qd_max, qd_max) * draw(st.sampled_from([0.05, 0.5, 1.0]))
    step = np.array(desc.qdd_max) * DT
    prev = draw(
        st.sampled_from(
            [
                np.zeros(desc.dof),
                rng.uniform(-qd_max, qd_max) * 0.3,
                desired + rng.uniform(-step, step) * 0.9,
            ]
        )
    )
    return name, q, obstacles, desired, np.clip(prev, -qd_max, qd_max)


def _rows(
    name: str, q: Array, obstacles: list[Obstacle], layer: SafetyLayer
) -> PairRows:
    """Obstacle and self rows up to the layer's ``d_i``."""
    model = _model(name)
    model.update(q)
    scene = compute_scene(model, obstacles)
    self_scene = _self_collision(name).scene()
    return stack(
        rows_from_scene(scene, layer.d_influence),
        rows_from_self(self_scene, layer.d_influence),
    )


def _distances(name: str, q: Array, obstacles: list[Obstacle]) -> Array:
    """Every obstacle and self distance at ``q`` [m] (exact kinematics)."""
    model = _model(name)
    model.update(q)
    return np.concatenate(
        [compute_scene(model, obstacles).d, _self_collision(name).scene().d]
    )


def _moved(obstacles: list[Obstacle], dt: float) -> list[Obstacle]:
    out = []
    for o in obstacles:
        p = np.array(o.position) + dt * np.array(o.velocity)
        out.append(
            Obstacle(
                o.id,
                o.shape,
                _vec3(p),
                size=o.size,
                velocity=o.velocity,
            )
        )
    return out


# ------------------------------------------------------------ properties
@EXAMPLES
@given(_situation())
def test_every_hard_constraint_holds_and_every_damper_when_feasible(
    case: tuple[str, Array, list[Obstacle], Array, Array],
) -> None:
    name, q, obstacles, desired, prev = case
    desc = get_description(name)
    layer = _layer(desc)
    rows = _rows(name, q, obstacles, layer)
    result = layer.filter(q, desired, prev, rows)
    cap = _cap(layer, rows, prev)
    assert result.speed_cap == pytest.approx(cap, abs=1e-12)
    lo, hi = _box(layer, prev, cap)
    assert np.all(result.qd >= lo - TOL)
    assert np.all(result.qd <= hi + TOL)
    if not result.infeasible:
        assert result.slack_max == 0.0
        assert np.all(_damper_margins(layer, q, result.qd, rows) >= -TOL)
    # What the layer returns, the guard lets through unchanged.
    guard = CommandGuard(desc.qd_max, desc.qdd_max, DT)
    guard.reset(prev)
    sent, verdict = guard(result.qd)
    assert verdict is GuardVerdict.PASSED
    assert np.array_equal(sent, result.qd)


@EXAMPLES
@given(_situation())
def test_one_step_with_exact_kinematics_keeps_d_safe(
    case: tuple[str, Array, list[Obstacle], Array, Array],
) -> None:
    name, q, obstacles, desired, prev = case
    layer = _layer(get_description(name))
    rows = _rows(name, q, obstacles, layer)
    result = layer.filter(q, desired, prev, rows)
    if result.infeasible:
        return
    before = _distances(name, q, obstacles)
    after = _distances(name, q + DT * result.qd, _moved(obstacles, DT))
    kept = before >= layer.d_safe
    # The prediction is first order; the path of a point curves by at most
    # (sum |qd_j| dt)^2 / 2 times its lever (module docstring).
    second_order = 0.5 * (float(np.abs(result.qd).sum()) * DT) ** 2 * REACH
    assert np.all(after[kept] >= layer.d_safe - second_order - 1e-12)


@EXAMPLES
@given(_situation())
def test_a_command_that_satisfies_everything_comes_back_unchanged(
    case: tuple[str, Array, list[Obstacle], Array, Array],
) -> None:
    name, q, obstacles, desired, prev = case
    layer = _layer(get_description(name))
    rows = _rows(name, q, obstacles, layer)
    first = layer.filter(q, desired, prev, rows)
    # Fed back, the layer's own output is (nearly) a fixed point; a command
    # that satisfies everything comes back bit for bit, one that violates
    # something does not (within rounding of a bound, either may happen).
    for command in (desired, first.qd, 0.5 * (first.qd + prev)):
        result = layer.filter(q, command, prev, rows)
        in_box = _in_box(layer, command, prev, rows)
        margin = float(np.min(_damper_margins(layer, q, command, rows), initial=1.0))
        if in_box and margin >= 1e-12:
            assert not result.modified
        elif not in_box or margin < -1e-12:
            assert result.modified
        if not result.modified:
            assert np.array_equal(result.qd, command)
    if not first.infeasible:
        # (Not with slack: the penalty moves a point that violates further.)
        again = layer.filter(q, first.qd, prev, rows)
        assert np.allclose(again.qd, first.qd, atol=1e-9)


@EXAMPLES
@given(_situation(), st.integers(0, 2**32 - 1))
def test_output_is_continuous_in_the_command(
    case: tuple[str, Array, list[Obstacle], Array, Array], seed: int
) -> None:
    name, q, obstacles, desired, prev = case
    layer = _layer(get_description(name))
    rows = _rows(name, q, obstacles, layer)
    step = np.random.default_rng(seed).normal(size=desired.shape)
    step *= 1e-4 / np.linalg.norm(step)
    a = layer.filter(q, desired, prev, rows)
    b = layer.filter(q, desired + step, prev, rows)
    # A W-projection is non-expansive; a switch between the hard and the
    # slack problem adds at most the penalty's bias.
    assert np.linalg.norm(b.qd - a.qd) <= 1e-4 + 1e-6


def test_a_safe_command_is_returned_without_a_solver() -> None:
    model = _model("ur5e")
    q = np.array(UR5E.home_q)
    model.update(q)
    seg = model.capsule_segments()
    centre = seg.p1[2] + np.array([0.0, 0.0, seg.radius[2] + 0.05 + 0.1])
    obstacle = Obstacle(0, Shape.SPHERE, _vec3(centre), size=(0.05,))
    layer = _layer(UR5E)
    rows = rows_from_scene(compute_scene(model, [obstacle]), layer.d_influence)
    assert rows.d.size
    desired = np.full(6, 0.01)
    result = layer.filter(q, desired, desired, rows)
    assert not result.modified
    assert result.qd is not desired
    assert np.array_equal(result.qd, desired)
    assert layer.modified_cycles == 0


# ------------------------------------------------------------ infeasible
def _closing(name: str, gap: float, speed: float) -> tuple[Array, list[Obstacle]]:
    """A sphere ``gap`` off the flange capsule, closing at ``speed`` (normal)."""
    desc = get_description(name)
    q = np.array(desc.home_q)
    model = _model(name)
    model.update(q)
    seg = model.capsule_segments()
    k = len(seg.radius) - 1
    outward = np.cross(seg.d_l[k], [0.0, 0.0, 1.0])
    if np.linalg.norm(outward) < 1e-6:
        outward = np.cross(seg.d_l[k], [1.0, 0.0, 0.0])
    outward /= np.linalg.norm(outward)
    tip = seg.p1[k]
    centre = tip + outward * (seg.radius[k] + 0.05 + gap)
    velocity = -speed * outward
    return q, [
        Obstacle(
            0,
            Shape.SPHERE,
            _vec3(centre),
            size=(0.05,),
            velocity=_vec3(velocity),
        )
    ]


@pytest.mark.parametrize("name", ROBOTS)
def test_infeasible_cycles_give_the_least_violating_command_and_are_counted(
    name: str,
) -> None:
    desc = get_description(name)
    layer = _layer(desc)
    q, obstacles = _closing(name, gap=0.021, speed=0.5)
    rows = _rows(name, q, obstacles, layer)
    n = desc.dof
    desired = np.zeros(n)
    result = layer.filter(q, desired, np.zeros(n), rows)
    assert result.infeasible and result.modified
    assert result.slack_max > 0.0
    assert (layer.infeasible_cycles, layer.infeasible_episodes) == (1, 1)
    lo, hi = _box(layer, np.zeros(n), result.speed_cap)
    assert np.all(result.qd >= lo - TOL)
    assert np.all(result.qd <= hi + TOL)
    # Optimality of 1/2 |qd - desired|^2 + w/2 |violation|^2 on the box (KKT):
    # the gradient points out of the box wherever a joint sits on an edge.
    w = layer.params.slack_weight
    margins = _damper_margins(layer, q, result.qd, rows)
    violation = np.maximum(-margins, 0.0)
    assert result.slack_max == pytest.approx(float(violation.max()), abs=1e-12)
    near = rows.d < layer.d_influence
    gradient = (result.qd - desired) - w * rows.gradient[near].T @ violation[
        : near.sum()
    ]
    scale = 1.0 + w * float(np.abs(rows.gradient).sum() * violation.max())
    at_lo = result.qd <= lo + 1e-12
    at_hi = result.qd >= hi - 1e-12
    inside = ~(at_lo | at_hi)
    assert np.all(np.abs(gradient[inside]) <= 1e-7 * scale)
    assert np.all(gradient[at_lo] >= -1e-7 * scale)
    assert np.all(gradient[at_hi] <= 1e-7 * scale)
    # No point of the box violates less (up to the penalty's bias).
    total = float(violation @ violation)
    rng = np.random.default_rng(0)
    for _ in range(200):
        other = rng.uniform(lo, hi)
        worse = np.maximum(-_damper_margins(layer, q, other, rows), 0.0)
        assert total <= float(worse @ worse) + 1e-5
    # The same situation again: one episode, two cycles; a feasible cycle ends it.
    layer.filter(q, desired, result.qd, rows)
    assert (layer.infeasible_cycles, layer.infeasible_episodes) == (2, 1)
    layer.filter(q, desired, result.qd, PairRows.empty(n))
    layer.filter(q, desired, np.zeros(n), rows)
    assert (layer.infeasible_cycles, layer.infeasible_episodes) == (3, 2)
    assert layer.cycles == 4


# ------------------------------------------------------------ the cap
@pytest.mark.parametrize("name", ROBOTS)
def test_the_cap_holds_near_an_obstacle_and_is_reached_at_the_deceleration_bound(
    name: str,
) -> None:
    desc = get_description(name)
    layer = _layer(desc)
    q, obstacles = _closing(name, gap=0.06, speed=0.0)
    rows = _rows(name, q, obstacles, layer)
    rest = np.zeros(desc.dof)
    cap = _cap(layer, rows, rest)
    assert cap < max(desc.qd_max)
    qd_max = np.array(desc.qd_max)
    full = qd_max * np.where(np.arange(desc.dof) % 2 == 0, 1.0, -1.0)
    # From rest: never above the cap (a static obstacle: the cap at d).
    assert cap == pytest.approx(layer.speed_cap(float(rows.d[rows.capped].min())))
    result = layer.filter(q, full, rest, rows)
    assert np.all(np.abs(result.qd) <= np.minimum(qd_max, cap) + 1e-12)
    # From full speed: decelerate at the bound until under the cap (the cap
    # of each cycle: the distance H ahead at the previous command).
    prev = full.copy()
    a = np.array(desc.qdd_max) * DT
    guard = CommandGuard(desc.qd_max, desc.qdd_max, DT)
    guard.reset(prev)
    for _ in range(1000):
        cap = _cap(layer, rows, prev)
        result = layer.filter(q, full, prev, rows)
        assert result.speed_cap == pytest.approx(cap, abs=1e-12)
        over = np.abs(prev) - a > np.minimum(qd_max, cap)
        expected = prev - np.sign(prev) * a
        assert np.allclose(result.qd[over], expected[over], atol=1e-12)
        sent, verdict = guard(result.qd)
        assert verdict is GuardVerdict.PASSED
        prev = sent.copy()
        if not over.any():
            break
    assert np.all(np.abs(prev) <= np.minimum(qd_max, cap) + 1e-12)


def test_the_cap_forbids_the_whirl_of_the_issue() -> None:
    """clik_repulsive's base went to pi rad/s from 0.137 m (activation 0.08)."""
    layer = _layer(UR5E)
    assert layer.speed_cap(0.137) == pytest.approx(1.84, abs=0.01)
    assert layer.speed_cap(0.06) == pytest.approx(1.22, abs=0.01)
    assert layer.speed_cap(layer.d_safe) == layer.params.cap_min
    assert layer.speed_cap(layer.params.cap_distance) == math.pi
    assert layer.speed_cap(0.137) < 0.6 * math.pi


# ------------------------------------------------------------ derivation
def test_gain_and_influence_follow_from_the_acceleration_limits() -> None:
    ur = _layer(UR5E)
    assert ur.a_brake == pytest.approx(8.0)
    assert ur.d_influence == pytest.approx(0.15)
    assert ur.xi == pytest.approx(math.sqrt(8.0 * 0.13))
    iiwa = _layer(IIWA7)
    assert iiwa.a_brake == pytest.approx(0.2 * 5.44)
    assert iiwa.d_influence == pytest.approx(0.02 + 0.25 / (0.2 * 5.44))
    assert iiwa.xi == pytest.approx(0.5)
    for layer in (ur, iiwa):
        span = layer.d_influence - layer.d_safe
        assert layer.xi**2 / span <= layer.a_brake * (1 + 1e-12)
        assert layer.xi >= layer.params.design_speed * (1 - 1e-12)
        assert layer.xi * DT / span < 0.02
        assert np.all(layer.joint_xi >= layer.qd_max * (1 - 1e-12))
        assert np.allclose(
            layer.joint_xi**2 / (layer.joint_influence - layer.params.joint_margin),
            layer.qdd_max,
        )
    given_xi = _layer(UR5E, SafetyParams(xi=2.0))
    assert given_xi.xi == 2.0
    assert given_xi.d_influence == pytest.approx(0.02 + 4.0 / 8.0)


def test_invalid_parameters_are_refused() -> None:
    with pytest.raises(ConfigError, match="d_influence"):
        SafetyParams(d_influence=0.01)
    with pytest.raises(ConfigError, match="cap_min"):
        SafetyParams(cap_min=0.0)
    with pytest.raises(ConfigError, match="xi"):
        SafetyParams(xi=math.inf)
    with pytest.raises(ValueError, match="one step"):
        SafetyLayer(UR5E.qd_max, UR5E.qdd_max, UR5E.q_min, UR5E.q_max, 1.0)
    with pytest.raises(ValueError, match="joint_weights"):
        _layer(UR5E, SafetyParams(joint_weights=(1.0, 2.0)))
    layer = _layer(UR5E)
    with pytest.raises(ValueError, match="finite"):
        layer.filter(np.zeros(6), np.full(6, math.nan), np.zeros(6), PairRows.empty(6))
    with pytest.raises(ValueError, match="finite"):
        layer.filter(np.zeros(6), np.zeros(6), np.full(6, math.inf), PairRows.empty(6))
    with pytest.raises(ValueError, match="q must be finite"):
        layer.filter(np.full(6, math.nan), np.zeros(6), np.zeros(6), PairRows.empty(6))
    with pytest.raises(ValueError, match="must be"):
        layer.filter(np.zeros(6), np.zeros(7), np.zeros(6), PairRows.empty(6))


# ------------------------------------------------------------ the rows
@pytest.mark.parametrize("name", ROBOTS)
def test_rows_are_the_distance_rates(name: str) -> None:
    """gradient = normal^T J_p (the pair's Jacobian), drift = -normal . v_obstacle,
    and a finite difference of the exact distance in q."""
    q, obstacles = _closing(name, gap=0.05, speed=0.3)
    model = _model(name)
    model.update(q)
    scene = compute_scene(model, obstacles)
    rows = rows_from_scene(scene, 0.3)
    index = np.flatnonzero(scene.d < 0.3)
    assert rows.d.size == index.size > 0
    for row, i in enumerate(index.tolist()):
        pair = scene[i]
        assert np.allclose(rows.gradient[row], pair.normal @ pair.J_p, atol=1e-12)
        assert rows.drift[row] == pytest.approx(-pair.normal @ pair.obstacle_velocity)
        assert rows.obstacle[row] == pair.obstacle_id
        assert rows.capsule[row] == pair.capsule_index
    assert rows.capped.all()
    h = 1e-7
    closest = int(np.argmin(rows.d))
    for j in range(model.n):
        step = np.zeros(model.n)
        step[j] = h
        model.update(q + step)
        plus = compute_scene(model, obstacles).d[index[closest]]
        model.update(q - step)
        minus = compute_scene(model, obstacles).d[index[closest]]
        assert (plus - minus) / (2 * h) == pytest.approx(
            rows.gradient[closest, j], abs=1e-6
        )


def test_beyond_the_influence_distance_the_closest_pair_still_sets_the_cap() -> None:
    layer = _layer(UR5E)
    q, obstacles = _closing("ur5e", gap=0.25, speed=0.0)
    model = _model("ur5e")
    model.update(q)
    scene = compute_scene(model, obstacles)
    assert layer.d_influence < scene.d_min < layer.params.cap_distance
    rows = rows_from_scene(scene, layer.d_influence)
    assert rows.d.tolist() == [scene.d_min]
    # Under the cap ahead by less than one period's change: it is reached.
    previous = np.full(6, layer.speed_cap(scene.d_min) - 0.15)
    ahead = layer.cap_distance_ahead(rows, previous)
    assert ahead <= scene.d_min
    cap = layer.speed_cap(ahead)
    assert cap < math.pi
    result = layer.filter(q, np.array(UR5E.qd_max), previous, rows)
    assert result.speed_cap == pytest.approx(cap)
    assert result.active == 0  # no damper beyond d_i
    assert np.allclose(result.qd, cap, rtol=0.0, atol=1e-12)
    assert rows_from_scene(compute_scene(model, []), layer.d_influence).d.size == 0


def test_points_and_normals_of_selected_pairs_match_the_whole_scene() -> None:
    """Spheres, capsules and boxes (coal's normals), degenerate or not."""
    model = _model("ur5e")
    model.update(np.array(UR5E.home_q))
    seg = model.capsule_segments()
    on_axis = seg.p0[4] + 0.5 * seg.d_l[4]
    obstacles = [
        Obstacle(0, Shape.SPHERE, _vec3(on_axis), size=(0.05,)),  # centre on an axis
        Obstacle(
            1,
            Shape.CAPSULE,
            _vec3(on_axis + np.array([0.0, 0.2, 0.0])),
            size=(0.04, 0.1),
        ),
        Obstacle(
            2, Shape.BOX, _vec3(on_axis + np.array([0.2, 0.0, 0.0])), size=(0.05,) * 3
        ),
    ]
    index = np.array([3, 4, 8, 12, 17, 20, 23], dtype=np.intp)
    fresh = compute_scene(model, obstacles).points_and_normals(index)
    whole = compute_scene(model, obstacles)
    expected = (whole.p_robot[index], whole.normal[index])
    cached = whole.points_and_normals(index)
    for got, cached_got, want in zip(fresh, cached, expected, strict=True):
        assert np.allclose(got, want, atol=1e-12)
        assert np.array_equal(cached_got, want)
    # Capsule pairs whose closest point is inside the obstacle's axis (t > 0).
    assert whole.t[8:16].any()


def test_self_rows_have_both_sides_moving_and_no_drift() -> None:
    model = _model("ur5e")
    q = np.array([0.0, -1.9, 2.6, -1.57, -1.57, 0.0])
    model.update(q)
    scene = _self_collision("ur5e").scene()
    rows = rows_from_self(scene, 0.5)
    index = np.flatnonzero(scene.d < 0.5)
    assert rows.d.size == index.size > 0
    assert np.array_equal(rows.gradient, scene.gradient_rows(index))
    assert not rows.drift.any()
    assert not rows.capped.any()
    assert list(rows.obstacle) == [self_obstacle_id(int(b)) for b in scene.b[index]]
    both = stack(rows, PairRows.empty(6))
    assert both.d.size == rows.d.size
    with pytest.raises(ValueError, match="joint counts"):
        stack(rows, PairRows.empty(7))
    with pytest.raises(ValueError, match="at least one"):
        stack()
    # Self rows bind the dampers but not the cap.
    layer = _layer(UR5E)
    result = layer.filter(q, np.zeros(6), np.zeros(6), rows)
    assert result.speed_cap == math.pi


def test_joint_limit_dampers_slow_a_joint_toward_its_limit() -> None:
    layer = _layer(IIWA7)
    q = np.array(IIWA7.home_q)
    q[1] = IIWA7.q_max[1] - 0.2  # inside joint 2's influence
    desired = np.zeros(7)
    desired[1] = IIWA7.qd_max[1]
    prev = desired.copy()
    result = layer.filter(q, desired, prev, PairRows.empty(7))
    rho = layer.joint_influence[1] - layer.params.joint_margin
    bound = layer.joint_xi[1] * (0.2 - layer.params.joint_margin) / rho
    assert result.modified
    assert result.active == 1
    assert result.qd[1] == pytest.approx(max(bound, prev[1] - IIWA7.qdd_max[1] * DT))


# ------------------------------------------------------------ closed loop
def _rollout(
    name: str, q: Array, obstacles: list[Obstacle], steps: int, *, layer_on: bool
) -> tuple[float, float, SafetyLayer]:
    """Hold still through the layer (or without it) while the obstacles move.

    Returns the smallest exact distance over the run [m], the largest joint
    speed commanded [rad/s] and the layer.
    """
    desc = get_description(name)
    layer = _layer(desc)
    model = _model(name)
    builder = SceneBuilder(model)
    self_collision = _self_collision(name)
    prev = np.zeros(desc.dof)
    d_min, speed = math.inf, 0.0
    for _ in range(steps):
        model.update(q)
        scene = builder(obstacles)
        self_scene = self_collision.scene()
        d_min = min(d_min, scene.d_min, self_scene.d_min)
        if layer_on:
            rows = stack(
                rows_from_scene(scene, layer.d_influence),
                rows_from_self(self_scene, layer.d_influence),
            )
            prev = layer.filter(q, np.zeros(desc.dof), prev, rows).qd
            speed = max(speed, float(np.abs(prev).max()))
        q = q + DT * prev
        obstacles = _moved(obstacles, DT)
    return d_min, speed, layer


@pytest.mark.parametrize("name", ROBOTS)
def test_an_obstacle_closing_at_the_design_speed_is_kept_at_d_safe(name: str) -> None:
    q, obstacles = _closing(name, gap=0.2, speed=0.5)
    d_min, _, layer = _rollout(name, q, obstacles, 400, layer_on=True)
    assert d_min >= layer.d_safe - ONE_STEP_EPS
    alone, _, _ = _rollout(name, q, obstacles, 400, layer_on=False)
    assert alone < 0.0


def test_the_issue_s_elbow_case_neither_whirls_nor_touches() -> None:
    """A sphere (r 0.05 m, 0.15 m/s) along the UR5e elbow's axis, from the
    issue's q0: without avoidance it touches; the layer keeps d_s, every joint
    under 1 rad/s (clik_repulsive drove the base at pi rad/s)."""
    q0 = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
    model = _model("ur5e")
    model.update(q0)
    seg = model.capsule_segments()
    k = model.capsule_names.index("elbow")
    axis = seg.d_l[k] / np.linalg.norm(seg.d_l[k])
    centre = seg.p1[k] + axis * (seg.radius[k] + 0.05 + 0.06)
    velocity = -0.15 * axis
    obstacles = [
        Obstacle(
            0,
            Shape.SPHERE,
            _vec3(centre),
            size=(0.05,),
            velocity=_vec3(velocity),
        )
    ]
    d_min, speed, layer = _rollout("ur5e", q0, obstacles, 800, layer_on=True)
    assert d_min >= layer.d_safe - ONE_STEP_EPS
    assert speed < 1.0
    alone, _, _ = _rollout("ur5e", q0, obstacles, 800, layer_on=False)
    assert alone < 0.0


def test_the_cap_looks_the_watchdog_window_ahead_of_closing_pairs_only() -> None:
    layer = _layer(UR5E)
    # The command period and the periods the robot goes on without a new one.
    assert layer.cap_horizon_s == H == (1 + cc.DEFAULT_WATCHDOG_CYCLES) * DT
    g = np.array([[1.0, 0, 0, 0, 0, 0], [0, 1.0, 0, 0, 0, 0]])
    rows = PairRows(
        d=np.array([0.10, 0.12]),
        gradient=g,
        drift=np.array([-0.5, 0.0]),  # the first pair's obstacle closes at 0.5 m/s
        obstacle=np.array([1, 2]),
        capsule=np.array([0, 1]),
        capped=np.array([True, True]),
    )
    rest = np.zeros(6)
    assert layer.cap_distance_ahead(rows, rest) == pytest.approx(0.10 - 0.5 * H)
    opening = np.array([2.0, 0, 0, 0, 0, 0])  # the arm outruns it: at d now
    assert layer.cap_distance_ahead(rows, opening) == pytest.approx(0.10)
    closing = np.array([0.0, -8.0, 0, 0, 0, 0])  # the second pair closes faster
    assert layer.cap_distance_ahead(rows, closing) == pytest.approx(0.12 - 8.0 * H)
    uncapped = rows._replace(capped=np.array([False, False]))
    assert layer.cap_distance_ahead(uncapped, rest) == math.inf
    result = layer.filter(np.zeros(6), np.zeros(6), rest, rows)
    assert result.speed_cap == pytest.approx(layer.speed_cap(0.10 - 0.5 * H))
    law = layer.speed_cap_law()
    assert law == {
        "d_safe": layer.d_safe,
        "cap_min": layer.params.cap_min,
        "cap_distance": layer.params.cap_distance,
        "cap_top": math.pi,
    }


def _layer_counts(layer: SafetyLayer) -> tuple[float, ...]:
    return (
        layer.cycles, layer.capped_cycles, layer.modified_cycles,
        layer.solver_fallbacks, layer.infeasible_cycles, layer.infeasible_episodes,
        layer.slack_max,
    )  # fmt: skip


@given(
    _situation(),
    st.sampled_from(["none", "self", "boxes"]),
    st.sampled_from([0.0, -0.25]),
)
def test_the_layer_cycle_in_one_call_is_the_rows_then_the_filter_to_the_bit(
    situation: tuple[str, Array, list[Obstacle], Array, Array],
    extra: str,
    drift_offset: float,
) -> None:
    name, q, obstacles, desired, prev = situation
    desc = get_description(name)
    model = _model(name)
    model.update(q)
    if extra == "boxes":  # explicit normals (and an empty self set)
        centre = model.capsule_segments().p1[-1] + np.array([0.0, 0.0, 0.12])
        obstacles = [
            *obstacles,
            Obstacle(9, Shape.BOX, _vec3(centre), size=(0.05, 0.04, 0.03)),
        ]
    scene = SceneBuilder(model)(obstacles)
    own = _self_collision(name) if extra == "self" else None
    one, two = _layer(desc), _layer(desc)
    for _ in range(2):  # the second call reuses the first one's buffers
        rows, d_self = layer_rows(
            scene, two.d_influence, own, drift_offset=drift_offset
        )
        want = two.filter(q, desired, prev, rows)
        got, got_rows, got_d_self = one.filter_scene(
            q, desired, prev, scene, own, drift_offset
        )
        np.testing.assert_array_equal(got.qd, want.qd)
        assert got[1:] == want[1:]  # the flags, counts and numbers
        assert got_d_self == d_self or (math.isinf(got_d_self) and math.isinf(d_self))
        for a, b in zip(got_rows, rows, strict=True):
            np.testing.assert_array_equal(a, b)
        assert _layer_counts(one) == _layer_counts(two)


def test_the_layer_cycle_grows_its_buffers_and_refuses_a_stale_scene() -> None:
    model = _model("ur5e")
    model.update(np.array(UR5E.home_q))
    seg = model.capsule_segments()
    crowd = [
        Obstacle(
            i, Shape.SPHERE, _vec3(seg.p1[i % len(seg.radius)] + 0.1), size=(0.05,)
        )
        for i in range(6)
    ]
    scene = SceneBuilder(model)(crowd)
    layer = _layer(UR5E)
    own = _self_collision("ur5e")
    _, rows, _ = layer.filter_scene(model.q, np.zeros(6), np.zeros(6), scene, own)
    want, _ = layer_rows(scene, layer.d_influence, own)
    assert scene.d.size > 16 and rows.d.size == want.d.size
    np.testing.assert_array_equal(rows.gradient, want.gradient)
    model.update(np.array(UR5E.home_q) + 0.01)
    with pytest.raises(StaleSceneError):
        layer.filter_scene(model.q, np.zeros(6), np.zeros(6), scene, own)
    with pytest.raises(ValueError, match="must be"):
        layer.filter_scene(
            np.zeros(5), np.zeros(6), np.zeros(6), SceneBuilder(model)([])
        )
