r"""Orthogonal avoidance by sampled QPs, with a virtual wall: proximity servoing.

References:
    * Y. Ding, U. Thomas, "With Proximity Servoing towards Safe
      Human-Robot-Interaction", IEEE/RSJ IROS 2019, pp. 4907-4912,
      doi:10.1109/IROS40897.2019.8968438 (TU Chemnitz; KUKA LBR iiwa 7 R800
      with proximity sensor cuffs): §IV-A (eqs. 1-12), §IV-B (eqs. 13-17),
      §IV-C (eqs. 18-20), §V-A (d_min = 250 mm, 12 samples, cylinder 250 mm
      long and 200 mm wide). Called "the paper" below.
    * T. Yoshikawa, "Manipulability of robotic mechanisms", Int. J. Robotics
      Research 4(2):3-9, 1985, doi:10.1177/027836498500400201: the
      manipulability ellipsoid ``J J^T`` of Q_man (the paper's [15]).
    * The CLIK task ``x_1 = x_dot + K e`` (eq. 8 of the UR5e paper,
      "Experimental Evaluation of Collision Avoidance Techniques for
      Collaborative Robots") and its damped least squares, reused from
      :mod:`controller.strategies.clik_repulsive`.

Implemented equations (code names in brackets):

* Task: ``x_1 = x_dot + K e`` [``x1``] at the TCP with ``J_1 = J`` (6 x n)
  [``kin.J``]; the nominal motion is ``J_1* x_1`` (eq. 1 with the damped
  inverse of eq. 2 of the UR5e paper) [``qd_raw``], exactly what
  ``clik_repulsive`` commands without obstacles.
* Avoidance: ``x_2`` [``x2``] at the robot point ``p_c`` closest to the
  obstacle, with ``J_2`` [``j2``] its point Jacobian stacked per mode (below).
* eqs. 3, 6-8, ``g_1`` (keep the task, :func:`solve_g1`):
  ``min mu/2 |qd|^2 + 1/2 |x_2 - J_2 qd|^2  s.t.  J_1 qd = x_1``, solved by
  the KKT system ``[[J_2^T J_2 + mu I, J_1^T], [J_1, 0]] [qd; nu] =
  [J_2^T x_2; x_1]`` (eq. 8).
* eqs. 9-10, ``g_2`` (give the task up, :func:`solve_g2`):
  ``min mu/2 |qd|^2 + 1/2 |x_1 - J_1 qd|^2  s.t.  J_2 qd = x_2``, KKT
  ``[[J_1^T J_1 + mu I, J_2^T], [J_2, 0]]`` (eq. 10). ``g_2`` replaces ``g_1``
  when the relative deviation ``eps_1 = |x_2 - J_2 qd| / v_avoid``
  [``eps1``] exceeds ``deviation_max``.
* eqs. 11-12, joint limits: the box ``lower <= qd <= upper`` of
  :func:`joint_limit_bounds`. A solution leaving it is solved again by
  quadprog's active set (:func:`controller.qp.solve_batch`), which is eq.
  11-12's compensation done optimally: the joints at a bound are fixed there
  (``qd^c``) and their motion ``J^c qd^c`` moves to the right-hand side that
  the remaining joints ``qd'`` satisfy.
* §IV-B, the collision frame ``R_c = [x_c y_c z_c]`` [:func:`sample_directions`]:
  ``z_c = -normal`` points from ``p_c`` to the obstacle; ``x_c`` turns about
  it in ``samples`` steps; ``x_2 = v_avoid x_c`` for each.
* Q_dist [:func:`quality_distance`]: for each ``x_c`` a cylinder of radius
  ``cylinder_radius`` and length ``cylinder_length`` from ``p_c`` along
  ``x_c``; ``c_i`` = distance from its centre to the nearest obstacle point
  inside it (``sqrt((L/2)^2 + R^2)``, the farthest the cylinder reaches, if
  none), ``Q_dist = c_i / max c``.
* eqs. 13-14, Q_man [:func:`quality_manipulability`]: ``v_c = R_c^T v``, so
  ``v_{c,x} = x_c . v``; ``Q_man = (lambda_max |v_{c,max,x}| + lambda_mid
  |v_{c,mid,x}|) / (lambda_max + lambda_mid)`` with the two largest
  eigenvalues and their eigenvectors of ``J_p J_p^T``.
* eqs. 15-16, Q_dir [:func:`quality_direction`]: ``Q_dir = (m_{c,x} + 1) /
  2`` with ``m`` the unit current motion direction of ``p_c``.
* Q_opt (ours, the paper names it only) [``q_opt``]: ``1 - eps_1 / (2
  deviation_max)`` in [0.5, 1] where ``g_1`` keeps the task, ``(1 -
  min(eps_2, 1)) / 2`` in [0, 0.5] where ``g_2`` gives it up, with ``eps_2 =
  |x_1 - J_1 qd| / (|x_1| + v_avoid)``.
* eq. 17, ``Q = Q_dist Q_man (b + Q_dir + Q_opt)`` [:func:`quality`]; the
  sample of largest ``Q`` gives ``qd*`` [``qd_star``].
* eqs. 18-20: the virtual wall ``qd^w = J_2* (-z_c) k_w (d_min - d)``
  [``qd_wall``], the sigmoid ``S(d) = 1 / (1 + exp(-a (d - c)))``
  [:func:`sigmoid`] and ``qd = S(d) qd* + (1 - S(d)) qd^w``.
* §IV-C: closer than ``d_slow`` the joint speed limit drops to ``qd_slow``.
* Joint speed saturation as ``clik_repulsive`` (:func:`saturate`).

Modes (the task is always the full 6-D pose, as ``clik_repulsive``'s CLIK):
the mode picks ``J_2`` and ``x_2`` exactly as ``clik_repulsive`` picks its
perturbation system. I: ``J_2 = J_0p`` (3 x n), ``x_2 = v_avoid x_c``.
II: ``J_2 = [J_0p; J_r4; J_r5]``, ``x_2 = [v_avoid x_c; 0_2]`` (the avoidance
may turn the tool about base z only). III: ``J_2 = [J_0p; J_r]``, ``x_2 =
[v_avoid x_c; 0_3]`` (the avoidance does not turn the tool). The virtual wall
uses the same ``J_2``. On a 6-DOF arm ``g_1`` has no redundancy left, so its
deviation is large and ``g_2`` decides (the paper's case of an obstacle at
the end-effector); on the 7-DOF iiwa ``g_1`` keeps the task where it can.

State (reset-safe): the previous command and its ``q``, for Q_dir's "current
motion". It is used only if the new ``q`` is within ``memory_jump`` of
``q_prev + qd_prev dt`` on every joint; otherwise (first step, a jump, a
different arm) the nominal ``J_1* x_1`` gives ``m``. :meth:`OrthogonalQp.reset`
forgets it.

Fallback: if the shared KKT system of ``g_1`` or ``g_2`` cannot be solved
(:class:`controller.qp.NoSolutionFound`), no sample is feasible, or a result
is not finite, the command is the virtual wall ``qd^w`` alone, saturated, and
zero if that is not finite either. It never raises and never returns NaN.

Frames and units: base frame, SI (m, rad, s).

Deviations:
    * **Distances** are the controller's capsule-obstacle surface distances,
      not a sensed point cloud; the "point cloud" of Q_dist is every
      obstacle's surface point closest to every capsule (``N x m`` points,
      ``DistanceScene.p_obstacle``). ``p_c`` is the closest pair's surface
      witness on the robot; ``J_2`` is that of its axis point (same normal
      velocity, :mod:`controller.geometry`).
    * **Critical pair**: the closest pair over capsules that move (link >= 1);
      the fixed base capsule cannot avoid anything.
    * **Eq. 18's garbled factor** (printed ``J^dagger z_c (d_min d) t``):
      read as ``-z_c (d_min - d) k_w`` with a gain ``k_w`` [1/s], pushing
      away from the obstacle.
    * **Eq. 14** printed as ``(max |v..| + min |v..|) / (max + min)``: read as
      the eigenvalues ``lambda_max`` and ``lambda_mid`` of ``J_p J_p^T`` (the
      symbols were lost); with ``lambda_max + lambda_mid = 0`` (a point that
      cannot move), ``Q_man = 1``.
    * **Transition function** (the paper's stated future work against jerky
      transitions): ``qd* `` is blended with the nominal motion by the raised
      cosine ``alpha(d)`` of ``clik.activation`` (0 at ``d_min``, 1
      at ``d_full``): ``qd = S (alpha qd* + (1 - alpha) qd_nom) + (1 - S)
      qd^w``. Without it the command jumps at ``d = d_min`` by the whole
      avoidance velocity. ``qd^w`` is zero at ``d_min`` by eq. 18, so the only
      step left is ``(1 - S(d_min)) qd_nom``, about ``1e-5`` of it with the
      defaults.
    * **Damping**: a rank-deficient ``J_1`` or ``J_2`` (singularity, a point
      on the first links) makes eq. 8/10 singular; its equality is then
      regularised by ``-lambda^2`` in the KKT matrix, ``lambda`` from
      ``damping_factor`` of its smallest singular value (the damped least
      squares of the constraint).
    * **Joint-limit box** ``k_limit (q_min - q) <= qd <= k_limit (q_max - q)``
      (ours: the paper does not say when the set is active); joint *speed*
      limits are applied afterwards by saturation, which keeps the direction.
    * **Q_opt** and ``eps_1``, ``eps_2`` are ours (see above); an infeasible
      sample gets ``Q = 0``.
    * **Current motion** ``m`` of Q_dir: the previous command at ``p_c``
      (see State); the paper does not say which velocity.
    * **Defaults** not in the paper: ``v_avoid, mu, deviation_max, b, a, c,
      k_w, d_slow, qd_slow, d_full, k_limit`` (see :class:`OrthogonalQpParams`).
      ``d_min = 0.15`` m, not the paper's 0.25 m: the paper's is a sensed
      range with a sensor's uncertainty, ours an exact surface clearance, and
      inside ``d_min`` the method keeps dodging at ``v_avoid`` whatever the
      obstacle does, so with 0.25 m the UR5e scenarios never settle (a hold
      task next to an obstacle that stopped 0.18 m away orbits for ever).
      ``d_min = 0.25`` restores the paper's value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import ClassVar, Final, NamedTuple

import numpy as np

from controller.arrays import Matrix, Vector
from controller.geometry import DistancePair, DistanceScene
from controller.model import RobotModel
from controller.qp import (
    Bounds,
    Equality,
    Mask,
    NoSolutionFound,
    Objective,
    solve_batch,
)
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
    "OrthogonalQp",
    "OrthogonalQpDiagnostics",
    "OrthogonalQpParams",
    "avoidance_system",
    "joint_limit_bounds",
    "quality",
    "quality_direction",
    "quality_distance",
    "quality_manipulability",
    "sample_directions",
    "sigmoid",
    "solve_g1",
    "solve_g2",
]

TABLE: Final = "controller.strategy.orthogonal_qp"
"""Dotted name of this strategy's configuration table (for error keys)."""
_TINY: Final = 1e-12
"""Below this a norm (or eigenvalue sum) counts as zero."""
_NOT_ALONG_Z: Final = 0.9
"""|z component| of z_c above which base x (not z) seeds the sample basis."""
_MAX_EXPONENT: Final = 700.0
"""Clamp of the sigmoid's exponent, so ``exp`` never overflows."""
_BOUND_CAP: Final = 1e3
"""Largest joint-limit bound magnitude [rad/s] (keeps the box finite)."""
_SCHOENFLIES_ROWS: Final = 5
"""End (exclusive) of rows ``J_r4, J_r5`` in the stacked ``J`` (mode II)."""


# ------------------------------------------------------------ parameters
@dataclass(frozen=True, slots=True)
class OrthogonalQpParams:
    r"""Parameters of :class:`OrthogonalQp`.

    The paper gives ``d_min``, ``samples`` and the cylinder (§V-A); the CLIK
    gains and damping are ``clik_repulsive``'s defaults; the rest is ours
    (the paper gives no values), chosen for the UR5e scenarios.

    Attributes:
        mode: Avoidance mode (I, II, III): which ``J_2`` (module docstring).
        k_ep: Position error gain [1/s] of ``x_1 = x_dot + K e``.
        k_er: Orientation error gain [1/s].
        epsilon: Singular value threshold of the damping.
        lambda_max: Largest damping factor.
        theta_dot_max: Joint speed saturation [rad/s].
        mu: Weighting factor ``mu`` of eqs. 3 and 9 [m^2/rad^2], > 0.
        v_avoid: Speed ``|x_2|`` of the orthogonal avoidance [m/s].
        deviation_max: ``eps_1`` above which ``g_2`` replaces ``g_1``.
        samples: Number of sampled directions ``x_c`` (paper: 12).
        d_min: Distance below which avoidance takes over [m] (paper: 0.25;
            ours is smaller, see Deviations).
        d_full: Distance of full transition ``alpha = 1`` [m], < ``d_min``.
        cylinder_radius: Q_dist cylinder radius ``R`` [m] (paper: 0.1).
        cylinder_length: Q_dist cylinder length ``L`` [m] (paper: 0.25).
        b: Offset ``b`` of eq. 17, > 0.
        sigmoid_a: Shape ``a`` of the sigmoid [1/m], > 0.
        sigmoid_c: Centre ``c`` of the sigmoid [m].
        k_w: Virtual wall gain [1/s] (eq. 18).
        d_slow: Distance below which the speed limit is ``qd_slow`` [m].
        qd_slow: Slow joint speed limit [rad/s].
        k_limit: Joint position limit gain [1/s] of the box (eqs. 11-12).
        memory_jump: Largest joint jump [rad] for which the previous command
            still describes the current motion (Q_dir).
    """

    mode: Mode = field(default=Mode.SIX_DOF, metadata=MODE_FIELD)
    k_ep: float = field(default=10.0, metadata=NON_NEGATIVE)
    k_er: float = field(default=30.0, metadata=NON_NEGATIVE)
    epsilon: float = field(default=1e-3, metadata=POSITIVE)
    lambda_max: float = field(default=1e-3, metadata=NON_NEGATIVE)
    theta_dot_max: float = field(default=math.pi, metadata=POSITIVE)
    mu: float = field(default=1e-3, metadata=POSITIVE)
    v_avoid: float = field(default=0.3, metadata=POSITIVE)
    deviation_max: float = field(default=0.3, metadata=POSITIVE)
    samples: int = 12
    d_min: float = field(default=0.15, metadata=POSITIVE)
    d_full: float = 0.05
    cylinder_radius: float = field(default=0.10, metadata=POSITIVE)
    cylinder_length: float = field(default=0.25, metadata=POSITIVE)
    b: float = field(default=0.1, metadata=POSITIVE)
    sigmoid_a: float = field(default=100.0, metadata=POSITIVE)
    sigmoid_c: float = 0.05
    k_w: float = field(default=5.0, metadata=NON_NEGATIVE)
    d_slow: float = field(default=0.02, metadata=NON_NEGATIVE)
    qd_slow: float = field(default=1.0, metadata=POSITIVE)
    k_limit: float = field(default=10.0, metadata=NON_NEGATIVE)
    memory_jump: float = field(default=0.05, metadata=POSITIVE)

    def __post_init__(self) -> None:
        """Validate the values (the loader has checked their types).

        Raises:
            protocol.process.config.ConfigError: Naming the key at fault.
        """
        check_bounds(self, TABLE)
        if self.samples < 1:
            raise ConfigError(f"{TABLE}.samples", f"must be >= 1, got {self.samples}")
        if not self.d_full < self.d_min:
            raise ConfigError(f"{TABLE}.d_full", f"must be < d_min = {self.d_min}")
        if not self.d_slow < self.d_min:
            raise ConfigError(f"{TABLE}.d_slow", f"must be < d_min = {self.d_min}")


# ------------------------------------------------------------ the equations
def avoidance_system(mode: Mode, jac: Matrix, j_p: Matrix) -> Matrix:
    r"""``J_2`` of the mode: ``J_0p``, ``[J_0p; J_r4; J_r5]`` or ``[J_0p; J_r]``.

    Args:
        mode: The avoidance mode.
        jac: TCP Jacobian ``[J_p; J_r]`` (6, n).
        j_p: Point Jacobian ``J_0p`` of ``p_c`` (3, n).

    Returns:
        ``J_2``, shape (3, n), (5, n) or (6, n); ``x_2`` pads its rows below
        the first three with zeros.
    """
    if mode is Mode.SIX_DOF:
        return j_p
    if mode is Mode.SCHOENFLIES:
        return np.vstack([j_p, jac[3:_SCHOENFLIES_ROWS]])
    return np.vstack([j_p, jac[3:]])


def sample_directions(z_c: Vector, count: int) -> Matrix:
    r"""The sampled ``x_c``: ``count`` unit vectors turning about ``z_c``.

    ``x_c(theta_i) = cos(theta_i) e_1 + sin(theta_i) e_2``, ``theta_i = 2 pi
    i / count``, with ``e_1`` base z (base x if ``z_c`` is nearly vertical)
    made orthogonal to ``z_c`` and ``e_2 = z_c x e_1``: ``[x_c y_c z_c]`` is
    right-handed, and ``theta = 0`` is "up" wherever that is defined.

    Args:
        z_c: Unit collision direction (3,), from ``p_c`` to the obstacle.
        count: Number of samples, >= 1.

    Returns:
        ``x_c`` of every sample, shape (count, 3).
    """
    zx, zy, zz = z_c.tolist()
    # e_1 = seed - (seed . z_c) z_c for seed = e_z (or e_x), normalised.
    if abs(zz) > _NOT_ALONG_Z:
        ax, ay, az = 1.0 - zx * zx, -zx * zy, -zx * zz
    else:
        ax, ay, az = -zz * zx, -zz * zy, 1.0 - zz * zz
    norm = math.sqrt(ax * ax + ay * ay + az * az)
    ax, ay, az = ax / norm, ay / norm, az / norm
    basis = np.array(
        [
            [ax, ay, az],
            [zy * az - zz * ay, zz * ax - zx * az, zx * ay - zy * ax],  # z_c x e_1
        ]
    )
    directions: Matrix = _circle(count) @ basis
    return directions


@lru_cache(maxsize=8)
def _circle(count: int) -> Matrix:
    """Rows ``[cos(theta_i), sin(theta_i)]``, ``theta_i = 2 pi i / count``."""
    theta = 2.0 * math.pi * np.arange(count) / count
    circle: Matrix = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    circle.setflags(write=False)
    return circle


def quality_distance(
    directions: Matrix,
    p_c: Vector,
    points: Matrix,
    radius: float,
    length: float,
) -> Vector:
    r"""Q_dist of every sample (§IV-B), normalised to the largest.

    For direction ``x_c`` the cylinder has its axis from ``p_c`` to ``p_c +
    L x_c`` and radius ``R``. A point ``P`` is inside iff ``0 <= t <= L`` and
    ``|P - p_c|^2 - t^2 <= R^2`` with ``t = x_c . (P - p_c)``; its distance to
    the centre ``p_c + L/2 x_c`` is ``sqrt(|P - p_c|^2 - L t + L^2/4)``.
    ``c_i`` is the smallest over the points inside, ``sqrt(L^2/4 + R^2)`` if
    none; ``Q_dist = c / max(c)`` (all 1 if ``max(c) = 0``).

    Args:
        directions: ``x_c`` (S, 3).
        p_c: Cylinder base on the robot [m] (3,).
        points: Obstacle points [m] (K, 3), base frame.
        radius: ``R`` [m].
        length: ``L`` [m].

    Returns:
        Q_dist in [0, 1], shape (S,).
    """
    empty = math.sqrt(0.25 * length * length + radius * radius)
    if points.shape[0] == 0:
        return np.ones(directions.shape[0])
    rel = points - p_c
    rel2 = np.einsum("kc,kc->k", rel, rel)[None, :]
    t = directions @ rel.T  # (S, K)
    inside = (t >= -_TINY) & (t <= length) & (rel2 - t * t <= radius * radius)
    centre2 = np.maximum(rel2 - length * t + 0.25 * length * length, 0.0)
    c = np.where(inside, np.sqrt(centre2), empty).min(axis=1)
    top = float(c.max())
    if top <= 0.0:
        return np.ones(directions.shape[0])
    q_dist: Vector = c / top
    return q_dist


def quality_manipulability(directions: Matrix, j_p: Matrix) -> tuple[Vector, float]:
    r"""Q_man of every sample (eqs. 13-14) and ``sigma_min^2`` of ``J_p``.

    ``J_p J_p^T = V diag(lambda) V^T`` (ascending); ``v_{c,x} = x_c . v``
    (eq. 13: the x row of ``R_c^T v``); ``Q_man = (lambda_max |x_c . v_max| +
    lambda_mid |x_c . v_mid|) / (lambda_max + lambda_mid)`` (eq. 14), 1 where
    the sum is 0.

    Args:
        directions: ``x_c`` (S, 3).
        j_p: Point Jacobian of ``p_c`` (3, n).

    Returns:
        Q_man in [0, 1] (S,), and the smallest eigenvalue of ``J_p J_p^T``
        (0 if ``n < 3``).
    """
    eigenvalues, vectors = np.linalg.eigh(j_p @ j_p.T)
    lam_mid, lam_max = float(eigenvalues[1]), float(eigenvalues[2])
    lam_mid = max(lam_mid, 0.0)
    smallest = max(float(eigenvalues[0]), 0.0) if j_p.shape[1] >= 3 else 0.0  # noqa: PLR2004
    total = lam_max + lam_mid
    if total <= _TINY:
        return np.ones(directions.shape[0]), smallest
    q_man: Vector = (
        lam_max * np.abs(directions @ vectors[:, 2])
        + lam_mid * np.abs(directions @ vectors[:, 1])
    ) / total
    return q_man, smallest


def quality_direction(directions: Matrix, motion: Vector) -> Vector:
    r"""Q_dir of every sample (eqs. 15-16): ``(x_c . m + 1) / 2``.

    Args:
        directions: ``x_c`` (S, 3).
        motion: Current velocity of ``p_c`` [m/s] (3,), normalised here to
            ``m``; a zero motion gives ``Q_dir = 1/2`` everywhere.

    Returns:
        Q_dir in [0, 1], shape (S,).
    """
    norm = float(np.linalg.norm(motion))
    if norm <= _TINY:
        return np.full(directions.shape[0], 0.5)
    q_dir: Vector = 0.5 * (directions @ (motion / norm) + 1.0)
    return q_dir


def quality(
    q_dist: Vector, q_man: Vector, q_dir: Vector, q_opt: Vector, b: float
) -> Vector:
    """Overall quality of eq. 17: ``Q = Q_dist Q_man (b + Q_dir + Q_opt)``."""
    q: Vector = q_dist * q_man * (b + q_dir + q_opt)
    return q


def sigmoid(x: float, a: float, c: float) -> float:
    """The sigmoid of eq. 19, ``S(x) = 1 / (1 + exp(-a (x - c)))``."""
    exponent = min(max(-a * (x - c), -_MAX_EXPONENT), _MAX_EXPONENT)
    return 1.0 / (1.0 + math.exp(exponent))


def solve_g1(
    j1: Matrix,
    x1: Vector,
    j2: Matrix,
    x2: Matrix,
    *,
    mu: float,
    delta1: float,
    bounds: Bounds | None = None,
) -> tuple[Matrix, Mask]:
    r"""``g_1`` (eqs. 3, 8) for every column of ``x2``: keep the task.

    ``min mu/2 |qd|^2 + 1/2 |x_2 - J_2 qd|^2  s.t.  J_1 qd = x_1``: Hessian
    ``J_2^T J_2 + mu I``, linear term ``-J_2^T x_2``, equality ``J_1 qd =
    x_1`` regularised by ``delta1``.

    Args:
        j1: Task Jacobian ``J_1`` (m1, n).
        x1: Task velocity ``x_1`` (m1,).
        j2: Avoidance Jacobian ``J_2`` (m2, n).
        x2: Avoidance velocities ``x_2``, one per column (m2, S).
        mu: Weighting factor, > 0.
        delta1: Regularisation of the task equality (``lambda^2``), >= 0.
        bounds: Joint-limit box (eqs. 11-12), or ``None``.

    Returns:
        ``qd`` per column (n, S) and feasibility (S,) (bool).

    Raises:
        controller.qp.NoSolutionFound: If the KKT system is singular.
    """
    n = j1.shape[1]
    samples = x2.shape[1]
    objective = Objective(j2.T @ j2 + mu * np.eye(n), -(j2.T @ x2))
    equality = Equality(j1, np.repeat(x1[:, None], samples, axis=1), delta1)
    batch = solve_batch(objective, equality, bounds)
    return batch.x, batch.feasible


def solve_g2(
    j1: Matrix,
    x1: Vector,
    j2: Matrix,
    x2: Matrix,
    *,
    mu: float,
    delta2: float,
    bounds: Bounds | None = None,
) -> tuple[Matrix, Mask]:
    r"""``g_2`` (eqs. 9-10) for every column of ``x2``: give the task up.

    ``min mu/2 |qd|^2 + 1/2 |x_1 - J_1 qd|^2  s.t.  J_2 qd = x_2``: Hessian
    ``J_1^T J_1 + mu I``, linear term ``-J_1^T x_1``, equality ``J_2 qd =
    x_2`` regularised by ``delta2``.

    Args:
        j1: Task Jacobian ``J_1`` (m1, n).
        x1: Task velocity ``x_1`` (m1,).
        j2: Avoidance Jacobian ``J_2`` (m2, n).
        x2: Avoidance velocities, one per column (m2, S).
        mu: Weighting factor, > 0.
        delta2: Regularisation of the avoidance equality, >= 0.
        bounds: Joint-limit box (eqs. 11-12), or ``None``.

    Returns:
        ``qd`` per column (n, S) and feasibility (S,) (bool).

    Raises:
        controller.qp.NoSolutionFound: If the KKT system is singular.
    """
    n = j1.shape[1]
    samples = x2.shape[1]
    linear = np.repeat(-(j1.T @ x1)[:, None], samples, axis=1)
    objective = Objective(j1.T @ j1 + mu * np.eye(n), linear)
    batch = solve_batch(objective, Equality(j2, x2, delta2), bounds)
    return batch.x, batch.feasible


def joint_limit_bounds(model: RobotModel, q: Vector, k_limit: float) -> Bounds:
    r"""The box of eqs. 11-12: ``k_limit (q_min - q) <= qd <= k_limit (q_max - q)``.

    A joint approaches a limit no faster than exponentially with rate
    ``k_limit``, and one beyond a limit must move back. Each bound is capped
    at ``1e3`` rad/s so the box is finite; ``lower < upper`` always holds.

    Args:
        model: Supplies ``q_min``, ``q_max`` [rad] (n,).
        q: Joint positions [rad] (n,).
        k_limit: Gain [1/s], >= 0; 0 disables the box (only the caps).

    Returns:
        The box (n,) each [rad/s].
    """
    lower = np.clip(k_limit * (model.q_min - q), -_BOUND_CAP, _BOUND_CAP)
    upper = np.clip(k_limit * (model.q_max - q), -_BOUND_CAP, _BOUND_CAP)
    if k_limit == 0.0:
        lower, upper = np.full_like(q, -_BOUND_CAP), np.full_like(q, _BOUND_CAP)
    return Bounds(lower, upper)


# ------------------------------------------------------------ the strategy
class OrthogonalQpDiagnostics(NamedTuple):
    """What the last avoidance step chose (for tests and plots).

    Attributes:
        directions: Sampled ``x_c`` (S, 3).
        q: Overall quality ``Q`` of each sample (S,).
        q_dist: Q_dist (S,).
        q_man: Q_man (S,).
        q_dir: Q_dir (S,).
        q_opt: Q_opt (S,).
        keeps_task: Whether ``g_1`` (true) or ``g_2`` solved each sample (S,).
        chosen: Index of the chosen sample, -1 on the fallback.
        s: Sigmoid ``S(d)``.
        alpha: Transition ``alpha(d)``.
        fallback: Whether the virtual-wall fallback was used.
    """

    directions: Matrix
    q: Vector
    q_dist: Vector
    q_man: Vector
    q_dir: Vector
    q_opt: Vector
    keeps_task: Mask
    chosen: int
    s: float
    alpha: float
    fallback: bool


class OrthogonalQp:
    r"""Proximity-servoing avoidance: sampled orthogonal QPs and a virtual wall.

    Per step: the CLIK task ``x_1`` and nominal ``J_1* x_1``; without a
    movable pair closer than ``d_min`` that nominal (saturated) is the
    command. Otherwise the collision frame, ``samples`` avoidance velocities
    ``x_2 = v_avoid x_c``, ``g_1`` and ``g_2`` for all of them in two KKT
    solves (quadprog only where the joint-limit box bites), the qualities of
    eqs. 13-17, the best sample ``qd*``, the transition to the nominal, the
    virtual wall and sigmoid of eqs. 18-20, ``qd_slow`` and saturation.

    Args:
        model: The robot model it runs on (its limits and capsules); each
            step's ``kin.model``.
        params: The parameters (see :class:`OrthogonalQpParams`).
    """

    name: ClassVar[str] = "orthogonal_qp"
    Params: ClassVar[type[OrthogonalQpParams]] = OrthogonalQpParams

    def __init__(
        self, model: RobotModel, params: OrthogonalQpParams | None = None
    ) -> None:
        self.params = params if params is not None else OrthogonalQpParams()
        p = self.params
        self.model = model
        self.joint_speed_limit: Vector = np.minimum(p.theta_dot_max, model.qd_max)
        """Per-joint limit ``min(theta_dot_max, qd_max[i])`` [rad/s], (n,)."""
        self._k = np.array([p.k_ep] * 3 + [p.k_er] * 3)
        self._movable = model.capsule_links > 0
        self._radii = model.capsule_radii
        self._prev_q: Vector | None = None
        self._prev_qd: Vector | None = None
        self._prev_dt = 0.0
        self.last: OrthogonalQpDiagnostics | None = None
        """Diagnostics of the last step that avoided (``None`` before)."""

    def reset(self) -> None:
        """Forget the previous command (the only state between steps)."""
        self._prev_q = None
        self._prev_qd = None
        self.last = None

    def step(
        self,
        kin: KinematicState,
        task: TaskReference,
        scene: DistanceScene,
        dt: float,
    ) -> StepResult:
        r"""One cycle of eqs. 1-20 (module docstring).

        Args:
            kin: Robot state; ``kin.J`` is ``J_1``.
            task: ``P_d, R_d`` and ``x_dot``.
            scene: The obstacle pairs at ``kin.q``.
            dt: Control period [s] (to age the previous command).

        Returns:
            ``qd`` [rad/s] (n,) and diagnostics (``a_v`` is ``alpha``, ``r``
            is ``d_min``).
        """
        p = self.params
        limit = self.joint_speed_limit
        e = task_error(kin.p, kin.R, task.p_d, task.R_d)
        x1 = np.concatenate([task.v_d, task.w_d]) + self._k * e
        qd_raw, lam = dls_solve(kin.J, x1, p.epsilon, p.lambda_max)
        qd_nominal, nominal_scale = saturate(qd_raw, limit)
        index, d, d_min = (
            self._critical(scene) if len(scene) else (-1, math.inf, math.inf)
        )
        if index < 0 or d >= p.d_min:
            capsule, obstacle = (None, None)
            if index >= 0:
                capsule, obstacle = scene.pair_names(index)
            self._remember(kin.q, qd_nominal, dt)
            return StepResult(
                qd=qd_nominal,
                qd_nominal=qd_nominal,
                d_min=d_min,
                critical_capsule=capsule,
                critical_obstacle=obstacle,
                a_v=0.0,
                r=p.d_min if index >= 0 else math.nan,
                damping=lam,
                saturation=nominal_scale,
                e=e,
            )
        pair = scene[index]
        qd, diagnostics = self._avoid(
            kin=kin, scene=scene, pair=pair, d=d, x1=x1, qd_raw=qd_raw, lam=lam
        )
        speed_limit = limit if d >= p.d_slow else np.minimum(limit, p.qd_slow)
        qd, scale = saturate(qd, speed_limit)
        self.last = diagnostics
        self._remember(kin.q, qd, dt)
        return StepResult(
            qd=qd,
            qd_nominal=qd_nominal,
            d_min=d_min,
            critical_capsule=pair.capsule,
            critical_obstacle=pair.obstacle_id,
            a_v=diagnostics.alpha,
            r=p.d_min,
            damping=lam,
            saturation=scale,
            e=e,
        )

    # ------------------------------------------------------------ internals
    def _avoid(
        self,
        *,
        kin: KinematicState,
        scene: DistanceScene,
        pair: DistancePair,
        d: float,
        x1: Vector,
        qd_raw: Vector,
        lam: float,
    ) -> tuple[Vector, OrthogonalQpDiagnostics]:
        """Eqs. 3-20 for the critical pair; never raises, always finite."""
        p = self.params
        z_c = -pair.normal
        j_p = pair.J_p
        j2 = avoidance_system(p.mode, kin.J, j_p)
        rows = j2.shape[0]
        # Eq. 18, the virtual wall, also the fallback.
        wall = np.zeros(rows)
        wall[:3] = pair.normal * (p.k_w * (p.d_min - d))
        qd_wall, _ = dls_solve(j2, wall, p.epsilon, p.lambda_max)
        if not np.isfinite(qd_wall).all():
            qd_wall = np.zeros_like(qd_raw)
        s = sigmoid(d, p.sigmoid_a, p.sigmoid_c)
        alpha = activation(d, p.d_min, p.d_full)
        directions = sample_directions(z_c, p.samples)
        count = directions.shape[0]
        p_c = pair.p_robot - self._radii[pair.capsule_index] * pair.normal
        q_dist = quality_distance(
            directions,
            p_c,
            scene.p_obstacle,
            p.cylinder_radius,
            p.cylinder_length,
        )
        q_man, sigma_p2 = quality_manipulability(directions, j_p)
        q_dir = quality_direction(directions, j_p @ self._current_motion(kin.q, qd_raw))
        x2 = np.zeros((rows, count))
        x2[:3] = p.v_avoid * directions.T
        if rows == 3:  # noqa: PLR2004
            sigma2 = sigma_p2
        elif rows <= j2.shape[1]:
            sigma2 = max(float(np.linalg.eigvalsh(j2 @ j2.T)[0]), 0.0)
        else:
            sigma2 = 0.0
        lam2 = damping_factor(math.sqrt(sigma2), p.epsilon, p.lambda_max)
        bounds = joint_limit_bounds(kin.model, kin.q, p.k_limit)
        try:
            qd1, ok1 = solve_g1(
                kin.J, x1, j2, x2, mu=p.mu, delta1=lam * lam, bounds=bounds
            )
            qd2, ok2 = solve_g2(
                kin.J, x1, j2, x2, mu=p.mu, delta2=lam2 * lam2, bounds=bounds
            )
        except NoSolutionFound:
            return self._fallback(qd_wall, directions, s, alpha)
        eps1 = np.linalg.norm(x2 - j2 @ qd1, axis=0) / p.v_avoid
        eps2 = np.linalg.norm(x1[:, None] - kin.J @ qd2, axis=0) / (
            float(np.linalg.norm(x1)) + p.v_avoid
        )
        keeps_task = ok1 & (eps1 <= p.deviation_max)
        feasible = keeps_task | ok2
        q_opt = np.where(
            keeps_task,
            1.0 - 0.5 * eps1 / p.deviation_max,
            0.5 * (1.0 - np.minimum(eps2, 1.0)),
        )
        q_all = quality(q_dist, q_man, q_dir, q_opt, p.b) * feasible
        if not feasible.any():
            return self._fallback(qd_wall, directions, s, alpha)
        chosen = int(np.argmax(q_all))
        qd_star = qd1[:, chosen] if keeps_task[chosen] else qd2[:, chosen]
        qd = s * (alpha * qd_star + (1.0 - alpha) * qd_raw) + (1.0 - s) * qd_wall
        if not np.isfinite(qd).all():
            return self._fallback(qd_wall, directions, s, alpha)
        return qd, OrthogonalQpDiagnostics(
            directions=directions,
            q=q_all,
            q_dist=q_dist,
            q_man=q_man,
            q_dir=q_dir,
            q_opt=q_opt,
            keeps_task=keeps_task,
            chosen=chosen,
            s=s,
            alpha=alpha,
            fallback=False,
        )

    def _fallback(
        self, qd_wall: Vector, directions: Matrix, s: float, alpha: float
    ) -> tuple[Vector, OrthogonalQpDiagnostics]:
        """The documented safe command: the virtual wall alone."""
        zeros = np.zeros(directions.shape[0])
        return qd_wall, OrthogonalQpDiagnostics(
            directions=directions,
            q=zeros,
            q_dist=zeros,
            q_man=zeros,
            q_dir=zeros,
            q_opt=zeros,
            keeps_task=zeros.astype(bool),
            chosen=-1,
            s=s,
            alpha=alpha,
            fallback=True,
        )

    def _current_motion(self, q: Vector, qd_raw: Vector) -> Vector:
        """The previous command if it still describes the motion, else nominal."""
        prev_q, prev_qd = self._prev_q, self._prev_qd
        if (
            prev_q is None
            or prev_qd is None
            or prev_q.shape != q.shape
            or not np.all(
                np.abs(q - prev_q - prev_qd * self._prev_dt) <= self.params.memory_jump
            )
        ):
            return qd_raw
        return prev_qd

    def _remember(self, q: Vector, qd: Vector, dt: float) -> None:
        self._prev_q = np.array(q, dtype=np.float64)
        self._prev_qd = np.array(qd, dtype=np.float64)
        self._prev_dt = dt

    def _critical(self, scene: DistanceScene) -> tuple[int, float, float]:
        """Closest movable pair: its index (-1 if none) and ``d``, and ``d_min``."""
        count = scene.obstacle_ids.shape[0]
        movable = np.tile(self._movable, count)
        if not movable.any():
            return -1, math.inf, scene.d_min
        masked = np.where(movable, scene.d, np.inf)
        index = int(np.argmin(masked))
        return index, float(scene.d[index]), scene.d_min
