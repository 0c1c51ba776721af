r"""Null-space collision avoidance: a constraint task along the closest-point line.

References:
    * "Collision Avoidance Control Using Null Space Criteria" (seed paper
      001 of the comparison; called "the paper" below):
      §3 eqs. 1-6 (redundant inverse kinematics, null-space projection),
      §4 eqs. 7-11 (constraint task, augmented Jacobian), §5 eq. 12 (the
      collision-avoidance Jacobian between the closest points, the avoidance
      velocity from a virtual force, the distance-based blending of the task
      and avoidance joint velocities).
    * B. Siciliano, J.-J. E. Slotine, "A general framework for managing
      multiple tasks in highly redundant robotic systems", Proc. ICAR 1991,
      pp. 1211-1216, and Y. Nakamura, H. Hanafusa, T. Yoshikawa,
      "Task-priority based redundancy control of robot manipulators",
      Int. J. Robotics Research 6(2):3-15, 1987: the recursive form of the
      paper's ``q_dot_0`` (a lower-priority task solved in the null space of
      the higher ones).
    * "Experimental Evaluation of Collision Avoidance Techniques for
      Collaborative Robots" (Appl. Sci. 2023, 13(5), 2944): the nominal
      CLIK, its damped least squares and the Modes I/II/III, reused from
      :mod:`controller.strategies.clik_repulsive` (:func:`dls_solve`,
      :func:`damping_factor`, :func:`task_error`, :func:`activation`,
      :func:`saturate`).

What the paper says, and what this module makes of it
------------------------------------------------------
The paper resolves redundancy with the null-space projection
``qd = J_t^+ x_dot_t + (I - J_t^+ J_t) qd_0`` (eq. 4), stacks an
end-effector task ``x_t`` and a constraint task ``x_c = k_c(q)`` into the
augmented task ``x_a = [x_t; x_c]`` with ``J_a = [J_t; J_c]`` (eqs. 9-10) and
solves ``qd = J_a^+ x_dot_a + (I - J_a^+ J_a) qd_0`` (eq. 11). In §5 the
constraint is one scalar: the velocity ``y_dot_ca`` of the critical point
along the line joining the two closest points (the ``y`` axis of its
collision-avoidance frame), with the row Jacobian ``J_ca`` "between closest
points" (eq. 12), ``y_dot_ca`` derived from a virtual force and limited.
The whole-robot-motion (task) joint velocity and the collision-avoidance
joint velocity are then blended by a ratio computed from the distance.

Implemented equations (code names in brackets), every vector in the robot
base frame, SI units:

* Task velocity ("whole robot motion", the first joint velocity vector):
  ``qd_wbm = J* (x_dot + K e)`` [``qd_wbm``], the CLIK law with eq. 2 of the
  UR5e paper (:func:`dls_solve`) and ``e = [e_p; e_r]`` (:func:`task_error`),
  ``K = diag(k_ep I_3, k_er I_3)``. For a square, full-rank ``J`` this is
  eq. 4 with ``qd_0 = 0``. It is the output (``qd_nominal``) whenever no
  obstacle is within ``d_a``.
* Critical points and distances (§1, §5): every pair ``i`` (capsule,
  obstacle) with surface clearance ``d_i < d_a``; its robot point ``P_r``
  (on the capsule axis), and the unit vector ``n_i`` [``pair.normal``] from
  the obstacle's closest point to the robot's: the line joining the closest
  points, the ``y`` axis of the paper's avoidance frame. ``d_min`` is the
  smallest ``d_i``.
* Eq. 8 / eq. 12's Jacobian: ``J_ca,i = n_i^T J_0p,i`` [``j_ca``] (1 x n),
  the ``y`` row of the critical point's linear Jacobian ``J_0p`` expressed in
  its avoidance frame (the frame's ``x`` and ``z`` axes do not enter). The
  ``p`` active rows, each scaled by its own ``f_i = f(d_i)`` (so a row fades
  in continuously as its pair enters the sphere of influence), form the
  constraint Jacobian ``J_c`` of eq. 8.
* Virtual force, limited (§5): ``y_dot_ca = min(k_ca (d_a - d), v_ca)``
  [``y_dot_ca``] for ``d < d_a``: a virtual spring that is zero on the
  sphere of influence (radius ``d_a``) and grows towards the obstacle; ``v_ca``
  is the "maximum translational velocity" the paper limits it to.
* Augmented system, eqs. 9-11: the constraint level ``J_a = [f_i J_ca,i]``
  (p x n), ``x_dot_a = [f_i y_dot_ca,i]``, solved first: ``qd_1 = J_a*
  x_dot_a``, ``N_1 = I - J_a^+ J_a``. The task ``x_t`` (rate ``x_dot + K
  e``) enters below it in the levels of the mode (see *Modes*): first the
  TCP rows ``J_keep`` the mode does not let the avoidance perturb, then the
  rows it may trade.
* Eq. 11's ``qd_0``, recursively (task priority): each lower-priority task
  level ``k`` with rows ``J_k`` and rate ``x_dot_k`` is solved in the null space
  left by the levels above, ``qd_k = qd_{k-1} + (J_k N_{k-1})* (x_dot_k -
  J_k qd_{k-1})``, ``N_k = N_{k-1} - (J_k N_{k-1})^+ (J_k N_{k-1})``
  [:func:`priority_solve`] (damped inverse ``*`` for the velocity, exact
  ``^+`` for the projector). The result ``qd_ca`` [``qd_ca``] tracks the
  constraint exactly (up to damping) and the task as well as the remaining
  degrees of freedom allow: "collision avoidance does not affect other
  degrees of freedom, which remain available for the task execution" (§5).
* Blending (§5): ``qd = (1 - f(d_min)) qd_wbm + f(d_min) qd_ca`` [``f``],
  with ``f`` the raised cosine :func:`activation` (1 at and below
  ``d_full``, 0 at and beyond ``d_a``, C1), then joint speed saturation
  (:func:`saturate`).

Modes (which task the avoidance must keep, as in ``clik_repulsive``)
--------------------------------------------------------------------
The levels, highest priority first (:func:`mode_levels` gives the task
levels below ``J_a``):

* **Mode I** (full 6-D pose): ``[J_ca]`` then the whole task ``[J]``. On
  the 6-joint UR5e ``J`` is square: a 6-D task has no null space, so the
  constraint can only be met by giving up one task DOF; the task level is
  then solved in least squares in the 5-D null space of ``J_ca``. That is
  what the augmented Jacobian does when ``J_a = [J; J_ca]`` has more rows
  than joints: it trades task accuracy. On a 7-joint arm (iiwa) the same
  levels have a 6-D null space left for the 6-D task, and the result equals
  ``J_a^-1 x_dot_a`` of eq. 11 with both tasks exact: the paper's case
  (``p = n - m = 1``).
* **Mode II** (position + Schoenflies orientation): ``[J_ca]``, then the
  tilt ``[J_r4; J_r5]`` (the tool may not tilt), then ``[J_p; J_r6]``, the
  position and the yaw (rotation about base z) together, in least squares:
  the avoidance may trade position and yaw, as ``clik_repulsive``'s
  perturbation (eqs. 9-10) may, and the yaw error ``k_er e_r6`` keeps
  pulling the yaw back meanwhile.
* **Mode III** (position + fixed orientation): ``[J_ca]``, then the
  orientation ``[J_r]``, then the position ``[J_p]``: the position gives
  way along the directions the constraint takes; the orientation only where
  the active rows leave it too few joints (several pairs in range, e.g.
  rank 3 of ``J_a`` + 3 orientation rows on 6 joints), and then in least
  squares, as the whole task in Mode I.

Without an obstacle within ``d_a`` all modes give the same ``qd_wbm``: the
modes only say which task rows the avoidance may perturb.

Deviations:
    * **Constraint first, not plain least squares over ``J_a = [J_t;
      J_ca]``.** On the 6-joint arm a plain ``J_a^+`` of the 7 x 6 system
      splits the conflict between the task and the constraint: for a
      critical point at the TCP the critical point gets only half of
      ``y_dot_ca - J_ca qd_wbm``, so an approaching task can still drive the
      link into the obstacle. We give the constraint the highest priority
      and solve the task in its null space (the paper's ``qd_0``); for a
      square ``J_a`` both coincide with eq. 11.
    * **The kept rows are a level of their own under the constraint, not
      rows of ``J_a``.** Stacked into the constraint level (``J_a = [f_i
      J_ca,i; J_keep]``, an earlier version), that level is square or
      over-determined as soon as a few pairs are in range (e.g. 4 + 3 rows
      in Mode III on 6 joints). Solved exactly, it ignores the weights
      ``f_i`` (a pair barely inside ``d_a`` dictates its ``y_dot_ca`` as
      hard as the closest one) and, with the kept rows, fixes every joint,
      leaving the position nothing; over-determined, its damping trades the
      kept rows against the constraint. In the ideal case-2 rollout the TCP
      then fell up to 0.21 m (III) / 0.34 m (II) off the path and the joints
      saturated (Mode I: 0.15 m, 1.2 rad/s). That version also put Mode
      II's yaw alone at the lowest level, with no joint left for it (the
      tool turned up to 145 deg about the vertical); the yaw now shares the
      position's level.
    * **One-sided constraint** (``one_sided = true``, default). The paper's
      aim is "to stop motion of the critical point toward the obstacle"; an
      equality ``J_ca qd = y_dot_ca`` would also *slow down* a link that
      already moves away faster. A row whose nominal motion already recedes
      at least as fast (``J_ca,i qd_wbm >= y_dot_ca,i``) is left out (a
      one-step active set: the row can switch, so ``qd`` can step there;
      with no row left ``qd_ca = qd_wbm``). ``one_sided = false`` keeps every
      row as an equality.
    * **Virtual force, sphere of influence, blending function.** The paper
      names them but gives no formula: the spring ``k_ca (d_a - d)``
      limited to ``v_ca``, a fixed radius ``d_a`` (§1: "having a fixed
      radius"; no speed dependence) measured surface to surface, and the
      raised-cosine ``f`` are ours.
    * **One row per pair in range, weighted by ``f_i``** (the paper's
      ``p``-dimensional ``x_c``; its §5 speaks of the closest obstacle only).
      With the closest pair alone the critical point jumps between adjacent
      capsules that share a joint (equal distances), and the command
      chattered at the control rate in a rollout; with all pairs in range
      it does not. Many rows (more than joints) make ``J_a`` rank-deficient;
      its damping then applies throughout (CLIK removes the remainder). A
      row's weight ``f_i`` acts through that damping only: once the row is
      active its direction is withheld from the task levels below in full
      (exact projector).
    * **Damping.** Every inversion is damped least squares (eq. 2 of the
      UR5e paper, :func:`dls_solve` / :func:`damping_factor`) instead of the
      paper's plain ``^+``. The constraint level has its own, larger
      ``epsilon_a``/``lambda_max_a``: ``J_ca`` vanishes for points near the
      base axis, and duplicate rows (adjacent capsules sharing a joint) make
      ``J_a`` rank-deficient; its damping keeps ``qd_ca`` bounded there.
      The kept level (Modes II/III) uses the same ``epsilon_a`` /
      ``lambda_max_a``: ``J_keep N_1`` loses rank where the constraint and
      the kept rows conflict (an algorithmic singularity; with the task
      damping there the joints saturated in the ideal fast_crossing
      rollout, Mode II). The traded level is structurally rank-deficient on
      a 6-joint arm (e.g. ``J N_1`` has rank 5 in Mode I), so its smallest
      singular value is 0 and it is damped with ``lambda_max`` (1e-3 by
      default, i.e. practically the pseudo-inverse on the rest).
      The projectors ``N_k`` are exact (``^+``): a damped ``A* A`` is no
      projector, and in a rollout its leftovers let the task level undo the
      constraint (velocities of hundreds of m/s at the critical point,
      saturated, and penetration).
    * **No obstacle velocity.** The paper's constraint uses the distance
      only; a moving obstacle is handled by the distance it reaches.

Stateless: nothing is carried between steps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar, Final

import numpy as np

from controller.arrays import Matrix, Vector
from controller.geometry import DistancePair, DistanceScene
from controller.model import RobotModel
from controller.strategies.base import KinematicState, StepResult, TaskReference
from controller.strategies.clik import (
    activation,
    damping_factor,
    dls_solve,
    saturate,
    task_error,
)
from controller.strategies.params import (
    MODE_FIELD,
    NON_NEGATIVE,
    POSITIVE,
    Mode,
    check_bounds,
)
from protocol.process.config import ConfigError

__all__ = [
    "NullSpace",
    "NullSpaceParams",
    "avoidance_velocity",
    "dls_pinv",
    "mode_levels",
    "priority_solve",
]

TABLE: Final = "controller.strategy.null_space"
"""Dotted name of this strategy's configuration table (for error keys)."""
_POSITION: Final = (0, 1, 2)
_TILT: Final = (3, 4)
_ORIENTATION: Final = (3, 4, 5)
_YAW: Final = (5,)
_RCOND: Final = 1e-9
"""Relative singular value below which a direction counts as used up (projector)."""


@dataclass(frozen=True, slots=True)
class NullSpaceParams:
    r"""Parameters of :class:`NullSpace`.

    The task gains and the task damping are those of ``clik_repulsive``
    (Table 1 / Table 3 of the UR5e paper, simulated set), so both strategies
    track the same nominal motion. The paper gives no numbers for its
    avoidance; ``d_a``, ``d_full``, ``k_ca``, ``v_ca``, ``epsilon_a`` and
    ``lambda_max_a`` are ours (``d_a`` = the UR5e paper's ``r_inf``).

    Attributes:
        mode: Which task the avoidance keeps (I, II, III; module docstring).
        k_ep: Position error gain ``k_ep`` [1/s].
        k_er: Orientation error gain ``k_er`` [1/s].
        epsilon: Singular value threshold of the task inversions.
        lambda_max: Largest damping of the task inversions.
        theta_dot_max: Joint speed saturation [rad/s].
        d_a: Radius of the sphere of influence ``d_a`` [m] (surface
            clearance at which avoidance starts), > 0.
        d_full: Clearance at and below which ``f = 1`` [m], ``< d_a``.
        k_ca: Virtual spring gain ``k_ca`` [1/s] of ``y_dot_ca``.
        v_ca: Limit ``v_ca`` of ``y_dot_ca`` [m/s].
        epsilon_a: Singular value threshold of the constraint level ``J_a``
            and of the kept level (Modes II/III).
        lambda_max_a: Largest damping of the constraint and kept levels.
        one_sided: ``J_ca qd >= y_dot_ca`` (true) or ``=`` (false).
    """

    mode: Mode = field(default=Mode.SIX_DOF, metadata=MODE_FIELD)
    k_ep: float = field(default=10.0, metadata=NON_NEGATIVE)
    k_er: float = field(default=30.0, metadata=NON_NEGATIVE)
    epsilon: float = field(default=1e-3, metadata=POSITIVE)
    lambda_max: float = field(default=1e-3, metadata=NON_NEGATIVE)
    theta_dot_max: float = field(default=math.pi, metadata=POSITIVE)
    d_a: float = field(default=0.15, metadata=POSITIVE)
    d_full: float = field(default=0.05, metadata=NON_NEGATIVE)
    k_ca: float = field(default=10.0, metadata=NON_NEGATIVE)
    v_ca: float = field(default=1.0, metadata=NON_NEGATIVE)
    epsilon_a: float = field(default=0.05, metadata=POSITIVE)
    lambda_max_a: float = 0.05
    one_sided: bool = True

    def __post_init__(self) -> None:
        """Validate the values (the loader has checked their types).

        Raises:
            protocol.process.config.ConfigError: Naming the key at fault.
        """
        check_bounds(self, TABLE)
        if not self.lambda_max_a >= 0.0:
            raise ConfigError(f"{TABLE}.lambda_max_a", "must be >= 0")
        if not self.d_full < self.d_a:
            raise ConfigError(f"{TABLE}.d_full", f"must be < d_a = {self.d_a}")


# ------------------------------------------------------------ the equations
def dls_pinv(a: Matrix, epsilon: float, lambda_max: float) -> tuple[Matrix, float]:
    r"""The damped pseudo-inverse ``A* = A^T (A A^T + lambda^2 I)^-1`` as a matrix.

    The same ``lambda`` as :func:`dls_solve` (``sigma_min^2`` the smallest
    eigenvalue of ``A A^T``, 0 for more rows than columns; then
    :func:`damping_factor`); with ``lambda_max = 0`` and a rank-deficient
    ``A`` the Moore-Penrose pseudo-inverse (singular values below ``1e-9``
    of the largest count as zero: a lower level projected into the null
    space of the levels above has exact zeros that rounding makes ~1e-16).
    Needed as a matrix for the
    null-space update ``N - A* A`` of :func:`priority_solve`.

    Args:
        a: The matrix, shape (k, n).
        epsilon: Singular value threshold ``epsilon`` > 0.
        lambda_max: Largest damping ``lambda_max`` >= 0.

    Returns:
        ``A*`` (n, k) and the ``lambda`` used.
    """
    rows, cols = a.shape
    gram = a @ a.T
    sigma_min2 = float(np.linalg.eigvalsh(gram)[0]) if rows <= cols else 0.0
    lam = damping_factor(math.sqrt(max(sigma_min2, 0.0)), epsilon, lambda_max)
    if lam > 0.0:
        gram[np.diag_indices(rows)] += lam * lam
    elif sigma_min2 < epsilon * epsilon:
        pinv = np.asarray(np.linalg.pinv(a, rcond=_RCOND), dtype=np.float64)
        return pinv, 0.0
    out = np.asarray(np.linalg.solve(gram, a).T, dtype=np.float64)
    return out, lam


def priority_solve(
    levels: Sequence[tuple[Matrix, Vector, float, float]], n: int
) -> Vector:
    r"""Recursive task-priority solution (eq. 11 with ``qd_0`` from the next level).

    ``qd_0 = 0``, ``N_0 = I``; for each level ``(J_k, x_dot_k, epsilon_k,
    lambda_max_k)`` in order: ``A = J_k N_{k-1}``, ``qd_k = qd_{k-1} + A*
    (x_dot_k - J_k qd_{k-1})``, ``N_k = N_{k-1} - A* A`` (Siciliano & Slotine
    1991). The first level alone is ``J_1* x_dot_1``; a level that the ones
    above leave no room for (``A = 0``) changes nothing.

    Args:
        levels: ``(J_k (m_k, n), x_dot_k (m_k,), epsilon_k, lambda_max_k)``,
            highest priority first.
        n: Number of joints.

    Returns:
        ``qd`` [rad/s], shape (n,).
    """
    qd = np.zeros(n)
    null = np.eye(n)
    last = len(levels) - 1
    for k, (jac, rate, epsilon, lambda_max) in enumerate(levels):
        a = jac @ null
        a_star, _ = dls_pinv(a, epsilon, lambda_max)
        qd = qd + a_star @ (rate - jac @ qd)
        if k < last:
            # The exact projector: a damped A* A is no projector, and its
            # leftovers would let a lower level undo this one.
            null = null - np.linalg.pinv(a, rcond=_RCOND) @ a
    return qd


def avoidance_velocity(d: float, d_a: float, k_ca: float, v_ca: float) -> float:
    r"""``y_dot_ca = min(k_ca (d_a - d), v_ca)`` for ``d < d_a``, else 0 [m/s].

    The virtual force of §5 as a velocity along the closest-point line,
    positive away from the obstacle (ours: the paper gives no formula).

    Args:
        d: Surface clearance of the critical pair [m] (negative: penetrating).
        d_a: Radius of the sphere of influence [m].
        k_ca: Spring gain [1/s].
        v_ca: Limit [m/s].

    Returns:
        ``y_dot_ca`` in ``[0, v_ca]``.
    """
    if d >= d_a:
        return 0.0
    return min(k_ca * (d_a - d), v_ca)


def mode_levels(mode: Mode) -> tuple[tuple[int, ...], ...]:
    """The task levels solved below the constraint level, by mode.

    Rows index ``J = [J_p; J_r]`` (0-2 position, 3-5 angular velocity). The
    constraint level ``J_a`` holds the constraint rows only; the rows a mode
    keeps form the next level; the rows the avoidance may trade (position,
    and in Mode II the yaw) form one least-squares level below it.

    Args:
        mode: The mode.

    Returns:
        The row indices of each task level, highest priority first.
    """
    if mode is Mode.SIX_DOF:
        return (_POSITION + _ORIENTATION,)
    if mode is Mode.SCHOENFLIES:
        return (_TILT, _POSITION + _YAW)
    return (_ORIENTATION, _POSITION)


# ------------------------------------------------------------ the strategy
class NullSpace:
    r"""Null-space collision avoidance (seed paper 001): constraint task + blend.

    Per step: ``qd_wbm`` (nominal CLIK); the closest pair; ``f(d)``; if
    ``f > 0``: ``J_ca = n^T J_0p``, ``y_dot_ca``, the priority levels of the
    mode, ``qd_ca``, and ``qd = (1 - f) qd_wbm + f qd_ca``; saturation. With
    no pair closer than ``d_a`` the output is the saturated ``qd_wbm``.

    Args:
        model: The robot model it runs on (its limits and capsules); each
            step's ``kin.model``.
        params: The parameters (see :class:`NullSpaceParams`).
    """

    name: ClassVar[str] = "null_space"
    Params: ClassVar[type[NullSpaceParams]] = NullSpaceParams

    def __init__(
        self, model: RobotModel, params: NullSpaceParams | None = None
    ) -> None:
        self.params = params if params is not None else NullSpaceParams()
        p = self.params
        self.model = model
        self.joint_speed_limit: Vector = np.minimum(p.theta_dot_max, model.qd_max)
        """Per-joint limit ``min(theta_dot_max, qd_max[i])`` [rad/s], (n,)."""
        self._k = np.array([p.k_ep] * 3 + [p.k_er] * 3)
        self._levels = [np.array(rows) for rows in mode_levels(p.mode)]

    def step(
        self,
        kin: KinematicState,
        task: TaskReference,
        scene: DistanceScene,
        dt: float,
    ) -> StepResult:
        """Blend of the task and avoidance joint velocities, saturated.

        Args:
            kin: Robot state; ``kin.J`` is ``[J_p; J_r]``.
            task: ``P_d, R_d`` and ``x_dot = [v_d; w_d]``.
            scene: The obstacle pairs at ``kin.q``.
            dt: Control period [s] (unused: a velocity law).

        Returns:
            ``qd`` [rad/s] (n,) and diagnostics (``a_v`` is the blend ``f``,
            ``r`` the radius ``d_a``).
        """
        del dt
        p = self.params
        limit = self.joint_speed_limit
        e = task_error(kin.p, kin.R, task.p_d, task.R_d)
        rate = np.concatenate([task.v_d, task.w_d]) + self._k * e  # x_dot + K e
        qd_wbm, lam = dls_solve(kin.J, rate, p.epsilon, p.lambda_max)
        qd_nominal, nominal_scale = saturate(qd_wbm, limit)
        if len(scene) == 0:
            return StepResult(
                qd=qd_nominal,
                qd_nominal=qd_nominal,
                damping=lam,
                saturation=nominal_scale,
                e=e,
            )
        in_range = scene.within(p.d_a)
        index = scene.argmin()
        d_min = scene.d_min
        f = activation(d_min, p.d_a, p.d_full)
        capsule, obstacle = scene.pair_names(index)
        if f == 0.0:
            return StepResult(
                qd=qd_nominal,
                qd_nominal=qd_nominal,
                d_min=d_min,
                critical_capsule=capsule,
                critical_obstacle=obstacle,
                a_v=0.0,
                r=p.d_a,
                damping=lam,
                saturation=nominal_scale,
                e=e,
            )
        pairs = [scene[i] for i in in_range]
        qd_ca = self.avoidance_joint_velocity(kin.J, rate, qd_wbm, pairs)
        qd, scale = saturate(qd_wbm + f * (qd_ca - qd_wbm), limit)
        return StepResult(
            qd=qd,
            qd_nominal=qd_nominal,
            d_min=d_min,
            critical_capsule=capsule,
            critical_obstacle=obstacle,
            a_v=f,
            r=p.d_a,
            damping=lam,
            saturation=scale,
            e=e,
        )

    def avoidance_joint_velocity(
        self,
        jac: Matrix,
        rate: Vector,
        qd_wbm: Vector,
        pairs: Sequence[DistancePair],
    ) -> Vector:
        r"""``qd_ca``: the constraint rows ``f_i J_ca,i qd = f_i y_dot_ca,i`` first.

        Args:
            jac: TCP Jacobian ``J`` (6, n).
            rate: Task rate ``x_dot + K e`` (6,).
            qd_wbm: Task joint velocity (for the one-sided targets) (n,).
            pairs: The pairs within ``d_a`` (normal, clearance and ``J_0p``).

        Returns:
            ``qd_ca`` [rad/s], shape (n,); ``qd_wbm`` if no pair has ``f_i > 0``.
        """
        p = self.params
        rows: list[Vector] = []
        rhs: list[float] = []
        for pair in pairs:
            f_i = activation(pair.d, p.d_a, p.d_full)
            if f_i == 0.0:
                continue
            j_ca = pair.normal @ pair.J_p  # n^T J_0p (eq. 12's J_ca)
            y_dot_ca = avoidance_velocity(pair.d, p.d_a, p.k_ca, p.v_ca)
            if p.one_sided and float(j_ca @ qd_wbm) >= y_dot_ca:
                continue  # receding faster than y_dot_ca: inactive
            rows.append(f_i * j_ca)
            rhs.append(f_i * y_dot_ca)
        if not rows:
            return qd_wbm
        # J_a = [f_i J_ca,i] alone, then the kept rows, then the traded rows.
        levels = [(np.array(rows), np.array(rhs), p.epsilon_a, p.lambda_max_a)]
        *kept, traded = self._levels
        levels += [(jac[r], rate[r], p.epsilon_a, p.lambda_max_a) for r in kept]
        levels.append((jac[traded], rate[traded], p.epsilon, p.lambda_max))
        return priority_solve(levels, jac.shape[1])
