"""The controller's last check on every command before it leaves for the robot.

Theory of operation
-------------------
The strategies saturate their own output, but a command is the one thing that
moves a real arm, so the controller validates it once more, independently of
whichever strategy produced it (the robot validates it again on arrival:
``robot_emulator/programs/swerve.py``, and ``swerve_control.script`` on a UR):

1. **Finite.** A NaN or inf anywhere blocks the command: the loop sends STOP
   instead and counts it. Clamping a NaN would hide a bug upstream.
2. **Speed.** ``|qd_i| <= qd_max_i``: the whole vector is scaled by one factor,
   so the joint-space direction (and with it the TCP path) is kept.
3. **Acceleration.** The change from the previous command obeys
   ``|qd_i - qd_prev_i| <= qdd_max_i * dt``; the change vector is scaled by one
   factor, as UR's ``speedj`` scales its ramp on the leading axis.

"Previous" is the last command that went out, or the measured joint velocity
after :meth:`CommandGuard.reset` (start, resume after a stale episode, robot
reconnected): a fresh start ramps up from where the arm actually is, so the
commanded velocity never jumps.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from controller import native
from controller.kernel_codes import (
    GUARD_ACCEL_CLAMPED,
    GUARD_NONFINITE,
    GUARD_SPEED_CLAMPED,
)

__all__ = ["CommandGuard", "GuardVerdict"]


_F64 = npt.NDArray[np.float64]


class GuardVerdict(enum.Enum):
    """What the guard did to a command."""

    PASSED = "passed"
    CLAMPED = "clamped"
    """Scaled onto the speed or acceleration limits."""
    BLOCKED = "blocked"
    """Not finite: must not be sent."""


class CommandGuard:
    """Speed and acceleration limits on the command stream.

    Args:
        qd_max: Joint speed limits [rad/s], shape (n,), > 0.
        qdd_max: Joint acceleration limits [rad/s^2], shape (n,), > 0.
        dt: Control period [s], > 0.

    Attributes:
        speed_clamps: Commands scaled onto the speed limits.
        accel_clamps: Commands whose change was scaled onto ``qdd_max * dt``.
        blocked: Non-finite commands refused.
    """

    def __init__(
        self, qd_max: Sequence[float], qdd_max: Sequence[float], dt: float
    ) -> None:
        self.qd_max = np.asarray(qd_max, dtype=np.float64)
        self.dqd_max = np.asarray(qdd_max, dtype=np.float64) * dt
        if self.qd_max.shape != self.dqd_max.shape or self.qd_max.ndim != 1:
            msg = f"limit shapes differ: {self.qd_max.shape} vs {self.dqd_max.shape}"
            raise ValueError(msg)
        if not (np.all(self.qd_max > 0) and np.all(self.dqd_max > 0) and dt > 0):
            msg = "limits and dt must be > 0"
            raise ValueError(msg)
        self._previous = np.zeros_like(self.qd_max)
        self._dqd_max_sum = math.fsum(self.dqd_max.tolist())
        self._out = np.zeros_like(self.qd_max)
        self.speed_clamps = 0
        self.accel_clamps = 0
        self.blocked = 0

    @property
    def previous(self) -> _F64:
        """The velocity the next command's change is measured from [rad/s]."""
        return self._previous.copy()

    def speed_sum_bound(self) -> float:
        """The most the next command's joint speeds can add up to [rad/s].

        ``sum_j (|previous_j| + qdd_max_j dt)``: each changes by at most its
        ``qdd_max dt``; in scalar arithmetic (no numpy call per cycle).
        """
        return sum(map(abs, self._previous.tolist())) + self._dqd_max_sum

    def reset(self, qd_measured: npt.ArrayLike) -> None:
        """Measure the next change from the arm's velocity [rad/s].

        A non-finite measurement counts as rest (the safest base to ramp from).
        """
        qd = np.asarray(qd_measured, dtype=np.float64)
        if qd.shape != self._previous.shape or not np.all(np.isfinite(qd)):
            self._previous[:] = 0.0
        else:
            np.clip(qd, -self.qd_max, self.qd_max, out=self._previous)

    def __call__(self, qd: npt.ArrayLike) -> tuple[_F64, GuardVerdict]:
        """Check one command.

        Args:
            qd: Joint velocity the strategy asks for [rad/s], shape (n,).

        Returns:
            The command to send (a view into a buffer reused by the next call;
            zeros when blocked) and the verdict. A blocked command leaves the
            previous one in place: the caller sends STOP and should
            :meth:`reset` from the measured velocity afterwards.
        """
        cmd = np.asarray(qd, dtype=np.float64)
        out = self._out
        # One compiled pass (kernels.guard_clamp): the same IEEE operations
        # as the array form, without a numpy call per step.
        code = (
            native.guard_clamp(cmd, self._previous, self.qd_max, self.dqd_max, out)
            if cmd.shape == out.shape
            else GUARD_NONFINITE
        )
        if code == GUARD_NONFINITE:
            out[:] = 0.0
            self.blocked += 1
            return out, GuardVerdict.BLOCKED
        if not code:
            return out, GuardVerdict.PASSED
        if code & GUARD_SPEED_CLAMPED:
            self.speed_clamps += 1
        if code & GUARD_ACCEL_CLAMPED:
            self.accel_clamps += 1
        return out, GuardVerdict.CLAMPED
