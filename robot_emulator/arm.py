r"""Pure joint-space motion model of the emulated arm.

No clocks, sockets or threads: the caller issues motion commands and calls
:meth:`Arm.step` once per control period ``dt``. The arm is ideal (the target
state equals the actual state after every step), but both are kept because UR
reports ``target_*`` and ``actual_*`` separately.

Theory of operation
-------------------
Each step has three stages.

1. **Desired velocity.** The active command (each replaces the previous one)
   proposes the joint velocity ``qd_des`` for the end of the step:

   * ``speedj(qd_target, a)`` (URScript semantics, docs/protocol.md, "speedj"):
     ``delta = qd_target - qd_now``; the leading axis (largest ``|delta|``)
     changes at ``a``, the others proportionally, so all arrive together after
     ``T = max|delta| / a``: ``qd_des(k) = qd_now + min(1, k dt / T) delta``.
     Then the speed is held. ``qd_target`` is scaled as a whole vector onto
     the speed limits (direction kept) and ``a`` is lowered until no joint
     exceeds its acceleration limit.
   * ``stopj(a)``: the same ramp to zero.
   * ``servoj(q_target, t, lookahead_time, gain)``: **our** model, not UR's (UR
     does not publish its servo law). A proportional tracker with look-ahead,
     ``qd = gain (q_target - (q + lookahead_time qd))``, solved for ``qd``
     (the explicit form is unstable for ``gain lookahead_time > 1``):
     ``qd_des = gain / (1 + gain lookahead_time) (q_target - q)``, so the time
     constant is about ``lookahead_time`` for the usual gains. Each joint's
     ``|qd_des|`` is also capped by ``sqrt(2 qdd_max |q_target - q|)`` so it
     can brake in time and does not overshoot a step. ``t`` is validated and
     stored only (UR uses it as the blocking time of the call).
   * ``movej(q_target, v, a)``: a synchronous trapezoid. The path is
     ``q = q_start + s(t) (q_target - q_start)`` with ``s`` going 0 to 1 under
     ``ds/dt <= v / max|delta|`` and ``d2s/dt2 <= a / max|delta|`` (the
     leading axis moves at ``v`` and ``a``), both lowered further until every
     joint is within its limits. Each step uses the mean velocity over the
     step, ``(s(t_k) - s(t_k-1)) delta / dt``, so the integrated position lies
     on the profile exactly. A ``movej`` issued while moving first ramps to
     rest at ``a`` (like ``stopj``) and then plans from where it stopped (UR
     instead blends from the current velocity).
   * Idle (no command yet, or after a protective stop): decelerate to zero.

2. **Limits.** ``qd_des`` is scaled as a whole vector into the speed box
   ``|qd| <= qd_max``; then the change ``qd_des - qd`` is scaled as a whole
   vector so ``|qd_new - qd| <= qdd_max dt`` per joint. Both sets are convex,
   so both limits hold after every step.

3. **Position limits: protective stop** (as the real robot does when a joint
   would leave its range). Let ``D(v)`` be the distance a joint travels when
   it brakes from speed ``v`` at its acceleration limit in this discrete
   model, ``D(v) = dt sum_{k>=1} max(v - k qdd_max dt, 0)``. A proposed step
   ``(q + qd_new dt, qd_new)`` is accepted only if every joint can still stop
   inside ``[q_min, q_max]`` from there. Otherwise the arm enters a
   **protective stop**: every joint brakes at its maximum acceleration,
   ``|qd| -> max(|qd| - qdd_max dt, 0)``. Braking keeps ``q + D(|qd|)`` constant,
   so from an accepted state the limit is never crossed. Motion commands are
   then ignored (they return ``False``) until the arm is at rest and
   :meth:`Arm.unlock_protective_stop` is called; the mode returns to idle.
   :attr:`Arm.protective_stop_reason` names the joint by its 0-based index
   and name, e.g. ``"joint 3 (wrist_1_joint) would pass its upper limit
   6.2832 rad"``. The check has no tolerance, so a ``movej`` whose target is
   exactly on a limit could, at rounding level, trip it on the last step (not
   seen in 3000 random trials).

Integration is semi-implicit Euler: ``qd`` is updated first, then
``q += qd dt``; ``qdd`` is the applied ``(qd_new - qd_old) / dt``. A final clip
of ``q`` to its range is a safety net only; :attr:`Arm.limit_clip_count`
counts its (rounding-level) use.

Bad arguments (non-finite values, wrong shapes, non-positive speeds,
accelerations or times, servo gains outside UR's ranges, a ``movej`` target
outside the joint range) raise ``ValueError`` and leave the current motion
unchanged; the caller counts and reports them.
"""

from __future__ import annotations

import enum
import math
from typing import Final

import numpy as np
import numpy.typing as npt

from protocol.world.robots import RobotDescription
from robot_emulator.kinematics import Vector

__all__ = [
    "LOOKAHEAD_TIME_RANGE_S",
    "SERVO_GAIN_RANGE",
    "Arm",
    "CommandedMode",
]

LOOKAHEAD_TIME_RANGE_S: Final = (0.03, 0.2)
"""Accepted ``servoj`` look-ahead times [s] (URScript manual, ``servoj``)."""

SERVO_GAIN_RANGE: Final = (100.0, 2000.0)
"""Accepted ``servoj`` gains [1/s] (URScript manual, ``servoj``)."""

REST_SPEED: Final = 1e-6
"""Largest joint speed [rad/s] still counted as at rest."""

SERVO_ARRIVED: Final = 1e-6
"""Largest joint error [rad] counted as having reached the servo target."""


class CommandedMode(enum.Enum):
    """The motion command the arm is executing."""

    IDLE = "idle"
    """No command, or the last one was aborted by a protective stop."""
    SPEEDJ = "speedj"
    STOPJ = "stopj"
    SERVOJ = "servoj"
    MOVEJ = "movej"


def _finite_positive(value: float, what: str) -> float:
    """Check a scalar argument is a finite number > 0.

    Args:
        value: The argument.
        what: Its name, for the message.

    Returns:
        ``value`` as a float.

    Raises:
        ValueError: If ``value`` is not finite and positive.
    """
    try:
        number = float(value)
    except (TypeError, ValueError) as exc:
        msg = f"{what} must be a number, got {value!r}"
        raise ValueError(msg) from exc
    if not (math.isfinite(number) and number > 0.0):
        msg = f"{what} must be finite and > 0, got {number}"
        raise ValueError(msg)
    return number


def _in_range(value: float, what: str, bounds: tuple[float, float]) -> float:
    """Check a scalar argument is finite and within ``bounds`` (inclusive).

    Args:
        value: The argument.
        what: Its name, for the message.
        bounds: ``(low, high)``.

    Returns:
        ``value`` as a float.

    Raises:
        ValueError: If ``value`` is not finite or outside ``bounds``.
    """
    number = _finite_positive(value, what)
    low, high = bounds
    if not low <= number <= high:
        msg = f"{what} must be in [{low}, {high}], got {number}"
        raise ValueError(msg)
    return number


class Arm:
    """Ideal joint-space arm with UR-like motion commands (see module docs).

    Args:
        description: Joint limits (and names) of the robot.
        q0: Start joint positions [rad], shape (dof,), within the limits.
        dt: Control period [s], > 0.

    Raises:
        ValueError: If ``q0`` is not finite, has the wrong shape or is outside
            the joint range, or ``dt`` is not finite and positive.
    """

    def __init__(
        self, description: RobotDescription, q0: npt.ArrayLike, dt: float = 0.002
    ) -> None:
        self._description = description
        self._dof = description.dof
        self._dt = _finite_positive(dt, "dt")
        self._q_min = np.array(description.q_min)
        self._q_max = np.array(description.q_max)
        self._qd_max = np.array(description.qd_max)
        self._qdd_max = np.array(description.qdd_max)
        self._dv_max = self._qdd_max * self._dt
        q = self._joint_vector(q0, "q0")
        self._check_in_range(q, "q0")
        self._q = q.copy()
        self._qd = np.zeros(self._dof)
        self._qdd = np.zeros(self._dof)
        self._target_q = self._q.copy()
        self._target_qd = self._qd.copy()
        self._target_qdd = self._qdd.copy()

        self._mode = CommandedMode.IDLE
        self._protective_stop = False
        self._protective_stop_reason: str | None = None

        # speedj / stopj / movej-braking ramp
        self._ramp_start = np.zeros(self._dof)
        self._ramp_delta = np.zeros(self._dof)
        self._ramp_target = np.zeros(self._dof)
        self._ramp_duration = 0.0
        self._ramp_steps = 0
        # servoj
        self._servo_target = self._q.copy()
        self._servo_gain = 0.0
        self._servo_time = 0.0
        # movej
        self._move_target = self._q.copy()
        self._move_v = 0.0
        self._move_a = 0.0
        self._move_braking = False
        self._move_planned = False
        self._move_arrived = False
        self._move_start = self._q.copy()
        self._move_delta = np.zeros(self._dof)
        self._move_s_accel = 0.0
        self._move_s_speed = 0.0
        self._move_t_accel = 0.0
        self._move_duration = 0.0
        self._move_steps = 0
        self._move_s = 0.0
        self._land_on: Vector | None = None

        self.step_count = 0
        """Steps taken since construction."""
        self.command_count = 0
        """Motion commands accepted."""
        self.ignored_command_count = 0
        """Valid motion commands ignored because of a protective stop."""
        self.protective_stop_count = 0
        """Protective stops entered."""
        self.limit_clip_count = 0
        """Steps in which the position safety clip changed ``q`` (rounding)."""
        self.limit_clip_max = 0.0
        """Largest correction the position safety clip applied [rad]."""

    # ------------------------------------------------------------ state
    @property
    def description(self) -> RobotDescription:
        """The robot this arm models."""
        return self._description

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return self._dt

    @property
    def q(self) -> Vector:
        """Actual joint positions [rad], shape (dof,) (a copy)."""
        return self._q.copy()

    @property
    def qd(self) -> Vector:
        """Actual joint velocities [rad/s], shape (dof,) (a copy)."""
        return self._qd.copy()

    @property
    def qdd(self) -> Vector:
        """Joint accelerations applied in the last step [rad/s^2], (dof,)."""
        return self._qdd.copy()

    @property
    def target_q(self) -> Vector:
        """Target joint positions [rad], shape (dof,); equal to ``q`` here."""
        return self._target_q.copy()

    @property
    def target_qd(self) -> Vector:
        """Target joint velocities [rad/s], shape (dof,); equal to ``qd``."""
        return self._target_qd.copy()

    @property
    def target_qdd(self) -> Vector:
        """Target joint accelerations [rad/s^2], shape (dof,); equal to ``qdd``."""
        return self._target_qdd.copy()

    @property
    def commanded_mode(self) -> CommandedMode:
        """The command being executed."""
        return self._mode

    @property
    def protective_stop(self) -> bool:
        """Whether the arm is in (or braking into) a protective stop."""
        return self._protective_stop

    @property
    def protective_stop_reason(self) -> str | None:
        """Why the current protective stop happened; ``None`` when not stopped."""
        return self._protective_stop_reason

    @property
    def is_at_rest(self) -> bool:
        """Whether every joint speed is at most ``REST_SPEED``."""
        return bool(np.max(np.abs(self._qd)) <= REST_SPEED)

    @property
    def motion_done(self) -> bool:
        """Whether the active command has completed.

        Idle: always (unless in a protective stop, which aborts the command:
        then ``False``). ``speedj``: the target speed is reached. ``stopj``:
        at rest. ``servoj``: within ``SERVO_ARRIVED`` of the target and at
        rest. ``movej``: arrived at the target and at rest.
        """
        if self._protective_stop:
            return False
        mode = self._mode
        if mode is CommandedMode.IDLE:
            return True
        if mode in (CommandedMode.SPEEDJ, CommandedMode.STOPJ):
            return self._ramp_done and (mode is CommandedMode.SPEEDJ or self.is_at_rest)
        if mode is CommandedMode.SERVOJ:
            error = float(np.max(np.abs(self._servo_target - self._q)))
            return error <= SERVO_ARRIVED and self.is_at_rest
        return self._move_arrived and self.is_at_rest

    @property
    def speed_target(self) -> Vector:
        """Joint speed the current ``speedj``/``stopj`` ramps to [rad/s], (dof,).

        After clamping to the speed limits; zeros in other modes.
        """
        if self._mode in (CommandedMode.SPEEDJ, CommandedMode.STOPJ):
            return self._ramp_target.copy()
        return np.zeros(self._dof)

    # ---------------------------------------------------------- commands
    def speedj(self, qd_target: npt.ArrayLike, a: float) -> bool:
        """Accelerate linearly in joint space to ``qd_target``, then hold it.

        Args:
            qd_target: Target joint speeds [rad/s], shape (dof,). Scaled as a
                whole vector onto the speed limits if any is exceeded.
            a: Acceleration of the leading axis [rad/s^2], > 0; lowered to
                what the acceleration limits allow.

        Returns:
            ``True`` if applied, ``False`` if ignored (protective stop).

        Raises:
            ValueError: If an argument is not finite, ``a <= 0`` or the shape
                is wrong; the current motion is unchanged.
        """
        target = self._joint_vector(qd_target, "qd")
        accel = _finite_positive(a, "a")
        if not self._accept():
            return False
        self._start_ramp(self._clamp_speed(target), accel)
        self._mode = CommandedMode.SPEEDJ
        return True

    def stopj(self, a: float) -> bool:
        """Decelerate all joints to rest, synchronously.

        Args:
            a: Deceleration of the leading axis [rad/s^2], > 0; lowered to
                what the acceleration limits allow.

        Returns:
            ``True`` if applied, ``False`` if ignored (protective stop).

        Raises:
            ValueError: If ``a`` is not finite and positive; the current
                motion is unchanged.
        """
        accel = _finite_positive(a, "a")
        if not self._accept():
            return False
        self._start_ramp(np.zeros(self._dof), accel)
        self._mode = CommandedMode.STOPJ
        return True

    def servoj(
        self,
        q_target: npt.ArrayLike,
        t: float,
        lookahead_time: float,
        gain: float,
    ) -> bool:
        """Track joint positions with our first-order servo model.

        ``qd_des = gain / (1 + gain lookahead_time) (q_target - q)``, capped
        per joint by ``sqrt(2 qdd_max |q_target - q|)``, then held within the
        speed and acceleration limits (see the module docstring).

        Args:
            q_target: Joint positions to track [rad], shape (dof,).
            t: Time the command controls the robot [s], > 0 (stored only).
            lookahead_time: Look-ahead time [s], in ``LOOKAHEAD_TIME_RANGE_S``.
            gain: Proportional gain [1/s], in ``SERVO_GAIN_RANGE``.

        Returns:
            ``True`` if applied, ``False`` if ignored (protective stop).

        Raises:
            ValueError: If an argument is not finite, has the wrong shape or
                is out of range; the current motion is unchanged.
        """
        target = self._joint_vector(q_target, "q")
        time_s = _finite_positive(t, "t")
        lookahead = _in_range(lookahead_time, "lookahead_time", LOOKAHEAD_TIME_RANGE_S)
        k = _in_range(gain, "gain", SERVO_GAIN_RANGE)
        if not self._accept():
            return False
        self._servo_target = target
        self._servo_gain = k / (1.0 + k * lookahead)
        self._servo_time = time_s
        self._mode = CommandedMode.SERVOJ
        return True

    def movej(self, q_target: npt.ArrayLike, v: float, a: float) -> bool:
        """Move to ``q_target`` along a synchronous trapezoidal joint profile.

        Args:
            q_target: Target joint positions [rad], shape (dof,), within the
                joint range.
            v: Speed of the leading axis [rad/s], > 0; lowered to what the
                speed limits allow.
            a: Acceleration of the leading axis [rad/s^2], > 0; lowered to
                what the acceleration limits allow.

        Returns:
            ``True`` if applied, ``False`` if ignored (protective stop).

        Raises:
            ValueError: If an argument is not finite, ``v`` or ``a`` is not
                positive, the shape is wrong or the target is outside the
                joint range; the current motion is unchanged.
        """
        target = self._joint_vector(q_target, "q")
        speed = _finite_positive(v, "v")
        accel = _finite_positive(a, "a")
        self._check_in_range(target, "movej target")
        if not self._accept():
            return False
        self._move_target = target
        self._move_v = speed
        self._move_a = accel
        self._move_arrived = False
        self._move_planned = False
        self._move_braking = not self.is_at_rest
        if self._move_braking:
            self._start_ramp(np.zeros(self._dof), accel)
        else:
            self._plan_move()
        self._mode = CommandedMode.MOVEJ
        return True

    def protective_stop_now(self, reason: str) -> None:
        """Enter a protective stop at once (a stop the arm's safety system raised).

        The emulator's trigger for what it cannot detect itself (a force
        limit, a collision it does not model): every joint brakes at its
        acceleration limit, as after a position-limit stop. No-op when already
        stopped.
        """
        if self._protective_stop:
            return
        self._protective_stop = True
        self._protective_stop_reason = reason
        self.protective_stop_count += 1
        self._mode = CommandedMode.IDLE

    def unlock_protective_stop(self) -> bool:
        """Clear a protective stop once the arm is at rest.

        Returns:
            ``True`` if the arm is (now) free to move, ``False`` if it is in a
            protective stop and still braking.
        """
        if not self._protective_stop:
            return True
        if not self.is_at_rest:
            return False
        self._qd = np.zeros(self._dof)
        self._target_qd = self._qd.copy()
        self._protective_stop = False
        self._protective_stop_reason = None
        self._mode = CommandedMode.IDLE
        return True

    # -------------------------------------------------------------- step
    def step(self) -> None:
        """Advance the arm by one control period ``dt``."""
        self.step_count += 1
        qd = self._qd
        self._land_on = None
        if self._protective_stop:
            qd_new = self._braking_velocity()
        else:
            qd_new = self._limit(self._desired_velocity())
            unsafe = self._unsafe_joint(qd_new)
            if unsafe is not None:
                self._enter_protective_stop(unsafe)
                self._land_on = None
                qd_new = self._braking_velocity()
        q_new = self._q + qd_new * self._dt
        if self._land_on is not None:
            # movej's last step: q + qd dt equals the target up to rounding;
            # take the target itself.
            q_new = self._land_on
        clipped = np.clip(q_new, self._q_min, self._q_max)
        if not np.array_equal(clipped, q_new):
            self.limit_clip_count += 1
            correction = float(np.max(np.abs(clipped - q_new)))
            self.limit_clip_max = max(self.limit_clip_max, correction)
        self._qdd = (qd_new - qd) / self._dt
        self._qd = qd_new
        self._q = clipped
        self._target_q = clipped.copy()
        self._target_qd = qd_new.copy()
        self._target_qdd = self._qdd.copy()

    # --------------------------------------------------------- internals
    def _joint_vector(self, values: npt.ArrayLike, what: str) -> Vector:
        try:
            vector = np.array(values, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            msg = f"{what} must be {self._dof} numbers, got {values!r}"
            raise ValueError(msg) from exc
        if vector.shape != (self._dof,):
            msg = f"{what} must have shape ({self._dof},), got {vector.shape}"
            raise ValueError(msg)
        if not np.all(np.isfinite(vector)):
            msg = f"{what} must be finite, got {vector.tolist()}"
            raise ValueError(msg)
        return vector

    def _check_in_range(self, q: Vector, what: str) -> None:
        outside = np.flatnonzero((q < self._q_min) | (q > self._q_max))
        if outside.size:
            i = int(outside[0])
            msg = (
                f"{what}: joint {i} at {q[i]:.6g} rad is outside "
                f"[{self._q_min[i]:.6g}, {self._q_max[i]:.6g}]"
            )
            raise ValueError(msg)

    def _accept(self) -> bool:
        """Count a valid command; ``False`` if a protective stop blocks it."""
        if self._protective_stop:
            self.ignored_command_count += 1
            return False
        self.command_count += 1
        return True

    def _clamp_speed(self, qd: Vector) -> Vector:
        """Scale ``qd`` as a whole onto the speed box ``|qd| <= qd_max``."""
        ratio = float(np.max(np.abs(qd) / self._qd_max))
        return qd / ratio if ratio > 1.0 else qd

    def _limit(self, qd_des: Vector) -> Vector:
        """Apply the speed box, then the per-step velocity-change box."""
        qd_des = self._clamp_speed(qd_des)
        change = qd_des - self._qd
        ratio = float(np.max(np.abs(change) / self._dv_max))
        if ratio > 1.0:
            return self._qd + change / ratio
        return qd_des

    def _start_ramp(self, target: Vector, a: float) -> None:
        delta = target - self._qd
        lead = float(np.max(np.abs(delta)))
        self._ramp_start = self._qd.copy()
        self._ramp_delta = delta
        self._ramp_target = target.copy()
        self._ramp_steps = 0
        if lead == 0.0:
            self._ramp_duration = 0.0
            return
        # The joint with the largest |delta| ramps at a; joint i at
        # a |delta_i| / lead, which must not exceed qdd_max_i, so the ramp
        # lasts at least max_i |delta_i| / qdd_max_i.
        shortest = float(np.max(np.abs(delta) / self._qdd_max))
        self._ramp_duration = max(lead / a, shortest)

    @property
    def _ramp_done(self) -> bool:
        return self._ramp_steps * self._dt >= self._ramp_duration

    def _ramp_velocity(self) -> Vector:
        self._ramp_steps += 1
        if self._ramp_done:
            return self._ramp_target.copy()
        fraction = self._ramp_steps * self._dt / self._ramp_duration
        return self._ramp_start + fraction * self._ramp_delta

    def _servo_velocity(self) -> Vector:
        error = self._servo_target - self._q
        qd_des = self._servo_gain * error
        cap = np.sqrt(2.0 * self._qdd_max * np.abs(error))
        return np.clip(qd_des, -cap, cap)

    def _plan_move(self) -> None:
        """Plan the trapezoid in the path parameter s from the current q."""
        self._move_start = self._q.copy()
        delta = self._move_target - self._q
        self._move_delta = delta
        self._move_steps = 0
        self._move_s = 0.0
        self._move_planned = True
        lead = float(np.max(np.abs(delta)))
        if lead == 0.0:
            self._move_duration = 0.0
            self._move_arrived = True
            return
        span = np.abs(delta)
        s_speed = min(self._move_v / lead, 1.0 / float(np.max(span / self._qd_max)))
        s_accel = min(self._move_a / lead, 1.0 / float(np.max(span / self._qdd_max)))
        if s_speed * s_speed >= s_accel:  # never reaches s_speed: triangle
            t_accel = math.sqrt(1.0 / s_accel)
            s_speed = s_accel * t_accel
            duration = 2.0 * t_accel
        else:
            t_accel = s_speed / s_accel
            duration = 1.0 / s_speed + t_accel
        self._move_s_accel = s_accel
        self._move_s_speed = s_speed
        self._move_t_accel = t_accel
        self._move_duration = duration

    def _move_profile(self, t: float) -> float:
        """Path parameter s(t) in [0, 1] of the planned trapezoid."""
        a = self._move_s_accel
        t_accel = self._move_t_accel
        duration = self._move_duration
        if t >= duration:
            return 1.0
        if t <= t_accel:
            return 0.5 * a * t * t
        if t <= duration - t_accel:
            return 0.5 * a * t_accel * t_accel + self._move_s_speed * (t - t_accel)
        remaining = duration - t
        return 1.0 - 0.5 * a * remaining * remaining

    def _move_velocity(self) -> Vector:
        if self._move_braking:
            qd_des = self._ramp_velocity()
            if self._ramp_done:
                self._move_braking = False
            return qd_des
        if not self._move_planned:
            self._plan_move()
        if self._move_arrived:
            return np.zeros(self._dof)
        self._move_steps += 1
        s_new = self._move_profile(self._move_steps * self._dt)
        if s_new >= 1.0:
            # Land exactly on the target (the sum of steps is only exact to
            # rounding).
            self._move_arrived = True
            self._land_on = self._move_target.copy()
            return (self._move_target - self._q) / self._dt
        qd_des = (s_new - self._move_s) / self._dt * self._move_delta
        self._move_s = s_new
        return qd_des

    def _desired_velocity(self) -> Vector:
        mode = self._mode
        if mode is CommandedMode.SPEEDJ or mode is CommandedMode.STOPJ:
            return self._ramp_velocity()
        if mode is CommandedMode.SERVOJ:
            return self._servo_velocity()
        if mode is CommandedMode.MOVEJ:
            return self._move_velocity()
        return np.zeros(self._dof)

    def _braking_distance(self, speed: Vector) -> Vector:
        """Distance D(speed) travelled braking at qdd_max in this model [rad].

        ``D(v) = dt sum_{k>=1} max(v - k qdd_max dt, 0)
        = dt (n v - qdd_max dt n (n + 1) / 2)`` with ``n = floor(v / (qdd_max
        dt))``.

        Args:
            speed: Joint speeds ``|qd|`` [rad/s], shape (dof,).

        Returns:
            Braking distances [rad], shape (dof,).
        """
        n = np.floor(speed / self._dv_max)
        distance: Vector = self._dt * (n * speed - self._dv_max * n * (n + 1.0) * 0.5)
        return distance

    def _unsafe_joint(self, qd_new: Vector) -> tuple[int, str] | None:
        """First joint that could not stop inside its range after this step."""
        q_next = self._q + qd_new * self._dt
        reach = self._braking_distance(np.abs(qd_new))
        over = (qd_new > 0.0) & (q_next + reach > self._q_max)
        under = (qd_new < 0.0) & (q_next - reach < self._q_min)
        bad = np.flatnonzero(over | under)
        if bad.size == 0:
            return None
        i = int(bad[0])
        side = "upper" if over[i] else "lower"
        limit = self._q_max[i] if over[i] else self._q_min[i]
        return i, f"{side} limit {limit:.4f} rad"

    def _enter_protective_stop(self, unsafe: tuple[int, str]) -> None:
        joint, what = unsafe
        name = self._description.joint_names[joint]
        self._protective_stop = True
        self._protective_stop_reason = f"joint {joint} ({name}) would pass its {what}"
        self.protective_stop_count += 1
        self._mode = CommandedMode.IDLE

    def _braking_velocity(self) -> Vector:
        """Every joint one step closer to rest at its acceleration limit."""
        speed = np.maximum(np.abs(self._qd) - self._dv_max, 0.0)
        braking: Vector = np.copysign(speed, self._qd)
        return braking
