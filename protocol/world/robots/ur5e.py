r"""Universal Robots UR5e: DH table, joint limits and capsule model.

Sources:
    * Universal Robots, "DH parameters for calculations of kinematics and
      dynamics" (support article, universal-robots.com/articles/ur/
      application-installation/dh-parameters-for-calculations-of-kinematics-
      and-dynamics/). UR5e, standard DH:
      ``a = [0, -0.425, -0.3922, 0, 0, 0]`` m,
      ``d = [0.1625, 0, 0, 0.1333, 0.0997, 0.0996]`` m,
      ``alpha = [pi/2, 0, 0, pi/2, -pi/2, 0]`` rad, theta offsets zero.
    * Universal Robots, "UR5e technical specifications": working range
      +/-360 deg on every joint, maximum speed 180 deg/s on every joint,
      footprint diameter 149 mm, tool flange ISO 9409-1-50-4-M6 (63 mm).
    * SDU ``ur_rtde``, ``include/ur_rtde/rtde_control_interface.h``:
      ``UR_JOINT_VELOCITY_MAX = 3.14`` rad/s and
      ``UR_JOINT_ACCELERATION_MAX = 40.0`` rad/s^2, the client-side caps that
      library applies to ``speedJ``/``moveJ``. UR does not publish a joint
      acceleration limit for the e-Series, so we take ur_rtde's 40 rad/s^2.
    * Universal Robots ``ur_description`` (ROS) UR5e parameters, and the same
      numbers in MuJoCo Menagerie's body offsets: ``shoulder_offset = 0.138``
      m and ``elbow_offset = -0.131`` m, the lateral offsets of the upper-arm
      and forearm tubes along the shoulder/elbow axes, which standard DH folds
      into ``d4`` (``d4 = 0.138 - 0.131 + 0.1263``, the last term being the
      forearm-to-wrist-2 offset).
    * Universal Robots Client Library, ``resources/external_control.urscript``:
      on a communication timeout the driver script runs ``stopj(4.0)``; we use
      4 rad/s^2 as the deceleration of a program stop.
    * Cross-check for the radii: the capsule fits to UR's CAD meshes in
      MuJoCo Menagerie ``universal_robots_ur5e/ur5e.xml`` (housings of the
      size-3 joints r = 0.055-0.06 m, upper-arm tube r = 0.05 m, forearm tube
      r = 0.038 m, wrist housings r = 0.04 m).

Capsule derivation (frames as in :mod:`protocol.world.robots.description`; at
``q = 0`` frame 1 has ``y_1`` up and ``z_1 = -y_0`` along the shoulder axis,
and ``z_1 = z_2 = z_3`` are the three parallel axes, so "along the axis" below
means along ``z``):

* ``base`` (frame 0): the fixed base and base-joint housing, vertical from the
  mounting plane to the shoulder height ``d1 = 0.1625``. Radius 0.08 = half the
  149 mm footprint plus 5 mm. The lower endpoint sits one radius above
  ``z = 0`` so the capsule touches but does not enter the mounting surface;
  the base's bottom rim is therefore not covered (it never moves).
* ``shoulder`` (frame 1): the shoulder housing, coaxial with the shoulder axis
  from the base axis (``z_1 = 0``) to the upper-arm plane
  (``z_1 = shoulder_offset = 0.138``). Radius 0.065 (Menagerie 0.06, + 5 mm).
* ``upper_arm`` (frame 2): the tube from the shoulder axis to the elbow axis.
  Frame 2's origin is on the elbow axis and the shoulder axis is at
  ``x_2 = -a2 = 0.425``; the tube lies in the plane ``z_2 = 0.138``.
  Radius 0.055 (Menagerie 0.05, + 5 mm).
* ``elbow`` (frame 2): the elbow housing, coaxial with the elbow axis from the
  forearm plane ``z_2 = 0.138 - 0.131 = 0.007`` to the upper-arm plane 0.138.
  Radius 0.06 (Menagerie 0.055, + 5 mm).
* ``forearm`` (frame 3): the tube from the elbow axis (``x_3 = -a3 = 0.3922``)
  to the wrist-1 axis (frame 3's origin), in the plane ``z_3 = 0.007``.
  Radius 0.045 (Menagerie 0.038, + 7 mm).
* ``wrist_1`` (frame 3): the wrist-1 housing, coaxial with the wrist-1 axis
  from the forearm plane 0.007 to ``d4 = 0.1333``, where the wrist-2 axis
  crosses it. Radius 0.045 (Menagerie 0.04, + 5 mm).
* ``wrist_2`` (frame 4): the wrist-2 housing, along ``z_4`` (the wrist-2 axis)
  from the wrist-1 axis to the wrist-3 axis at ``d5 = 0.0997``. Radius 0.045.
* ``wrist_3`` (frame 6, the flange): the wrist-3 housing and tool flange,
  along ``z_6`` from the wrist-2 axis (``z_6 = -d6 = -0.0996``) to 0.02 m
  behind the flange face. With r = 0.045 the end cap covers the 63 mm flange's
  rim at the face and reaches 25 mm in front of it, where a tool sits anyway.

Radii carry about 5 mm of margin over the housings; a controller adds its own
clearance (``d_min``) on top.

The start configuration ``home_q = (0, -pi/2, pi/2, -pi/2, -pi/2, 0)`` rad is
the usual "ready" pose (upper arm vertical, forearm horizontal, tool pointing
down, TCP at about ``(-0.492, -0.133, 0.488)`` m in the base frame). It is not
PolyScope's upright Home; it was chosen because it is far from the elbow
(``q[2] = 0``), wrist (``q[4] = 0``) and shoulder singularities and from every
joint limit.
"""

from __future__ import annotations

import math
from typing import Final

from protocol.world.robots.description import Capsule, RobotDescription

__all__ = ["UR5E"]

_HALF_PI: Final = math.pi / 2.0

# Standard DH, UR's "DH parameters" article (values in m and rad).
_D1: Final = 0.1625
_A2: Final = -0.425
_A3: Final = -0.3922
_D4: Final = 0.1333
_D5: Final = 0.0997
_D6: Final = 0.0996

# ur_description physical parameters: lateral offsets along the shoulder and
# elbow axes [m] (upper-arm tube plane and forearm tube plane).
_SHOULDER_OFFSET: Final = 0.138
_FOREARM_PLANE: Final = _SHOULDER_OFFSET - 0.131

_JOINT_SPEED_MAX: Final = math.pi
"""180 deg/s, UR5e technical specifications [rad/s]."""

_JOINT_ACCELERATION_MAX: Final = 40.0
"""ur_rtde ``UR_JOINT_ACCELERATION_MAX`` [rad/s^2]."""

_PROGRAM_STOP_DECELERATION: Final = 4.0
"""``stopj(4.0)`` as URCL's ``external_control.urscript`` does on timeout [rad/s^2]."""

_JOINT_RANGE: Final = math.tau
"""+/-360 deg working range, UR5e technical specifications [rad]."""

_BASE_RADIUS: Final = 0.08
_WRIST_RADIUS: Final = 0.045

UR5E: Final[RobotDescription] = RobotDescription(
    name="ur5e",
    dof=6,
    joint_names=(
        "shoulder_pan_joint",
        "shoulder_lift_joint",
        "elbow_joint",
        "wrist_1_joint",
        "wrist_2_joint",
        "wrist_3_joint",
    ),
    dh_a=(0.0, _A2, _A3, 0.0, 0.0, 0.0),
    dh_d=(_D1, 0.0, 0.0, _D4, _D5, _D6),
    dh_alpha=(_HALF_PI, 0.0, 0.0, _HALF_PI, -_HALF_PI, 0.0),
    q_min=(-_JOINT_RANGE,) * 6,
    q_max=(_JOINT_RANGE,) * 6,
    qd_max=(_JOINT_SPEED_MAX,) * 6,
    qdd_max=(_JOINT_ACCELERATION_MAX,) * 6,
    home_q=(0.0, -_HALF_PI, _HALF_PI, -_HALF_PI, -_HALF_PI, 0.0),
    program_stop_deceleration=_PROGRAM_STOP_DECELERATION,
    capsules=(
        Capsule(0, (0.0, 0.0, _BASE_RADIUS), (0.0, 0.0, _D1), _BASE_RADIUS, "base"),
        Capsule(1, (0.0, 0.0, 0.0), (0.0, 0.0, _SHOULDER_OFFSET), 0.065, "shoulder"),
        Capsule(
            2,
            (-_A2, 0.0, _SHOULDER_OFFSET),
            (0.0, 0.0, _SHOULDER_OFFSET),
            0.055,
            "upper_arm",
        ),
        Capsule(
            2, (0.0, 0.0, _FOREARM_PLANE), (0.0, 0.0, _SHOULDER_OFFSET), 0.06, "elbow"
        ),
        Capsule(
            3,
            (-_A3, 0.0, _FOREARM_PLANE),
            (0.0, 0.0, _FOREARM_PLANE),
            _WRIST_RADIUS,
            "forearm",
        ),
        Capsule(
            3, (0.0, 0.0, _FOREARM_PLANE), (0.0, 0.0, _D4), _WRIST_RADIUS, "wrist_1"
        ),
        Capsule(4, (0.0, 0.0, 0.0), (0.0, 0.0, _D5), _WRIST_RADIUS, "wrist_2"),
        Capsule(6, (0.0, 0.0, -_D6), (0.0, 0.0, -0.02), _WRIST_RADIUS, "wrist_3"),
    ),
    elbow_frame=2,
)
"""The UR5e description (see the module docstring for sources)."""
