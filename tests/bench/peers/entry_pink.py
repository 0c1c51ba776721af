"""pink's entry of the peer benchmark (run in the peers' virtual environment).

The robot is swerve's UR5e description built as a pinocchio model (one
revolute-z joint per DH row, the DH transform as each joint's placement) with
coal capsules on the DH frames, so the geometry is the one every entry uses.
The obstacles are geometry objects on the universe joint whose placements are
moved each step. Collision pairs: every arm capsule with both obstacles, and
(unless obstacles-only) every pair of capsules on joints that are neither the
same nor parent and child, but those already within d_min at ``q0``. Tasks:
``FrameTask`` on the flange frame and a ``PostureTask`` at ``q0``;
``SelfCollisionBarrier`` over all pairs (d_min 0.02 m); the model's velocity
limit pi rad/s; solver daqp. pink accepts no feed-forward velocity and no
obstacle velocity.

Timed per step: ``Configuration.update`` (kinematics, Jacobians, every pair
distance) and ``solve_ik`` (barrier rows, the QP). Not timed: the target and
obstacle poses, the integration.
"""

from __future__ import annotations

import sys
from importlib import metadata
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

import coal
import pink
import pinocchio as pin
from pink.barriers import SelfCollisionBarrier
from pink.tasks import FrameTask, PostureTask

from tests.bench.peers.common import EntryArgs, parse_args, report, run_steps
from tests.bench.peers.scenario import (
    CHECK_CONFIGURATIONS,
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


def _segment_placement(p0: np.ndarray, p1: np.ndarray) -> pin.SE3:
    """A frame at the segment's midpoint with z along it (a coal capsule's axis)."""
    axis = p1 - p0
    z = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    rotation = np.column_stack([x, np.cross(z, x), z])
    return pin.SE3(rotation, (p0 + p1) / 2)


def build() -> tuple[pin.Model, pin.GeometryModel, int, list[int]]:
    """The model, its capsules and obstacles, the flange frame id, the obstacle ids."""
    robot = ROBOT
    model = pin.Model()
    joint_placements = []
    parent = 0
    for k in range(robot.dof):
        if k == 0:
            placement = pin.SE3.Identity()
        else:
            a, d, alpha = robot.dh_a[k - 1], robot.dh_d[k - 1], robot.dh_alpha[k - 1]
            placement = pin.SE3(pin.utils.rotate("x", alpha), np.array([a, 0.0, d]))
        parent = model.addJoint(
            parent,
            pin.JointModelRZ(),
            placement,
            robot.joint_names[k],
            max_effort=np.array([100.0]),
            max_velocity=np.array([QD_MAX]),
            min_config=np.array([robot.q_min[k]]),
            max_config=np.array([robot.q_max[k]]),
        )
        model.appendBodyToJoint(parent, pin.Inertia.Random(), pin.SE3.Identity())
        joint_placements.append(placement)
    # DH frame k (k >= 1) is fixed to joint k - 1 (pinocchio's joint k).
    a, d, alpha = robot.dh_a[-1], robot.dh_d[-1], robot.dh_alpha[-1]
    last = pin.SE3(pin.utils.rotate("x", alpha), np.array([a, 0.0, d]))
    frame_in_joint = [pin.SE3.Identity(), *joint_placements[1:], last]
    flange = model.addFrame(
        pin.Frame("tool0", robot.dof, 0, last, pin.FrameType.OP_FRAME)
    )
    geometry = pin.GeometryModel()
    for c in robot.capsules:
        p0, p1 = np.array(c.p0), np.array(c.p1)
        shape = coal.Capsule(c.radius, float(np.linalg.norm(p1 - p0)))
        placement = frame_in_joint[c.link] * _segment_placement(p0, p1)
        geometry.addGeometryObject(pin.GeometryObject(c.name, c.link, placement, shape))
    sphere = geometry.addGeometryObject(
        pin.GeometryObject("sphere", 0, pin.SE3.Identity(), coal.Sphere(SPHERE_RADIUS))
    )
    length = float(np.linalg.norm(POLE_TOP - POLE_BOTTOM))
    pole = geometry.addGeometryObject(
        pin.GeometryObject(
            "pole",
            0,
            _segment_placement(POLE_BOTTOM, POLE_TOP),
            coal.Capsule(POLE_RADIUS, length),
        )
    )
    return model, geometry, flange, [sphere, pole]


def main() -> int:
    args: EntryArgs = parse_args(__doc__ or "")
    model, geometry, flange, obstacles = build()
    arm = range(len(ROBOT.capsules))
    for g in arm:
        for o in obstacles:
            geometry.addCollisionPair(pin.CollisionPair(g, o))
    if args.self_pairs:
        for g in arm:
            for h in arm:
                ja = geometry.geometryObjects[g].parentJoint
                jb = geometry.geometryObjects[h].parentJoint
                related = ja == jb or model.parents[ja] == jb or model.parents[jb] == ja
                if g < h and not related:
                    geometry.addCollisionPair(pin.CollisionPair(g, h))
    data = model.createData()
    if args.self_pairs:
        # As an SRDF's disabled pairs would: the self pairs already within
        # d_min at q0 (the wrist housings overlap) leave a barrier no
        # command satisfies, so they go.
        probe = pin.GeometryData(geometry)
        pin.computeDistances(model, data, geometry, probe, Q0.copy())
        for k in reversed(range(len(geometry.collisionPairs))):
            pair = geometry.collisionPairs[k]
            own = pair.first in arm and pair.second in arm
            if own and probe.distanceResults[k].min_distance <= D_SAFE:
                geometry.removeCollisionPair(pair)
    pairs = len(geometry.collisionPairs)
    collision_data = pin.GeometryData(geometry)
    configuration = pink.Configuration(
        model, data, Q0.copy(), collision_model=geometry, collision_data=collision_data
    )
    scenario = Scenario.at_start()
    frame = FrameTask("tool0", position_cost=1.0, orientation_cost=1.0)
    posture = PostureTask(cost=1e-2)
    posture.set_target(Q0.copy())
    barrier = SelfCollisionBarrier(n_collision_pairs=pairs, d_min=D_SAFE)
    tasks = [frame, posture]
    sphere = geometry.geometryObjects[obstacles[0]]

    def distance(name_a: str, name_b: str) -> float:
        i = geometry.getGeometryId(name_a)
        j = geometry.getGeometryId(name_b)
        for k, pair in enumerate(geometry.collisionPairs):
            if {pair.first, pair.second} == {i, j}:
                return float(collision_data.distanceResults[k].min_distance)
        raise KeyError((name_a, name_b))

    tcps = []
    for q in CHECK_CONFIGURATIONS:
        configuration.update(q.copy())
        tcps.append(
            configuration.get_transform_frame_to_world("tool0").translation.tolist()
        )
    sphere.placement = pin.SE3(np.eye(3), scenario.sphere(0.0)[0])
    configuration.update(Q0.copy())
    checks = {
        "tcp": tcps,
        "wrist_3_sphere": distance("wrist_3", "sphere"),
        "upper_arm_pole": distance("upper_arm", "pole"),
    }
    del flange

    def prepare(t: float, q: np.ndarray) -> None:
        p, _ = scenario.target(t)
        frame.set_target(pin.SE3(scenario.R0, p))
        sphere.placement = pin.SE3(np.eye(3), scenario.sphere(t)[0])

    def step(q: np.ndarray) -> np.ndarray:
        configuration.update(q)
        qd: np.ndarray = pink.solve_ik(
            configuration, tasks, DT, solver="daqp", barriers=[barrier], damping=1e-3
        )
        return qd

    times, qs = run_steps(args, Q0, prepare, step)
    report(
        args,
        entry="pink",
        pairs=pairs,
        versions={
            p: metadata.version(p) for p in ("pin-pink", "pin", "coal", "daqp", "numpy")
        },
        feed_forward="none (pink takes no target velocity or obstacle velocity)",
        checks=checks,
        times_ns=times,
        q=qs,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
