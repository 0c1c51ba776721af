"""The ideal run: the controller's law on a perfect robot, in one process.

No network, no latency, perfect velocity tracking (``q += qd dt`` at 500 Hz,
:func:`controller.simulate.simulate`), obstacles straight from the scenario: the
paper's "simulated" case, against which the networked run is compared
(``deploy.paper``). It writes the same ``cycles.npz`` columns as a real run.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from controller.command_guard import CommandGuard
from controller.config import TABLE, ControllerConfig, effective_config
from controller.model import RobotModel
from controller.policy import PolicyParams
from controller.runlog import CycleLog
from controller.safety import SafetyLayer
from controller.simulate import simulate
from controller.strategies import strategy_class
from controller.strategies.base import TaskReference
from protocol.process.config import project_version
from protocol.world.robots import get_description
from protocol.world.scenario_file import load_scenario

__all__ = ["run_ideal"]

log = logging.getLogger(__name__)


def run_ideal(config: ControllerConfig) -> dict[str, Any]:
    """Simulate ``config``'s scenario; writes ``cycles.npz`` to ``config.out_dir``."""
    scenario = load_scenario(config.scenario)
    description = get_description(scenario.robot)
    model = RobotModel.from_description(description)
    strategy = strategy_class(config.strategy)(model, config.strategy_params)
    q0 = np.asarray(scenario.q0, dtype=np.float64)
    model.update(q0)
    p0 = model.tcp_position()
    start = (float(p0[0]), float(p0[1]), float(p0[2]))
    r_start = np.array(model.tcp_rotation(), dtype=np.float64)
    zero3 = np.zeros(3)
    duration = (
        config.duration_s
        if config.duration_s is not None
        else scenario.duration_s + config.settle_s
    )

    def reference(t: float) -> TaskReference:
        ref = scenario.task.reference(min(t, scenario.duration_s), start)
        v_d = np.asarray(ref.linear_velocity) if t <= scenario.duration_s else zero3
        return TaskReference(np.asarray(ref.position), r_start, v_d, zero3)

    dt = 1.0 / config.frequency_hz
    # The networked loop's guard and safety layer (controller.app), so the
    # ideal run differs from it only by the network and the robot.
    guard = CommandGuard(description.qd_max, description.qdd_max, dt)
    safety = (
        SafetyLayer(
            description.qd_max, description.qdd_max, description.q_min,
            description.q_max, dt,
        )
        if config.safety
        else None
    )  # fmt: skip
    result = simulate(
        strategy,
        model,
        q0,
        reference,
        scenario.obstacles_at,
        duration_s=duration,
        dt=dt,
        guard=guard,
        safety=safety,
        policy_params=PolicyParams(
            stale_after_s=config.stale_after_s,
            stale_speed_bound=config.stale_speed_bound,
            blocked_after_s=config.blocked_after_s,
        ),
    )
    steps = len(result.t)
    cycles = CycleLog(steps, description.dof)
    # The ideal robot's measured velocity is the command of the previous step.
    qd_measured = np.vstack([np.zeros(description.dof), result.qd[:-1]])
    for k in range(steps):
        cycles.append(
            t=result.t[k],
            state_seq=k,
            q=result.q[k],
            qd=qd_measured[k],
            qd_cmd=result.qd[k],
            qd_strategy=result.qd_strategy[k],
            tcp=result.p_tcp[k],
            tcp_ref=result.p_d[k],
            d_min=result.d_min[k],
            clearance=result.d_min[k],
            period_us=dt * 1e6,
            compute_us=math.nan,
            obstacle_age_us=0.0,
            latency_us=0.0,
            skipped=0,
            stale=result.stale[k],
            activation=result.a_v[k],
            filtered=float(np.any(result.qd_strategy[k] != result.qd[k])),
            blocked=result.blocked[k],
        )
    end = np.asarray(scenario.task.end_position(start))
    model.update(result.q_end)
    summary = {
        "scenario": scenario.name,
        "strategy": config.strategy,
        "mode": config.mode,
        "ideal": True,
        "duration_s": duration,
        "min_distance_m": float(np.min(result.d_min)) if steps else None,
        "final_position_error_m": float(np.linalg.norm(model.tcp_position() - end)),
        "safety": safety is not None,
        "safety_modified_cycles": None if safety is None else safety.modified_cycles,
        "safety_infeasible_cycles": None
        if safety is None
        else safety.infeasible_cycles,
        "blocked_s": result.policy.blocked.blocked_s,
        "blocked_episodes": result.policy.blocked.episodes,
        "stalled_s": result.policy.arrival.stalled_s,
        "stalled_episodes": result.policy.arrival.episodes,
        "chatter_reversals_per_s": result.policy.chatter.per_second,
        "version": project_version(),
        "config": {TABLE: effective_config(config)},
    }
    if config.out_dir:
        out = Path(config.out_dir)
        cycles.save(out / "cycles.npz")
        (out / "controller_summary.json").write_text(
            json.dumps(summary, indent=2, sort_keys=True) + "\n"
        )
    log.info("ideal run: %s", json.dumps(summary, sort_keys=True))
    return summary
