"""swerve's entry of the peer benchmark (run in the project's environment).

One :meth:`controller.policy.CyclePolicy.decide` per step, as the networked
controller runs it before each send: kinematics, every capsule-obstacle
distance, the strategy
(``clik_repulsive`` mode I unless ``--strategy``), the safety layer (obstacle
rows with the obstacles' velocities, self rows, joint-limit dampers, the
separation-dependent speed cap, the QP when the command must change) and the
command guard. swerve gets the target's analytic velocity as its planned twist
and the sphere's velocity in its obstacle message. Self pairs: the 11 the
controller selects for the UR5e (``default``) or every pair that is neither on
one link nor on adjacent links nor invariant (``all``: 14), or none.

Timed per step: ``decide``. Not timed: building the task reference and the
obstacle messages (what the loop receives), the integration, and
``CyclePolicy.account`` (the blocked, stalled and chatter bookkeeping the
controller runs after the send: diagnostics).
"""

from __future__ import annotations

import argparse
import sys
from importlib import metadata
from pathlib import Path
from typing import Final

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

from controller.command_guard import CommandGuard
from controller.geometry import SceneBuilder
from controller.loop import ControlStep
from controller.model import RobotModel
from controller.native import BACKEND
from controller.policy import CycleDecision, CyclePolicy
from controller.safety import SafetyLayer, SafetyParams
from controller.self_collision import SelectionSettings, SelfCollision
from controller.strategies import build_strategy
from controller.strategies.base import TaskReference
from protocol.wire.obstacles import Obstacle, Shape
from tests.bench.peers.common import EntryArgs, report, run_steps
from tests.bench.peers.scenario import (
    CHECK_CONFIGURATIONS,
    D_INFLUENCE,
    D_SAFE,
    DT,
    POLE_BOTTOM,
    POLE_RADIUS,
    POLE_TOP,
    Q0,
    ROBOT,
    SPHERE_RADIUS,
    Scenario,
)

POLE: Final = Obstacle(
    2,
    Shape.CAPSULE,
    tuple((POLE_BOTTOM + POLE_TOP) / 2),
    size=(POLE_RADIUS, float(np.linalg.norm(POLE_TOP - POLE_BOTTOM)) / 2),
)
"""The scenario's static capsule pole, as the feed would send it."""


def build_policy(
    strategy: str = "clik_repulsive", self_pairs: str = "default"
) -> tuple[CyclePolicy, RobotModel, SelfCollision]:
    """swerve's cycle as the controller builds it for the scenario's UR5e.

    Args:
        strategy: A registered strategy (mode I).
        self_pairs: ``default`` (the controller's selection), ``all`` or
            ``none``.

    Returns:
        The policy (prepared, at rest), its model (at ``Q0``) and self pairs.
    """
    model = RobotModel.from_description(ROBOT)
    model.update(Q0)
    if self_pairs == "none":
        self_collision = SelfCollision(model, ())
    else:
        settings = SelectionSettings(never_within=None) if self_pairs == "all" else None
        self_collision = SelfCollision.for_model(model, q_start=Q0, settings=settings)
    layer = SafetyLayer(
        ROBOT.qd_max,
        ROBOT.qdd_max,
        ROBOT.q_min,
        ROBOT.q_max,
        DT,
        SafetyParams(d_safe=D_SAFE, d_influence=D_INFLUENCE),
    )
    policy = CyclePolicy(
        ControlStep(model, build_strategy(strategy, model, mode="I"), self_collision),
        CommandGuard(ROBOT.qd_max, ROBOT.qdd_max, DT),
        layer,
    )
    policy.prepare()
    policy.reset(np.zeros(ROBOT.dof))
    return policy, model, self_collision


def inputs_at(
    scenario: Scenario, t: float
) -> tuple[TaskReference, tuple[Obstacle, ...]]:
    """The task reference and the obstacles the loop would have at ``t`` [s]."""
    p, v = scenario.target(t)
    centre, velocity = scenario.sphere(t)
    sphere = Obstacle(
        1, Shape.SPHERE, tuple(centre), size=(SPHERE_RADIUS,), velocity=tuple(velocity)
    )
    return TaskReference(p, scenario.R0, v, np.zeros(3)), (sphere, POLE)


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--warmup", type=int, default=100)
    parser.add_argument(
        "--self-pairs", choices=("default", "all", "none"), default="default"
    )
    parser.add_argument("--strategy", default="clik_repulsive")
    parser.add_argument("--out", type=Path, required=True)
    ns = parser.parse_args()
    args = EntryArgs(ns.steps, ns.warmup, ns.self_pairs != "none", ns.out)
    policy, model, self_collision = build_policy(ns.strategy, ns.self_pairs)
    scenario = Scenario.at_start()
    references: list[TaskReference] = []
    scenes: list[tuple[Obstacle, ...]] = []
    measured = np.zeros(ROBOT.dof)

    decided: list[CycleDecision] = []

    def prepare(t: float, q: np.ndarray) -> None:
        # The last cycle's bookkeeping (blocked, stalled, chatter), which the
        # controller runs after the command is sent: diagnostics, not timed.
        if decided:
            policy.account(decided.pop())
        reference, obstacles = inputs_at(scenario, t)
        references[:] = [reference]
        scenes[:] = [obstacles]

    def step(q: np.ndarray) -> np.ndarray:
        nonlocal measured
        decision = policy.decide(
            q,
            measured,
            scenes[0],
            age_s=0.0,
            reference=references[0],
            dt=DT,
        )
        decided.append(decision)
        measured = decision.qd
        return decision.qd

    tcps = []
    for q in CHECK_CONFIGURATIONS:
        model.update(q)
        tcps.append(model.tcp_position().tolist())
    model.update(Q0)
    prepare(0.0, Q0)
    names = [c.name for c in ROBOT.capsules]
    scene = SceneBuilder(model)(scenes[0])
    d = scene.d.reshape(2, len(names))
    checks = {
        "tcp": tcps,
        "wrist_3_sphere": float(d[0, names.index("wrist_3")]),
        "upper_arm_pole": float(d[1, names.index("upper_arm")]),
    }
    times, qs = run_steps(args, Q0, prepare, step)
    label = "swerve" if ns.strategy == "clik_repulsive" else f"swerve {ns.strategy}"
    report(
        args,
        entry=label if ns.self_pairs != "all" else f"{label} (all self pairs)",
        pairs=2 * len(names) + len(self_collision.a),
        versions={
            "swerve": metadata.version("swerve"),
            "pin": metadata.version("pin"),
            "numpy": metadata.version("numpy"),
            "kernels": str(BACKEND),
        },
        feed_forward="the target's velocity (planned twist) and the sphere's velocity",
        checks=checks,
        times_ns=times,
        q=qs,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
