"""mink's entry of the peer benchmark (run in the peers' virtual environment).

The robot is swerve's UR5e description exported to MJCF: one body per DH joint
(a hinge about its z axis) and one welded body per DH frame holding that
frame's capsules as ``fromto`` geoms, so the geometry is the one every entry
uses. The sphere is a mocap body, the pole a geom of the world body. Tasks:
``FrameTask`` on the flange site and a ``PostureTask`` at ``q0``; limits:
``ConfigurationLimit``, ``VelocityLimit`` (pi rad/s) and
``CollisionAvoidanceLimit`` (0.02 m minimum, 0.15 m detection); solver daqp.
mink accepts no feed-forward velocity and no obstacle velocity.

Timed per step: ``Configuration.update`` (kinematics) and ``solve_ik`` (every
pair distance, its Jacobian row, the QP). Not timed: the target and the
mocap pose, the integration.
"""

from __future__ import annotations

import math
import sys
from importlib import metadata
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

import mink
import mujoco

from tests.bench.peers.common import EntryArgs, parse_args, report, run_steps
from tests.bench.peers.scenario import (
    CHECK_CONFIGURATIONS,
    D_INFLUENCE,
    D_SAFE,
    DT,
    POLE_BOTTOM,
    POLE_RADIUS,
    POLE_TOP,
    Q0,
    QD_MAX,
    ROBOT,
    SPHERE_RADIUS,
    Scenario,
)


def _vec(v: object) -> str:
    return " ".join(f"{float(x):.17g}" for x in v)  # type: ignore[attr-defined]


def mjcf() -> str:
    """The UR5e of :mod:`scenario` as MJCF, with the two obstacles."""
    robot = ROBOT
    geoms: dict[int, list[str]] = {}
    for c in robot.capsules:
        geoms.setdefault(c.link, []).append(
            f'<geom name="{c.name}" type="capsule" size="{c.radius}" '
            f'fromto="{_vec(c.p0)} {_vec(c.p1)}"/>'
        )
    lim = 2 * math.pi

    def chain(k: int) -> str:
        # Body b_k: frame k turned by q_k; it holds f_{k+1} (frame k+1, welded)
        # and b_{k+1}, both at the DH transform of row k.
        a, d, alpha = robot.dh_a[k], robot.dh_d[k], robot.dh_alpha[k]
        place = (
            f'pos="{a:.17g} 0 {d:.17g}" '
            f'quat="{math.cos(alpha / 2):.17g} {math.sin(alpha / 2):.17g} 0 0"'
        )
        inner = "".join(geoms.get(k + 1, []))
        if k + 1 == robot.dof:
            inner += '<site name="tcp" pos="0 0 0"/>'
        child = f"<body name='f{k + 1}' {place}>{inner}</body>"
        if k + 1 < robot.dof:
            child += f"<body name='b{k + 1}' {place}>{chain(k + 1)}</body>"
        joint = (
            f'<joint name="{robot.joint_names[k]}" type="hinge" axis="0 0 1" '
            f'range="{-lim} {lim}" limited="true"/>'
        )
        # Kinematics only, but MuJoCo wants mass on every moving body.
        inertial = '<inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>'
        return joint + inertial + child

    world = "".join(geoms.get(0, []))
    return (
        '<mujoco model="ur5e_swerve"><compiler angle="radian"/>'
        '<option timestep="0.002"/><worldbody>'
        f"{world}<body name='b0'>{chain(0)}</body>"
        f'<body name="sphere" mocap="true"><geom name="sphere" type="sphere" '
        f'size="{SPHERE_RADIUS}"/></body>'
        f'<geom name="pole" type="capsule" size="{POLE_RADIUS}" '
        f'fromto="{_vec(POLE_BOTTOM)} {_vec(POLE_TOP)}"/>'
        "</worldbody></mujoco>"
    )


def main() -> int:
    args: EntryArgs = parse_args(__doc__ or "")
    model = mujoco.MjModel.from_xml_string(mjcf())
    configuration = mink.Configuration(model)
    configuration.update(Q0.copy())
    arm = [c.name for c in ROBOT.capsules]
    pairs: list[tuple[list[str], list[str]]] = [(arm, ["sphere", "pole"])]
    if args.self_pairs:
        pairs.append((arm, arm))
    collision = mink.CollisionAvoidanceLimit(
        model,
        pairs,
        minimum_distance_from_collisions=D_SAFE,
        collision_detection_distance=D_INFLUENCE,
    )
    limits = [
        mink.ConfigurationLimit(model),
        mink.VelocityLimit(model, dict.fromkeys(ROBOT.joint_names, QD_MAX)),
        collision,
    ]
    scenario = Scenario.at_start()
    frame = mink.FrameTask("tcp", "site", position_cost=1.0, orientation_cost=1.0)
    posture = mink.PostureTask(model, cost=1e-2)
    posture.set_target(Q0)
    tasks = [frame, posture]
    rotation = mink.SO3.from_matrix(scenario.R0)
    data = configuration.data
    tcp = model.site("tcp").id

    def check() -> dict[str, object]:
        tcps = []
        for q in CHECK_CONFIGURATIONS:
            configuration.update(q)
            tcps.append(data.site_xpos[tcp].tolist())
        configuration.update(Q0.copy())
        data.mocap_pos[0] = scenario.sphere(0.0)[0]
        mujoco.mj_kinematics(model, data)
        fromto = np.empty(6)
        wrist = model.geom("wrist_3").id
        d = mujoco.mj_geomDistance(
            model, data, wrist, model.geom("sphere").id, 10.0, fromto
        )
        d_pole = mujoco.mj_geomDistance(
            model, data, model.geom("upper_arm").id, model.geom("pole").id, 10.0, fromto
        )
        return {"tcp": tcps, "wrist_3_sphere": d, "upper_arm_pole": d_pole}

    checks = check()

    def prepare(t: float, q: np.ndarray) -> None:
        p, _ = scenario.target(t)
        frame.set_target(mink.SE3.from_rotation_and_translation(rotation, p))
        data.mocap_pos[0] = scenario.sphere(t)[0]

    def step(q: np.ndarray) -> np.ndarray:
        configuration.update(q)
        qd: np.ndarray = mink.solve_ik(
            configuration, tasks, DT, solver="daqp", damping=1e-3, limits=limits
        )
        return qd

    times, qs = run_steps(args, Q0, prepare, step)
    report(
        args,
        entry="mink",
        pairs=collision.max_num_contacts,
        versions={p: metadata.version(p) for p in ("mink", "mujoco", "daqp", "numpy")},
        feed_forward="none (mink takes no target velocity or obstacle velocity)",
        checks=checks,
        times_ns=times,
        q=qs,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
