"""Robot descriptions as pure data: DH table, joint limits and a capsule model.

A :class:`RobotDescription` is read by both processes: the emulator computes its
own forward kinematics from the DH table with numpy, the controller builds a
pinocchio model from the same numbers, and both place the same
:class:`Capsule` s. Nothing here computes anything; this module imports only the
standard library (``protocol`` is sans-I/O and numpy-free).

Conventions
-----------
* **Standard (distal) DH**, as Universal Robots publish it. Row ``i`` (0-based)
  maps frame ``i`` to frame ``i + 1``::

      T_i_ip1 = Rz(q[i]) @ Tz(dh_d[i]) @ Tx(dh_a[i]) @ Rx(dh_alpha[i])

  The joint angle enters as ``theta_i = q[i]`` with no offset (UR's
  convention).
* **Frame indices.** Frame 0 is the robot base frame (UR's "base", the frame of
  ``actual_TCP_pose``). Frame ``i`` for ``i >= 1`` is the frame after the
  ``i``-th joint counted from 1, i.e. after applying DH row ``i - 1`` (0-based)
  with ``q[i - 1]``; joint ``q[i]`` turns about the z axis of frame ``i``.
  Frame ``dof`` is the tool flange (``tool0``). Elsewhere (arrays, messages)
  joints are numbered from 0 like ``q``.
* **Units.** SI throughout: metres, radians, seconds.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

__all__ = ["Capsule", "Point3", "RobotDescription"]

Point3 = tuple[float, float, float]
"""A point ``(x, y, z)`` [m] in some frame named by the context."""


def _as_point(value: Iterable[float], what: str) -> Point3:
    """Coerce a 3-sequence of numbers to a tuple of finite floats.

    Args:
        value: The candidate point.
        what: Name used in the error message.

    Returns:
        The point as ``(x, y, z)`` floats [m].

    Raises:
        ValueError: If ``value`` is not three finite numbers.
    """
    try:
        items = tuple(float(v) for v in value)
    except (TypeError, ValueError) as exc:
        msg = f"{what} must be three numbers, got {value!r}"
        raise ValueError(msg) from exc
    if len(items) != 3 or not all(math.isfinite(v) for v in items):  # noqa: PLR2004
        msg = f"{what} must be three finite numbers, got {value!r}"
        raise ValueError(msg)
    return (items[0], items[1], items[2])


def _as_floats(value: Iterable[float], what: str, length: int) -> tuple[float, ...]:
    """Coerce a sequence of numbers to a tuple of ``length`` finite floats.

    Args:
        value: The candidate sequence.
        what: Field name used in the error message.
        length: Required length (the robot's ``dof``).

    Returns:
        The values as a tuple of floats.

    Raises:
        ValueError: If the length is wrong or a value is not finite.
    """
    try:
        items = tuple(float(v) for v in value)
    except (TypeError, ValueError) as exc:
        msg = f"{what} must be a sequence of numbers, got {value!r}"
        raise ValueError(msg) from exc
    if len(items) != length:
        msg = f"{what} has {len(items)} entries, expected dof = {length}"
        raise ValueError(msg)
    if not all(math.isfinite(v) for v in items):
        msg = f"{what} must be finite, got {items!r}"
        raise ValueError(msg)
    return items


@dataclass(frozen=True, slots=True)
class Capsule:
    """A capsule (swept sphere) rigidly attached to one DH frame.

    The capsule is the set of points within ``radius`` of the segment
    ``p0`` to ``p1``; the hemispherical end caps reach ``radius`` beyond the
    endpoints.

    Attributes:
        link: Index of the DH frame ``p0`` and ``p1`` are expressed in
            (0 = base frame, ``i`` = frame after the ``i``-th joint counted
            from 1, i.e. moved by ``q[0..i-1]``; see the module docstring).
        p0: First segment endpoint in frame ``link`` [m].
        p1: Second segment endpoint in frame ``link`` [m] (may equal ``p0``,
            which makes a sphere).
        radius: Capsule radius [m], > 0.
        name: Unique name within a description (e.g. ``"forearm"``).
    """

    link: int
    p0: Point3
    p1: Point3
    radius: float
    name: str

    def __post_init__(self) -> None:
        """Validate and normalise the fields.

        Raises:
            ValueError: On a negative link index, non-finite endpoints, a
                non-positive or non-finite radius, or an empty name.
        """
        if isinstance(self.link, bool) or not isinstance(self.link, int):
            msg = f"capsule link must be an int, got {self.link!r}"
            raise ValueError(msg)
        if self.link < 0:
            msg = f"capsule {self.name!r}: link must be >= 0, got {self.link}"
            raise ValueError(msg)
        object.__setattr__(self, "p0", _as_point(self.p0, f"capsule {self.name!r} p0"))
        object.__setattr__(self, "p1", _as_point(self.p1, f"capsule {self.name!r} p1"))
        radius = float(self.radius)
        if not (math.isfinite(radius) and radius > 0.0):
            msg = f"capsule {self.name!r}: radius must be finite and > 0, got {radius}"
            raise ValueError(msg)
        object.__setattr__(self, "radius", radius)
        if not self.name:
            msg = "capsule name must not be empty"
            raise ValueError(msg)


@dataclass(frozen=True, slots=True)
class RobotDescription:
    """Kinematics, limits and collision capsules of a serial arm, as data.

    All per-joint tuples have ``dof`` entries, in joint order from the base.
    Sequences given as lists are normalised to tuples of floats, so instances
    are hashable.

    Attributes:
        name: Lower-case robot name used for lookup (e.g. ``"ur5e"``).
        dof: Number of revolute joints.
        joint_names: Joint names, base first (UR/ROS names for UR arms).
        dh_a: Standard-DH link lengths ``a_i`` [m].
        dh_d: Standard-DH link offsets ``d_i`` [m].
        dh_alpha: Standard-DH link twists ``alpha_i`` [rad].
        q_min: Lower joint position limits [rad].
        q_max: Upper joint position limits [rad]; ``q_min < q_max``.
        qd_max: Joint speed limits [rad/s], > 0, symmetric (``|qd| <= qd_max``).
        qdd_max: Joint acceleration limits [rad/s^2], > 0, symmetric.
        home_q: Default start configuration [rad], within the limits.
        program_stop_deceleration: Deceleration of the leading joint when a
            program stops or a watchdog trips (a ``stopj``) [rad/s^2], > 0.
        capsules: Collision capsules, each in its own DH frame.
        elbow_frame: Index of the DH frame whose origin is reported as the
            elbow position (RTDE ``elbow_position``).
    """

    name: str
    dof: int
    joint_names: tuple[str, ...]
    dh_a: tuple[float, ...]
    dh_d: tuple[float, ...]
    dh_alpha: tuple[float, ...]
    q_min: tuple[float, ...]
    q_max: tuple[float, ...]
    qd_max: tuple[float, ...]
    qdd_max: tuple[float, ...]
    home_q: tuple[float, ...]
    program_stop_deceleration: float
    capsules: tuple[Capsule, ...]
    elbow_frame: int

    def __post_init__(self) -> None:
        """Validate and normalise the description.

        Raises:
            ValueError: If a per-joint field does not have ``dof`` entries, a
                value is not finite, limits are not ordered, speed or
                acceleration limits or the program-stop deceleration are not
                positive, ``home_q`` is outside the limits, or a capsule
                refers to a frame that does not exist or repeats a name.
        """
        if not self.name:
            msg = "robot name must not be empty"
            raise ValueError(msg)
        if isinstance(self.dof, bool) or not isinstance(self.dof, int) or self.dof < 1:
            msg = f"{self.name}: dof must be a positive int, got {self.dof!r}"
            raise ValueError(msg)
        dof = self.dof
        names = tuple(str(n) for n in self.joint_names)
        if len(names) != dof or len(set(names)) != dof:
            msg = f"{self.name}: joint_names must be {dof} distinct names, got {names}"
            raise ValueError(msg)
        object.__setattr__(self, "joint_names", names)
        for field in (
            "dh_a",
            "dh_d",
            "dh_alpha",
            "q_min",
            "q_max",
            "qd_max",
            "qdd_max",
            "home_q",
        ):
            values = _as_floats(getattr(self, field), f"{self.name}.{field}", dof)
            object.__setattr__(self, field, values)
        for i in range(dof):
            if not self.q_min[i] < self.q_max[i]:
                msg = (
                    f"{self.name}: joint {i} limits not ordered: "
                    f"q_min {self.q_min[i]} >= q_max {self.q_max[i]}"
                )
                raise ValueError(msg)
            if not self.qd_max[i] > 0.0:
                msg = f"{self.name}: joint {i} qd_max must be > 0, got {self.qd_max[i]}"
                raise ValueError(msg)
            if not self.qdd_max[i] > 0.0:
                msg = (
                    f"{self.name}: joint {i} qdd_max must be > 0, got {self.qdd_max[i]}"
                )
                raise ValueError(msg)
            if not self.q_min[i] <= self.home_q[i] <= self.q_max[i]:
                msg = (
                    f"{self.name}: joint {i} home_q {self.home_q[i]} outside "
                    f"[{self.q_min[i]}, {self.q_max[i]}]"
                )
                raise ValueError(msg)
        decel = float(self.program_stop_deceleration)
        if not (math.isfinite(decel) and decel > 0.0):
            msg = (
                f"{self.name}: program_stop_deceleration must be finite and > 0, "
                f"got {decel}"
            )
            raise ValueError(msg)
        object.__setattr__(self, "program_stop_deceleration", decel)
        capsules = tuple(self.capsules)
        if not all(isinstance(c, Capsule) for c in capsules):
            msg = f"{self.name}: capsules must be Capsule instances"
            raise ValueError(msg)
        seen: set[str] = set()
        for capsule in capsules:
            if capsule.link > dof:
                msg = (
                    f"{self.name}: capsule {capsule.name!r} is in frame "
                    f"{capsule.link}, but frames run 0..{dof}"
                )
                raise ValueError(msg)
            if capsule.name in seen:
                msg = f"{self.name}: duplicate capsule name {capsule.name!r}"
                raise ValueError(msg)
            seen.add(capsule.name)
        object.__setattr__(self, "capsules", capsules)
        if (
            isinstance(self.elbow_frame, bool)
            or not isinstance(self.elbow_frame, int)
            or not 0 <= self.elbow_frame <= dof
        ):
            msg = (
                f"{self.name}: elbow_frame must be in 0..{dof}, "
                f"got {self.elbow_frame!r}"
            )
            raise ValueError(msg)
