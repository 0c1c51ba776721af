r"""An ideal in-process simulation of the control loop, for tests and tuning.

"Ideal" as in the paper's simulations: no network, no latency, and perfect
velocity tracking, ``q(t + dt) = q(t) + qd(t) dt`` (explicit Euler at the
control rate, 500 Hz by default). Joint position limits are not enforced
(the UR5e's are +/-2 pi, beyond any avoidance excursion); joint *speed*
limits are the strategy's job. The scenario enters as two functions of time,
so this module depends on no scenario format: pass e.g.
``lambda t: scenario.obstacles_at(t)`` and a closure over
``task.reference(t, start_position)`` converted to a
:class:`~controller.strategies.base.TaskReference`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from controller.arrays import IndexArray, Matrix, Vector
from controller.command_guard import CommandGuard
from controller.loop import ControlStep
from controller.model import RobotModel
from controller.policy import CommandKind, CyclePolicy, PolicyParams
from controller.safety import SafetyLayer
from controller.strategies.base import AvoidanceStrategy, TaskReference
from protocol.wire.obstacles import Obstacle

__all__ = ["NO_OBSTACLE", "SimulationResult", "simulate"]

NO_OBSTACLE: Final = -1
"""``critical_obstacle`` entry of a step without a critical obstacle."""


@dataclass(frozen=True, slots=True)
class SimulationResult:
    """Per-step record of a simulated run (``K`` steps).

    Row ``k`` holds the state at ``t[k]`` and the command computed from it.

    Attributes:
        t: Times [s], shape (K,).
        q: Joint positions [rad], shape (K, n).
        qd: Joint velocity commands [rad/s], shape (K, n) (after the guard,
            if one was given).
        p_tcp: TCP positions in the base frame [m], shape (K, 3).
        R_tcp: TCP rotations in the base frame, shape (K, 3, 3).
        p_d: Reference TCP positions [m], shape (K, 3).
        d_min: Smallest capsule-obstacle clearance seen by the controller [m],
            shape (K,) (``inf`` without obstacles).
        critical_obstacle: Feed id of the critical obstacle, shape (K,)
            (:data:`NO_OBSTACLE` if none).
        a_v: Activation factor, shape (K,).
        q_end: Joint positions after the last step [rad], shape (n,).
        qd_strategy: The strategy's commands before the safety layer
            [rad/s], shape (K, n).
        stale: 1 where the obstacle data was stale, shape (K,).
        blocked: 1 where the task was held as blocked, shape (K,).
        policy: The cycle policy after the run (its counters: stale
            episodes, blocked time and episodes, chatter).
    """

    t: Vector
    q: Matrix
    qd: Matrix
    p_tcp: Matrix
    R_tcp: Matrix
    p_d: Matrix
    d_min: Vector
    critical_obstacle: IndexArray
    a_v: Vector
    q_end: Vector
    qd_strategy: Matrix
    stale: Vector
    blocked: Vector
    policy: CyclePolicy


def simulate(
    strategy: AvoidanceStrategy,
    model: RobotModel,
    q0: npt.ArrayLike,
    reference_fn: Callable[[float], TaskReference],
    obstacles_fn: Callable[[float], Sequence[Obstacle]],
    *,
    duration_s: float,
    dt: float = 0.002,
    guard: CommandGuard | None = None,
    safety: SafetyLayer | None = None,
    policy_params: PolicyParams | None = None,
    age_fn: Callable[[float], float | None] | None = None,
) -> SimulationResult:
    """Run the control loop on an ideal robot.

    Args:
        strategy: The avoidance strategy.
        model: The robot model (its state is overwritten).
        q0: Initial joint positions [rad], shape (n,).
        reference_fn: ``t [s] -> TaskReference``.
        obstacles_fn: ``t [s] -> obstacles`` in the base frame.
        duration_s: Simulated time [s], > 0.
        dt: Control period [s], > 0 (500 Hz by default).
        guard: Pass every command through this guard, as the networked loop
            does (``controller.app``): speed and acceleration limits on what
            the arm executes; a blocked command becomes rest. None = no limits
            (the strategy's output as it is, unless the layer changes it).
        safety: The safety layer every command passes first (None: the raw
            method), with the same :class:`~controller.policy.CyclePolicy`
            rules as the networked loop.
        policy_params: The policy's rules (None: defaults).
        age_fn: ``t [s] -> age [s]`` of the obstacle data ``obstacles_fn``
            returns at ``t`` (None: always fresh, age 0); with it a test
            freezes the feed: return the frozen obstacles and their growing age.

    Returns:
        The per-step record.

    Raises:
        ValueError: On a non-positive duration or period, or a bad ``q0``.
    """
    if not (duration_s > 0.0 and dt > 0.0):
        msg = f"duration_s and dt must be > 0, got {duration_s}, {dt}"
        raise ValueError(msg)
    q = np.array(q0, dtype=np.float64)
    n = model.n
    if q.shape != (n,):
        msg = f"q0 must have shape ({n},), got {q.shape}"
        raise ValueError(msg)
    steps = round(duration_s / dt)
    if guard is None:
        unlimited = [math.inf] * n
        guard = CommandGuard(unlimited, unlimited, dt)
    policy = CyclePolicy(ControlStep(model, strategy), guard, safety, policy_params)
    model.update(q)
    policy.prepare()
    policy.reset(np.zeros(n))
    t: Vector = np.arange(steps, dtype=np.float64) * dt
    q_log = np.empty((steps, n))
    qd_log = np.empty((steps, n))
    qd_strategy = np.empty((steps, n))
    p_log = np.empty((steps, 3))
    r_log = np.empty((steps, 3, 3))
    p_d_log = np.empty((steps, 3))
    d_min = np.empty(steps)
    critical = np.full(steps, NO_OBSTACLE, dtype=np.intp)
    a_v = np.empty(steps)
    stale = np.zeros(steps)
    blocked = np.zeros(steps)
    qd_measured = np.zeros(n)
    for k in range(steps):
        time_s = float(t[k])
        reference = reference_fn(time_s)
        age = 0.0 if age_fn is None else age_fn(time_s)
        decision = policy.cycle(
            q, qd_measured, obstacles_fn(time_s), age_s=age, reference=reference, dt=dt
        )
        # STOP on the ideal arm: at rest within the cycle.
        qd = decision.qd if decision.kind is CommandKind.SPEEDJ else np.zeros(n)
        result = decision.step
        q_log[k] = q
        qd_log[k] = qd
        qd_strategy[k] = qd if result is None else result.qd
        p_log[k] = model.tcp_position()
        r_log[k] = model.tcp_rotation()
        p_d_log[k] = reference.p_d
        d_min[k] = decision.d_min
        if result is not None and result.critical_obstacle is not None:
            critical[k] = result.critical_obstacle
        a_v[k] = decision.activation
        stale[k] = decision.stale
        blocked[k] = decision.blocked
        qd_measured = qd
        q = q + qd * dt
    return SimulationResult(
        t=t,
        q=q_log,
        qd=qd_log,
        p_tcp=p_log,
        R_tcp=r_log,
        p_d=p_d_log,
        d_min=d_min,
        critical_obstacle=critical,
        a_v=a_v,
        q_end=q,
        qd_strategy=qd_strategy,
        stale=stale,
        blocked=blocked,
        policy=policy,
    )
