"""What every strategy in the registry must do, whatever its method.

Parametrised over ``REGISTRY``: a strategy added to the registry is held to
these checks without touching this file. The checks that move an arm run on
every robot description in ``ROBOTS``: the 6-joint UR5e and the 7-joint
(redundant) KUKA LBR iiwa 7 R800. Each is built with its defaults
(``cls()``). Strategy-specific behaviour belongs in
``test_<strategy>.py``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from controller.command_guard import CommandGuard
from controller.geometry import compute_scene
from controller.model import RobotModel
from controller.safety import SafetyLayer
from controller.simulate import simulate
from controller.strategies import REGISTRY, build_strategy
from controller.strategies.base import AvoidanceStrategy, KinematicState
from controller.strategies.params import Mode
from protocol.process.config import ConfigError
from protocol.world.robots import IIWA7, UR5E, RobotDescription
from robot_emulator.kinematics import capsule_segments_in_base, link_transforms
from tests.support.references import task_reference
from tests.unit.controller.controller_cases import (
    DT,
    HOME,
    Array,
    ground_truth_clearance,
    hold,
    home_pose_of,
    moving_sphere,
    sphere,
)

MODEL = RobotModel.from_description(UR5E)
STRATEGIES = sorted(REGISTRY.values(), key=lambda cls: cls.name)
ROBOTS = (UR5E, IIWA7)
MODELS = {robot.name: RobotModel.from_description(robot) for robot in ROBOTS}
MODELS[UR5E.name] = MODEL

# Drawn for the largest arm; each robot uses its first dof entries.
joint_offsets = arrays(
    np.float64, (max(r.dof for r in ROBOTS),), elements=st.floats(-1.0, 1.0)
)
task_offsets = arrays(np.float64, (3,), elements=st.floats(-0.3, 0.3))
obstacle_offsets = arrays(np.float64, (3,), elements=st.floats(-0.3, 0.3))


def _build(cls: type[AvoidanceStrategy], model: RobotModel) -> AvoidanceStrategy:
    return cls(model)


def _state(q: Array, model: RobotModel = MODEL) -> KinematicState:
    model.update(q)
    return KinematicState.from_model(model)


@pytest.fixture(params=STRATEGIES, ids=lambda cls: cls.name)
def strategy_class(request: pytest.FixtureRequest) -> type[AvoidanceStrategy]:
    cls: type[AvoidanceStrategy] = request.param
    return cls


@pytest.fixture(params=ROBOTS, ids=lambda robot: robot.name)
def robot(request: pytest.FixtureRequest) -> RobotDescription:
    description: RobotDescription = request.param
    return description


def test_registry_keys_are_the_strategy_names() -> None:
    assert REGISTRY
    for name, cls in REGISTRY.items():
        assert cls.name == name
        assert build_strategy(name, MODEL).name == name


def test_unknown_strategy_is_a_config_error() -> None:
    with pytest.raises(ConfigError) as caught:
        build_strategy("telepathy", MODEL)
    assert caught.value.key == "controller.strategy"


def test_the_mode_is_the_deployments_and_not_a_table_key(
    strategy_class: type[AvoidanceStrategy],
) -> None:
    name = strategy_class.name
    assert strategy_class(MODEL).params.mode is Mode.SIX_DOF
    assert build_strategy(name, MODEL, mode="II").params.mode is Mode.SCHOENFLIES
    assert build_strategy(name, MODEL, mode=Mode.FIXED_ORIENTATION).params.mode is (
        Mode.FIXED_ORIENTATION
    )
    with pytest.raises(ConfigError) as caught:
        build_strategy(name, MODEL, mode="V")
    assert caught.value.key == "controller.mode"
    with pytest.raises(ConfigError) as caught:
        build_strategy(name, MODEL, params={"mode": "II"})
    assert caught.value.key == f"controller.strategy.{name}.mode"
    assert "controller.mode" in caught.value.reason


def test_params_are_a_frozen_dataclass_of_the_strategy(
    strategy_class: type[AvoidanceStrategy],
) -> None:
    params = strategy_class(MODEL).params
    assert type(params) is strategy_class.Params
    assert dataclasses.is_dataclass(params)
    with pytest.raises(dataclasses.FrozenInstanceError):
        params.mode = Mode.SCHOENFLIES


@pytest.mark.parametrize("robot", ROBOTS, ids=lambda robot: robot.name)
@pytest.mark.parametrize("cls", STRATEGIES, ids=lambda cls: cls.name)
@settings(max_examples=60, deadline=None)
@given(
    dq=joint_offsets,
    dp=task_offsets,
    obstacle_offset=obstacle_offsets,
    speed=st.floats(0.0, 1.0),
)
def test_output_shape_finite_and_within_joint_limits(
    cls: type[AvoidanceStrategy],
    robot: RobotDescription,
    *,
    dq: Array,
    dp: Array,
    obstacle_offset: Array,
    speed: float,
) -> None:
    model = MODELS[robot.name]
    strategy = _build(cls, model)
    kin = _state(np.array(robot.home_q) + dq[: robot.dof], model)
    reference = task_reference(kin.p + dp, 5.0 * dp, kin.R)  # large errors too
    obstacle = sphere(kin.p + obstacle_offset, 0.05, 1, [speed, 0.0, 0.0])
    scene = compute_scene(model, [obstacle, sphere([0.5, -0.4, 0.3], ident=2)])
    result = strategy.step(kin, reference, scene, DT)
    assert result.qd.shape == (model.n,)
    assert np.all(np.isfinite(result.qd))
    assert np.all(np.abs(result.qd) <= model.qd_max * (1 + 1e-12))
    assert result.d_min == pytest.approx(scene.d_min)


def test_no_obstacles_gives_the_nominal_output(
    strategy_class: type[AvoidanceStrategy], robot: RobotDescription
) -> None:
    model = MODELS[robot.name]
    strategy = _build(strategy_class, model)
    kin = _state(np.array(robot.home_q) + 0.1, model)
    reference = task_reference(kin.p + 0.02, [0.05, 0.0, -0.02], kin.R)
    empty = strategy.step(kin, reference, compute_scene(model, []), DT)
    np.testing.assert_array_equal(empty.qd, empty.qd_nominal)
    assert empty.d_min == math.inf
    # Obstacles far beyond any influence change nothing.
    far = compute_scene(model, [sphere([4.0, 4.0, 4.0]), sphere([-4.0, 0.0, 2.0])])
    np.testing.assert_array_equal(strategy.step(kin, reference, far, DT).qd, empty.qd)


def test_closing_obstacle_never_pushes_clearance_below_zero(
    strategy_class: type[AvoidanceStrategy], robot: RobotDescription
) -> None:
    # A sphere comes at the holding arm's wrist from the side at ~0.2 m/s and
    # stops next to where the TCP was; the ground-truth clearance (emulator
    # FK, not the controller's geometry) must stay positive throughout.
    model = MODELS[robot.name]
    p0, r0 = home_pose_of(robot)
    obstacles = moving_sphere(
        p0 + np.array([0.15, 0.35, 0.1]), np.array([0.0, -0.2, -0.05]), 3.0
    )
    result = simulate(
        _build(strategy_class, model),
        model,
        np.array(robot.home_q),
        hold(p0, r0),
        obstacles,
        duration_s=4.0,
    )
    clearance = [
        ground_truth_clearance(q, obstacles(t), robot)
        for t, q in zip(result.t[::4], result.q[::4], strict=True)
    ]
    assert min(clearance) > 0.0
    assert np.all(np.abs(result.qd) <= model.qd_max * (1 + 1e-12))


def _head_on(
    robot: RobotDescription, link: int, side: Array, speed: float
) -> tuple[Array, Array, float]:
    """A sphere (r 0.05 m) heading at the middle of capsule ``link`` of the
    arm held at ``home_q``, square to the link from direction ``side``, at
    ``speed`` [m/s] from 0.3 m off its surface, stopping 10 mm inside the
    held capsule: left where it is, the arm would be hit.

    Returns:
        (start [m], velocity [m/s], stop time [s]).
    """
    a, b, radius = capsule_segments_in_base(robot, np.array(robot.home_q))[link]
    axis = (b - a) / np.linalg.norm(b - a)
    normal = side - (side @ axis) * axis
    if np.linalg.norm(normal) < 0.3 * np.linalg.norm(side):  # nearly along the link
        normal = np.cross(
            axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0]
        )
    normal /= np.linalg.norm(normal)
    middle = 0.5 * (a + b)
    stop = middle + normal * (radius + 0.05 - 0.010)
    start = middle + normal * (radius + 0.05 + 0.3)
    travel = float(np.linalg.norm(stop - start))
    return start, (stop - start) / travel * speed, travel / speed


@pytest.mark.parametrize("speed", [0.2, 0.5])
def test_with_the_layer_a_closing_obstacle_never_touches(
    strategy_class: type[AvoidanceStrategy], robot: RobotDescription, speed: float
) -> None:
    # Spheres head square at three links of the held arm (the middle of the
    # chain, the last-but-one and the last) from three directions, at up to
    # 0.5 m/s, and stop where the held arm would be hit. With the layer and
    # the guard (the networked loop's chain), whatever the strategy, the
    # ground-truth clearance (the emulator's FK) stays positive.
    model = MODELS[robot.name]
    p0, r0 = home_pose_of(robot)
    n = len(robot.capsules)
    sides = (
        np.array([0.0, 1.0, 0.3]),
        np.array([1.0, -0.4, 0.2]),
        np.array([0.0, 0.0, 1.0]),
    )
    for link, side in zip((n // 2, n - 2, n - 1), sides, strict=True):
        start, velocity, stop_s = _head_on(robot, link, side, speed)
        obstacles = moving_sphere(start, velocity, stop_s)
        assert (
            ground_truth_clearance(np.array(robot.home_q), obstacles(stop_s), robot)
            < 0.0
        )
        layer = SafetyLayer(robot.qd_max, robot.qdd_max, robot.q_min, robot.q_max, DT)
        result = simulate(
            _build(strategy_class, model), model, np.array(robot.home_q), hold(p0, r0),
            obstacles, duration_s=stop_s + 1.0,
            guard=CommandGuard(robot.qd_max, robot.qdd_max, DT), safety=layer,
        )  # fmt: skip
        clearance = [
            ground_truth_clearance(q, obstacles(t), robot)
            for t, q in zip(result.t[::2], result.q[::2], strict=True)
        ]
        assert min(clearance) > 0.0, (robot.capsules[link].name, min(clearance))


def test_scene_jacobians_match_finite_differences() -> None:
    # The Jacobians every strategy gets from the scene are those of the
    # witness points: held fixed in their link's DH frame, they move as J_p qd.
    q = HOME + np.array([0.2, -0.1, 0.2, -0.3, 0.1, 0.4])
    kin = _state(q)
    scene = compute_scene(MODEL, [sphere(kin.p + np.array([0.0, 0.1, -0.05]))])
    for pair in (scene[scene.argmin()], scene[4]):
        frame = link_transforms(UR5E, q)[pair.link]
        local = frame[:3, :3].T @ (pair.p_robot - frame[:3, 3])
        numeric = np.zeros((3, 6))
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = 1e-6
            plus = link_transforms(UR5E, q + dq)[pair.link]
            minus = link_transforms(UR5E, q - dq)[pair.link]
            numeric[:, i] = (
                (plus[:3, :3] - minus[:3, :3]) @ local + plus[:3, 3] - minus[:3, 3]
            ) / 2e-6
        np.testing.assert_allclose(pair.J_p, numeric, atol=1e-7)
