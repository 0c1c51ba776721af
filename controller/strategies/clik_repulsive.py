r"""CLIK with a repulsive velocity at the critical point: the paper's method, §2.

References:
    * "Experimental Evaluation of Collision Avoidance Techniques for
      Collaborative Robots", Appl. Sci. 2023, 13(5), 2944,
      doi:10.3390/app13052944 (DIISM, Università Politecnica delle Marche):
      §2 (eqs. 1-12), Table 1 (common parameters), Table 3 (gains). Called
      "the paper" below.
    * S. Chiaverini, "Singularity-robust task-priority redundancy resolution
      for real-time kinematic control of robot manipulators", IEEE Trans.
      Robot. Autom. 13(3):398-410, 1997, doi:10.1109/70.585902, and
      A. A. Maciejewski, C. A. Klein, "Numerical filtering for the operation
      of robotic manipulators through kinematically singular configurations",
      J. Robotic Systems 5(6):527-552, 1988, doi:10.1002/rob.4620050603: the
      damping schedule ``lambda(sigma_min)`` the paper describes but does not
      write out.
    * S. L. Chiu, "Task compatibility of manipulator postures", Int. J.
      Robotics Research 7(5):13-21, 1988: the velocity transmission ratio
      along a direction ``u``, ``(u^T (J J^T)^-1 u)^(-1/2)``, our push gain
      ``alpha``.
    * B. Siciliano, L. Sciavicco, L. Villani, G. Oriolo, *Robotics:
      Modelling, Planning and Control*, Springer 2009, §3.7.3: the
      orientation error ``e_o = 1/2 (n x n_d + s x s_d + a x a_d)`` of eq. 8
      and the CLIK law ``qd = J^-1 (x_dot_d + K e)`` with ``e = x_d - x``.

Implemented equations (code names in brackets):

* eq. 2, damped least squares ``J* = J^T (J J^T + lambda^2 I)^-1``
  [:func:`dls_solve`], applied as written (a symmetric solve, never an
  explicit inverse). The damping [:func:`damping_factor`] follows Chiaverini /
  Maciejewski-Klein: ``lambda = 0`` for ``sigma_min >= epsilon`` and
  ``lambda^2 = (1 - (sigma_min / epsilon)^2) lambda_max^2`` below, with
  ``sigma_min`` the smallest singular value of the matrix being inverted
  (0 if it has more rows than columns). Each inversion (``J``, ``J_I``,
  ``J_II``, ``J_III``) gets its own ``lambda`` from its own ``sigma_min``,
  so a rank-deficient ``J_0p`` (a point on the first links) is damped, not
  divided by zero. ``sigma_min^2`` is read off the Gram matrix ``J J^T``
  (its smallest eigenvalue), which resolves ``sigma_min`` to ~1e-8: far finer
  than ``epsilon``.
* eqs. 4-6, the critical point ``P_r`` of each link and ``d_o``:
  :mod:`controller.geometry` (all links, all obstacles).
* eq. 7 (Mode I), ``qd = J* (x_dot + K e) + J_I* [a_v v_rep d_hat_o]`` with
  ``J_I = J_0p`` (3 x n).
* eq. 8, ``e = [e_p; e_r]``, ``e_r = 1/2 (i x i_d + j x j_d + k x k_d)``
  [:func:`task_error`], with ``K = diag(k_ep, k_ep, k_ep, k_er, k_er, k_er)``.
* eqs. 9-10 (Mode II, Schoenflies), ``J_II = [J_0p; J_r4; J_r5]`` (5 x n):
  ``J_r4``, ``J_r5`` are the first two rows of the TCP's orientation
  Jacobian ``J_r``, i.e. rows 3 and 4 of ``J`` (base-frame ``omega_x``,
  ``omega_y``), right-hand side ``[x_dot_o; 0_2]``: the perturbation may
  rotate the tool about the vertical (base z) axis only. (Base z is vertical
  for a floor- or ceiling-mounted arm, as the paper's inverted UR5e.)
* eqs. 11-12 (Mode III), ``J_III = [J_0p; J_r]`` (6 x n), right-hand side
  ``[x_dot_o; 0_3]``: the perturbation does not rotate the tool.
* §3.2 / Table 1: influence radius ``r`` linear in the obstacle speed ``v``
  between ``(v_inf, r_inf)`` and ``(v_sup, r_sup)``, clamped outside
  [:func:`influence_radius`]; joint speed saturation at ``theta_dot_max`` on
  every joint [:func:`saturate`].

Extension (ours): push-gain damping of the repulsion term
[:func:`repulsion_solve`, ``push_damping``, ``push_epsilon``]. Eq. 2's
``lambda`` looks at ``sigma_min(J_M)`` with ``epsilon = lambda_max = 1e-3``
(Table 1), and the DLS gain ``sigma / (sigma^2 + lambda^2)`` of a singular
direction peaks at ``1 / (2 lambda) = 500`` rad/s per m/s at ``sigma =
lambda``. For the task term that is harmless (its right-hand side ``x_dot + K
e`` is small), but the repulsion asks ``a_v v_rep`` of up to 2 m/s of a point
that may barely be able to move along ``d_hat_o``: an elbow approached along
its own joint axis moves along it at 3.4e-4 m/rad (scenario
``elbow_axis_approach``), so ``a_v = 0.02`` already asks 11 rad/s of the base,
the saturation scales the whole command (the task term too) onto pi rad/s, and
the arm whirls without moving the elbow away. The repulsion term is therefore
damped by how well the critical point can move *along the push*: with the
velocity transmission ratio ``alpha`` of ``J_M`` along ``[d_hat_o; 0]``
(Chiu 1988), the push rows of ``J_M`` get ``lambda_a^2 = max(0,
push_epsilon^2 - alpha^2)`` on top of eq. 2's ``lambda_p^2``: the
Maciejewski-Klein / Chiaverini schedule with ``alpha`` for ``sigma_min``; the
mode's rows keep ``lambda_p``, so II and III still do not turn the tool.
Where ``alpha >= push_epsilon`` (0.2 m/rad by default; the paper's cases 2 and
3 never go below 0.217) the term is the paper's to the bit; it is bounded by
``(sqrt(5) / 2) a_v v_rep / push_epsilon`` (Mode I, or wherever eq. 2 itself
needs no damping), and what it asks along a direction the point can barely
move in vanishes with that direction's gain.
``push_damping = false`` restores eq. 2 exactly. The task term ``J* (x_dot +
K e)`` keeps the paper's damping.

Deviations:
    * **Error sign (eq. 8).** The paper writes ``e_p = P - P_d``; with
      ``qd = J* (x_dot + K e)`` that diverges. We use ``e_p = P_d - P``
      (Siciliano et al.), which converges; ``e_r`` as printed already has the
      convergent sign (it is ``sin(theta) u`` of the rotation from the
      current to the desired frame).
    * **Activation a_v(d).** The paper does not give it. We use the C1
      raised cosine ``a_v = 1`` for ``d <= d_full``,
      ``a_v = (1 + cos(pi (d - d_full) / (r - d_full))) / 2`` for
      ``d_full < d < r`` and ``a_v = 0`` for ``d >= r``: continuous with a
      continuous slope at both ends, so the command has no step when an
      obstacle enters the region of influence, and full strength (also
      while penetrating, ``d < 0``) inside ``d_full``.
    * **Distance measured surface to surface.** The paper compares ``r`` with
      ``d_o``, the distance from the obstacle *centre* to the link *axis*,
      so its ``r`` includes both radii. We compare it with the clearance
      ``d = d_o - r_capsule - r_obstacle`` between the capsule and the
      obstacle surfaces (boxes and capsules have no centre), which reacts
      earlier for the same ``r``. ``use_surface_distance = false`` restores
      the paper's ``d_o``.
    * **Critical pair.** The paper takes the "most critical obstacle" without
      defining it for several obstacles of different speeds (each with its own
      ``r``). We take the pair that is deepest inside its own region of
      influence, ``argmin(d - r(v))``; with one obstacle that is the closest
      link, as in the paper.
    * **Saturation limit.** ``theta_dot_max`` applies together with the
      robot description's joint speed limits: each joint is held to
      ``min(theta_dot_max, qd_max[i])``; the whole vector is scaled by one
      factor, so its direction is kept (the paper: "saturate ... if the
      algorithm generates a speed excessively high").
    * **Influence radius (Table 1 text).** The paper states
      ``r = r_sup for v >= v_inf``; we read ``v >= v_sup`` (otherwise the
      "linear function" between the bounds would be empty).
    * **lambda_max = 0** (not the paper's value) with a rank-deficient
      matrix falls back to the pseudo-inverse, where eq. 2 is undefined.
    * **Defaults.** ``d_full = 0.05`` m is ours; Table 3's simulated gains are
      the default set (see :class:`ClikRepulsiveParams` for why) and the
      mode defaults to I (eq. 7, the paper's base formulation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar, Final

import numpy as np

from controller import native
from controller.arrays import Matrix, Vector
from controller.geometry import DistanceScene
from controller.model import RobotModel
from controller.strategies.base import KinematicState, StepResult, TaskReference
from controller.strategies.clik import (
    activation,
    dls_solve,
    gram_solve,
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

__all__ = ["ClikRepulsive", "ClikRepulsiveParams", "influence_radius"]

TABLE: Final = "controller.strategy.clik_repulsive"
"""Dotted name of this strategy's configuration table (for error keys)."""
_SECOND_ROW: Final = 5
"""End (exclusive) of rows ``J_r4, J_r5`` in the stacked ``J`` (eq. 10)."""
_POINT_ROWS: Final = 3
"""Rows of a point Jacobian ``J_0p``: the scalar fast path of :func:`dls_solve`."""
_MODE_ROWS: Final = {
    Mode.SIX_DOF: 0.0,
    Mode.SCHOENFLIES: 2.0,
    Mode.FIXED_ORIENTATION: 3.0,
}
"""Rows of ``J`` the mode adds below ``J_0p`` in ``J_M`` (eqs. 7, 10, 12)."""
_DIAGNOSTICS: Final = 6
"""Length of ``kernels.clik_step``'s ``diag``."""
_NO_PAIRS: Final = np.zeros(0)
_NO_POINTS: Final = np.zeros((0, 3))
_NO_SCENE: Final = (
    *(_NO_PAIRS,) * 4,
    _NO_POINTS,
    _NO_POINTS,
    np.zeros(0, dtype=np.intp),
    _NO_POINTS,
    _NO_POINTS,
    _NO_PAIRS,
    np.zeros(0, dtype=np.bool_),
    _NO_POINTS,
)
"""``kernels.clik_step``'s scene arguments when there are no pairs (read only)."""


@dataclass(frozen=True, slots=True)
class ClikRepulsiveParams:
    r"""Parameters of :class:`ClikRepulsive`; the defaults are the paper's.

    Table 1 gives ``r_inf, r_sup, v_inf, v_sup, lambda_max, epsilon,
    theta_dot_max``; Table 3 gives ``v_rep, k_ep, k_er`` for simulation and
    for the real UR5e (:meth:`paper_simulated`, :meth:`paper_real`). The
    defaults take the *simulated* set: this controller's targets are the
    in-process ideal simulation and the emulator, which tracks velocity
    commands as ideally as the paper's simulation did; the paper itself notes
    that the simulated gains "would have been acceptable" on the real robot
    too; and the low real-robot gains (``k_er = 0.16`` /s, a 6 s time
    constant) let orientation errors linger long after an avoidance. Use
    :meth:`paper_real` (in the table: ``v_rep = 1.0``, ``k_ep = 1.0``,
    ``k_er = 0.16``) on hardware with latency.

    Attributes:
        mode: Avoidance mode (I, II, III); set by ``controller.mode``.
        v_rep: Repulsive speed magnitude ``v_rep`` [m/s] (Table 3).
        k_ep: Position error gain ``k_ep`` [1/s] (Table 3).
        k_er: Orientation error gain ``k_er`` [1/s] (Table 3).
        r_inf: Influence radius at low obstacle speed ``r_inf`` [m].
        r_sup: Influence radius at high obstacle speed ``r_sup`` [m].
        v_inf: Obstacle speed up to which ``r = r_inf`` [m/s].
        v_sup: Obstacle speed from which ``r = r_sup`` [m/s].
        lambda_max: Largest damping factor ``lambda_max`` [m] (eq. 2).
        epsilon: Singular value threshold ``epsilon`` below which damping
            starts (eq. 2).
        theta_dot_max: Joint speed saturation ``theta_dot_max`` [rad/s].
        d_full: Distance at and below which ``a_v = 1`` [m] (ours; the paper
            gives no activation function), ``0 <= d_full < r_inf``.
        use_surface_distance: Compare ``r`` with the surface clearance ``d``
            (true) or, as the paper, with the centre-to-axis ``d_o`` (false).
        push_damping: Damp the repulsion term by its push gain (ours; see
            :func:`repulsion_solve`); false: eq. 2 as the paper has it.
        push_epsilon: Push gain ``alpha`` [m/rad] below which the repulsion
            term is damped, and its largest extra damping (ours), > 0.
    """

    mode: Mode = field(default=Mode.SIX_DOF, metadata=MODE_FIELD)
    v_rep: float = field(default=2.0, metadata=NON_NEGATIVE)
    k_ep: float = field(default=10.0, metadata=NON_NEGATIVE)
    k_er: float = field(default=30.0, metadata=NON_NEGATIVE)
    r_inf: float = field(default=0.15, metadata=POSITIVE)
    r_sup: float = 0.20
    v_inf: float = field(default=0.1, metadata=NON_NEGATIVE)
    v_sup: float = field(default=0.5, metadata=POSITIVE)
    lambda_max: float = field(default=1e-3, metadata=NON_NEGATIVE)
    epsilon: float = field(default=1e-3, metadata=POSITIVE)
    theta_dot_max: float = field(default=math.pi, metadata=POSITIVE)
    d_full: float = field(default=0.05, metadata=NON_NEGATIVE)
    use_surface_distance: bool = True
    push_damping: bool = True
    push_epsilon: float = field(default=0.2, metadata=POSITIVE)

    def __post_init__(self) -> None:
        """Validate the values (the loader has checked their types).

        Raises:
            protocol.process.config.ConfigError: Naming the key at fault.
        """
        check_bounds(self, TABLE)
        if not self.r_sup >= self.r_inf:
            raise ConfigError(f"{TABLE}.r_sup", f"must be >= r_inf = {self.r_inf}")
        if not self.v_sup > self.v_inf:
            raise ConfigError(f"{TABLE}.v_sup", f"must be > v_inf = {self.v_inf}")
        if not self.d_full < self.r_inf:
            raise ConfigError(f"{TABLE}.d_full", f"must be < r_inf = {self.r_inf}")

    @classmethod
    def paper_simulated(cls, **overrides: Any) -> ClikRepulsiveParams:
        """Table 1 with Table 3's simulation gains (v_rep 2, k_ep 10, k_er 30)."""
        return replace(cls(v_rep=2.0, k_ep=10.0, k_er=30.0), **overrides)

    @classmethod
    def paper_real(cls, **overrides: Any) -> ClikRepulsiveParams:
        """Table 1 with Table 3's real-robot gains (v_rep 1, k_ep 1, k_er 0.16)."""
        return replace(cls(v_rep=1.0, k_ep=1.0, k_er=0.16), **overrides)


# ------------------------------------------------------------ the equations
def repulsion_solve(
    j_m: Matrix, normal: Vector, speed: float, params: ClikRepulsiveParams
) -> tuple[Vector, float, float]:
    r"""The repulsion term ``J_M* [speed d_hat_o; 0]``, push-gain damped (ours).

    ``J_M`` is ``J_I``, ``J_II`` or ``J_III`` (k x n; eqs. 7, 10, 12), its
    rows the push rows ``J_0p`` and the mode's rows ``J_c`` (none in I),
    ``n~ = [d_hat_o; 0_(k-3)]`` and ``b = speed d_hat_o``. First eq. 2 as the
    paper has it, ``y_0 = (J_M J_M^T + lambda_p^2 I)^-1 n~`` with
    ``lambda_p`` from ``sigma_min(J_M)`` (``epsilon``, ``lambda_max``); then
    the push gain

        ``alpha = (n~^T y_0)^(-1/2)``  [m/rad],

    the velocity transmission ratio along ``n~`` (S. L. Chiu, "Task
    compatibility of manipulator postures", Int. J. Robotics Research 7(5),
    1988): the speed of the critical point along ``d_hat_o`` per unit joint
    speed norm while the mode's rows hold (the point does not move sideways;
    in II/III the TCP does not turn about the constrained axes); for
    ``lambda_p = 0`` it is that of ``J~ = J_0p (I - J_c^+ J_c)``, the point
    Jacobian in the null space of the mode's rows (the Schur complement of
    ``J_c J_c^T`` in ``J_M J_M^T`` is ``J~ J~^T``). ``alpha -> 0`` as
    ``J_M`` loses rank *in the push direction*, whatever ``sigma_min`` says,
    and ``alpha >= lambda_p``. With ``push_damping``, below ``push_epsilon``
    the push rows get the extra damping of the Maciejewski & Klein (1988) /
    Chiaverini (1997) schedule with ``alpha`` for ``sigma_min`` and
    ``lambda_max = push_epsilon``:

        ``lambda_a^2 = max(0, push_epsilon^2 - alpha^2)``,
        ``qd_o = J_M^T (J_M J_M^T + lambda_p^2 I + lambda_a^2 E)^-1 [b; 0]``,

    ``E = diag(I_3, 0)``. The mode's rows keep eq. 2's ``lambda_p``: with
    ``lambda_p = 0`` they hold exactly (``J_c qd_o = 0``) and ``qd_o`` is
    eq. 2 for ``J~`` with ``lambda_a``, ``J~^T (J~ J~^T + lambda_a^2 I)^-1
    b`` (block elimination); in Mode I it is eq. 2 with ``lambda^2 =
    lambda_p^2 + lambda_a^2``. Where ``alpha >= push_epsilon`` it is the
    paper's term, and it is continuous in ``alpha``.

    Bounds (Mode I, or ``lambda_p = 0``; the tests check them): eq. 2 gives
    ``|qd| <= |b| / alpha`` undamped and ``<= |b| / (2 lambda_a)``; their
    minimum peaks at ``alpha = 2 push_epsilon / sqrt(5)``, so ``|qd_o| <=
    (sqrt(5) / 2) speed / push_epsilon`` (11 rad/s at ``speed`` = 2 m/s)
    against ``speed / (2 lambda_max)`` = 1000 rad/s for eq. 2 alone. A push
    into a direction of gain ``sigma << push_epsilon`` (then ``lambda_a``
    ~ ``push_epsilon``) is answered with ``sigma / push_epsilon^2`` per m/s,
    which vanishes with ``sigma``, where eq. 2 alone answers ``sigma /
    (sigma^2 + lambda_max^2)``: 500 rad/s per m/s at ``sigma = lambda_max``.

    Args:
        j_m: The mode's Jacobian ``J_M``, shape (k, n), ``k`` in {3, 5, 6}.
        normal: Push direction ``d_hat_o``, unit, base frame, shape (3,).
        speed: Repulsive speed ``a_v v_rep`` [m/s], >= 0.
        params: Supplies ``epsilon``, ``lambda_max``, ``push_damping`` and
            ``push_epsilon``.

    Returns:
        ``qd_o`` [rad/s] (n,), the push rows' damping ``sqrt(lambda_p^2 +
        lambda_a^2)`` and ``alpha`` [m/rad] (``inf`` if ``n~`` has no
        component in the range of ``J_M``: then ``qd_o = 0``).
    """
    n_tilde = np.zeros(j_m.shape[0])
    n_tilde[:3] = normal
    y, lam = gram_solve(j_m, n_tilde, params.epsilon, params.lambda_max)
    gain2 = float(n_tilde @ y)
    alpha = 1.0 / math.sqrt(gain2) if gain2 > 0.0 else math.inf
    eps = params.push_epsilon
    if params.push_damping and alpha < eps:
        lam_a2 = (eps - alpha) * (eps + alpha)
        gram = j_m @ j_m.T
        gram[np.diag_indices(gram.shape[0])] += lam * lam
        # Only the push rows get lambda_a: the mode's rows stay as eq. 2 has
        # them (exact if lambda_p = 0), i.e. eq. 2 for J~ = J_0p P_c.
        gram[np.diag_indices(_POINT_ROWS)] += lam_a2
        lam = math.sqrt(lam * lam + lam_a2)
        if params.lambda_max > 0.0:
            y = np.linalg.solve(gram, n_tilde).astype(np.float64, copy=False)
        else:  # lambda_p = 0: the mode's rows may be rank deficient
            y = np.linalg.pinv(gram, hermitian=True) @ n_tilde
    qd_o: Vector = j_m.T @ (speed * y)
    return qd_o, lam, alpha


def influence_radius(
    speed: Vector | float, params: ClikRepulsiveParams
) -> Vector | float:
    r"""Influence radius ``r`` linear in the obstacle speed (§3.2, Table 1).

    ``r = r_inf`` for ``v <= v_inf``, ``r = r_sup`` for ``v >= v_sup`` and
    linear in between.

    Args:
        speed: Obstacle speed(s) ``v`` [m/s], scalar or shape (N,).
        params: Supplies ``r_inf, r_sup, v_inf, v_sup``.

    Returns:
        ``r`` [m], a float for a scalar ``speed``, else shape (N,).
    """
    slope = (params.r_sup - params.r_inf) / (params.v_sup - params.v_inf)
    if isinstance(speed, float | int):
        v = min(max(float(speed), params.v_inf), params.v_sup)
        return params.r_inf + slope * (v - params.v_inf)
    v_clamped = np.minimum(np.maximum(speed, params.v_inf), params.v_sup)
    r: Vector = params.r_inf + slope * (v_clamped - params.v_inf)
    return r


class ClikRepulsive:
    r"""The paper's CLIK + repulsive-velocity avoidance, Modes I-III (§2).

    Per step: ``e`` (eq. 8), ``qd_clik = J* (x_dot + K e)`` (eq. 2 and the
    first term of eqs. 7, 9, 11), the critical pair over all links and
    obstacles, ``x_dot_o = a_v v_rep d_hat_o`` and the mode's second term
    ``J_M* [x_dot_o; 0]``, then saturation. Without a pair inside its
    influence radius the second term is exactly zero and ``qd`` is the
    saturated ``qd_clik``. Where neither eq. 2 nor the repulsion needs damping
    (the common case) the whole step runs compiled
    (``controller.kernels.clik_step``); the numpy form here is its reference
    (the tests hold them together) and the path for every damped case.

    Args:
        model: The robot model it runs on (its limits and capsules); each
            step's ``kin.model``.
        params: The parameters (see :class:`ClikRepulsiveParams`).
    """

    name: ClassVar[str] = "clik_repulsive"
    Params: ClassVar[type[ClikRepulsiveParams]] = ClikRepulsiveParams

    def __init__(
        self, model: RobotModel, params: ClikRepulsiveParams | None = None
    ) -> None:
        self.params = params if params is not None else ClikRepulsiveParams()
        p = self.params
        self.model = model
        self.joint_speed_limit: Vector = np.minimum(p.theta_dot_max, model.qd_max)
        """Per-joint limit ``min(theta_dot_max, qd_max[i])`` [rad/s], (n,)."""
        self._k = np.array([p.k_ep] * 3 + [p.k_er] * 3)
        self._scalars = np.array(
            [
                p.epsilon, p.lambda_max, p.r_inf, p.r_sup, p.v_inf, p.v_sup,
                p.d_full, p.v_rep, p.push_epsilon, float(p.push_damping),
                float(p.use_surface_distance), _MODE_ROWS[p.mode],
            ]
        )  # fmt: skip

    def step(
        self,
        kin: KinematicState,
        task: TaskReference,
        scene: DistanceScene,
        dt: float,
    ) -> StepResult:
        r"""Joint velocity of eq. 7, 9 or 11 (by mode), saturated.

        Args:
            kin: Robot state; ``kin.J`` is ``[J_p; J_r]`` (eq. 1).
            task: ``P_d, R_d`` and ``x_dot = [v_d; w_d]``.
            scene: The obstacle pairs at ``kin.q``.
            dt: Control period [s] (unused: the law is a velocity law).

        Returns:
            ``qd`` [rad/s] (n,) and diagnostics.
        """
        del dt
        p = self.params
        limit = self.joint_speed_limit
        fast = self._compiled_step(kin, task, scene, limit)
        if fast is not None:
            return fast
        e = task_error(kin.p, kin.R, task.p_d, task.R_d)
        x_dot = np.concatenate([task.v_d, task.w_d])
        qd_clik, lam = dls_solve(kin.J, x_dot + self._k * e, p.epsilon, p.lambda_max)
        qd_nominal, nominal_scale = saturate(qd_clik, limit)
        if len(scene) == 0:
            return StepResult(
                qd=qd_nominal,
                qd_nominal=qd_nominal,
                damping=lam,
                saturation=nominal_scale,
                e=e,
            )
        index, d, r, d_min = self._critical(scene)
        a_v = activation(d, r, p.d_full)
        if a_v == 0.0:
            pair_capsule, pair_obstacle = scene.pair_names(index)
            return StepResult(
                qd=qd_nominal,
                qd_nominal=qd_nominal,
                d_min=d_min,
                critical_capsule=pair_capsule,
                critical_obstacle=pair_obstacle,
                a_v=0.0,
                r=r,
                damping=lam,
                saturation=nominal_scale,
                e=e,
            )
        pair = scene[index]
        # x_dot_o = a_v v_rep d_hat_o (eq. 7), damped by its push gain.
        qd_o, _, _ = repulsion_solve(
            self._mode_jacobian(kin.J, pair.J_p), pair.normal, a_v * p.v_rep, p
        )
        qd, scale = saturate(qd_clik + qd_o, limit)
        return StepResult(
            qd=qd,
            qd_nominal=qd_nominal,
            d_min=d_min,
            critical_capsule=pair.capsule,
            critical_obstacle=pair.obstacle_id,
            a_v=a_v,
            r=r,
            damping=lam,
            saturation=scale,
            e=e,
        )

    def _compiled_step(
        self,
        kin: KinematicState,
        task: TaskReference,
        scene: DistanceScene,
        limit: Vector,
    ) -> StepResult | None:
        """:meth:`step` in one compiled pass (``kernels.clik_step``), or None.

        None where eq. 2 or the repulsion needs damping (``sigma_min <
        epsilon``), ``lambda_max = 0``, or the scene is stale: :meth:`step`'s
        numpy form then decides, as it always did.
        """
        model = kin.model
        if scene.generation != model.generation or scene.model is not model:
            return None
        n = model.n
        qd = np.empty(n)
        qd_nominal = np.empty(n)
        e = np.empty(6)
        diag = np.empty(_DIAGNOSTICS)
        if len(scene):
            seg = scene.segments
            explicit, normals = scene.explicit_normals()
            pairs = (
                scene.d, scene.d_o, scene.x, scene.t, seg.p0, seg.d_l, seg.link,
                scene.reference_points, scene.reference_axes, scene.obstacle_speed,
                explicit, normals,
            )  # fmt: skip
        else:
            pairs = _NO_SCENE
        status = native.clik_step(
            kin.J, model.data.J, kin.p, kin.R, task.p_d, task.R_d, task.v_d,
            task.w_d, self._k, limit, *pairs, self._scalars, qd, qd_nominal, e, diag,
        )  # fmt: skip
        if not status:
            return None
        d_min, a_v, r, scale, nominal_scale, index = diag.tolist()
        if index < 0:
            return StepResult(
                qd=qd_nominal, qd_nominal=qd_nominal, saturation=nominal_scale, e=e
            )
        capsule, obstacle = scene.pair_names(int(index))
        return StepResult(
            qd=qd if a_v > 0.0 else qd_nominal,
            qd_nominal=qd_nominal,
            d_min=d_min,
            critical_capsule=capsule,
            critical_obstacle=obstacle,
            a_v=a_v,
            r=r,
            saturation=scale if a_v > 0.0 else nominal_scale,
            e=e,
        )

    def _mode_jacobian(self, jac: Matrix, j_0p: Matrix) -> Matrix:
        """``J_M`` of eq. 7 (I), 10 (II) or 12 (III), for ``[x_dot_o; 0]``."""
        mode = self.params.mode
        if mode is Mode.SIX_DOF:
            return j_0p  # J_I = J_0p (eq. 7)
        if mode is Mode.SCHOENFLIES:
            # J_II = [J_0p; J_r4; J_r5], rows 3-4 of J = omega_x, omega_y (eq. 10)
            return np.vstack([j_0p, jac[3:_SECOND_ROW]])
        return np.vstack([j_0p, jac[3:]])  # J_III = [J_0p; J_r] (eq. 12)

    def _critical(self, scene: DistanceScene) -> tuple[int, float, float, float]:
        """The critical pair: index, its distance and radius, and ``d_min``.

        Critical is ``argmin(d - r(v))`` over all pairs (module docstring),
        with ``d`` the surface clearance or the paper's ``d_o``.
        """
        p = self.params
        count = scene.obstacle_ids.shape[0]
        d_all = scene.d if p.use_surface_distance else scene.d_o
        r_obstacle = np.asarray(influence_radius(scene.obstacle_speed, p))
        depth = d_all.reshape(count, -1) - r_obstacle[:, None]
        index = int(np.argmin(depth))
        j = index // depth.shape[1]
        return index, float(d_all[index]), float(r_obstacle[j]), scene.d_min
