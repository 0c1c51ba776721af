r"""KUKA LBR iiwa 7 R800: DH table, joint limits and capsule model.

The 7-DOF arm of the seed 003 paper (proximity servoing on a "Kuka LBR iiwa 7
R800", Sec. III). It is not a UR arm: the emulator serves it over RTDE with
the joint-count extension of :mod:`protocol.rtde.command_channel` (joints 0-5 in
the standard ``VECTOR6D`` fields, joint 6 in extension registers).

Sources:
    * KUKA, "LBR iiwa 7 R800, LBR iiwa 14 R820 Specification"
      (``spez_lbr_iiwa_en.pdf``) and the "LBR iiwa technical data" sheet,
      axis data of the LBR iiwa 7 R800: range of motion A1-A7 = +/-170,
      +/-120, +/-170, +/-120, +/-170, +/-120, +/-175 deg; maximum speed
      98, 98, 100, 130, 140, 180, 180 deg/s; link lengths 0.340 m (base to
      the A2 axis), 0.400 m (A2 to A4), 0.400 m (A4 to A6) and 0.126 m (A6 to
      the media-flange-less flange face). The same speeds are in Drake's
      ``manipulation/models/iiwa_description/README.md`` ("Velocity and
      Effort Limits for IIWA 7").
    * Standard DH with zero link lengths ``a`` and alternating +/-pi/2 twists,
      the iiwa 7 DH table of the robotics literature, e.g. the ``LBR`` DH
      model of Corke's Robotics Toolbox for Python:
      ``d = [0.34, 0, 0.4, 0, 0.4, 0, 0.126]`` m,
      ``alpha = [-pi/2, pi/2, pi/2, -pi/2, -pi/2, pi/2, 0]``, no theta
      offsets. With these twists the joint axes at ``q = 0`` are
      ``+z, +y, +z, -y, +z, +y, +z`` of the base frame, the axis directions
      of KUKA's model as Drake and ``iiwa_stack`` carry it
      (``iiwa7_with_box_collision.sdf``: joint 2 ``0 1 0``, joint 4
      ``0 -1 0``, joint 6 ``0 1 0``), so ``q`` here is KUKA's axis angle.
    * Acceleration limits: KUKA does not publish them (``iiwa_stack``'s
      MoveIt ``joint_limits.yaml`` sets ``has_acceleration_limits: false``).
      We take Drake's iiwa 7 values (``iiwa_description/README.md``,
      "Acceleration Limits for iiwa 7": 8.65, 5.44, 5.69, 11.01, 11.78,
      13.76, 13.17 rad/s^2), which Drake scales from the iiwa 14 limits
      measured in C. Larsen, "Including a Collaborative Robot in Digital Twin
      Manufacturing Systems", MSc thesis, Chalmers 2019, Table 4, by the two
      arms' mass matrices and torque limits. Drake notes they ignore gravity
      and depend on the configuration; they are a model, not a rating.
    * Capsule radii: the collision boxes Drake fits to KUKA's iiwa 7 meshes
      (``iiwa7/iiwa7_with_box_collision.sdf``): every moving link is
      0.132-0.136 m wide across its axis (a housing radius of 0.066-0.068 m),
      link 7 (the flange) 0.104 m, the base 0.217 x 0.208 m. The z extents of
      those boxes give where one link housing ends and the next begins along
      the arm: A1/A2 interface at ``z = 0.1575`` m, A3 at 0.5245 m, A5 at
      0.924 m, A7 at 1.22 m (Drake's link placements at ``q = 0``).
    * Program-stop deceleration: our choice, 4 rad/s^2 as for the UR5e; it is
      below every joint's acceleration limit.

Frames (as in :mod:`protocol.world.robots.description`). At ``q = 0`` the arm
stands straight up along the base z axis, with every frame's x axis along
base x: frames 1 and 2 sit at height 0.340 m (the A2 axis), 3 and 4 at
0.740 m (A4), 5 and 6 at 1.140 m (A6) and frame 7, the flange, at 1.266 m
with ``z_7`` up, out of the flange face. Frames 1, 3 and 5 have their z axis
along a pivot axis (``z_1 = z_5 = +y_0``, ``z_3 = -y_0``) and their y axis
along the arm (``y_1 = y_5`` down, ``y_3`` up); frames 2, 4 and 6 have ``z``
along a roll axis (A3, A5, A7), up the arm.

Capsules (radius 0.075 m on the arm = the 0.068 m housing + 7 mm margin,
like the UR5e's 5-7 mm):

* ``base`` (frame 0): base and A1 housing below the A1/A2 interface, from
  ``z = r`` (touching the mounting plane) to 0.1575; radius 0.11 (half the
  0.217 m base box, + 2 mm).
* ``link_1`` (frame 1, moved by A1): from the A1/A2 interface
  (``y_1 = 0.340 - 0.1575 = 0.1825``) to the A2 axis (frame 1's origin).
* ``shoulder`` (frame 1): the A2 housing along ``z_1`` (the A2 axis): Drake's
  link 1 and 2 boxes together span -0.114..+0.108 m along it, so the segment
  runs from -0.04 to 0.035 (the caps add 0.075).
* ``link_2`` (frame 2, moved by A2): from the A2 axis up ``z_2`` to the A3
  interface at 0.5245 - 0.340 = 0.1845.
* ``link_3`` (frame 3, moved by A3): from the A3 interface
  (``y_3 = 0.5245 - 0.740 = -0.2155``) to the A4 axis.
* ``elbow`` (frame 3): the A4 housing along ``z_3`` (A4): the link 3/4 boxes
  span about -0.110..+0.115 m along it; segment -0.035..0.04.
* ``link_4`` (frame 4, moved by A4): from the A4 axis up ``z_4`` to the A5
  interface at 0.924 - 0.740 = 0.184.
* ``link_5`` (frame 5, moved by A5): from the A5 interface
  (``y_5 = 1.140 - 0.924 = 0.216``) to the A6 axis.
* ``wrist`` (frame 5): the A6 housing along ``z_5`` (A6), segment
  -0.03..0.03 (Drake's link 6 box is 0.137 m along A6).
* ``link_6`` (frame 6, moved by A6): the A6/A7 housing above the A6 axis, from
  it to 0.015 up ``z_6`` (Drake's link 6 box reaches 0.089 m up the arm; the
  cap covers it).
* ``flange`` (frame 7, moved by A7): link 7, from the A7 interface
  (``z_7 = 1.22 - 1.266 = -0.046``) to 0.03 m behind the flange face, radius
  0.055 (the 0.104 m box + 3 mm): the cap reaches 25 mm in front of the
  face, as the UR5e's ``wrist_3`` does.

The elbow point (RTDE ``elbow_position``) is the origin of frame 3, on the A4
axis. The start configuration ``home_q = (0, 30, 0, -90, 0, 60, 0)`` deg bends
A2, A4 and A6 in the base x-z plane so the flange points straight down at
about (0.546, 0, 0.360) m, far from the A4 stretch singularity and every
limit.
"""

from __future__ import annotations

import math
from typing import Final

from protocol.world.robots.description import Capsule, RobotDescription

__all__ = ["IIWA7"]

_HALF_PI: Final = math.pi / 2.0
_DEG: Final = math.pi / 180.0

# Link lengths, KUKA LBR iiwa 7 R800 specification [m].
_D1: Final = 0.340
_D3: Final = 0.400
_D5: Final = 0.400
_D7: Final = 0.126

# Where the link housings meet along the arm at q = 0, base-frame heights from
# Drake's iiwa7 link placements [m].
_A1_A2_INTERFACE: Final = 0.1575
_A3_INTERFACE: Final = 0.5245
_A5_INTERFACE: Final = 0.924
_A7_INTERFACE: Final = 1.22

_RANGE_DEG: Final = (170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0)
"""Axis ranges A1-A7, +/- [deg], KUKA specification."""
_SPEED_DEG_S: Final = (98.0, 98.0, 100.0, 130.0, 140.0, 180.0, 180.0)
"""Maximum axis speeds A1-A7 [deg/s], KUKA specification."""
_ACCELERATION: Final = (8.65, 5.44, 5.69, 11.01, 11.78, 13.76, 13.17)
"""Axis acceleration limits A1-A7 [rad/s^2], Drake's iiwa 7 model."""

_PROGRAM_STOP_DECELERATION: Final = 4.0
"""Our choice, as for the UR5e [rad/s^2]."""

_ARM_RADIUS: Final = 0.075
_BASE_RADIUS: Final = 0.11
_FLANGE_RADIUS: Final = 0.055

IIWA7: Final[RobotDescription] = RobotDescription(
    name="iiwa7",
    dof=7,
    joint_names=tuple(f"iiwa_joint_{i}" for i in range(1, 8)),
    dh_a=(0.0,) * 7,
    dh_d=(_D1, 0.0, _D3, 0.0, _D5, 0.0, _D7),
    dh_alpha=(-_HALF_PI, _HALF_PI, _HALF_PI, -_HALF_PI, -_HALF_PI, _HALF_PI, 0.0),
    q_min=tuple(-r * _DEG for r in _RANGE_DEG),
    q_max=tuple(r * _DEG for r in _RANGE_DEG),
    qd_max=tuple(v * _DEG for v in _SPEED_DEG_S),
    qdd_max=_ACCELERATION,
    home_q=(0.0, 30.0 * _DEG, 0.0, -90.0 * _DEG, 0.0, 60.0 * _DEG, 0.0),
    program_stop_deceleration=_PROGRAM_STOP_DECELERATION,
    capsules=(
        Capsule(
            0,
            (0.0, 0.0, _BASE_RADIUS),
            (0.0, 0.0, _A1_A2_INTERFACE),
            _BASE_RADIUS,
            "base",
        ),
        Capsule(
            1,
            (0.0, _D1 - _A1_A2_INTERFACE, 0.0),
            (0.0, 0.0, 0.0),
            _ARM_RADIUS,
            "link_1",
        ),
        Capsule(1, (0.0, 0.0, -0.04), (0.0, 0.0, 0.035), _ARM_RADIUS, "shoulder"),
        Capsule(
            2,
            (0.0, 0.0, 0.0),
            (0.0, 0.0, _A3_INTERFACE - _D1),
            _ARM_RADIUS,
            "link_2",
        ),
        Capsule(
            3,
            (0.0, _A3_INTERFACE - _D1 - _D3, 0.0),
            (0.0, 0.0, 0.0),
            _ARM_RADIUS,
            "link_3",
        ),
        Capsule(3, (0.0, 0.0, -0.035), (0.0, 0.0, 0.04), _ARM_RADIUS, "elbow"),
        Capsule(
            4,
            (0.0, 0.0, 0.0),
            (0.0, 0.0, _A5_INTERFACE - _D1 - _D3),
            _ARM_RADIUS,
            "link_4",
        ),
        Capsule(
            5,
            (0.0, _D1 + _D3 + _D5 - _A5_INTERFACE, 0.0),
            (0.0, 0.0, 0.0),
            _ARM_RADIUS,
            "link_5",
        ),
        Capsule(5, (0.0, 0.0, -0.03), (0.0, 0.0, 0.03), _ARM_RADIUS, "wrist"),
        Capsule(6, (0.0, 0.0, 0.0), (0.0, 0.0, 0.015), _ARM_RADIUS, "link_6"),
        Capsule(
            7,
            (0.0, 0.0, _A7_INTERFACE - (_D1 + _D3 + _D5 + _D7)),
            (0.0, 0.0, -0.03),
            _FLANGE_RADIUS,
            "flange",
        ),
    ),
    elbow_frame=3,
)
"""The LBR iiwa 7 R800 description (see the module docstring for sources)."""
