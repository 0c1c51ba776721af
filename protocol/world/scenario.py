r"""Scenarios: a robot task and obstacles that move in time.

A :class:`Scenario` is what every process of a run agrees on: the robot and its
start joints ``q0``, the task the TCP should perform (:class:`Task`) and how each
obstacle moves (:class:`ObstacleSpec`). The obstacle feed samples
:meth:`Scenario.obstacles_at` on its clock; the controller samples
:meth:`Task.reference` on the same clock. Both are pure functions of the
scenario time ``t`` [s], so two processes given the same start instant compute
the same world without talking to each other.

Scenarios are written as TOML files, read and validated by
:func:`protocol.world.scenario_file.load_scenario`; the format is documented for users
in ``protocol/world/scenarios/FORMAT.md``, and the shipped files (``case1`` …
``case3`` of the UR5e paper, and ``moving_crowd``) live beside it.

Frames and units: every position, velocity and orientation is in the robot
base frame (UR's ``base``, the frame of ``actual_TCP_pose``), SI units (m, s,
rad, m/s). Quaternions are ``(x, y, z, w)`` as in :mod:`protocol.wire.obstacles`.

Time: scenario time ``t`` starts at 0 when the run starts. For ``t < 0``
everything is in its state at ``t = 0`` (a run that has not started yet shows
its first frame). Motions that end hold their last point with zero velocity.

This module is pure data and maths (stdlib only: no numpy, clocks or I/O), like
the rest of :mod:`protocol`.
"""

from __future__ import annotations

import bisect
import enum
import itertools
import math
from dataclasses import dataclass, field
from typing import Final, NamedTuple

from protocol.wire.obstacles import (
    Obstacle,
    Quaternion,
    Shape,
    Vec3,
)

__all__ = [
    "DEFAULT_FEED_RATE_HZ",
    "FEED_RATE_MAX_HZ",
    "FEED_RATE_MIN_HZ",
    "MAX_DURATION_S",
    "MAX_NAME_LENGTH",
    "Motion",
    "MotionKind",
    "ObstacleSpec",
    "PeriodicMotion",
    "Profile",
    "Scenario",
    "StaticMotion",
    "Task",
    "TaskKind",
    "TaskReference",
    "WaypointMotion",
]

FEED_RATE_MIN_HZ: Final = 1.0
"""Slowest obstacle feed rate a scenario or the feed accepts [Hz]."""
FEED_RATE_MAX_HZ: Final = 500.0
"""Fastest obstacle feed rate: the robot's 500 Hz control cycle [Hz]."""
DEFAULT_FEED_RATE_HZ: Final = 100.0
"""The paper's minimum duty cycle (§1: "at least 100 Hz") [Hz]."""
MAX_DURATION_S: Final = 7 * 24 * 3600.0
"""Longer durations, periods and start times are refused as typos [s]."""
MAX_NAME_LENGTH: Final = 64
"""A scenario's name travels in every scene (``Scene.source``)."""

_ZERO: Final[Vec3] = (0.0, 0.0, 0.0)


# ------------------------------------------------------------------ vectors
def _add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _scale(a: Vec3, k: float) -> Vec3:
    return (a[0] * k, a[1] * k, a[2] * k)


def _norm(a: Vec3) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def _clamp_time(t: float) -> float:
    """``t`` if it is at least 0, else 0; refuses NaN and infinities."""
    if not math.isfinite(t):
        raise ValueError(f"scenario time must be finite, got {t!r}")
    return t if t > 0.0 else 0.0


# ------------------------------------------------------------------ task
class TaskKind(enum.StrEnum):
    """What the TCP does."""

    LINE = "line"
    """Straight line of the TCP position from ``start`` to the end."""
    HOLD = "hold"
    """Stay at one position."""


class Profile(enum.StrEnum):
    """How the position advances along a line with time."""

    QUINTIC = "quintic"
    r"""Minimum jerk: ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5``, zero velocity
    and acceleration at both ends, peak speed ``1.875 * length / duration_s``."""
    LINEAR = "linear"
    """Constant speed ``length / duration_s``; the velocity jumps at both ends."""


class TaskReference(NamedTuple):
    """The task's desired TCP motion at one instant, base frame.

    The orientation is not included: every task holds the TCP orientation it
    starts with (the orientation at ``q0``), which the caller keeps.

    Attributes:
        position: Desired TCP position [m].
        linear_velocity: Its time derivative [m/s] (feed-forward).
    """

    position: Vec3
    linear_velocity: Vec3


@dataclass(frozen=True, slots=True)
class Task:
    """The TCP task of a scenario: a straight line or a hold.

    Positions that depend on the robot (the TCP position at ``q0``) are not
    known here (``protocol`` has no kinematics): the caller computes that
    *start position* and passes it to :meth:`reference` and
    :meth:`end_position`. The TCP orientation is always held at its
    orientation at ``q0``; the caller keeps it.

    Attributes:
        kind: Line or hold.
        duration_s: Line: time to travel from start to end [s]; hold: the
            scenario duration [s] (informational).
        start: Line: where the line starts; hold: the held position; both in
            the base frame [m]. ``None`` means the TCP position at ``q0``
            (the string ``"start"`` in a file).
        end: Line: absolute end position, base frame [m]; ``None`` when
            :attr:`offset` is given instead.
        offset: Line: end relative to the line's start, base frame axes [m].
        profile: Line: how the position advances with time.
    """

    kind: TaskKind
    duration_s: float
    start: Vec3 | None = None
    end: Vec3 | None = None
    offset: Vec3 | None = None
    profile: Profile = Profile.QUINTIC

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ValueError(f"task duration_s must be > 0, got {self.duration_s!r}")
        if self.kind is TaskKind.LINE:
            if (self.end is None) == (self.offset is None):
                raise ValueError("a line task needs exactly one of end and offset")
        elif self.end is not None or self.offset is not None:
            raise ValueError("a hold task takes neither end nor offset")

    def start_position(self, start_position: Vec3) -> Vec3:
        """Where the task starts (line) or stays (hold), base frame [m].

        Args:
            start_position: TCP position at ``q0`` in the base frame [m],
                computed by the caller.

        Returns:
            :attr:`start` if the file gave one, else ``start_position``.
        """
        return start_position if self.start is None else self.start

    def end_position(self, start_position: Vec3) -> Vec3:
        """Where the task ends, base frame [m].

        Args:
            start_position: TCP position at ``q0`` in the base frame [m].

        Returns:
            Line: :attr:`end`, or the line's start plus :attr:`offset`. Hold:
            the held position.
        """
        origin = self.start_position(start_position)
        if self.end is not None:
            return self.end
        if self.offset is not None:
            return _add(origin, self.offset)
        return origin

    def reference(self, t: float, start_position: Vec3) -> TaskReference:
        r"""Desired TCP position and velocity at scenario time ``t``.

        Line, with ``p0`` the start, ``p1`` the end, ``T = duration_s`` and
        ``tau = clamp(t / T, 0, 1)``::

            position        = p0 + (p1 - p0) * s(tau)
            linear_velocity = (p1 - p0) * ds_dtau(tau) / T

        with ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` (quintic) or
        ``s(tau) = tau`` (linear, ``ds_dtau = 1`` for ``0 <= t < T``). Before
        ``t = 0`` and after ``T`` the position is held with zero velocity.
        Hold: the held position, zero velocity.

        The orientation is the TCP orientation at ``q0``, held; it is not part
        of the reference (the caller keeps it).

        Args:
            t: Scenario time [s].
            start_position: TCP position at ``q0`` in the base frame [m].

        Returns:
            Position [m] and linear velocity [m/s], base frame.

        Raises:
            ValueError: If ``t`` is not finite.
        """
        t = _clamp_time(t)
        p0 = self.start_position(start_position)
        if self.kind is TaskKind.HOLD:
            return TaskReference(p0, _ZERO)
        delta = _sub(self.end_position(start_position), p0)
        duration = self.duration_s
        if t >= duration:
            return TaskReference(_add(p0, delta), _ZERO)
        tau = t / duration
        if self.profile is Profile.QUINTIC:
            tau2 = tau * tau
            s = tau2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
            ds_dtau = 30.0 * tau2 * (1.0 - tau) * (1.0 - tau)
        else:
            s = tau
            ds_dtau = 1.0
        return TaskReference(
            _add(p0, _scale(delta, s)), _scale(delta, ds_dtau / duration)
        )


# ------------------------------------------------------------------ motions
class MotionKind(enum.StrEnum):
    """How an obstacle moves (the ``motion`` key of a file)."""

    STATIC = "static"
    WAYPOINTS = "waypoints"
    PERIODIC = "periodic"


@dataclass(frozen=True, slots=True)
class StaticMotion:
    """An obstacle that does not move.

    Attributes:
        position: Its centre, base frame [m].
    """

    position: Vec3

    def state_at(self, t: float) -> tuple[Vec3, Vec3]:
        """Position [m] and velocity [m/s] at scenario time ``t`` [s]."""
        _clamp_time(t)
        return self.position, _ZERO


@dataclass(frozen=True, slots=True)
class WaypointMotion:
    """Constant speed along a polyline through ``points``.

    The obstacle waits at ``points[0]`` until ``start_time_s``, then moves at
    ``speed`` along the straight segments. At the last point it stops (zero
    velocity), unless ``loop`` (it goes straight back to ``points[0]`` and
    round again) or ``ping_pong`` (it comes back along the same polyline, and
    again). At a corner the velocity jumps; at the corner instant itself it is
    that of the segment leaving the corner.

    Attributes:
        points: At least two points, base frame [m]; consecutive points differ.
        speed: Speed along the path [m/s], > 0.
        loop: Close the polyline and repeat.
        ping_pong: Go back and forth along the polyline.
        start_time_s: Scenario time at which the motion starts [s], >= 0.
    """

    points: tuple[Vec3, ...]
    speed: float
    loop: bool = False
    ping_pong: bool = False
    start_time_s: float = 0.0
    _vertices: tuple[Vec3, ...] = field(init=False, repr=False, compare=False)
    _directions: tuple[Vec3, ...] = field(init=False, repr=False, compare=False)
    _arc: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if len(self.points) < 2:  # noqa: PLR2004
            raise ValueError("a waypoint motion needs at least two points")
        if not (math.isfinite(self.speed) and self.speed > 0.0):
            raise ValueError(f"speed must be > 0, got {self.speed!r}")
        if self.loop and self.ping_pong:
            raise ValueError("loop and ping_pong exclude each other")
        if not (math.isfinite(self.start_time_s) and self.start_time_s >= 0.0):
            raise ValueError(f"start_time_s must be >= 0, got {self.start_time_s!r}")
        vertices = list(self.points)
        if self.loop and vertices[-1] != vertices[0]:
            vertices.append(vertices[0])
        elif self.ping_pong:
            vertices += reversed(self.points[:-1])
        directions: list[Vec3] = []
        arc = [0.0]
        for a, b in itertools.pairwise(vertices):
            length = _norm(_sub(b, a))
            if length <= 0.0:
                raise ValueError(f"consecutive points must differ: {a!r}")
            directions.append(_scale(_sub(b, a), 1.0 / length))
            arc.append(arc[-1] + length)
        object.__setattr__(self, "_vertices", tuple(vertices))
        object.__setattr__(self, "_directions", tuple(directions))
        object.__setattr__(self, "_arc", tuple(arc))

    @property
    def length(self) -> float:
        """Path length of one pass (loop: closed; ping-pong: there and back) [m]."""
        return self._arc[-1]

    @property
    def repeats(self) -> bool:
        """Whether the motion goes on for ever (``loop`` or ``ping_pong``)."""
        return self.loop or self.ping_pong

    def state_at(self, t: float) -> tuple[Vec3, Vec3]:
        """Position [m] and velocity [m/s] at scenario time ``t`` [s].

        With arc length ``s = speed * (t - start_time_s)`` (wrapped modulo
        :attr:`length` when repeating), the position is the point at ``s``
        along the path and the velocity ``speed`` times the unit direction of
        the segment holding it.
        """
        t = _clamp_time(t)
        if t < self.start_time_s:
            return self._vertices[0], _ZERO
        s = self.speed * (t - self.start_time_s)
        total = self._arc[-1]
        if self.repeats:
            s = math.fmod(s, total)
        elif s >= total:
            return self._vertices[-1], _ZERO
        segment = min(bisect.bisect_right(self._arc, s) - 1, len(self._directions) - 1)
        direction = self._directions[segment]
        position = _add(
            self._vertices[segment], _scale(direction, s - self._arc[segment])
        )
        return position, _scale(direction, self.speed)


@dataclass(frozen=True, slots=True)
class PeriodicMotion:
    r"""A sinusoid about a centre, per axis.

    With ``omega = 2 pi / period_s``, for each axis ``i``::

        position[i] = centre[i] + amplitude[i] * sin(omega * t + phase[i])
        velocity[i] = amplitude[i] * omega * cos(omega * t + phase[i])

    Equal phases give a back-and-forth along the ``amplitude`` vector; phases
    a quarter turn apart give an ellipse (a circle for equal amplitudes).

    Attributes:
        centre: Centre of the motion, base frame [m].
        amplitude: Amplitude per base axis [m].
        period_s: Period [s], > 0.
        phase: Phase per axis [rad].
    """

    centre: Vec3
    amplitude: Vec3
    period_s: float
    phase: Vec3 = _ZERO

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period_s) and self.period_s > 0.0):
            raise ValueError(f"period_s must be > 0, got {self.period_s!r}")

    @property
    def max_speed(self) -> float:
        """Largest speed reached [m/s] (bounded by ``|amplitude| * omega``)."""
        return _norm(self.amplitude) * math.tau / self.period_s

    def state_at(self, t: float) -> tuple[Vec3, Vec3]:
        """Position [m] and velocity [m/s] at scenario time ``t`` [s]."""
        t = _clamp_time(t)
        omega = math.tau / self.period_s
        c, a, ph = self.centre, self.amplitude, self.phase
        angles = (omega * t + ph[0], omega * t + ph[1], omega * t + ph[2])
        position = (
            c[0] + a[0] * math.sin(angles[0]),
            c[1] + a[1] * math.sin(angles[1]),
            c[2] + a[2] * math.sin(angles[2]),
        )
        velocity = (
            a[0] * omega * math.cos(angles[0]),
            a[1] * omega * math.cos(angles[1]),
            a[2] * omega * math.cos(angles[2]),
        )
        return position, velocity


Motion = StaticMotion | WaypointMotion | PeriodicMotion
"""Any obstacle motion: each has ``state_at(t) -> (position, velocity)``."""


@dataclass(frozen=True, slots=True)
class ObstacleSpec:
    """One obstacle of a scenario: its shape and how it moves.

    Attributes:
        id: Identifier, unique in the scenario, in ``[0, 2^31)``; becomes
            :attr:`protocol.wire.obstacles.Obstacle.id`.
        shape: The primitive.
        size: Per :data:`protocol.wire.obstacles.SIZE_FIELDS` [m].
        orientation: Unit quaternion ``(x, y, z, w)`` of the obstacle frame in
            the base frame; constant (obstacles translate, they do not turn).
        motion: How its centre moves.
    """

    id: int
    shape: Shape
    size: tuple[float, ...]
    orientation: Quaternion
    motion: Motion

    def at(self, t: float) -> Obstacle:
        """The obstacle at scenario time ``t`` [s], with its velocity."""
        position, velocity = self.motion.state_at(t)
        return Obstacle(
            self.id, self.shape, position, self.orientation, self.size, velocity
        )


# ------------------------------------------------------------------ scenario
@dataclass(frozen=True, slots=True)
class Scenario:
    """A robot task with obstacles (a scenario file, loaded).

    Attributes:
        name: Short name (the file's stem unless the file sets ``name``).
        description: Free text: what the scenario shows, deviations from its
            source.
        robot: Robot description name (:func:`protocol.world.robots.get_description`).
        q0: Start joint positions [rad], ``dof`` entries.
        duration_s: How long a run lasts [s].
        task: What the TCP does.
        obstacles: The obstacles, ids unique.
        feed_rate_hz: Rate the obstacle feed publishes at [Hz].
        feed_freeze: ``(at_s, for_s)``: the launcher freezes the feed process
            (SIGSTOP) at scenario time ``at_s`` for ``for_s`` seconds, while
            the obstacles go on moving in the emulator's ground truth; None =
            never. A fault to test the controller's stale-data policy with.
        source_path: The file it was read from, if any.
    """

    name: str
    description: str
    robot: str
    q0: tuple[float, ...]
    duration_s: float
    task: Task
    obstacles: tuple[ObstacleSpec, ...]
    feed_rate_hz: float = DEFAULT_FEED_RATE_HZ
    feed_freeze: tuple[float, float] | None = None
    source_path: str | None = None

    def obstacles_at(self, t: float) -> tuple[Obstacle, ...]:
        """Every obstacle's pose and velocity at scenario time ``t``.

        Args:
            t: Scenario time [s]; before 0 the state at 0 is returned.

        Returns:
            One :class:`protocol.wire.obstacles.Obstacle` per spec, in file order,
            position [m] and velocity [m/s] in the base frame.

        Raises:
            ValueError: If ``t`` is not finite.
        """
        return tuple(spec.at(t) for spec in self.obstacles)
