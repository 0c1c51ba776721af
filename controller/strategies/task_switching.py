r"""Task switching at the closest point: LM IK with a distance-switched avoidance task.

Reference: A. Namiki, O. Alcalá, "Real-time Inverse Kinematics Computation
and Self-Collision Avoidance for a Master-Slave Robot" (slides, University of
Chiba / University of Monterrey, after the 2015 IEEE/SICE SII paper), with
its nominal solver from T. Sugihara, "Solvability-Unconcerned Inverse
Kinematics by the Levenberg-Marquardt Method", IEEE Trans. Robotics 27(5),
2011. Called "the slides" below; the slides number eqs. 1-4 on the "Previous
Method" slides, the others are named by their slide.

Implemented equations (code names in brackets):

* "Arm Inverse Kinematics LM Method": ``e = [p_d - p; alpha(R_d R^T)]``
  [``e``, :func:`~controller.strategies.clik.task_error`], and the
  LM step ``q_{k+1} = q_k + H_k^-1 g_k``, ``H_k = J^T W_E J + W_N``,
  ``g_k = J^T W_E e_k`` with Sugihara's damping ``W_N = (E_k + w_n_bar) I``,
  ``E_k = 1/2 e^T W_E e`` [:func:`lm_step`, ``w_n_bar``]. One LM step per
  control cycle, as a velocity: ``qd_nom = H^-1 J^T W_E (x_dot + K e)``
  (CLIK form, ``K = diag(k_ep I_3, k_er I_3)``).
* "Weighted Least Norm (WLN)": ``if q_{k+1,j} > q_max,j and dq_j > 0: dq_j =
  0`` (and likewise at ``q_min``) with ``q_{k+1} = q + qd dt``
  [:func:`clamp_joint_limits`].
* "Jacobian for avoidance": ``J_avoid = -u^T J_c`` at the closest point only
  (``-u`` the unit vector towards the collision, so ``J_avoid`` is the
  gradient of ``d``: eq. 1, ``Delta d = J_avoid Delta q``)
  [``g``, :func:`controller.self_collision.distance_gradient_rows`]; for
  obstacles ``J_c`` is the point Jacobian of the link point, for self pairs
  the relative one ``J_a - J_b``.
* eq. 3, ``Delta q' = -lambda(d_{k+1}) J_avoid^+ Delta d_k + (I -
  lambda(d_{k+1}) J_avoid^+ J_avoid) Delta q_k`` with ``Delta q_k`` the
  nominal step, applied as velocities [:func:`switch_task`]; ``J_avoid^+ =
  J_avoid^T / (J_avoid J_avoid^T)`` (a 1 x n row).
* eq. 4, ``lambda(d) = 0`` if ``Delta d > 0``, ``(d_m / d)^n`` if ``d >=
  d_m``, ``1`` otherwise, ``n = 5`` [:func:`switching_gain`], evaluated at
  ``d_{k+1} = d_k + Delta d_k``.
* "Limit Control": ``if |Delta d_k| > |Delta d_rate|: |Delta d_k| =
  |Delta d_rate|`` [``dd_rate``].
* Self collision: capsule pairs of the arm handled exactly like obstacle
  pairs (the slides' collision tree), from :mod:`controller.self_collision`.

Here ``Delta d_k`` is the distance change the nominal step would cause this
cycle, ``(J_avoid qd_nom - u . v_obstacle) dt``. With ``lambda = 1`` eq. 3
replaces it by its mirror image (``J_avoid qd = -Delta d_k / dt``), with
``lambda = 1/2`` it cancels it: a robot driven against a static obstacle
settles near ``d = d_m 2^(1/n)``; an obstacle closing on a holding robot is
matched at ``lambda`` times its speed, so inside ``d_m`` the distance is held.

Modes: the nominal LM step always tracks the full pose (as the CLIK term of
``clik_repulsive``); the mode restricts what the avoidance term may change,
as ``clik_repulsive``'s modes restrict its perturbation. I: eq. 3 as written.
II: ``J_avoid`` is projected onto the null space of ``[J_r4; J_r5]`` (the
base-frame ``omega_x, omega_y`` rows), so the avoidance leaves the tool's
tilt alone and may turn it about base z only. III: onto the null space of
``J_r``: the avoidance does not rotate the tool. The projected row
``g N`` replaces ``J_avoid`` in eq. 3; the orientation rows then see exactly
the nominal motion.

Deviations:
    * **Velocity form.** The slides iterate an IK; we take one step per
      control cycle and write eq. 3 for velocities (``Delta q = qd dt``),
      so ``dd_rate`` is a speed [m/s] and independent of ``dt``.
    * **Sign of u.** The slides' ``J_avoid = -u^T J_c`` with "``-u`` = unit
      vector in the direction of the collision" is ambiguous; we read
      ``J_avoid`` as the distance gradient so that eq. 1 and eq. 4's
      "``Delta d > 0``: receding" hold (``u_0 = (C_1 - C_2) / ||C_1 - C_2||``
      from the other body to the robot).
    * **Which pair.** The slides take "the point closest to collision". With
      obstacles and self pairs together the closest pair may be receding
      (``lambda = 0``) while another approaches; we take, among the pairs
      within ``d_cut``, the one with the largest ``lambda`` (ties: the
      closest), i.e. the closest *approaching* pair. Only that pair acts
      (the slides: one closest point).
    * **Cut-off.** ``(d_m / d)^n`` is never zero; we set ``lambda = 0`` for
      ``d_{k+1} >= d_cut = d_m lambda_cut^(-1/n)`` (``lambda_cut = 1e-3``:
      ``d_cut`` is 3.98 ``d_m``), so far pairs cost nothing and the output
      is the nominal one exactly. The step at ``d_cut`` is ``lambda_cut``.
    * **Pseudo-inverse.** ``J_avoid^+`` is damped as eq. 2 of the UR5e paper
      (:func:`~controller.strategies.clik.damping_factor` on
      ``||J_avoid||``) so a point on the base (``J_avoid = 0``) gives no
      avoidance instead of a division by zero.
    * **Obstacle velocity.** ``Delta d_k`` includes the obstacle's motion
      ``-u . v_obstacle dt`` (the slides' self pairs have none); without it a
      holding robot would not react to a moving obstacle at all.
    * **Recovery inside d_m.** Eq. 3 only answers an approach: inside
      ``d_m`` (``lambda = 1``) it holds the distance against a closing
      obstacle but never restores it, so latency and the command guard's
      acceleration clamp erode it cycle by cycle (a networked case 3 lost
      5 cm that way). The first term uses ``Delta d_k - k_recover (d_m -
      d) dt`` for ``d < d_m``: at ``lambda = 1`` the distance returns to
      ``d_m`` at rate ``k_recover``. Outside ``d_m`` nothing changes;
      ``k_recover = 0`` is the slides' law.
    * **Two switching distances.** ``d_m`` for obstacles and ``d_m_self``
      for self pairs (the capsules already carry ~5 mm of margin).
    * **WLN clamp twice.** On the nominal step (the slides' IK) and again on
      the final command, so the avoidance cannot drive a joint past its limit.
    * **Saturation** at ``min(theta_dot_max, qd_max)``, scaling the whole
      vector (:func:`~controller.strategies.clik.saturate`).

State: none but the joint speed limit of the last model seen. The self pairs
are the scene's (:attr:`~controller.geometry.DistanceScene.self_pairs`, the
set the safety layer uses too). Frames: robot base frame; units SI.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar, Final

import numpy as np

from controller.arrays import IndexArray, Matrix, Vector
from controller.geometry import DistanceScene, SelfPairs
from controller.model import RobotModel
from controller.self_collision import (
    distance_gradient_rows,
    self_obstacle_id,
)
from controller.strategies.base import KinematicState, StepResult, TaskReference
from controller.strategies.clik import damping_factor, dls_solve, saturate, task_error
from controller.strategies.params import (
    MODE_FIELD,
    NON_NEGATIVE,
    POSITIVE,
    Mode,
    check_bounds,
)
from protocol.process.config import ConfigError

__all__ = [
    "TaskSwitching",
    "TaskSwitchingParams",
    "clamp_joint_limits",
    "cut_off_distance",
    "lm_step",
    "switch_task",
    "switching_gain",
    "switching_gains",
]

TABLE: Final = "controller.strategy.task_switching"
"""Dotted name of this strategy's configuration table (for error keys)."""
_SCHOENFLIES_ROWS: Final = slice(3, 5)
"""Rows ``J_r4, J_r5`` (base ``omega_x, omega_y``) of the stacked ``J``."""
_ORIENTATION_ROWS: Final = slice(3, 6)


@dataclass(frozen=True, slots=True)
class TaskSwitchingParams:
    r"""Parameters of :class:`TaskSwitching`.

    The slides give ``n = 5``; everything else is ours (the slides give no
    values): ``k_ep, k_er, epsilon, lambda_max, theta_dot_max`` as the UR5e
    paper's simulated set used by ``clik_repulsive``, ``w_n_bar = 1e-3`` as
    Sugihara recommends.

    Attributes:
        mode: What the avoidance term may change (module docstring).
        k_ep: Position error gain [1/s].
        k_er: Orientation error gain [1/s].
        w_n_bar: Sugihara's bias damping ``w_n_bar`` of ``W_N`` [m^2].
        d_m: Switching boundary ``d_m`` of eq. 4 for obstacle pairs [m], > 0.
        d_m_self: ``d_m`` for self pairs [m], > 0.
        n: Exponent ``n`` of eq. 4, an integer >= 1.
        lambda_cut: ``lambda`` below which it is set to 0 (``d_cut``), in
            (0, 1).
        dd_rate: Rate limit ``|Delta d_rate| / dt`` of the Limit Control
            slide [m/s], > 0.
        k_recover: Recovery gain inside ``d_m`` [1/s], >= 0 (ours; 0 is the
            slides' eq. 3 exactly).
        epsilon: Norm of ``J_avoid`` below which ``J_avoid^+`` is damped
            [m/rad], > 0.
        lambda_max: Largest damping of ``J_avoid^+`` (and of the mode
            projection) [m/rad], >= 0.
        theta_dot_max: Joint speed saturation [rad/s], > 0.
        self_collision: Whether self pairs take part.
    """

    mode: Mode = field(default=Mode.SIX_DOF, metadata=MODE_FIELD)
    k_ep: float = field(default=10.0, metadata=NON_NEGATIVE)
    k_er: float = field(default=30.0, metadata=NON_NEGATIVE)
    w_n_bar: float = field(default=1e-3, metadata=NON_NEGATIVE)
    d_m: float = field(default=0.05, metadata=POSITIVE)
    d_m_self: float = field(default=0.02, metadata=POSITIVE)
    n: int = 5
    lambda_cut: float = 1e-3
    dd_rate: float = field(default=0.5, metadata=POSITIVE)
    k_recover: float = field(default=5.0, metadata=NON_NEGATIVE)
    epsilon: float = field(default=1e-3, metadata=POSITIVE)
    lambda_max: float = field(default=1e-3, metadata=NON_NEGATIVE)
    theta_dot_max: float = field(default=math.pi, metadata=POSITIVE)
    self_collision: bool = True

    def __post_init__(self) -> None:
        """Validate the values (the loader has checked their types).

        Raises:
            protocol.process.config.ConfigError: Naming the key at fault.
        """
        check_bounds(self, TABLE)
        if self.n < 1:
            raise ConfigError(f"{TABLE}.n", f"must be >= 1, got {self.n}")
        if not 0.0 < self.lambda_cut < 1.0:
            raise ConfigError(f"{TABLE}.lambda_cut", "must be in (0, 1)")


# ------------------------------------------------------------ equations
def switching_gain(d_next: float, delta_d: float, d_m: float, n: int) -> float:
    r"""``lambda(d)`` of eq. 4: 0 if receding, ``(d_m / d)^n`` if ``d >= d_m``, else 1.

    Args:
        d_next: Distance ``d_{k+1}`` at which the gain is evaluated [m].
        delta_d: Distance change ``Delta d_k`` of the nominal step [m].
        d_m: Switching boundary ``d_m`` > 0 [m].
        n: Exponent ``n`` >= 1.

    Returns:
        ``lambda`` in [0, 1].
    """
    if delta_d > 0.0:
        return 0.0
    if d_next >= d_m:
        return float((d_m / d_next) ** n)
    return 1.0


def switching_gains(
    d_next: Vector, delta_d: Vector, d_m: Vector, n: int, d_cut: Vector
) -> Vector:
    """:func:`switching_gain` for many pairs, and 0 at or beyond ``d_cut``.

    Args:
        d_next: ``d_{k+1}`` per pair [m], shape (P,).
        delta_d: ``Delta d_k`` per pair [m], shape (P,).
        d_m: ``d_m`` per pair [m], shape (P,).
        n: Exponent ``n`` >= 1.
        d_cut: Cut-off distance per pair [m], shape (P,).

    Returns:
        ``lambda`` per pair, in [0, 1], shape (P,).
    """
    outside = d_next >= d_m
    ratio = d_m / np.where(outside, d_next, 1.0)
    lam: Vector = np.where(outside, ratio**n, 1.0)
    lam[(delta_d > 0.0) | (d_next >= d_cut)] = 0.0
    return lam


def cut_off_distance(d_m: float, n: int, lambda_cut: float) -> float:
    """``d_cut = d_m lambda_cut^(-1/n)``: where ``(d_m / d)^n = lambda_cut`` [m]."""
    return d_m * float(lambda_cut ** (-1.0 / n))


def lm_step(
    jac: Matrix, rhs: Vector, e: Vector, w_e: Vector, w_n_bar: float
) -> tuple[Vector, float]:
    r"""Sugihara's LM step ``H^-1 J^T W_E rhs``, ``H = J^T W_E J + W_N`` (one cycle).

    ``W_N = (E + w_n_bar) I`` with ``E = 1/2 e^T W_E e``; ``H`` is
    positive definite for ``W_N > 0`` whatever the rank of ``J``, so the
    step exists at singularities and for redundant arms (n > 6).

    Args:
        jac: Task Jacobian ``J`` (6, n).
        rhs: Task-space velocity ``x_dot + K e`` (6,).
        e: Task error ``e`` (6,) [m, rad].
        w_e: Diagonal of ``W_E`` (6,).
        w_n_bar: Bias damping ``w_n_bar`` >= 0.

    Returns:
        ``qd_nom`` (n,) [rad/s] and ``W_N`` (the scalar on the diagonal).
    """
    weighted = jac.T * w_e  # J^T W_E
    w_n = 0.5 * float(e @ (w_e * e)) + w_n_bar
    hessian = weighted @ jac
    hessian[np.diag_indices(hessian.shape[0])] += w_n
    if w_n > 0.0:
        step: Vector = np.asarray(np.linalg.solve(hessian, weighted @ rhs), np.float64)
    else:
        step = np.asarray(np.linalg.pinv(hessian) @ (weighted @ rhs), np.float64)
    return step, w_n


def clamp_joint_limits(
    qd: Vector, q: Vector, q_min: Vector, q_max: Vector, dt: float
) -> Vector:
    r"""The WLN slide: ``dq_j = 0`` where ``q_{k+1,j}`` passes a limit moving outwards.

    Args:
        qd: Joint velocity (n,) [rad/s].
        q: Joint positions (n,) [rad].
        q_min: Lower limits (n,) [rad].
        q_max: Upper limits (n,) [rad].
        dt: Step [s].

    Returns:
        ``qd`` with those joints zeroed (the same array if none).
    """
    q_next = q + qd * dt
    if (q_next <= q_max).all() and (q_next >= q_min).all():
        return qd
    blocked = ((q_next > q_max) & (qd > 0.0)) | ((q_next < q_min) & (qd < 0.0))
    out: Vector = np.where(blocked, 0.0, qd)
    return out


def switch_task(
    qd_nom: Vector,
    g: Vector,
    d_dot: float,
    lam: float,
    *,
    epsilon: float,
    lambda_max: float,
) -> Vector:
    r"""Eq. 3 as velocities: ``qd = -lambda J^+ d_dot + (I - lambda J^+ J) qd_nom``.

    Args:
        qd_nom: Nominal joint velocity ``Delta q_k / dt`` (n,) [rad/s].
        g: ``J_avoid`` (n,) [m/rad] (possibly mode-projected).
        d_dot: ``Delta d_k / dt`` after the rate limit [m/s].
        lam: ``lambda`` of eq. 4.
        epsilon: Damping threshold on ``||J_avoid||``.
        lambda_max: Largest damping.

    Returns:
        The joint velocity (n,) [rad/s].
    """
    g2 = float(g @ g)
    damping = damping_factor(math.sqrt(g2), epsilon, lambda_max)
    denominator = g2 + damping * damping
    if denominator <= 0.0:
        return qd_nom
    # J^+ = J^T / (J J^T): -lambda J^+ (d_dot + J qd_nom) + qd_nom.
    coefficient = lam * (d_dot + float(g @ qd_nom)) / denominator
    out: Vector = qd_nom - coefficient * g
    return out


# ------------------------------------------------------------ the strategy
class TaskSwitching:
    r"""LM IK with the slides' task-switching avoidance at the closest point.

    Per step: ``e``, the LM step with WLN clamping (``qd_nom``), then over
    obstacle and self pairs within ``d_cut``: ``J_avoid``, ``Delta d``,
    ``lambda(d_{k+1})``; the pair with the largest ``lambda`` switches the
    task (eq. 3); WLN clamp and saturation. With no pair within ``d_cut``
    (or all receding) the command is the saturated ``qd_nom`` exactly.

    ``StepResult.d_min`` is the obstacle clearance (as for every strategy);
    self pairs show up as ``critical_obstacle = -2 - b``
    (:func:`controller.self_collision.self_obstacle_id`) when they act.

    Args:
        model: The robot model it runs on (its limits and capsules); each
            step's ``kin.model``.
        params: The parameters (see :class:`TaskSwitchingParams`).
    """

    name: ClassVar[str] = "task_switching"
    Params: ClassVar[type[TaskSwitchingParams]] = TaskSwitchingParams

    def __init__(
        self, model: RobotModel, params: TaskSwitchingParams | None = None
    ) -> None:
        self.params = params if params is not None else TaskSwitchingParams()
        p = self.params
        self.model = model
        self.joint_speed_limit: Vector = np.minimum(p.theta_dot_max, model.qd_max)
        """Per-joint limit ``min(theta_dot_max, qd_max[i])`` [rad/s], (n,)."""
        self._k = np.array([p.k_ep] * 3 + [p.k_er] * 3)
        self._w_e = np.ones(6)
        self._d_cut = cut_off_distance(p.d_m, p.n, p.lambda_cut)
        self._d_cut_self = cut_off_distance(p.d_m_self, p.n, p.lambda_cut)

    def step(
        self,
        kin: KinematicState,
        task: TaskReference,
        scene: DistanceScene,
        dt: float,
    ) -> StepResult:
        """One cycle: LM step, task switching at the critical pair, limits.

        Args:
            kin: Robot state (model updated to ``kin.q``).
            task: ``P_d, R_d`` and ``x_dot``.
            scene: The obstacle pairs at ``kin.q``, with the self pairs.
            dt: Control period [s] (``d_{k+1}``, WLN clamp).

        Returns:
            ``qd`` [rad/s] (n,) and diagnostics.
        """
        p = self.params
        model = kin.model
        own = scene.self_pairs if p.self_collision else None
        limit = self.joint_speed_limit
        e = task_error(kin.p, kin.R, task.p_d, task.R_d)
        qd_lm, w_n = lm_step(kin.J, task.x_dot + self._k * e, e, self._w_e, p.w_n_bar)
        qd_lm = clamp_joint_limits(qd_lm, kin.q, model.q_min, model.q_max, dt)
        qd_nominal, nominal_scale = saturate(qd_lm, limit)
        d_min = scene.d_min
        base = StepResult(
            qd=qd_nominal,
            qd_nominal=qd_nominal,
            d_min=d_min,
            damping=math.sqrt(w_n),
            saturation=nominal_scale,
            e=e,
        )
        candidates = self._candidates(kin, scene, own, qd_lm, dt)
        if candidates is None:
            return base
        g_all, d_dot_all, lam_all, d_all, d_m_all, names, ids, d_cut = candidates
        best = int(np.argmax(lam_all))
        lam = float(lam_all[best])
        if lam == 0.0:
            return base._replace(
                critical_capsule=names[best], critical_obstacle=ids[best], r=d_cut[best]
            )
        g = self._mode_row(kin.J, g_all[best])
        # Recovery inside d_m (a deviation): Delta d less k_recover (d_m - d) dt.
        shortfall = max(float(d_m_all[best]) - float(d_all[best]), 0.0)
        d_dot = float(d_dot_all[best]) - p.k_recover * shortfall
        d_dot = min(max(d_dot, -p.dd_rate), p.dd_rate)
        qd = switch_task(
            qd_lm, g, d_dot, lam, epsilon=p.epsilon, lambda_max=p.lambda_max
        )
        qd = clamp_joint_limits(qd, kin.q, model.q_min, model.q_max, dt)
        qd, scale = saturate(qd, limit)
        return base._replace(
            qd=qd,
            critical_capsule=names[best],
            critical_obstacle=ids[best],
            a_v=lam,
            r=d_cut[best],
            saturation=scale,
        )

    def _mode_row(self, jac: Matrix, g: Vector) -> Vector:
        """``J_avoid`` projected by the mode (module docstring)."""
        mode = self.params.mode
        if mode is Mode.SIX_DOF:
            return g
        rows = (
            jac[_SCHOENFLIES_ROWS]
            if mode is Mode.SCHOENFLIES
            else jac[_ORIENTATION_ROWS]
        )
        # g N = g - A^T (A A^T)^-1 A g, damped as eq. 2.
        p = self.params
        correction, _ = dls_solve(rows, rows @ g, p.epsilon, p.lambda_max)
        out: Vector = g - correction
        return out

    def _candidates(
        self,
        kin: KinematicState,
        scene: DistanceScene,
        own: SelfPairs | None,
        qd_nom: Vector,
        dt: float,
    ) -> (
        tuple[Matrix, Vector, Vector, Vector, Vector, list[str], list[int], list[float]]
        | None
    ):
        """Pairs within their ``d_cut``: ``J_avoid``, ``d_dot``, ``lambda``, names."""
        p = self.params
        model = kin.model
        blocks: list[tuple[Matrix, Vector, Vector, Vector]] = []  # g, d_dot, d, d_m
        names: list[str] = []
        ids: list[int] = []
        cuts: list[float] = []
        near = np.flatnonzero(scene.d < self._d_cut)
        if near.size:
            m = len(model.capsule_names)
            capsule = near % m
            obstacle = near // m
            links: IndexArray = scene.segments.link[capsule]
            normal = scene.normal[near]
            g = distance_gradient_rows(model, links, scene.p_robot[near], normal)
            v_n = np.einsum("kc,kc->k", normal, scene.obstacle_velocity[obstacle])
            blocks.append(
                (g, g @ qd_nom - v_n, scene.d[near], np.full(near.size, p.d_m))
            )
            names += [model.capsule_names[k] for k in capsule.tolist()]
            ids += [int(scene.obstacle_ids[j]) for j in obstacle.tolist()]
            cuts += [self._d_cut] * near.size
        if own is not None and own.a.size:
            near = np.flatnonzero(own.d < self._d_cut_self)
            if near.size:
                g = own.gradient_rows(near)
                blocks.append(
                    (g, g @ qd_nom, own.d[near], np.full(near.size, p.d_m_self))
                )
                names += [model.capsule_names[int(k)] for k in own.a[near].tolist()]
                ids += [self_obstacle_id(int(k)) for k in own.b[near].tolist()]
                cuts += [self._d_cut_self] * near.size
        if not blocks:
            return None
        if len(blocks) == 1:
            g_all, d_dot, d, d_m = blocks[0]
        else:
            g_all = np.concatenate([b[0] for b in blocks])
            d_dot = np.concatenate([b[1] for b in blocks])
            d = np.concatenate([b[2] for b in blocks])
            d_m = np.concatenate([b[3] for b in blocks])
        lam = switching_gains(d + d_dot * dt, d_dot * dt, d_m, p.n, np.array(cuts))
        # Ties (lambda = 1 inside d_m): the closest pair wins.
        return g_all, d_dot, _tie_break(lam, d), d, d_m, names, ids, cuts


def _tie_break(lam: Vector, d: Vector) -> Vector:
    """``lambda`` with ties broken towards the closest pair (for ``argmax``)."""
    # argmax takes the first maximum: zero every tied pair but the closest.
    top = float(lam.max())
    if top == 0.0:
        return lam
    winners = np.flatnonzero(lam == top)
    if winners.size == 1:
        return lam
    keep = int(winners[np.argmin(d[winners])])
    out = lam.copy()
    out[winners] = 0.0
    out[keep] = top
    return out
