"""The pure control step, the reference helper and the ideal simulation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.geometry import compute_scene
from controller.loop import ControlStep
from controller.model import RobotModel
from controller.simulate import NO_OBSTACLE, simulate
from controller.strategies import build_strategy
from controller.strategies.base import KinematicState
from controller.strategies.clik_repulsive import ClikRepulsive
from protocol.world.robots import UR5E
from tests.support.references import task_reference
from tests.unit.controller.controller_cases import (
    DT,
    HOME,
    hold,
    home_pose,
    sphere,
    straight_line,
)


def test_task_reference_holds_the_rotation() -> None:
    p0, r0 = home_pose()
    reference = task_reference(p0, [0.1, 0.0, 0.0], r0)
    np.testing.assert_array_equal(reference.p_d, p0)
    np.testing.assert_array_equal(reference.R_d, r0)
    np.testing.assert_array_equal(reference.w_d, np.zeros(3))
    np.testing.assert_array_equal(reference.x_dot, [0.1, 0, 0, 0, 0, 0])


@pytest.mark.parametrize(
    ("position", "velocity", "rotation"),
    [
        ([0.0, 0.0], [0.0, 0.0, 0.0], np.eye(3)),
        ([0.0, 0.0, 0.0], [0.0, math.nan, 0.0], np.eye(3)),
        ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], np.eye(2)),
        ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], np.full((3, 3), math.inf)),
    ],
)
def test_task_reference_refuses_bad_input(
    position: list[float], velocity: list[float], rotation: np.ndarray
) -> None:
    with pytest.raises(ValueError, match="must"):
        task_reference(position, velocity, rotation)


def test_control_step_updates_the_model_first() -> None:
    model = RobotModel.from_description(UR5E)
    step = ControlStep(model, build_strategy("clik_repulsive", model, mode="III"))
    q = HOME + 0.05
    p0, r0 = home_pose()
    result = step.compute(q, (), task_reference(p0, np.zeros(3), r0), DT)
    np.testing.assert_array_equal(model.q, q)
    assert result.qd.shape == (6,)
    assert step.last_scene is not None
    assert len(step.last_scene) == 0


def test_simulation_integrates_the_commands_exactly() -> None:
    model = RobotModel.from_description(UR5E)
    p0, r0 = home_pose()
    goal = p0 + np.array([0.1, 0.0, -0.05])
    obstacles = (sphere(p0 + np.array([0.05, 0.1, 0.0]), ident=9),)
    result = simulate(
        ClikRepulsive(model),
        model,
        HOME,
        straight_line(p0, goal, r0, 1.0),
        lambda t: obstacles,
        duration_s=1.5,
    )
    steps = round(1.5 / DT)
    assert result.t.shape == (steps,)
    assert result.q.shape == result.qd.shape == (steps, 6)
    assert result.p_tcp.shape == result.p_d.shape == (steps, 3)
    assert result.R_tcp.shape == (steps, 3, 3)
    np.testing.assert_allclose(result.t[1] - result.t[0], DT)
    # Perfect velocity tracking: q[k + 1] = q[k] + qd[k] dt.
    np.testing.assert_allclose(result.q[1:], result.q[:-1] + result.qd[:-1] * DT)
    np.testing.assert_allclose(result.q_end, result.q[-1] + result.qd[-1] * DT)
    np.testing.assert_array_equal(result.q[0], HOME)
    # The recorded TCP is the FK of the recorded q.
    model.update(result.q[100])
    np.testing.assert_allclose(result.p_tcp[100], model.tcp_position())
    assert set(np.unique(result.critical_obstacle)) <= {9}
    scene = compute_scene(model, obstacles)
    assert result.d_min[100] == pytest.approx(scene.d_min)


def test_simulation_without_obstacles_records_none() -> None:
    model = RobotModel.from_description(UR5E)
    p0, r0 = home_pose()
    result = simulate(
        ClikRepulsive(model), model, HOME, hold(p0, r0), lambda t: (), duration_s=0.1
    )
    assert np.all(result.critical_obstacle == NO_OBSTACLE)
    assert np.all(np.isinf(result.d_min))
    assert np.all(result.a_v == 0.0)
    np.testing.assert_allclose(result.qd, 0.0, atol=1e-12)


@pytest.mark.parametrize(
    ("q0", "duration", "dt"),
    [(HOME, 0.0, DT), (HOME, 1.0, 0.0), (np.zeros(5), 1.0, DT)],
)
def test_simulation_refuses_bad_arguments(
    q0: np.ndarray, duration: float, dt: float
) -> None:
    model = RobotModel.from_description(UR5E)
    p0, r0 = home_pose()
    with pytest.raises(ValueError, match="must"):
        simulate(
            ClikRepulsive(model),
            model,
            q0,
            hold(p0, r0),
            lambda t: (),
            duration_s=duration,
            dt=dt,
        )


def test_kinematic_state_is_the_model_at_q() -> None:
    model = RobotModel.from_description(UR5E)
    model.update(HOME)
    kin = KinematicState.from_model(model)
    np.testing.assert_array_equal(kin.q, HOME)
    np.testing.assert_array_equal(kin.p, model.tcp_position())
    np.testing.assert_array_equal(kin.R, model.tcp_rotation())
    np.testing.assert_array_equal(kin.J, model.tcp_jacobian())
    assert kin.model is model
