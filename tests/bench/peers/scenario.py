r"""The peer benchmark's scenario, shared by every entry (numpy and ``protocol`` only).

UR5e at 500 Hz (``dt`` = 2 ms), from ``q0 = (0, -pi/2, pi/2, -pi/2, -pi/2, 0)``
rad. All positions are in swerve's robot base frame [m], the TCP is the tool
flange (DH frame 6, ``tool0``), and the flange rotation at ``q0`` is held
throughout:

* TCP target ``p_d(t) = p0 + (-0.15 sin(2 pi 0.25 t), -0.25 sin(2 pi 0.5 t), 0)``,
  with ``p0`` the flange position at ``q0``; its analytic derivative is the
  feed-forward velocity for an entry that accepts one.
* A sphere, radius 0.06, centred at ``p0 + (0, -(0.20 + 0.05 sin(2 pi 0.2 t)), 0)``,
  moving along y (its velocity known to whoever accepts it).
* A static vertical capsule pole, radius 0.04, on the axis through
  ``(x, y) = (-0.25, -0.45)``, from z = 0 to z = 0.8.
* Safety distance 0.02, influence (detection) distance 0.15, joint speed
  limit pi rad/s on every joint.

This module is imported by swerve's own entry and by the peer entries, which
run in a virtual environment of their own (``make bench-peers``) where only
numpy and the peers are installed; so it imports nothing of swerve but
``protocol`` (the standard library only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from protocol.world.robots import UR5E
from protocol.world.robots.description import RobotDescription

__all__ = [
    "CHECK_CONFIGURATIONS",
    "DT",
    "D_INFLUENCE",
    "D_SAFE",
    "POLE_BOTTOM",
    "POLE_RADIUS",
    "POLE_TOP",
    "Q0",
    "QD_MAX",
    "ROBOT",
    "SPHERE_RADIUS",
    "Scenario",
    "dh_frames",
]

ROBOT: Final[RobotDescription] = UR5E
DT: Final = 0.002
"""Control period [s]."""
Q0: Final = np.array([0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])
D_SAFE: Final = 0.02
"""Surface distance every entry keeps [m]."""
D_INFLUENCE: Final = 0.15
"""Surface distance at which a pair starts to count [m]."""
QD_MAX: Final = math.pi
"""Joint speed limit [rad/s], every joint."""
SPHERE_RADIUS: Final = 0.06
POLE_RADIUS: Final = 0.04
POLE_BOTTOM: Final = np.array([-0.25, -0.45, 0.0])
POLE_TOP: Final = np.array([-0.25, -0.45, 0.8])

CHECK_CONFIGURATIONS: Final = np.vstack(
    [Q0, np.random.default_rng(7).uniform(-math.pi, math.pi, size=(4, 6))]
)
"""Configurations at which every entry's forward kinematics is held to swerve's."""


def dh_frames(q: npt.ArrayLike, robot: RobotDescription = ROBOT) -> list[np.ndarray]:
    """Transforms (4, 4) of the DH frames ``0..dof`` in the base frame.

    Standard DH, as :mod:`protocol.world.robots.description` defines it:
    ``T_i_ip1 = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``.
    """
    q = np.asarray(q, dtype=np.float64)
    frames = [np.eye(4)]
    for i in range(robot.dof):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(robot.dh_alpha[i]), math.sin(robot.dh_alpha[i])
        a, d = robot.dh_a[i], robot.dh_d[i]
        step = np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        frames.append(frames[-1] @ step)
    return frames


@dataclass(frozen=True)
class Scenario:
    """The moving parts of the scenario, anchored at the flange position ``p0`` [m]."""

    p0: np.ndarray
    R0: np.ndarray

    @classmethod
    def at_start(cls) -> Scenario:
        """Anchored at the flange pose at :data:`Q0`."""
        flange = dh_frames(Q0)[-1]
        return cls(flange[:3, 3].copy(), flange[:3, :3].copy())

    def target(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """TCP target position [m] and its velocity [m/s] at ``t`` [s]."""
        w1, w2 = 2 * math.pi * 0.25, 2 * math.pi * 0.5
        offset = np.array([-0.15 * math.sin(w1 * t), -0.25 * math.sin(w2 * t), 0.0])
        rate = np.array(
            [-0.15 * w1 * math.cos(w1 * t), -0.25 * w2 * math.cos(w2 * t), 0]
        )
        return self.p0 + offset, rate

    def sphere(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Sphere centre [m] and velocity [m/s] at ``t`` [s]."""
        w = 2 * math.pi * 0.2
        centre = self.p0 + np.array([0.0, -(0.20 + 0.05 * math.sin(w * t)), 0.0])
        velocity = np.array([0.0, -0.05 * w * math.cos(w * t), 0.0])
        return centre, velocity
