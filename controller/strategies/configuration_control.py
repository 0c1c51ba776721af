r"""Configuration control with weighted damped least squares: Patel et al.'s scheme.

References:
    * R. V. Patel, F. Shadpey, F. Ranjbaran, J. Angeles, "A Collision-Avoidance
      Scheme for Redundant Manipulators: Theory and Experiments", J. Robotic
      Systems 22(12):737-757, 2005, doi:10.1002/rob.20096 (REDIESTRO, 7 DOF).
      Called "the paper" below: §2 (primitives, critical points and
      directions), §3.2 (main task, eqs. 25-32, the singularity-robustness
      factor), §3.2.4 (additional tasks SOCA, MOCA, SCA; eq. 37),
      Appendix A (configuration control, eq. A1).
    * H. Seraji, R. Colbaugh, "Improved configuration control for redundant
      robots", J. Robotic Systems 7(6):897-928, 1990, and H. Seraji,
      "Configuration control of redundant manipulators: theory and
      implementation", IEEE Trans. Robot. Autom. 5(4):472-490, 1989: the
      weighted damped least-squares solution that the paper's Appendix A
      uses (our copy of the paper stops after eq. A1, and also lacks the
      additional-task equations 33-36; their content is taken from these
      sources and from the paper's §2 text, see Deviations).

The method
----------
The pose task ``X`` is augmented by additional tasks ``Z`` (eq. A1,
``Y = [X; Z]``, ``Y_dot = J_A q_dot`` with ``J_A = [J_e; J_c]``) and all are
resolved together, each row with its own weight, by minimising

    ``E = |X_dot_r - J_e q_dot|^2_{W_e} + sum_c W_c (z_dot_r,c - J_c q_dot)^2
    + |q_dot|^2_{W_v}``

whose minimiser is [:func:`weighted_dls`]

    ``q_dot = (J_e^T W_e J_e + sum_c W_c J_c^T J_c + W_v)^-1
    (J_e^T W_e X_dot_r + sum_c W_c J_c^T z_dot_r,c)``.

Priorities are weights: a collision task whose weight ``W_c`` rises as the
obstacle nears takes over from the pose task continuously. On a redundant arm
(7 DOF) the additional tasks first use the self-motion, which costs the pose
task nothing; on the 6-DOF UR5e they trade against the pose task.

Implemented equations (code names in brackets):

* eqs. 25-27 and 31-32, the main task in closed loop: ``e_p = P_d - P``,
  ``e_O`` the orientation error (Siciliano's ``1/2 sum n x n_d``, as
  :func:`~controller.strategies.clik.task_error`),
  ``P_dot_r = P_dot_d + K_pP e_p`` (eq. 31) and ``Omega_r = Omega_d + K_pO
  e_O`` (eq. 32) [``x_dot_r``]; ``J_e = [J_Pe; J_Oe]`` is ``kin.J``
  (eq. 24 and its orientation counterpart).
* Appendix A, the weighted damped least-squares solution above
  [:func:`weighted_dls`], with ``W_e = diag(w_p / L^2 I_3, W_O)``
  [:func:`main_task_weights`]: ``L`` the characteristic length (the paper
  normalises the Jacobian with it, its ref. 28) so that ``w_p`` and ``w_o``
  are dimensionless, and ``W_O`` set by the mode (below).
* §3.2.3, the variable singularity-robustness factor ``W_v = w_v I_n``,
  ``w_v`` "proportional to the inverse of the minimum singular value of the
  normalised Jacobian of the main task" [:func:`robustness_factor`]:
  ``w_v = clamp(c_v / sigma_min(J_N), w_v_min, w_v_max)``, ``J_N = [J_Pe /
  L; J_Oe]``. ``sigma_min`` is exact (smallest eigenvalue of ``J_N J_N^T``)
  or, as the paper suggests for real time, its Gerschgorin lower bound
  (``sigma_bound = "gerschgorin"``) [:func:`sigma_min_estimate`]. A fixed
  ``W`` (the paper's first simulations) is ``c_v = 0, w_v_min = W``.
* §2, critical points and directions: for each capsule-obstacle pair, the
  critical point ``P_ci`` on the link axis (``pair.p_robot``), ``P_cj`` on
  the obstacle (``pair.p_obstacle``) and the critical direction ``u_ij``,
  the unit vector from ``P_ci`` to ``P_cj`` (``-pair.normal``)
  [:func:`collision_task`].
* §2 / §3.2.4, the collision-avoidance additional task: "inhibit the motion
  of the point ``P_ci`` towards ``P_cj`` along ``u_ij``", i.e. the task
  ``z = u_ij^T p_ci`` with ``J_c = u_ij^T J_Pci`` (1 x n) and reference
  ``z_dot_r = min(u_ij^T v_j, 0) - k_c (SOI - d_c)`` [:func:`collision_task`]:
  stationary obstacles (SOCA) ``v_j = 0``; moving obstacles (MOCA) with the
  obstacle velocity ``v_j`` the scene carries; ``k_c`` the closed-loop term
  of configuration control (see Deviations).
* eq. 37, the variable weight ``W_c = k (1/(d_c - R_O)^2 - 1/(SOI -
  R_O)^2)`` inside the surface of influence, 0 outside [:func:`task_weight`].
* §3.2.4, self-collision avoidance (SCA) as one more additional task per
  pair of links at risk: the same row with ``J_Pci`` replaced by the
  relative Jacobian ``J_Pci - J_Pcj`` of the two critical points, ``v_j =
  0`` and its own surface of influence ``d_soi_self``
  [:func:`self_collision_task`, :func:`self_scene_tasks`]. The pairs are
  the scene's (:attr:`~controller.geometry.DistanceScene.self_pairs`, from
  :mod:`controller.self_collision`: adjacent, same-link, always-touching and
  invariant pairs left out), the set the safety layer also uses.
* Joint speed saturation at ``min(theta_dot_max, qd_max[i])``, the whole
  vector scaled by one factor [:func:`~controller.strategies.clik.saturate`].

Primitives mapping (the paper's spheres and cylinders onto our geometry)
-------------------------------------------------------------------------
The paper models links by cylinders (sublinks) and obstacles by spheres and
cylinders, each enclosed in a surface of influence (SOI). Our robot
description models each link by capsules (a cylinder with hemispherical ends,
i.e. the paper's link cylinder whose base-body cases of §2.1 become the
rounded ends), and :mod:`controller.geometry` gives, per capsule-obstacle pair,
the closest points of the capsule *axis* and the obstacle, which are the
paper's critical points (§2.1, (A-1)/(A-2): the feet of the common normal, or
the end point and its projection). So:

* one paper "sublink ``S_ij`` or ``C_ij``" = one capsule; one pair (sublink,
  obstacle ``k``) at risk = one additional task;
* ``d_c - R_O`` of eq. 37 (distance from the critical point to the sphere's
  centre, or to the cylinder axis, minus the obstacle radius) = ``pair.d``,
  the surface-to-surface clearance: the capsule radius is folded into
  ``R_O`` (``R_O = r_obstacle + r_capsule``), so ``W_c`` diverges at
  contact of the surfaces, not of the axis with the obstacle;
* ``SOI - R_O`` = ``d_soi``, the thickness of the surface of influence
  beyond the obstacle surface (one value for all obstacles);
* boxes (no centre, no axis) use the same clearance and witness points from
  coal through :mod:`controller.geometry`; capsule obstacles are the paper's
  cylinders.

Modes
-----
The paper's task is the full pose (position and orientation subtasks, §3.2).
The deployment's modes, which in ``clik_repulsive`` say what the avoidance
may give up of the pose, become weights of the orientation rows of ``W_e``
(the position rows always have ``w_p / L^2``):

* ``I``: all three orientation rows ``w_o``: avoidance may change the
  tool's orientation as much as its position (the paper's own weighting);
* ``II`` (Schoenflies): rows ``omega_x, omega_y`` (base frame) get
  ``w_lock``, ``omega_z`` keeps ``w_o``: only rotation about the vertical
  may give way;
* ``III``: all three orientation rows ``w_lock``: the orientation is held.

With no obstacle in range the modes differ only in these weights; on a
non-redundant arm away from singularities the nominal motion is (up to the
robustness factor) ``J^-1 X_dot_r`` in all three.

State: none that depends on the motion. Per model (by identity) the joint
speed limit and the self-collision pair set are cached; the pair set is
built on the first step (its start-up check runs at that ``q``, ~0.1 s the
first time a description is seen) and a new model rebuilds both, so a
strategy object may be reused across runs.

Deviations:
    * **Equations 33-36 and Appendix A are missing from our copy.** The
      additional task row ``J_c = u^T J_Pci`` and the weighted
      damped-least-squares solution are the standard configuration-control
      forms (Seraji 1989; Seraji & Colbaugh 1990) that the paper cites and
      its text describes ("formulate an additional task and use
      configuration control to inhibit the motion of ``P_ci`` towards
      ``P_cj`` along ``u_ij``"; "weighted least-squares"; "singularity
      robustness factor ``W``").
    * **Closed-loop additional task.** Configuration control closes every
      task with a proportional term (as eqs. 31-32 for the pose). For the
      collision task we take ``Z = d_c`` with the desired value the SOI,
      which adds ``-k_c (SOI - d_c)`` to ``z_dot_r``: inside the SOI the
      critical point is asked to back away, not only to stop. ``k_c = 0``
      gives the pure "inhibit" task (which, with the capped weight below,
      lets a pose task that pulls into the obstacle creep on).
    * **Moving obstacles: approaching component only.** ``v_j`` enters as
      ``min(u^T v_j, 0)``: the critical point gives way to an approaching
      obstacle at its approach speed, but does not chase a receding one.
    * **Weight cap.** Eq. 37 diverges at contact; ``W_c`` is capped at
      ``w_c_max`` (also for penetration, ``d_c <= R_O``), so ``q_dot`` stays
      finite.
    * **Distance surface to surface** (capsule radius folded into ``R_O``,
      see the mapping above), one ``SOI`` for all obstacles.
    * **Task count.** All pairs inside the SOI are tasks, up to
      ``max_tasks`` (the closest), to bound the step's cost.
    * **Units and defaults.** The paper works in millimetres and gives only
      ``k = 0.01`` (for its MOCA simulation); our weights are dimensionless
      through ``L`` and SI throughout, and the defaults are ours, tuned on
      the UR5e cases (see :class:`ConfigurationControlParams`). The pose
      gains default to those of ``clik_repulsive`` (``K_pP = 10``, ``K_pO =
      30`` /s).
    * **Diagnostics.** ``StepResult.a_v`` is the largest ``W_c / w_c_max``,
      ``r`` the SOI thickness ``d_soi``, ``damping`` ``sqrt(w_v)`` (the
      ``lambda`` of an equivalent damped least squares), the critical pair
      the obstacle task of largest weight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar, Final, NamedTuple

import numpy as np

from controller.arrays import IndexArray, Matrix, Vector
from controller.geometry import DistancePair, DistanceScene, SelfPairs
from controller.model import RobotModel
from controller.strategies.base import KinematicState, StepResult, TaskReference
from controller.strategies.clik import saturate, task_error
from controller.strategies.params import (
    MODE_FIELD,
    NON_NEGATIVE,
    POSITIVE,
    Mode,
    check_bounds,
)
from protocol.process.config import ConfigError

__all__ = [
    "SIGMA_BOUNDS",
    "ConfigurationControl",
    "ConfigurationControlParams",
    "ConstraintTasks",
    "collision_task",
    "main_task_weights",
    "robustness_factor",
    "scene_task_rows",
    "self_collision_task",
    "self_scene_tasks",
    "sigma_min_estimate",
    "task_weight",
    "weighted_dls",
]

TABLE: Final = "controller.strategy.configuration_control"
"""Dotted name of this strategy's configuration table (for error keys)."""
SIGMA_BOUNDS: Final = ("exact", "gerschgorin")
"""Ways of estimating ``sigma_min(J_N)`` for the robustness factor."""
_POSE_ROWS: Final = 6


class ConstraintTasks(NamedTuple):
    """A block of ``c`` additional tasks ``J_c q_dot = z_dot_r``, weights ``W_c``.

    Attributes:
        J_c: The task rows ``u^T J_Pci``, shape (c, n) [m/rad].
        z_dot_r: Their reference rates [m/s] (negative: away), shape (c,).
        W_c: Their weights (eq. 37), >= 0, dimensionless, shape (c,).
        d: The clearances ``d_c - R_O`` they were built from [m], shape (c,).
    """

    J_c: Matrix
    z_dot_r: Vector
    W_c: Vector
    d: Vector

    @classmethod
    def empty(cls, n: int) -> ConstraintTasks:
        """No task, for ``n`` joints."""
        return cls(np.zeros((0, n)), np.zeros(0), np.zeros(0), np.zeros(0))

    @property
    def size(self) -> int:
        """Number of tasks ``c``."""
        return int(self.W_c.shape[0])

    def stacked(self, other: ConstraintTasks) -> ConstraintTasks:
        """Both blocks in one (``self`` first)."""
        return ConstraintTasks(
            np.vstack([self.J_c, other.J_c]),
            np.concatenate([self.z_dot_r, other.z_dot_r]),
            np.concatenate([self.W_c, other.W_c]),
            np.concatenate([self.d, other.d]),
        )


@dataclass(frozen=True, slots=True)
class ConfigurationControlParams:
    r"""Parameters of :class:`ConfigurationControl` (SI; weights dimensionless).

    Attributes:
        mode: Avoidance mode I, II, III (weights of the orientation rows).
        k_pp: Position gain ``K_pP`` of eq. 31 [1/s].
        k_po: Orientation gain ``K_pO`` of eq. 32 [1/s].
        length: Characteristic length ``L`` normalising the position rows
            [m], > 0.
        w_p: Weight of the position rows of the normalised main task, > 0.
        w_o: Weight of the free orientation rows, > 0.
        w_lock: Weight of the orientation rows a mode holds (II: ``omega_x,
            omega_y``; III: all three), >= ``w_o``.
        k: Gain ``k`` of eq. 37, > 0.
        d_soi: ``SOI - R_O``, thickness of the surface of influence beyond
            the obstacle surface [m], > 0.
        d_soi_self: The same for self-collision pairs (SCA) [m], > 0.
        self_collision: Avoid self collision (SCA) with the pairs of
            :mod:`controller.self_collision`.
        w_c_max: Cap of ``W_c`` (ours), > 0.
        k_c: Closed-loop gain of the collision task (ours, see Deviations)
            [1/s], >= 0.
        moving_obstacles: Use the obstacle velocity (MOCA); false treats
            every obstacle as stationary (SOCA).
        c_v: ``w_v = c_v / sigma_min(J_N)`` (§3.2.3), >= 0.
        w_v_min: Floor of ``w_v``, >= 0 (``c_v = 0``: the fixed ``W``).
        w_v_max: Ceiling of ``w_v``, > 0, >= ``w_v_min``.
        sigma_bound: ``"exact"`` or ``"gerschgorin"`` (see
            :func:`sigma_min_estimate`).
        theta_dot_max: Joint speed saturation [rad/s], > 0.
        max_tasks: Most collision tasks per step (closest first), >= 1.
    """

    mode: Mode = field(default=Mode.SIX_DOF, metadata=MODE_FIELD)
    k_pp: float = field(default=10.0, metadata=NON_NEGATIVE)
    k_po: float = field(default=30.0, metadata=NON_NEGATIVE)
    length: float = field(default=0.5, metadata=POSITIVE)
    w_p: float = field(default=1.0, metadata=POSITIVE)
    w_o: float = field(default=1.0, metadata=POSITIVE)
    w_lock: float = 1e3
    k: float = field(default=0.1, metadata=POSITIVE)
    d_soi: float = field(default=0.15, metadata=POSITIVE)
    d_soi_self: float = field(default=0.05, metadata=POSITIVE)
    self_collision: bool = True
    w_c_max: float = field(default=1e3, metadata=POSITIVE)
    k_c: float = field(default=2.0, metadata=NON_NEGATIVE)
    moving_obstacles: bool = True
    c_v: float = field(default=1e-4, metadata=NON_NEGATIVE)
    w_v_min: float = field(default=0.0, metadata=NON_NEGATIVE)
    w_v_max: float = field(default=1e-2, metadata=POSITIVE)
    sigma_bound: str = "exact"
    theta_dot_max: float = field(default=math.pi, metadata=POSITIVE)
    max_tasks: int = 16

    def __post_init__(self) -> None:
        """Validate the values (the loader has checked their types).

        Raises:
            protocol.process.config.ConfigError: Naming the key at fault.
        """
        check_bounds(self, TABLE)
        if self.sigma_bound not in SIGMA_BOUNDS:
            raise ConfigError(
                f"{TABLE}.sigma_bound",
                f"one of {', '.join(SIGMA_BOUNDS)}, got {self.sigma_bound!r}",
            )
        if not self.w_lock >= self.w_o:
            raise ConfigError(f"{TABLE}.w_lock", f"must be >= w_o = {self.w_o}")
        if not self.w_v_max >= self.w_v_min:
            raise ConfigError(
                f"{TABLE}.w_v_max", f"must be >= w_v_min = {self.w_v_min}"
            )
        if self.c_v == 0.0 and self.w_v_min == 0.0:
            raise ConfigError(
                f"{TABLE}.w_v_min", "must be > 0 when c_v = 0 (W_v would vanish)"
            )
        if self.max_tasks < 1:
            raise ConfigError(f"{TABLE}.max_tasks", "must be >= 1")


# ------------------------------------------------------------ the equations
def task_weight(
    d: Vector, params: ConfigurationControlParams, d_soi: float | None = None
) -> Vector:
    r"""``W_c`` of eq. 37: ``k (1/(d_c - R_O)^2 - 1/(SOI - R_O)^2)``, capped.

    With ``d = d_c - R_O`` (surface clearance) and ``d_soi = SOI - R_O``:
    ``0`` for ``d >= d_soi``, ``min(w_c_max, k (1/d^2 - 1/d_soi^2))`` for
    ``0 < d < d_soi``, ``w_c_max`` for ``d <= 0``. Continuous (C0) at the SOI.

    Args:
        d: Clearances ``d_c - R_O`` [m] (negative: penetrating), shape (c,).
        params: Supplies ``k``, ``d_soi``, ``w_c_max``.
        d_soi: Overrides ``params.d_soi`` (``d_soi_self`` for self pairs).

    Returns:
        ``W_c`` in ``[0, w_c_max]``, shape (c,).
    """
    soi = params.d_soi if d_soi is None else d_soi
    d = np.asarray(d, dtype=np.float64)
    positive = np.maximum(d, 1e-9)  # d <= 0 is capped below anyway
    w = params.k * (1.0 / (positive * positive) - 1.0 / (soi * soi))
    w = np.where(d <= 0.0, params.w_c_max, np.minimum(w, params.w_c_max))
    out: Vector = np.where(d >= soi, 0.0, w)
    return out


def main_task_weights(params: ConfigurationControlParams) -> Vector:
    r"""Diagonal of ``W_e`` (6,): ``w_p / L^2`` on position, the mode's on orientation.

    Mode I: ``[w_p/L^2] * 3 + [w_o] * 3``; II: ``omega_x, omega_y`` get
    ``w_lock``; III: all orientation rows ``w_lock`` (module docstring).

    Args:
        params: The parameters.

    Returns:
        The row weights of ``[v; omega]`` [1/m^2 on position rows, 1 on
        orientation rows], shape (6,).
    """
    w_pos = params.w_p / (params.length * params.length)
    if params.mode is Mode.SIX_DOF:
        orientation = [params.w_o] * 3
    elif params.mode is Mode.SCHOENFLIES:
        orientation = [params.w_lock, params.w_lock, params.w_o]
    else:
        orientation = [params.w_lock] * 3
    return np.array([w_pos] * 3 + orientation)


def sigma_min_estimate(j_n: Matrix, method: str = "exact") -> float:
    r"""``sigma_min`` of the normalised Jacobian ``J_N`` (k x n, ``k <= n``).

    ``"exact"``: the square root of the smallest eigenvalue of ``G = J_N
    J_N^T``. ``"gerschgorin"``: the square root of Gerschgorin's lower bound
    ``min_i (G_ii - sum_{j != i} |G_ij|)`` on the eigenvalues of ``G``
    (clamped at 0), which the paper suggests (its refs. 29-30) to avoid the
    SVD in real time; it is conservative (never above the exact value) and
    often 0 for a non-diagonally-dominant ``G``.

    Args:
        j_n: The normalised Jacobian, shape (k, n).
        method: ``"exact"`` or ``"gerschgorin"``.

    Returns:
        ``sigma_min`` or its lower bound, >= 0.
    """
    gram = j_n @ j_n.T
    if method == "gerschgorin":
        diag = np.diag(gram)
        radius = np.abs(gram).sum(axis=1) - np.abs(diag)
        return math.sqrt(max(float((diag - radius).min()), 0.0))
    return math.sqrt(max(float(np.linalg.eigvalsh(gram)[0]), 0.0))


def robustness_factor(sigma_min: float, params: ConfigurationControlParams) -> float:
    r"""``w_v`` of ``W_v = w_v I``: ``clamp(c_v / sigma_min, w_v_min, w_v_max)``.

    §3.2.3: proportional to the inverse of the smallest singular value of
    the normalised main-task Jacobian, so small far from singularities and
    growing near one; ``sigma_min = 0`` gives ``w_v_max``.

    Args:
        sigma_min: ``sigma_min(J_N)`` (or a lower bound), >= 0.
        params: Supplies ``c_v``, ``w_v_min``, ``w_v_max``.

    Returns:
        ``w_v`` in ``[w_v_min, w_v_max]``.
    """
    if params.c_v == 0.0:
        return params.w_v_min
    if sigma_min * params.w_v_max <= params.c_v:
        return params.w_v_max
    return max(params.c_v / sigma_min, params.w_v_min)


def weighted_dls(
    j_e: Matrix,
    w_e: Vector,
    x_dot_r: Vector,
    w_v: float,
    tasks: ConstraintTasks | None = None,
) -> Vector:
    r"""The configuration-control solution (Appendix A, Seraji & Colbaugh).

    ``q_dot = (J_e^T W_e J_e + sum_c W_c J_c^T J_c + w_v I)^-1 (J_e^T W_e
    X_dot_r + sum_c W_c J_c^T z_dot_r,c)``: the minimiser of ``E`` in the
    module docstring. ``w_v > 0`` makes the matrix positive definite, so the
    solve never fails.

    Args:
        j_e: Main-task Jacobian, shape (k, n).
        w_e: Diagonal of ``W_e``, shape (k,), > 0.
        x_dot_r: Main-task reference rate ``X_dot_r``, shape (k,).
        w_v: Singularity-robustness factor ``w_v`` > 0.
        tasks: Additional tasks, or ``None``.

    Returns:
        ``q_dot`` [rad/s], shape (n,).
    """
    hessian, gradient = _normal_equations(j_e, w_e, x_dot_r, w_v)
    if tasks is not None and tasks.size:
        weighted_c = tasks.J_c.T * tasks.W_c
        hessian += weighted_c @ tasks.J_c
        gradient += weighted_c @ tasks.z_dot_r
    return _solve(hessian, gradient)


def _solve(hessian: Matrix, gradient: Vector) -> Vector:
    """``hessian^-1 gradient`` (the matrix is symmetric positive definite)."""
    return np.linalg.solve(hessian, gradient).astype(np.float64, copy=False)


def _normal_equations(
    j_e: Matrix, w_e: Vector, x_dot_r: Vector, w_v: float
) -> tuple[Matrix, Vector]:
    """``J_e^T W_e J_e + w_v I`` and ``J_e^T W_e X_dot_r`` (fresh arrays)."""
    weighted = j_e.T * w_e  # J_e^T W_e, (n, k)
    hessian: Matrix = weighted @ j_e
    hessian.flat[:: hessian.shape[0] + 1] += w_v
    gradient: Vector = weighted @ x_dot_r
    return hessian, gradient


def collision_task(
    pair: DistancePair, params: ConfigurationControlParams
) -> ConstraintTasks:
    r"""The additional task of one critical pair (§2, §3.2.4, eq. 37).

    Critical direction ``u = -normal`` (from ``P_ci`` on the link axis
    towards the obstacle), ``J_c = u^T J_Pci``, ``z_dot_r = min(u^T v_j, 0) -
    k_c (d_soi - d)`` (``v_j`` the obstacle velocity if
    ``moving_obstacles``, else 0), ``W_c`` from :func:`task_weight`. The
    reference form of :func:`scene_task_rows`.

    Args:
        pair: The pair (its ``J_p`` is built on access for scene pairs).
        params: The parameters.

    Returns:
        A block of one task.
    """
    u = -pair.normal
    j_c: Vector = u @ pair.J_p
    approach = 0.0
    if params.moving_obstacles:
        approach = min(float(u @ pair.obstacle_velocity), 0.0)
    z_dot_r = approach - params.k_c * max(params.d_soi - pair.d, 0.0)
    d = np.array([pair.d])
    return ConstraintTasks(j_c[None, :], np.array([z_dot_r]), task_weight(d, params), d)


def self_collision_task(
    pair: DistancePair, params: ConfigurationControlParams
) -> ConstraintTasks:
    r"""SCA: the additional task of a self pair (relative Jacobian, no velocity).

    For a self pair (:meth:`controller.self_collision.SelfDistanceScene.pair`:
    two capsules ``a`` and ``b`` of the robot, ``d`` their surface clearance,
    ``p_robot`` the critical point on ``a``'s axis, ``J_p`` the *relative*
    Jacobian ``J_Pa - J_Pb`` (3, n) of the two critical points, ``normal``
    from ``b`` to ``a``, ``obstacle_velocity`` zero), ``u = -normal``
    and ``J_c = u^T J_p`` is the rate at which ``a``'s critical point moves
    towards ``b``'s; ``z_dot_r = -k_c (d_soi_self - d)`` and ``W_c`` from
    :func:`task_weight` with ``d_soi_self``: the stationary form of
    :func:`collision_task`, the other link's motion being in the relative
    Jacobian.

    Args:
        pair: The self pair.
        params: The parameters.

    Returns:
        A block of one task.
    """
    j_c: Vector = -pair.normal @ pair.J_p
    d = np.array([pair.d])
    z_dot_r = np.array([-params.k_c * max(params.d_soi_self - pair.d, 0.0)])
    w_c = task_weight(d, params, params.d_soi_self)
    return ConstraintTasks(j_c[None, :], z_dot_r, w_c, d)


def self_scene_tasks(
    scene: SelfPairs, params: ConfigurationControlParams
) -> ConstraintTasks:
    r""":func:`self_collision_task` for every self pair inside ``d_soi_self``.

    ``J_c = -J_avoid`` with ``J_avoid = u_0^T (J_a - J_b)``
    (:meth:`~controller.self_collision.SelfDistanceScene.gradient_rows`, the
    clearance gradient; ``u_0`` from ``b`` to ``a``), all pairs at once.

    Args:
        scene: The self pairs at the current ``q``.
        params: The parameters.

    Returns:
        The tasks (possibly none), in scene order.
    """
    inside = np.flatnonzero(scene.d < params.d_soi_self)
    d = scene.d[inside]
    n = scene.model.n
    if inside.size == 0:
        return ConstraintTasks.empty(n)
    rows = -scene.gradient_rows(inside)
    z_r = -params.k_c * (params.d_soi_self - d)
    return ConstraintTasks(rows, z_r, task_weight(d, params, params.d_soi_self), d)


def scene_task_rows(
    kin: KinematicState,
    scene: DistanceScene,
    indices: IndexArray,
    params: ConfigurationControlParams,
) -> ConstraintTasks:
    r""":func:`collision_task` for many scene pairs at once (the hot path).

    With ``P`` the critical point of a pair on link ``k`` and ``u`` its
    critical direction, ``J_Pci = J_v + [omega] x P`` on the joints before
    ``k`` (``J_v`` the base-origin linear Jacobian, ``J_omega`` the joint
    axes, i.e. the TCP's angular rows), so ``u^T J_Pci = u^T J_v + (P x u)^T
    J_omega`` there and 0 on the other joints: one product for all pairs,
    no :class:`DistancePair` built.

    Args:
        kin: The state (``kin.J[3:]`` are the joint axes ``J_omega``).
        scene: The scene at ``kin.q``.
        indices: Pair indices, shape (c,).
        params: The parameters.

    Returns:
        The tasks, in the order of ``indices``.
    """
    model = kin.model
    n = kin.J.shape[1]
    m = len(model.capsule_names)
    u = -scene.normal[indices]  # critical directions, (c, 3)
    p_c = scene.p_robot[indices]  # critical points on the link axes, (c, 3)
    j_v = model.point_jacobian(n, np.zeros(3))  # base-origin velocity, (3, n)
    ux, uy, uz = u.T
    px, py, pz = p_c.T
    p_cross_u = np.stack([py * uz - pz * uy, pz * ux - px * uz, px * uy - py * ux], 1)
    rows: Matrix = u @ j_v + p_cross_u @ kin.J[3:]
    link = scene.segments.link[indices % m]
    rows[np.arange(n)[None, :] >= link[:, None]] = 0.0
    d = scene.d[indices]
    z_r = -params.k_c * np.maximum(params.d_soi - d, 0.0)
    if params.moving_obstacles:
        velocity = scene.obstacle_velocity[indices // m]
        z_r += np.minimum(np.einsum("ij,ij->i", u, velocity), 0.0)
    return ConstraintTasks(rows, z_r, task_weight(d, params), d)


# ------------------------------------------------------------ the strategy
class ConfigurationControl:
    r"""Patel et al.'s configuration control with collision-avoidance tasks.

    Per step: the main-task rate ``X_dot_r`` (eqs. 31-32), the robustness
    factor ``w_v`` (§3.2.3), ``q_dot_nominal`` from :func:`weighted_dls`
    without additional tasks, then one additional task per pair inside the
    SOI (the scene's obstacle pairs and its self pairs), and
    ``q_dot`` from :func:`weighted_dls` with them; both saturated. Without
    a pair inside the SOI no task exists and ``q_dot`` is ``q_dot_nominal``
    (the very array).

    Args:
        model: The robot model it runs on (its limits and capsules); each
            step's ``kin.model``.
        params: The parameters (see :class:`ConfigurationControlParams`).
    """

    name: ClassVar[str] = "configuration_control"
    Params: ClassVar[type[ConfigurationControlParams]] = ConfigurationControlParams

    def __init__(
        self, model: RobotModel, params: ConfigurationControlParams | None = None
    ) -> None:
        self.params = params if params is not None else ConfigurationControlParams()
        p = self.params
        self.model = model
        self.joint_speed_limit: Vector = np.minimum(p.theta_dot_max, model.qd_max)
        """Per-joint limit ``min(theta_dot_max, qd_max[i])`` [rad/s], (n,)."""
        self._w_e = main_task_weights(p)
        self._k = np.array([p.k_pp] * 3 + [p.k_po] * 3)
        self._normaliser = np.array([1.0 / p.length] * 3 + [1.0] * 3)

    def step(
        self,
        kin: KinematicState,
        task: TaskReference,
        scene: DistanceScene,
        dt: float,
    ) -> StepResult:
        r"""Joint velocity of the weighted damped least-squares solution, saturated.

        Args:
            kin: Robot state; ``kin.J`` is ``J_e = [J_Pe; J_Oe]``.
            task: ``P_d, R_d`` and ``[P_dot_d; Omega_d]``.
            scene: The obstacle pairs at ``kin.q``, with the self pairs.
            dt: Control period [s] (unused: a velocity law).

        Returns:
            ``q_dot`` [rad/s] (n,) and diagnostics.
        """
        del dt
        p = self.params
        limit = self.joint_speed_limit
        e = task_error(kin.p, kin.R, task.p_d, task.R_d)
        x_dot_r = np.concatenate([task.v_d, task.w_d]) + self._k * e  # eqs. 31-32
        j_e = kin.J
        sigma = sigma_min_estimate(j_e * self._normaliser[:, None], p.sigma_bound)
        w_v = robustness_factor(sigma, p)
        hessian, gradient = _normal_equations(j_e, self._w_e, x_dot_r, w_v)
        qd_raw = _solve(hessian, gradient)
        qd_nominal, nominal_scale = saturate(qd_raw, limit)
        damping = math.sqrt(w_v)
        tasks, labels, d_min = self._obstacle_tasks(kin, scene)
        tasks = tasks.stacked(self._self_tasks(scene))
        if tasks.size == 0:
            critical = self._closest_names(scene)
            return StepResult(
                qd=qd_nominal,
                qd_nominal=qd_nominal,
                d_min=d_min,
                critical_capsule=critical[0],
                critical_obstacle=critical[1],
                a_v=0.0,
                r=p.d_soi if len(scene) else math.nan,
                damping=damping,
                saturation=nominal_scale,
                e=e,
            )
        weighted_c = tasks.J_c.T * tasks.W_c
        hessian += weighted_c @ tasks.J_c
        gradient += weighted_c @ tasks.z_dot_r
        qd, scale = saturate(_solve(hessian, gradient), limit)
        best = int(np.argmax(tasks.W_c))
        capsule: str | None
        obstacle: int | None
        if best < len(labels):
            capsule, obstacle = labels[best]
        else:  # a self pair weighs most
            capsule, obstacle = self._closest_names(scene)
        return StepResult(
            qd=qd,
            qd_nominal=qd_nominal,
            d_min=d_min,
            critical_capsule=capsule,
            critical_obstacle=obstacle,
            a_v=float(tasks.W_c[best]) / p.w_c_max,
            r=p.d_soi,
            damping=damping,
            saturation=scale,
            e=e,
        )

    def _obstacle_tasks(
        self, kin: KinematicState, scene: DistanceScene
    ) -> tuple[ConstraintTasks, list[tuple[str, int]], float]:
        """SOCA/MOCA tasks of the pairs inside the SOI (closest ``max_tasks``).

        The rows of all selected pairs at once (:func:`scene_task_rows`;
        :func:`collision_task` is the pair-by-pair reference form).

        Returns:
            The tasks, their pairs' (capsule, obstacle id) in the same order,
            and ``d_min`` over the scene.
        """
        p = self.params
        n = kin.J.shape[1]
        d_min = scene.d_min
        if not d_min < p.d_soi:
            return ConstraintTasks.empty(n), [], d_min
        inside = np.flatnonzero(scene.d < p.d_soi)
        if inside.size > p.max_tasks:
            order = np.argpartition(scene.d[inside], p.max_tasks - 1)
            inside = inside[order[: p.max_tasks]]
        labels = [scene.pair_names(i) for i in inside.tolist()]
        return scene_task_rows(kin, scene, inside, p), labels, d_min

    def _self_tasks(self, scene: DistanceScene) -> ConstraintTasks:
        """SCA tasks of the scene's self pairs (none with ``self_collision`` off)."""
        own = scene.self_pairs if self.params.self_collision else None
        if own is None:
            return ConstraintTasks.empty(scene.model.n)
        return self_scene_tasks(own, self.params)

    @staticmethod
    def _closest_names(scene: DistanceScene) -> tuple[str | None, int | None]:
        """Capsule name and obstacle id of the closest pair, without Jacobians."""
        if len(scene) == 0:
            return None, None
        return scene.pair_names(scene.argmin())
