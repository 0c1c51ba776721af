"""Potential-field baseline (Khatib 1986 on top of CLIK): equations, modes, minimum."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.geometry import compute_scene
from controller.model import RobotModel
from controller.simulate import simulate
from controller.strategies.base import KinematicState
from controller.strategies.params import Mode
from controller.strategies.potential_field import (
    PotentialField,
    PotentialFieldParams,
    repulsive_magnitude,
    repulsive_potential,
)
from protocol.process.config import ConfigError
from protocol.wire.obstacles import Obstacle
from protocol.world.robots import UR5E
from tests.support.references import task_reference
from tests.unit.controller.controller_cases import (
    DT,
    HOME,
    Array,
    ground_truth_clearance,
    hold,
    home_pose,
    load_params,
    sphere,
    straight_line,
)

MODEL = RobotModel.from_description(UR5E)
Q = HOME + np.array([0.0, 0.1, -0.2, 0.1, 0.3, 0.0])


def _state(q: Array) -> KinematicState:
    MODEL.update(q)
    return KinematicState.from_model(MODEL)


def _under_wrist(drop: float = 0.2) -> Array:
    MODEL.update(Q)
    point: Array = MODEL.capsule_segments().p1[6] + np.array([0.0, 0.0, -drop])
    return point


# ------------------------------------------------------------ parameters
def test_defaults_and_overrides() -> None:
    p = PotentialFieldParams()
    assert (p.k_ep, p.k_er, p.rho_0, p.mode) == (10.0, 30.0, 0.15, Mode.SIX_DOF)
    q = load_params(PotentialFieldParams, "potential_field", {"eta": "1e-3"}, text=True)
    assert q.eta == 1e-3


@pytest.mark.parametrize(
    ("mapping", "key"),
    [
        ({"gain": 1.0}, "gain"),
        ({"eta": -1.0}, "eta"),
        ({"eta": "big"}, "eta"),
        ({"rho_0": 0.0}, "rho_0"),
        ({"rho_min": 0.2}, "rho_min"),
        ({"k_ep": math.nan}, "k_ep"),
    ],
)
def test_bad_parameters_name_the_key(mapping: dict[str, object], key: str) -> None:
    with pytest.raises(ConfigError) as caught:
        load_params(PotentialFieldParams, "potential_field", mapping)
    assert caught.value.key == f"controller.strategy.potential_field.{key}"


# ------------------------------------------------------------ the equations
def test_firas_potential_hand_values() -> None:
    # U = 1/2 eta (1/rho - 1/rho_0)^2: rho = 0.05, rho_0 = 0.15, eta = 2
    # gives 1/2 * 2 * (20 - 6.667)^2 = 177.78.
    assert repulsive_potential(0.05, 0.15, 2.0) == pytest.approx((20 - 20 / 3) ** 2)
    assert repulsive_potential(0.15, 0.15, 2.0) == 0.0
    assert repulsive_potential(0.3, 0.15, 2.0) == 0.0
    # |F| = eta (1/rho - 1/rho_0) / rho^2 = 2 * 13.333 / 0.0025 = 10666.7
    assert repulsive_magnitude(0.05, 0.15, 2.0) == pytest.approx(2 * (40 / 3) / 0.0025)
    assert repulsive_magnitude(0.15, 0.15, 2.0) == 0.0


@pytest.mark.parametrize("rho", [0.01, 0.05, 0.1, 0.149])
def test_force_is_minus_the_potential_derivative(rho: float) -> None:
    h = 1e-7
    numeric = -(
        repulsive_potential(rho + h, 0.15, 1e-3)
        - repulsive_potential(rho - h, 0.15, 1e-3)
    ) / (2 * h)
    assert repulsive_magnitude(rho, 0.15, 1e-3) == pytest.approx(numeric, rel=1e-5)


def _total_potential(
    q: Array, obstacles: list[Obstacle], p: PotentialFieldParams
) -> float:
    MODEL.update(q)
    scene = compute_scene(MODEL, obstacles)
    return sum(repulsive_potential(float(d), p.rho_0, p.eta) for d in scene.d)


def test_repulsion_is_the_joint_space_gradient_descent_of_the_potential() -> None:
    # qd_rep = -grad_q sum_i U_i, checked by central differences of the
    # potential over the distances the geometry computes at q +/- h e_j.
    p = PotentialFieldParams(eta=1e-5)  # small: no saturation
    obstacles = [sphere(_under_wrist(), ident=1), sphere(_under_wrist(0.3), ident=2)]
    kin = _state(Q)
    scene = compute_scene(MODEL, obstacles)
    assert np.count_nonzero(scene.d < p.rho_0) >= 2  # several pairs summed
    reference = task_reference(kin.p, np.zeros(3), kin.R)
    result = PotentialField(MODEL, p).step(kin, reference, scene, DT)
    assert result.saturation == 1.0
    qd_rep = result.qd - result.qd_nominal
    numeric = np.zeros(6)
    h = 1e-6
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        numeric[j] = -(
            _total_potential(Q + dq, obstacles, p)
            - _total_potential(Q - dq, obstacles, p)
        ) / (2 * h)
    np.testing.assert_allclose(qd_rep, numeric, rtol=1e-4, atol=1e-8)


def test_no_pair_in_range_gives_the_clik_velocity() -> None:
    kin = _state(Q)
    reference = task_reference(kin.p + 0.01, [0.05, 0.0, 0.0], kin.R)
    alone = PotentialField(MODEL).step(kin, reference, compute_scene(MODEL, []), DT)
    rate = np.r_[reference.v_d + 10.0 * (reference.p_d - kin.p), np.zeros(3)]
    np.testing.assert_allclose(alone.qd, np.linalg.solve(kin.J, rate), atol=1e-9)
    far = compute_scene(MODEL, [sphere([3.0, 0.0, 3.0])])
    result = PotentialField(MODEL).step(kin, reference, far, DT)
    np.testing.assert_array_equal(result.qd, alone.qd)
    assert (result.a_v, result.critical_obstacle) == (0.0, 1)


@pytest.mark.parametrize("mode", list(Mode))
def test_mode_projection_keeps_the_tool_rotation(mode: Mode) -> None:
    p = PotentialFieldParams(mode=mode, eta=1e-5)
    kin = _state(Q)
    scene = compute_scene(MODEL, [sphere(_under_wrist())])
    reference = task_reference(kin.p, np.zeros(3), kin.R)
    result = PotentialField(MODEL, p).step(kin, reference, scene, DT)
    assert result.saturation == 1.0 and result.a_v > 0.0
    omega = kin.J[3:] @ (result.qd - result.qd_nominal)
    if mode is Mode.SCHOENFLIES:
        np.testing.assert_allclose(omega[:2], 0.0, atol=1e-9)
    elif mode is Mode.FIXED_ORIENTATION:
        np.testing.assert_allclose(omega, 0.0, atol=1e-9)
    else:
        assert np.linalg.norm(omega) > 1e-6


def test_penetration_is_floored_and_finite() -> None:
    kin = _state(Q)
    centre = MODEL.capsule_segments().p1[6]  # on the wrist axis: d < 0
    scene = compute_scene(MODEL, [sphere(centre)])
    result = PotentialField(MODEL).step(
        kin, task_reference(kin.p, [0, 0, 0], kin.R), scene, DT
    )
    assert scene.d_min < 0.0
    assert np.all(np.isfinite(result.qd))
    assert np.all(np.abs(result.qd) <= MODEL.qd_max * (1 + 1e-12))


# ------------------------------------------------------------ closed loop
def test_static_sphere_below_the_path_is_passed() -> None:
    # Case 2's geometry: the sphere sits 2.5 cm below the line, so the
    # repulsion has an upward component and the TCP slides over it.
    p0, r0 = home_pose()
    goal = p0 + np.array([0.0, 0.6, 0.0])
    obstacles = (sphere(0.5 * (p0 + goal) + [0.0, 0.0, -0.025]),)
    result = simulate(
        PotentialField(MODEL),
        MODEL,
        HOME,
        straight_line(p0, goal, r0, 5.0),
        lambda t: obstacles,
        duration_s=7.0,
    )
    clearance = min(ground_truth_clearance(q, obstacles) for q in result.q[::5])
    assert clearance > 0.03
    assert np.linalg.norm(result.p_tcp[-1] - goal) < 5e-3


def test_a_goal_behind_the_obstacle_is_a_local_minimum() -> None:
    # Seed paper 003's observation: the virtual wall balances the target's
    # pull and the arm stops short of the goal, at rest (qd = 0) though the
    # task error is not zero: a local minimum of the total potential.
    p0, r0 = home_pose()
    goal = p0 + np.array([0.0, 0.3, 0.0])
    obstacles = (sphere(p0 + np.array([0.0, 0.15, 0.0])),)
    result = simulate(
        PotentialField(MODEL),
        MODEL,
        HOME,
        hold(goal, r0),
        lambda t: obstacles,
        duration_s=3.0,
    )
    assert np.linalg.norm(result.qd[-1]) < 1e-6  # at rest...
    assert np.linalg.norm(result.p_tcp[-1] - goal) > 0.03  # ...but not there
    kin = _state(result.q_end)
    last = PotentialField(MODEL).step(
        kin, hold(goal, r0)(0.0), compute_scene(MODEL, obstacles), DT
    )
    assert np.linalg.norm(last.qd_nominal) > 0.1  # the pull is still there
    no_obstacle = simulate(
        PotentialField(MODEL), MODEL, HOME, hold(goal, r0), lambda t: (), duration_s=3.0
    )
    assert np.linalg.norm(no_obstacle.p_tcp[-1] - goal) < 1e-4
