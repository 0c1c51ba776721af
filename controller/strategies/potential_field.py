r"""A plain artificial-potential-field (virtual wall) baseline on top of CLIK.

References:
    * O. Khatib, "Real-time obstacle avoidance for manipulators and mobile
      robots", Int. J. Robotics Research 5(1):90-98, 1986,
      doi:10.1177/027836498600500106 (called "Khatib" below): the FIRAS
      repulsive potential ``U_rep = 1/2 eta (1/rho - 1/rho_0)^2`` for
      ``rho <= rho_0`` (0 beyond) at the points subjected to the potential
      (the closest point of each link to each obstacle), its force
      ``F = -grad U_rep`` and the mapping to the joints through the
      Jacobian transpose, ``Gamma = J_p^T F``, summed over the links.
    * "With Proximity Servoing towards Safe Human-Robot-Interaction" (seed
      paper 003, KUKA iiwa): the baseline it compares against (§II and the
      last experiment, Figs. 11-12): a force field / "virtual wall" that
      "push[es] the robot away along the normal direction of the obstacle's
      surface" and "gets stuck in front of the obstacle ... This resembles a
      local minimum, where the target's pulling force is compensated by the
      virtual wall." This module is that kind of baseline, kept plain on
      purpose; nothing here tries to escape local minima.
    * "Experimental Evaluation of Collision Avoidance Techniques for
      Collaborative Robots" (Appl. Sci. 2023, 13(5), 2944): the attractive
      part is its CLIK (eq. 2 damped least squares, eq. 8 error), shared with
      :mod:`controller.strategies.clik_repulsive` (:func:`dls_solve`,
      :func:`task_error`, :func:`saturate`).

Implemented equations (code names in brackets), base frame, SI units:

* Attraction: ``qd_att = J* (x_dot + K e)`` [``qd_att``], the CLIK law
  (``K = diag(k_ep I_3, k_er I_3)``): a first-order (velocity-level) form of
  Khatib's attractive potential ``1/2 k_p |x - x_d|^2`` at the TCP. It is the
  output (``qd_nominal``) when no pair is within ``rho_0``.
* Repulsion at each pair ``i`` within ``rho_0`` (every capsule against every
  obstacle, Khatib's points subjected to the potential), ``rho_i`` the
  surface clearance: Khatib's eq. for the FIRAS potential,
  ``U_i = 1/2 eta (1/rho_i - 1/rho_0)^2`` [:func:`repulsive_potential`], and
  its gradient magnitude ``|F_i| = eta (1/rho_i - 1/rho_0) / rho_i^2``
  [:func:`repulsive_magnitude`], along ``n_i`` (the unit vector from the
  obstacle's closest point to the robot's, ``grad rho``), so
  ``F_i = |F_i| n_i``.
* Jacobian transpose, summed: ``qd_rep = sum_i J_0p,i^T F_i`` [``qd_rep``]:
  the joint-space gradient descent ``qd_rep = -grad_q sum_i U_i`` (since
  ``grad_q rho_i = J_0p,i^T n_i``), the velocity-level counterpart of
  Khatib's ``Gamma = J^T F``.
* Modes (the task the avoidance must keep, as in ``clik_repulsive``): I,
  ``qd_rep`` as is; II, ``qd_rep`` projected onto the null space of the TCP's
  ``omega_x, omega_y`` rows, ``(I - J_c* J_c) qd_rep`` with
  ``J_c = J[3:5]`` (the repulsion may not tilt the tool); III, the same with
  ``J_c = J_r = J[3:6]`` (it may not rotate the tool). The projection is
  Liegeois' gradient projection (A. Liegeois, IEEE Trans. SMC 7(12), 1977).
* Output: ``qd = saturate(qd_att + qd_rep)``.

Units: ``eta`` is in m^2/s (rad taken as dimensionless): ``|F|`` is then in
1/(m s) and ``J_0p^T F`` (``J_0p`` in m/rad) in rad/s.

Deviations:
    * **Velocity level.** Khatib's potentials act on the operational-space
      dynamics (forces and torques); this controller commands joint
      velocities, so the repulsion enters as a joint velocity, the
      (negative) gradient of the potential in joint space, added to the CLIK
      velocity. The equilibria (where attraction and repulsion cancel) are
      the same kind as Khatib's: local minima remain, by design.
    * **Clearance floor.** ``rho`` is the surface clearance, floored at
      ``rho_min`` (> 0) so that a penetrating pair gives a large but finite
      push; the result is then saturated like every strategy's.
    * **Distance measured surface to surface** between the capsule and the
      obstacle (Khatib uses the distance between the link and the obstacle
      primitive; for spheres and capsules these coincide up to the radii).
    * **Jacobian transpose, not the pseudo-inverse.** A repulsive *velocity*
      at the point mapped through ``J_0p*`` is what ``clik_repulsive`` Mode I
      does already; the transpose keeps this baseline the plain gradient
      method (whose Cartesian effect ``J_0p J_0p^T F`` depends on the
      configuration, as Khatib's does).

Stateless: nothing is carried between steps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar, Final

import numpy as np

from controller.arrays import Vector
from controller.geometry import DistanceScene
from controller.model import RobotModel
from controller.strategies.base import KinematicState, StepResult, TaskReference
from controller.strategies.clik import dls_solve, saturate, task_error
from controller.strategies.params import (
    MODE_FIELD,
    NON_NEGATIVE,
    POSITIVE,
    Mode,
    check_bounds,
)
from protocol.process.config import ConfigError

__all__ = [
    "PotentialField",
    "PotentialFieldParams",
    "repulsive_magnitude",
    "repulsive_potential",
]

TABLE: Final = "controller.strategy.potential_field"
"""Dotted name of this strategy's configuration table (for error keys)."""
_CONSTRAINED_ROWS: Final = {
    Mode.SIX_DOF: None,
    Mode.SCHOENFLIES: slice(3, 5),
    Mode.FIXED_ORIENTATION: slice(3, 6),
}
"""TCP rows the repulsion may not move, by mode (None: no projection)."""


@dataclass(frozen=True, slots=True)
class PotentialFieldParams:
    r"""Parameters of :class:`PotentialField`.

    The CLIK gains and damping are ``clik_repulsive``'s defaults (UR5e paper,
    Tables 1 and 3, simulated set), so the attraction is the same nominal
    motion. ``rho_0`` is the UR5e paper's ``r_inf``; ``eta`` is ours, chosen
    so that the push at 5 cm from an obstacle is of the order of the CLIK's
    pull (about 0.2-0.5 m/s at the wrist).

    Attributes:
        mode: Which task the repulsion must not perturb (I, II, III).
        k_ep: Position error gain ``k_ep`` [1/s] (attraction).
        k_er: Orientation error gain ``k_er`` [1/s] (attraction).
        epsilon: Singular value threshold of the damped inversions.
        lambda_max: Largest damping factor.
        theta_dot_max: Joint speed saturation [rad/s].
        eta: Repulsive gain ``eta`` [m^2/s], >= 0.
        rho_0: Distance of influence ``rho_0`` [m], > 0.
        rho_min: Floor of the clearance in the potential [m],
            ``0 < rho_min < rho_0``.
    """

    mode: Mode = field(default=Mode.SIX_DOF, metadata=MODE_FIELD)
    k_ep: float = field(default=10.0, metadata=NON_NEGATIVE)
    k_er: float = field(default=30.0, metadata=NON_NEGATIVE)
    epsilon: float = field(default=1e-3, metadata=POSITIVE)
    lambda_max: float = field(default=1e-3, metadata=NON_NEGATIVE)
    theta_dot_max: float = field(default=math.pi, metadata=POSITIVE)
    eta: float = field(default=2e-3, metadata=NON_NEGATIVE)
    rho_0: float = field(default=0.15, metadata=POSITIVE)
    rho_min: float = field(default=5e-3, metadata=POSITIVE)

    def __post_init__(self) -> None:
        """Validate the values (the loader has checked their types).

        Raises:
            protocol.process.config.ConfigError: Naming the key at fault.
        """
        check_bounds(self, TABLE)
        if not self.rho_min < self.rho_0:
            raise ConfigError(f"{TABLE}.rho_min", f"must be < rho_0 = {self.rho_0}")


# ------------------------------------------------------------ the equations
def repulsive_potential(rho: float, rho_0: float, eta: float) -> float:
    r"""Khatib's FIRAS potential ``U = eta/2 (1/rho - 1/rho_0)^2`` (0 beyond rho_0).

    Args:
        rho: Clearance [m], > 0.
        rho_0: Distance of influence [m], > 0.
        eta: Gain [m^2/s].

    Returns:
        ``U`` [1/s] (with ``eta`` in m^2/s), >= 0.
    """
    if rho >= rho_0:
        return 0.0
    gap = 1.0 / rho - 1.0 / rho_0
    return 0.5 * eta * gap * gap


def repulsive_magnitude(rho: float, rho_0: float, eta: float) -> float:
    r"""``|F| = -dU/drho = eta (1/rho - 1/rho_0) / rho^2``, 0 beyond ``rho_0``.

    Args:
        rho: Clearance [m], > 0.
        rho_0: Distance of influence [m], > 0.
        eta: Gain [m^2/s].

    Returns:
        ``|F|`` [1/(m s)], >= 0, continuous (zero) at ``rho_0``.
    """
    if rho >= rho_0:
        return 0.0
    return eta * (1.0 / rho - 1.0 / rho_0) / (rho * rho)


# ------------------------------------------------------------ the strategy
class PotentialField:
    r"""CLIK attraction plus Khatib's repulsion through ``J_0p^T`` (a baseline).

    Per step: ``qd_att`` (CLIK); every pair with ``d < rho_0``: ``F_i`` and
    ``J_0p,i^T F_i`` (a Jacobian only for those pairs); the mode's
    projection; sum and saturation. Without a pair within ``rho_0`` the
    output is the saturated ``qd_att``.

    Args:
        model: The robot model it runs on (its limits and capsules); each
            step's ``kin.model``.
        params: The parameters (see :class:`PotentialFieldParams`).
    """

    name: ClassVar[str] = "potential_field"
    Params: ClassVar[type[PotentialFieldParams]] = PotentialFieldParams

    def __init__(
        self, model: RobotModel, params: PotentialFieldParams | None = None
    ) -> None:
        self.params = params if params is not None else PotentialFieldParams()
        p = self.params
        self.model = model
        self.joint_speed_limit: Vector = np.minimum(p.theta_dot_max, model.qd_max)
        """Per-joint limit ``min(theta_dot_max, qd_max[i])`` [rad/s], (n,)."""
        self._k = np.array([p.k_ep] * 3 + [p.k_er] * 3)
        self._rows = _CONSTRAINED_ROWS[p.mode]

    def step(
        self,
        kin: KinematicState,
        task: TaskReference,
        scene: DistanceScene,
        dt: float,
    ) -> StepResult:
        """Attraction plus the summed repulsion, saturated.

        Args:
            kin: Robot state; ``kin.J`` is ``[J_p; J_r]``.
            task: ``P_d, R_d`` and ``x_dot = [v_d; w_d]``.
            scene: The obstacle pairs at ``kin.q``.
            dt: Control period [s] (unused: a velocity law).

        Returns:
            ``qd`` [rad/s] (n,) and diagnostics: ``critical_*`` is the closest
            pair, ``a_v`` its ``|F| / (|F| + 1)`` (0 outside ``rho_0``, a
            monotone display of the push in [0, 1)), ``r`` is ``rho_0``.
        """
        del dt
        p = self.params
        limit = self.joint_speed_limit
        e = task_error(kin.p, kin.R, task.p_d, task.R_d)
        rate = np.concatenate([task.v_d, task.w_d]) + self._k * e
        qd_att, lam = dls_solve(kin.J, rate, p.epsilon, p.lambda_max)
        qd_nominal, nominal_scale = saturate(qd_att, limit)
        if len(scene) == 0:
            return StepResult(
                qd=qd_nominal,
                qd_nominal=qd_nominal,
                damping=lam,
                saturation=nominal_scale,
                e=e,
            )
        in_range = scene.within(p.rho_0)
        closest = scene.argmin()
        d_min = scene.d_min
        capsule, obstacle = scene.pair_names(closest)
        if not in_range:
            return StepResult(
                qd=qd_nominal,
                qd_nominal=qd_nominal,
                d_min=d_min,
                critical_capsule=capsule,
                critical_obstacle=obstacle,
                r=p.rho_0,
                damping=lam,
                saturation=nominal_scale,
                e=e,
            )
        qd_rep = self.repulsion(kin, scene, in_range)
        qd, scale = saturate(qd_att + qd_rep, limit)
        magnitude = repulsive_magnitude(max(d_min, p.rho_min), p.rho_0, p.eta)
        return StepResult(
            qd=qd,
            qd_nominal=qd_nominal,
            d_min=d_min,
            critical_capsule=capsule,
            critical_obstacle=obstacle,
            a_v=magnitude / (magnitude + 1.0),
            r=p.rho_0,
            damping=lam,
            saturation=scale,
            e=e,
        )

    def repulsion(
        self,
        kin: KinematicState,
        scene: DistanceScene,
        indices: Sequence[int],
    ) -> Vector:
        r"""``qd_rep = sum_i J_0p,i^T F_i`` over ``indices``, projected by mode.

        Args:
            kin: Robot state (``J`` for the mode's projection).
            scene: The distance pairs.
            indices: Pairs within ``rho_0``.

        Returns:
            ``qd_rep`` [rad/s], shape (n,).
        """
        p = self.params
        qd_rep = np.zeros(kin.J.shape[1])
        for i in indices:
            pair = scene[i]
            rho = max(pair.d, p.rho_min)
            force = repulsive_magnitude(rho, p.rho_0, p.eta) * pair.normal  # F_i
            qd_rep += pair.J_p.T @ force  # J_0p^T F (Khatib)
        if self._rows is not None:
            j_c = kin.J[self._rows]
            correction, _ = dls_solve(j_c, j_c @ qd_rep, p.epsilon, p.lambda_max)
            qd_rep = qd_rep - correction  # (I - J_c* J_c) qd_rep
        return qd_rep
