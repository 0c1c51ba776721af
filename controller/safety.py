r"""The safety layer: a minimal-intervention QP between every strategy and the guard.

Every cycle, whatever the strategy commands (``qd_desired``) passes through
:meth:`SafetyLayer.filter`, which returns the joint velocity closest to it
that keeps every constrained distance above ``d_s``, every joint inside its
limits, and every joint speed and acceleration within bounds:

.. code-block:: text

    min_qd  1/2 (qd - qd_desired)^T W (qd - qd_desired)                  (1)
    s.t.    lo <= qd <= hi                                  hard box     (2)
            gradient_p qd + drift_p >= -xi (d_p - d_s) / (d_i - d_s)
                                         for every pair with d_p < d_i   (3)
            +-qd_j >= -xi_j (m_j - rho_s) / (rho_j - rho_s)
                                         for every joint margin m_j < rho_j (4)

References:
    * B. Faverjon, P. Tournassoud, "A local based approach for path planning
      of manipulators with a high number of degrees of freedom", IEEE ICRA
      1987: the velocity damper (3), ``d_dot >= -xi (d - d_s) / (d_i -
      d_s)``.
    * J. Haviland, P. Corke, "NEO: A Novel Expeditious Optimisation Algorithm
      for Reactive Motion Control of Manipulators", IEEE Robotics and
      Automation Letters, 2021: the damper inside a QP, with the
      obstacle's own velocity in ``d_dot`` (our ``drift``), and joint limits
      as dampers (4).
    * ISO/TS 15066:2016, "Robots and robotic devices - Collaborative robots",
      clause 5.5.4 (speed and separation monitoring): the separation-dependent
      speed cap; ISO 10218-1:2011, clause 5.6: the collaborative reduced speed
      of 250 mm/s that the cap's floor is scaled from.
    * D. Goldfarb, A. Idnani, "A numerically stable dual method for solving
      strictly convex quadratic programs", Math. Programming 27:1-33, 1983,
      doi:10.1007/BF02591962: the solver (compiled, :func:`controller.kernels.box_qp`;
      ``quadprog``, the same method, when it reports a breakdown).

The rows: :class:`PairRows`
---------------------------
A constrained distance ``d`` (surface to surface) moves as
``d_dot = gradient qd + drift``. For a robot-obstacle pair
(:func:`rows_from_scene`) ``gradient = normal^T J_p`` (``J_p`` the point
Jacobian of the robot point ``P_r``, :mod:`controller.geometry`) and
``drift = -normal^T v_obstacle``: an obstacle moving toward the arm makes the
arm retreat (NEO's velocity term); the other arms of a cell arrive as capsule
obstacles with their velocity and are treated alike. For a self pair
(:func:`rows_from_self`) both sides are the arm's own:
``gradient = normal^T (J_a - J_b)``, ``drift = 0``.

The damper's gain from the acceleration limits (braking distance)
-----------------------------------------------------------------
On the damper's boundary ``d - d_s`` decays as ``exp(-t xi / (d_i - d_s))``,
so the distance rate it asks for changes at most as fast as
``d_ddot = xi^2 (d - d_s) / (d_i - d_s)^2 <= xi^2 / (d_i - d_s)`` (at
``d = d_i``). Two requirements follow, with ``a_brake`` the deceleration of a
distance the arm is assumed to deliver and ``v_design`` the obstacle speed
the layer is designed for:

* the damper never asks for more than ``a_brake``: ``xi^2 <= a_brake (d_i -
  d_s)``;
* an obstacle entering ``d_i`` at ``v_design`` needs no step in the command
  (the bound at ``d_i`` is ``-xi``): ``xi >= v_design``.

Both hold with ``xi = sqrt(a_brake (d_i - d_s))`` if ``d_i - d_s >=
v_design^2 / a_brake``, the exponential profile's braking distance (twice
the ``v^2 / (2 a)`` of a constant deceleration). So the layer takes
``d_i = max(d_influence, d_s + v_design^2 / a_brake)`` and
``xi = sqrt(a_brake (d_i - d_s))`` (or, with ``xi`` given, ``d_i =
max(d_influence, d_s + xi^2 / a_brake)``), where ``a_brake = brake_lever *
min(qdd_max)``: the deceleration of a point ``brake_lever`` from the axis of
the weakest joint. On the UR5e (40 rad/s^2) that is 8 m/s^2, ``d_i = 0.15``
m and ``xi = 1.02`` m/s; on the iiwa (5.44 rad/s^2) 1.09 m/s^2, ``d_i =
0.25`` m and ``xi = 0.5`` m/s. :attr:`SafetyLayer.d_influence` and
:attr:`SafetyLayer.xi` hold the values in force.

The same argument sizes the joint dampers (4), where the deceleration is
exactly ``qdd_max_j``: ``rho_j = max(joint_influence, rho_s + qd_max_j^2 /
qdd_max_j)``, ``xi_j = sqrt(qdd_max_j (rho_j - rho_s))`` (``>= qd_max_j``),
with ``m_j = q_j - q_min_j`` (row ``+e_j``) or ``q_max_j - q_j`` (row
``-e_j``).

One step: with ``d' = d + dt d_dot`` the first-order prediction, (3) gives
``d' - d_s >= (d - d_s) (1 - xi dt / (d_i - d_s))``: ``d' >= d_s`` whenever
``d >= d_s`` and ``xi dt < d_i - d_s`` (checked at construction; 0.016 on the
UR5e at 500 Hz: a step closes at most 1.6 % of the gap left). The
bound is a *rate* [m/s]; mink's ``CollisionAvoidanceLimit`` bounds the
per-step change by ``gain (d - d_min) / dt``, which grows as ``1 / dt`` (at
500 Hz and its gain 0.85 a step may close 425 times the gap left), so its
damper does not hold before contact. The exact kinematics differ from the
prediction by second-order terms (the point's path curves, the closest point
slides; the obstacle moves as predicted): at most ``(sum_j |qd_j| dt)^2 / 2``
times the arm's reach, 1 m for both robots (the unit tests check it with the
scene builder at ``q + qd dt``). At ``d_s`` the cap holds every joint to
``cap_min``, which makes it 58 um on the UR5e.

The speed cap near obstacles (ISO/TS 15066 in spirit)
-----------------------------------------------------
Speed and separation monitoring keeps the separation above ``S_p = v_r T +
C``: the robot speed allowed grows linearly with the separation beyond the
intrusion margin ``C``. Here, with ``d`` the smallest robot-obstacle
distance (self pairs do not count), every joint obeys ``|qd_j| <=
min(qd_max_j, cap(d))``::

    cap(d) = cap_min + (max(qd_max) - cap_min) * clip(ramp, 0, 1)
    ramp = (d - d_s) / (cap_distance - d_s)

``C = d_s``, and the floor ``cap_min`` keeps a retreat possible at contact
distance. The default floor, 0.9 rad/s, lets a point 0.2 m from an axis
retreat at 0.18 m/s, faster than a 0.15 m/s obstacle: with 0.5 rad/s a
sphere crossing the UR5e's forearm at 0.15 m/s touched it (-46 mm) in a run
beside a CPU hog (``frozen_crossing``); with 0.9 it did not in two
such runs (nor with 1.0 in five). With
``cap_distance = 0.30`` m the UR5e's joints are held to 1.84 rad/s at the
0.137 m where the issue's ``clik_repulsive`` whirl began (base at pi rad/s)
and to 1.22 rad/s at 0.06 m.
A joint cap bounds a point's speed by the cap times the sum of its lever
arms. The cap needs only the closest obstacle pair: :func:`rows_from_scene`
adds it when no pair is within ``d_i`` (a row beyond ``d_i`` carries no
damper).

The box (2): hard, never empty
------------------------------
``[lo_j, hi_j]`` is ``[-v_j, v_j]`` (``v_j = min(qd_max_j, cap)``)
intersected with the acceleration window ``[prev_j - a_j, prev_j + a_j]``,
``a_j = qdd_max_j dt`` (shrunk by ``1e-12`` relative, so that
:class:`~controller.command_guard.CommandGuard` lets the result through
unchanged). When the cap is below what one step can reach (the cap fell as
an obstacle came near), the window does not meet ``[-v_j, v_j]`` and the box
is the window's end nearest to it: the joint decelerates at ``qdd_max_j`` and
reaches the cap as fast as physics allows. ``prev`` is the previous command,
clipped to ``+-qd_max``.

Solving
-------
1. **Fast path.** If ``qd_desired`` already satisfies the exact box (the
   guard's own test) and every damper, it is returned unchanged, no solver.
2. **Hard QP.** Otherwise (1)-(4) by ``quadprog``; joints whose box is a
   point are fixed and eliminated first.
3. **Infeasible** (the hard QP has no solution: an obstacle closes faster
   than the arm can retreat within its limits): every damper row gets a slack
   ``s_p >= 0`` (``row + s_p >= bound``) with the cost ``slack_weight / 2
   |s|^2`` added to (1), the box staying hard: the least-violating command
   (its distance to ``qd_desired`` is worth ``1 / slack_weight`` of the
   violation), which decelerates within the acceleration bound. The cycle and
   the episode (a run of infeasible cycles) are counted.

Weights ``W`` are ``diag(joint_weights)`` (identity by default). Units: rows of
(3) are in m/s, rows of (4) in rad/s; their slacks share ``slack_weight``.

Pure: numpy and ``quadprog``, no I/O, no clock; the caller logs from
:class:`SafetyResult` and the counters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final, NamedTuple

import numpy as np
import numpy.typing as npt
import quadprog

from controller import kernel_codes, native
from controller.arrays import BoolArray, IndexArray, Matrix, Vector
from controller.geometry import DistanceScene, StaleSceneError
from controller.self_collision import SelfCollision, SelfDistanceScene
from protocol.process.config import ConfigError
from protocol.rtde import command_channel as cc

__all__ = [
    "CAP_LOOKAHEAD_PERIODS",
    "TABLE",
    "PairRows",
    "SafetyLayer",
    "SafetyParams",
    "SafetyResult",
    "rows_from_scene",
    "rows_from_self",
    "stack",
]

TABLE: Final = "controller.safety"
"""Configuration table of :class:`SafetyParams` (the prefix of its errors' keys)."""
_GUARD_MARGIN: Final = 1e-12
"""Relative shrink of the acceleration window, against the guard's rounding."""
CAP_LOOKAHEAD_PERIODS: Final = 1 + cc.DEFAULT_WATCHDOG_CYCLES
"""Periods ahead the speed cap is evaluated (:meth:`SafetyLayer.cap_distance_ahead`):
the one the command acts over and every period the robot goes on with it when no
new command comes (the program's watchdog, ``DEFAULT_WATCHDOG_CYCLES``, then
decelerates the arm): a late or missing command does not outrun the cap."""
_ACTIVE_TOL: Final = 1e-9
"""A damper row within this of its bound [m/s or rad/s] counts as active."""
_CHECK_TOL: Final = 1e-9
"""A hard-QP solution violating a damper by more than this is not trusted."""

_NO_BASIS: Final = np.zeros((12, 0))
"""The point-rate basis where there are no rows (never read)."""
_NO_OBSTACLE_PAIRS: Final = (
    np.zeros(0), np.zeros(0), np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)),
    np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=np.intp),
    np.zeros((0, 3)), np.zeros(0, dtype=np.intp),
    False, np.zeros(0, dtype=np.bool_), np.zeros((0, 3)),
)  # fmt: skip
"""``kernels.layer_cycle``'s scene arguments for a scene of no pairs (less the
basis, ``d_influence`` and the drift offset)."""
_NO_SELF_PAIRS: Final = (
    np.zeros((0, 3)),
    np.zeros((0, 5), dtype=np.intp),
    np.zeros((0, 5)),
)
"""``kernels.layer_cycle``'s self-pair arguments for a cycle without them."""


def _obstacle_row_inputs(
    scene: DistanceScene, basis: Matrix, d_influence: float, drift_offset: float
) -> tuple[object, ...]:
    """The inputs of ``kernels.obstacle_rows`` for ``scene``, in its order.

    A scene of no pairs gets empty arrays (it places no segments).
    """
    if not scene.d.size:
        empty = _NO_OBSTACLE_PAIRS
        return (*empty[:10], basis, d_influence, *empty[10:], drift_offset)
    seg = scene.segments
    explicit, normals = scene.explicit_normals()
    return (
        scene.d, scene.x, scene.t, scene.reference_points, scene.reference_axes,
        seg.p0, seg.d_l, seg.link, scene.obstacle_velocity, scene.obstacle_ids,
        basis, d_influence, explicit.size > 0, explicit, normals, drift_offset,
    )  # fmt: skip


class _RowBuffers(NamedTuple):
    """:meth:`SafetyLayer.filter_scene`'s outputs, kept from cycle to cycle."""

    gradient: Matrix
    values: Matrix
    """Per row ``(d, drift)``."""
    ids: IndexArray
    """Per row ``(obstacle, capsule)``."""
    capped: BoolArray
    result: Vector
    """``(d_self, cap, d_min, slack_max)``."""

    @classmethod
    def of(cls, rows: int, n: int) -> _RowBuffers:
        return cls(
            np.zeros((rows, n)),
            np.zeros((rows, 2)),
            np.zeros((rows, 2), dtype=np.intp),
            np.zeros(rows, dtype=np.bool_),
            np.zeros(4),
        )


@dataclass(frozen=True, slots=True)
class SafetyParams:
    r"""Parameters of the safety layer (module docstring for the derivations).

    Attributes:
        d_safe: ``d_s`` [m]: the surface-to-surface distance the layer keeps.
        d_influence: ``d_i`` asked for [m]: pairs closer than this are
            constrained by a damper; the layer enlarges it to the braking
            distance if needed (:attr:`SafetyLayer.d_influence`).
        xi: Damper gain ``xi`` [m/s]: the approach speed allowed at ``d_i``;
            ``None``: ``sqrt(a_brake (d_i - d_s))``, the largest gain whose
            damper never asks for more than ``a_brake``.
        design_speed: ``v_design`` [m/s]: obstacle speed that, entering
            ``d_i``, needs no step in the command (sizes ``d_i`` when ``xi``
            is ``None``).
        brake_lever: Lever arm [m] of the assumed braking point about the
            weakest joint: ``a_brake = brake_lever * min(qdd_max)`` [m/s^2].
        joint_margin: ``rho_s`` [rad]: distance to a joint limit the joint
            damper keeps.
        joint_influence: ``rho_i`` asked for [rad]: joint margins below this
            are damped (enlarged per joint to its braking distance).
        cap_distance: [m] below this robot-obstacle distance the joint speed
            cap applies; ``> d_safe``.
        cap_min: [rad/s] the joint speed cap at ``d <= d_safe``; it grows
            linearly to ``max(qd_max)`` at ``cap_distance``.
        slack_weight: Weight of ``1/2 |s|^2`` (slack [m/s]) against ``1/2
            |qd - qd_desired|^2_W`` ([rad/s]) in an infeasible cycle.
        joint_weights: Diagonal of ``W`` (one per joint, > 0), or ``None``
            for the identity.
    """

    d_safe: float = 0.02
    d_influence: float = 0.15
    xi: float | None = None
    design_speed: float = 0.5
    brake_lever: float = 0.2
    joint_margin: float = 0.05
    joint_influence: float = 0.3
    cap_distance: float = 0.30
    cap_min: float = 0.9
    slack_weight: float = 1e6
    joint_weights: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        """Validate.

        Raises:
            ConfigError: Naming ``controller.safety.<field>``.
        """
        for name in (
            "d_safe",
            "d_influence",
            "design_speed",
            "brake_lever",
            "joint_margin",
            "joint_influence",
            "cap_distance",
            "cap_min",
            "slack_weight",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(
                    f"{TABLE}.{name}", f"must be finite and > 0, got {value!r}"
                )
        if self.xi is not None and not (math.isfinite(self.xi) and self.xi > 0.0):
            raise ConfigError(f"{TABLE}.xi", f"must be finite and > 0, got {self.xi!r}")
        if not self.d_influence > self.d_safe:
            raise ConfigError(f"{TABLE}.d_influence", "must be > d_safe")
        if not self.cap_distance > self.d_safe:
            raise ConfigError(f"{TABLE}.cap_distance", "must be > d_safe")
        if not self.joint_influence > self.joint_margin:
            raise ConfigError(f"{TABLE}.joint_influence", "must be > joint_margin")
        if self.joint_weights is not None and not all(
            math.isfinite(w) and w > 0.0 for w in self.joint_weights
        ):
            raise ConfigError(f"{TABLE}.joint_weights", "must all be finite and > 0")


class PairRows(NamedTuple):
    r"""Linearised distances the layer constrains: ``d_dot = gradient @ qd + drift``.

    Attributes:
        d: Surface distances [m], shape (P,).
        gradient: ``dd/dq`` [m/rad], shape (P, n): ``normal^T J_p`` for a
            robot-obstacle pair, ``normal^T (J_a - J_b)`` for a self pair.
        drift: The other side's contribution [m/s], shape (P,):
            ``-normal^T v_obstacle``; 0 for self pairs.
        obstacle: Feed id of the obstacle (``>= 0``), or
            :func:`~controller.self_collision.self_obstacle_id` of the other
            capsule for a self pair (``<= -2``), shape (P,) (diagnostics).
        capsule: Capsule index on the robot side (``a`` of a self pair), (P,).
        capped: Whether the row's distance sets the speed cap (robot-obstacle
            pairs, including other arms; not self pairs), shape (P,).
    """

    d: Vector
    gradient: Matrix
    drift: Vector
    obstacle: IndexArray
    capsule: IndexArray
    capped: BoolArray

    @classmethod
    def empty(cls, n: int) -> PairRows:
        """No rows, for an arm of ``n`` joints."""
        return cls(
            d=np.zeros(0),
            gradient=np.zeros((0, n)),
            drift=np.zeros(0),
            obstacle=np.zeros(0, dtype=np.intp),
            capsule=np.zeros(0, dtype=np.intp),
            capped=np.zeros(0, dtype=np.bool_),
        )


def rows_from_scene(scene: DistanceScene, d_influence: float) -> PairRows:
    """The robot-obstacle pairs closer than ``d_influence``, as rows.

    For each such pair ``d``, the gradient ``normal^T J_p`` and the drift
    ``-normal^T v_obstacle``. When no pair is that close, the closest pair of
    the scene is the one row: it sets the speed cap (which reaches beyond
    ``d_i``) and carries no damper. :func:`layer_rows` without self pairs.

    Args:
        scene: The obstacle scene at the model's current ``q``.
        d_influence: Pairs with ``d < d_influence`` [m] are kept; pass
            :attr:`SafetyLayer.d_influence` (the value in force).

    Returns:
        The rows, obstacle-major as in the scene; ``capped`` all true; none
        for a scene without obstacles.

    Raises:
        StaleSceneError: If the model moved on since the scene was computed.
    """
    return layer_rows(scene, d_influence)[0]


def layer_rows(
    scene: DistanceScene,
    d_influence: float,
    own: SelfCollision | None = None,
    *,
    drift_offset: float = 0.0,
) -> tuple[PairRows, float]:
    """The layer's rows of one cycle: obstacle pairs, then self pairs.

    Obstacle pairs as :func:`rows_from_scene` says; self pairs (``own``) as
    :func:`rows_from_self` on ``own.scene()``; each in one compiled pass
    (:mod:`controller.kernels`, the same numbers to rounding), written into
    one set of arrays so that nothing is stacked afterwards.

    Args:
        scene: The obstacle scene at the model's current ``q``.
        d_influence: Pairs with ``d < d_influence`` [m] are kept.
        own: The arm's self pairs, measured at the same ``q`` (None: none).
        drift_offset: Added to every obstacle row's drift [m/s]: ``-bound``
            while the data is stale (the inflated surfaces approach).

    Returns:
        The rows, and the least self-pair distance [m] (``inf`` without
        ``own`` or without pairs).

    Raises:
        StaleSceneError: If the model moved on since the scene was computed.
    """
    model = scene.model
    if model.generation != scene.generation:
        raise StaleSceneError(scene.generation, model.generation)
    pairs = own.constants if own is not None else None
    size = scene.d.size + (pairs.a.size if pairs is not None else 0)
    if not size:
        return PairRows.empty(model.n), math.inf
    d = np.empty(size)
    gradient = np.empty((size, model.n))
    drift = np.empty(size)
    obstacle = np.empty(size, dtype=np.intp)
    capsule = np.empty(size, dtype=np.intp)
    capped = np.empty(size, dtype=np.bool_)
    basis = model.point_rate_basis()
    count = 0
    if scene.d.size:
        count = native.obstacle_rows(
            *_obstacle_row_inputs(scene, basis, d_influence, drift_offset),
            d, gradient, drift, obstacle, capsule, capped,
        )  # fmt: skip
    d_self = math.inf
    if pairs is not None and pairs.a.size:
        ends = model.capsule_segments().ends
        written, d_self = native.self_pairs(
            ends, pairs.a, pairs.b, pairs.link_a, pairs.link_b, pairs.l2_a,
            pairs.l2_b, pairs.inv_l2_a, pairs.inv_l2_b, pairs.radius_sum,
            pairs.partner_ids, basis, d_influence, d[count:], gradient[count:],
            drift[count:], obstacle[count:], capsule[count:], capped[count:],
        )  # fmt: skip
        count += written
    rows = PairRows(
        d[:count], gradient[:count], drift[:count], obstacle[:count],
        capsule[:count], capped[:count],
    )  # fmt: skip
    return rows, d_self


def rows_from_self(scene: SelfDistanceScene, d_influence: float) -> PairRows:
    """The self pairs closer than ``d_influence``, as rows (both sides move).

    Args:
        scene: The self scene at the model's current ``q``.
        d_influence: Pairs with ``d < d_influence`` [m] are kept; pass
            :attr:`SafetyLayer.d_influence` (self pairs carry a damper but
            do not set the cap, so farther rows would only cost).

    Returns:
        The rows; ``drift`` zero, ``capped`` all false.

    Raises:
        StaleSceneError: If the model moved on since the scene was computed.
    """
    index = np.flatnonzero(scene.d < d_influence)
    if not index.size:
        return PairRows.empty(scene.model.n)
    return PairRows(
        d=scene.d[index],
        gradient=scene.gradient_rows(index),
        drift=np.zeros(index.size),
        obstacle=scene.partner_ids[index],
        capsule=scene.a[index],
        capped=np.zeros(index.size, dtype=np.bool_),
    )


def stack(*rows: PairRows) -> PairRows:
    """Concatenate row sets (e.g. obstacle and self rows) into one.

    Raises:
        ValueError: Without any row set, or with different joint counts.
    """
    if not rows:
        msg = "stack needs at least one PairRows (PairRows.empty(n) for none)"
        raise ValueError(msg)
    if len(rows) == 1:
        return rows[0]
    widths = {r.gradient.shape[1] for r in rows}
    if len(widths) != 1:
        msg = f"rows of different joint counts: {sorted(widths)}"
        raise ValueError(msg)
    return PairRows(
        d=np.concatenate([r.d for r in rows]),
        gradient=np.concatenate([r.gradient for r in rows], axis=0),
        drift=np.concatenate([r.drift for r in rows]),
        obstacle=np.concatenate([r.obstacle for r in rows]),
        capsule=np.concatenate([r.capsule for r in rows]),
        capped=np.concatenate([r.capped for r in rows]),
    )


class SafetyResult(NamedTuple):
    """What the layer did to one command.

    Attributes:
        qd: The command to send [rad/s], shape (n,) (a new array).
        modified: False: the strategy's command came back unchanged (bit for
            bit, no solver ran).
        infeasible: The dampers could not all hold within the box: slack was
            needed (the least-violating command).
        slack_max: Largest damper violation accepted [m/s or rad/s]; 0 when
            feasible.
        active: Damper rows (pairs and joint limits) at their bound at the
            solution.
        speed_cap: The near-obstacle joint speed cap in force [rad/s]
            (``max(qd_max)`` when none).
        d_min: Smallest distance over the rows given [m] (``inf`` if none).
    """

    qd: Vector
    modified: bool
    infeasible: bool
    slack_max: float
    active: int
    speed_cap: float
    d_min: float


class _Problem(NamedTuple):
    """The damper rows of one cycle: ``A qd >= b``."""

    A: Matrix
    b: Vector


class SafetyLayer:
    r"""The per-cycle filter (module docstring); holds limits and counters.

    Args:
        qd_max: Joint speed limits [rad/s], shape (n,), > 0.
        qdd_max: Joint acceleration limits [rad/s^2], shape (n,), > 0.
        q_min: Lower joint position limits [rad], shape (n,).
        q_max: Upper joint position limits [rad], shape (n,), > ``q_min``.
        dt: Control period [s], > 0.
        params: The parameters; ``None`` for the defaults.

    Attributes:
        params: The parameters as given.
        qd_max: Joint speed limits [rad/s], shape (n,) (likewise ``qdd_max``
            [rad/s^2], ``q_min`` and ``q_max`` [rad]).
        n: Number of joints.
        dt: Control period [s].
        d_safe: ``d_s`` [m].
        d_influence: ``d_i`` in force [m] (>= ``params.d_influence``).
        xi: Damper gain in force [m/s].
        a_brake: Assumed distance deceleration [m/s^2].
        joint_influence: ``rho_j`` in force per joint [rad], shape (n,).
        joint_xi: ``xi_j`` per joint [rad/s], shape (n,).
        cycles: Calls of :meth:`filter`.
        modified_cycles: Cycles whose command was changed.
        infeasible_cycles: Cycles that needed slack.
        infeasible_episodes: Runs of consecutive infeasible cycles.
        capped_cycles: Cycles with a speed cap below ``max(qd_max)``.
        solver_fallbacks: QPs the compiled solver handed to quadprog
            (a numerically dependent row).
        slack_max: Largest slack accepted so far [m/s or rad/s].

    Raises:
        ValueError: On inconsistent limits, or a gain whose one-step
            prediction would overshoot (``xi dt >= d_i - d_s``).
    """

    def __init__(  # noqa: PLR0917 (the limits, as CommandGuard takes them)
        self,
        qd_max: npt.ArrayLike,
        qdd_max: npt.ArrayLike,
        q_min: npt.ArrayLike,
        q_max: npt.ArrayLike,
        dt: float,
        params: SafetyParams | None = None,
    ) -> None:
        p = params if params is not None else SafetyParams()
        self.params = p
        self.qd_max: Vector = np.array(qd_max, dtype=np.float64)
        self.qdd_max: Vector = np.array(qdd_max, dtype=np.float64)
        self.q_min: Vector = np.array(q_min, dtype=np.float64)
        self.q_max: Vector = np.array(q_max, dtype=np.float64)
        n = self.qd_max.shape[0]
        shapes = {a.shape for a in (self.qd_max, self.qdd_max, self.q_min, self.q_max)}
        if shapes != {(n,)} or n == 0:
            msg = f"limits must share one shape (n,), got {sorted(shapes)}"
            raise ValueError(msg)
        if not (np.all(self.qd_max > 0) and np.all(self.qdd_max > 0) and dt > 0):
            msg = "qd_max, qdd_max and dt must be > 0"
            raise ValueError(msg)
        if not np.all(self.q_max > self.q_min):
            msg = "q_max must exceed q_min"
            raise ValueError(msg)
        weights = np.ones(n) if p.joint_weights is None else np.array(p.joint_weights)
        if weights.shape != (n,):
            msg = f"joint_weights needs {n} values, got {weights.shape[0]}"
            raise ValueError(msg)
        self.n = n
        self.dt = float(dt)
        self._weights = weights
        self._unit_weights = bool(np.all(weights == 1.0))
        self._hessian = np.diag(weights)
        self._dqd: Vector = self.qdd_max * self.dt
        self.cap_horizon_s = CAP_LOOKAHEAD_PERIODS * self.dt
        """How far ahead the speed cap looks [s] (:meth:`cap_distance_ahead`)."""
        self._dqd_inner: Vector = self._dqd * (1.0 - _GUARD_MARGIN)
        # Braking: module docstring, "The damper's gain".
        self.d_safe = p.d_safe
        self.a_brake = p.brake_lever * float(self.qdd_max.min())
        approach = p.design_speed if p.xi is None else p.xi
        self.d_influence = max(p.d_influence, p.d_safe + approach**2 / self.a_brake)
        self.xi = (
            math.sqrt(self.a_brake * (self.d_influence - p.d_safe))
            if p.xi is None
            else p.xi
        )
        span = self.d_influence - p.d_safe
        if not self.xi * self.dt < span:
            msg = (
                f"xi dt = {self.xi * self.dt:.4g} m must be below d_i - d_s = "
                f"{span:.4g} m, or one step may overshoot d_s"
            )
            raise ValueError(msg)
        self._gain = self.xi / span
        self.joint_influence: Vector = np.maximum(
            p.joint_influence, p.joint_margin + self.qd_max**2 / self.qdd_max
        )
        self.joint_xi: Vector = np.sqrt(
            self.qdd_max * (self.joint_influence - p.joint_margin)
        )
        self._joint_gain: Vector = self.joint_xi / (
            self.joint_influence - p.joint_margin
        )
        self._cap_top = float(self.qd_max.max())
        # A floor above the fastest joint's limit caps nothing.
        self._cap_floor = min(p.cap_min, self._cap_top)
        self._cap_slope = (self._cap_top - self._cap_floor) / (
            p.cap_distance - p.d_safe
        )
        self._gain_d_safe = self._gain * p.d_safe
        self._q_mid: Vector = 0.5 * (self.q_min + self.q_max)
        self._q_free: Vector = 0.5 * (self.q_max - self.q_min) - self.joint_influence
        self._eye = np.eye(n)
        self._buffers: dict[int, tuple[Matrix, Vector]] = {}
        # The constants of kernels.layer_filter, in its JOINT_ROWS and SCALARS
        # order.
        joint_rows = {
            "qd_max": self.qd_max,
            "dqd": self._dqd,
            "dqd_inner": self._dqd_inner,
            "q_mid": self._q_mid,
            "q_free": self._q_free,
            "q_min": self.q_min,
            "q_max": self.q_max,
            "joint_influence": self.joint_influence,
            "joint_gain": self._joint_gain,
            "weights": self._weights,
        }
        self._joints: Matrix = np.array(
            [joint_rows[k] for k in kernel_codes.JOINT_ROWS]
        )
        scalars = {
            "d_influence": self.d_influence,
            "gain": self._gain,
            "gain_d_safe": self._gain_d_safe,
            "joint_margin": p.joint_margin,
            "cap_distance": p.cap_distance,
            "active_tol": _ACTIVE_TOL,
            "check_tol": _CHECK_TOL,
            "cap_top": self._cap_top,
            "cap_floor": self._cap_floor,
            "cap_slope": self._cap_slope,
            "d_safe": p.d_safe,
            "slack_weight": p.slack_weight,
            "cap_horizon_s": self.cap_horizon_s,
        }
        self._scalars: Vector = np.array([scalars[k] for k in kernel_codes.SCALARS])
        self._rows_buffers = _RowBuffers.of(16, self.n)
        self.cycles = 0
        self.modified_cycles = 0
        self.infeasible_cycles = 0
        self.infeasible_episodes = 0
        self.capped_cycles = 0
        self.solver_fallbacks = 0
        self.slack_max = 0.0
        self._was_infeasible = False

    # ------------------------------------------------------------ parts
    def speed_cap(self, d: float) -> float:
        """The joint speed cap [rad/s] at robot-obstacle distance ``d`` [m].

        ``cap_min`` at ``d <= d_s``, linear up to ``max(qd_max)`` at
        ``cap_distance`` and beyond (module docstring). :meth:`filter`
        evaluates it :data:`CAP_LOOKAHEAD_PERIODS` ahead
        (:meth:`cap_distance_ahead`).
        """
        p = self.params
        if d >= p.cap_distance:
            return self._cap_top
        if d <= p.d_safe:
            return self._cap_floor
        return self._cap_floor + self._cap_slope * (d - p.d_safe)

    def cap_distance_ahead(self, rows: PairRows, qd_previous: npt.ArrayLike) -> float:
        """The distance the speed cap is evaluated at [m]: the watchdog window ahead.

        ``min`` over the capping rows of ``d + h min(0, g . qd_previous +
        drift)``, ``h`` = :attr:`cap_horizon_s` (:data:`CAP_LOOKAHEAD_PERIODS`
        periods): where each pair will be after ``h`` at the previous
        command's rate (an opening pair at its distance now). The command
        decided now is what the arm moves at over the next period, and the
        robot goes on with it for as many periods as its watchdog allows when
        the next command is late or lost (a stalled cycle, a skipped state);
        capped at this distance, the joint speeds the robot reports stay
        within the cap at the clearance it has over that whole window (the
        command differs from the previous one by at most ``qdd_max dt``, a
        second-order term). ``inf`` without capping rows.
        """
        previous = np.asarray(qd_previous, dtype=np.float64)
        capped = rows.capped
        if not capped.any():
            return math.inf
        rate = rows.gradient[capped] @ previous + rows.drift[capped]
        return float(
            (rows.d[capped] + self.cap_horizon_s * np.minimum(rate, 0.0)).min()
        )

    def speed_cap_law(self) -> dict[str, float]:
        """The speed cap's parameters, as a run's summary reports them.

        Returns:
            ``d_safe`` and ``cap_distance`` [m], ``cap_min`` (the floor in
            force) and ``cap_top`` [rad/s]: :meth:`speed_cap` in numbers.
        """
        p = self.params
        return {
            "d_safe": p.d_safe,
            "cap_min": self._cap_floor,
            "cap_distance": p.cap_distance,
            "cap_top": self._cap_top,
        }

    # ------------------------------------------------------------ filter
    def filter(
        self,
        q: npt.ArrayLike,
        qd_desired: npt.ArrayLike,
        qd_previous: npt.ArrayLike,
        rows: PairRows,
        *,
        probe: bool = False,
    ) -> SafetyResult:
        """The command closest to ``qd_desired`` that keeps every constraint.

        Args:
            q: Measured joint positions [rad], shape (n,).
            qd_desired: The strategy's command [rad/s], shape (n,), finite.
            qd_previous: The previous command sent (the guard's
                ``previous``) [rad/s], shape (n,).
            rows: The pairs at ``q`` (:func:`rows_from_scene` and
                :func:`rows_from_self` with :attr:`d_influence`,
                :func:`stack`); rows at or beyond ``d_influence`` only set
                the cap.
            probe: A what-if call (the blocked test asks whether the
                strategy's own command would get through): nothing is
                counted and the infeasible episode goes on untouched.

        Returns:
            The command and what the layer did.

        Raises:
            ValueError: On a shape mismatch or a non-finite input.
        """
        if probe:
            saved = self._counts()
            try:
                return self.filter(q, qd_desired, qd_previous, rows)
            finally:
                self._restore(saved)
        self.cycles += 1
        q_now = np.asarray(q, dtype=np.float64)
        desired = np.asarray(qd_desired, dtype=np.float64)
        previous = np.asarray(qd_previous, dtype=np.float64)
        n = self.n
        if (
            q_now.shape != (n,)
            or desired.shape != (n,)
            or previous.shape != (n,)
            or rows.gradient.shape[1:] != (n,)
        ):
            msg = f"q, qd_desired, qd_previous must be ({n},), rows (P, {n})"
            raise ValueError(msg)
        # The whole filter compiled (kernels.layer_filter): the fast path (the
        # cap, the guard's exact tests, every damper); else the box and the
        # damper rows, the QP with hard dampers, else the least-violating
        # command. Non-finite values fail every test of the fast path and are
        # refused on the way to the solver.
        qd: Vector = np.empty(n)
        status, active, cap, d_min, slack_max = native.layer_filter(
            q_now, desired, previous, rows.d, rows.gradient, rows.drift,
            rows.capped, self._joints, self._scalars, qd,
        )  # fmt: skip
        return self._outcome(
            status, qd, active, cap, d_min, slack_max, q_now, desired, previous, rows
        )

    def filter_scene(  # noqa: PLR0917 (the cycle's inputs, as filter takes them)
        self,
        q: npt.ArrayLike,
        qd_desired: npt.ArrayLike,
        qd_previous: npt.ArrayLike,
        scene: DistanceScene,
        own: SelfCollision | None = None,
        drift_offset: float = 0.0,
    ) -> tuple[SafetyResult, PairRows, float]:
        """:func:`layer_rows` and :meth:`filter` of one cycle, in one compiled call.

        The same numbers, to the bit, as ``rows, d_self = layer_rows(scene,
        self.d_influence, own, drift_offset=drift_offset)`` followed by
        ``self.filter(q, qd_desired, qd_previous, rows)``
        (``kernels.layer_cycle``): the controller's cycle, without the rows'
        arrays crossing into Python between the two.

        Args:
            q: As :meth:`filter` [rad].
            qd_desired: As :meth:`filter` [rad/s].
            qd_previous: As :meth:`filter` [rad/s].
            scene: The obstacle scene at the model's current ``q``.
            own: The arm's self pairs, measured this cycle (None: none).
            drift_offset: As :func:`layer_rows`.

        Returns:
            The result, the rows (views of buffers this layer reuses: valid
            until its next call of this method) and the least self-pair
            distance [m] (``inf`` without ``own`` or without pairs).

        Raises:
            ValueError: On a shape mismatch or a non-finite input.
            StaleSceneError: If the model moved on since the scene was computed.
        """
        model = scene.model
        if model.generation != scene.generation:
            raise StaleSceneError(scene.generation, model.generation)
        self.cycles += 1
        q_now = np.asarray(q, dtype=np.float64)
        desired = np.asarray(qd_desired, dtype=np.float64)
        previous = np.asarray(qd_previous, dtype=np.float64)
        n = self.n
        if q_now.shape != (n,) or desired.shape != (n,) or previous.shape != (n,):
            msg = f"q, qd_desired, qd_previous must be ({n},)"
            raise ValueError(msg)
        pairs = own.constants if own is not None else None
        size = scene.d.size + (pairs.a.size if pairs is not None else 0)
        buffers = self._rows_buffers
        if buffers[0].shape[0] < size or buffers[0].shape[1] != model.n:
            buffers = self._rows_buffers = _RowBuffers.of(max(size, 16), model.n)
        basis = model.point_rate_basis() if size else _NO_BASIS
        obstacle_pairs = _obstacle_row_inputs(
            scene, basis, self.d_influence, drift_offset
        )
        self_pairs = (
            (model.capsule_segments().ends, pairs.packed_index, pairs.packed_values)
            if pairs is not None and pairs.a.size
            else _NO_SELF_PAIRS
        )
        gradient, values, ids, capped, result = buffers
        qd: Vector = np.empty(n)
        count, status, active = native.layer_cycle(
            *obstacle_pairs, *self_pairs, q_now, desired, previous, self._joints,
            self._scalars, gradient, values, ids, capped, qd, result,
        )  # fmt: skip
        d_self, cap, d_min, slack_max = result.tolist()
        rows = PairRows(
            values[:count, 0], gradient[:count], values[:count, 1],
            ids[:count, 0], ids[:count, 1], capped[:count],
        )  # fmt: skip
        safe = self._outcome(
            status, qd, active, cap, d_min, slack_max, q_now, desired, previous, rows
        )
        return safe, rows, d_self

    def _outcome(  # noqa: PLR0917 (the kernel's results, positional as they come)
        self,
        status: int,
        qd: Vector,
        active: int,
        cap: float,
        d_min: float,
        slack_max: float,
        q_now: Vector,
        desired: Vector,
        previous: Vector,
        rows: PairRows,
    ) -> SafetyResult:
        """The counts and the result of a cycle whose filter status is ``status``."""
        if cap < self._cap_top:
            self.capped_cycles += 1
        if status == kernel_codes.FILTER_UNCHANGED:
            self._was_infeasible = False
            return SafetyResult(qd, False, False, 0.0, active, cap, d_min)
        if status == kernel_codes.FILTER_NONFINITE_COMMAND:
            msg = "qd_desired and qd_previous must be finite"
            raise ValueError(msg)
        if status == kernel_codes.FILTER_NONFINITE_Q:
            msg = "q must be finite"
            raise ValueError(msg)
        self.modified_cycles += 1
        if status == kernel_codes.FILTER_FALLBACK:
            self.solver_fallbacks += 1
            qd, infeasible, slack_max, active = self._filter_quadprog(
                q_now, desired, previous, rows, cap
            )
        else:
            infeasible = status == kernel_codes.FILTER_SLACK
        if infeasible:
            self.infeasible_cycles += 1
            if not self._was_infeasible:
                self.infeasible_episodes += 1
            self.slack_max = max(self.slack_max, slack_max)
        self._was_infeasible = infeasible
        return SafetyResult(qd, True, infeasible, slack_max, active, cap, d_min)

    def _counts(self) -> tuple[int, int, int, int, int, int, float, bool]:
        return (
            self.cycles, self.capped_cycles, self.modified_cycles,
            self.solver_fallbacks, self.infeasible_cycles, self.infeasible_episodes,
            self.slack_max, self._was_infeasible,
        )  # fmt: skip

    def _restore(
        self, counts: tuple[int, int, int, int, int, int, float, bool]
    ) -> None:
        (
            self.cycles, self.capped_cycles, self.modified_cycles,
            self.solver_fallbacks, self.infeasible_cycles, self.infeasible_episodes,
            self.slack_max, self._was_infeasible,
        ) = counts  # fmt: skip

    def _filter_quadprog(
        self, q: Vector, desired: Vector, previous: Vector, rows: PairRows, cap: float
    ) -> tuple[Vector, bool, float, int]:
        """The QP part of :meth:`filter` by quadprog (the compiled solver broke down).

        Returns:
            ``(qd, infeasible, slack_max, active)``.
        """
        n = self.n
        v = np.minimum(self.qd_max, cap)
        size = rows.d.shape[0] + 2 * n
        a_all = np.empty((size, n))
        b_all = np.empty(size)
        lo = np.empty(n)
        hi = np.empty(n)
        count = native.layer_problem(
            q, previous, rows.d, rows.gradient, rows.drift, v, self.qd_max,
            self._dqd_inner, self.d_influence, self._q_mid, self._q_free,
            self.q_min, self.q_max, self.joint_influence, self._joint_gain,
            self._gain, self._gain_d_safe, self.params.joint_margin, a_all,
            b_all, lo, hi,
        )  # fmt: skip
        a_mat, b = problem = _Problem(a_all[:count], b_all[:count])
        if not count:
            return np.minimum(np.maximum(desired, lo), hi), False, 0.0, 0
        hard = self._solve_hard_quadprog(desired, lo, hi, problem)
        if hard is not None:
            residual = a_mat @ hard - b
            # quadprog reports inconsistency by raising; its solutions are
            # checked all the same, so a breakdown cannot pass as feasible.
            if float(residual.min()) >= -_CHECK_TOL:
                active = int(np.count_nonzero(residual <= _ACTIVE_TOL))
                return hard, False, 0.0, active
        qd = self._solve_slack_quadprog(desired, lo, hi, problem)
        residual = a_mat @ qd - b
        active = int(np.count_nonzero(residual <= _ACTIVE_TOL))
        return qd, True, max(0.0, -float(residual.min())), active

    def _constraints(self, k: int, r: int) -> tuple[Matrix, Vector]:
        """``C^T`` (2k + r, k) with the box rows ``[I; -I]`` in place, and ``c``.

        Buffers reused across cycles (one per joint count ``k``, grown as
        the row count needs), so a cycle writes the damper rows only.
        """
        buffers = self._buffers.get(k)
        if buffers is None or buffers[0].shape[0] < 2 * k + r:
            rows = 2 * k + max(r, 2 * (buffers[0].shape[0] - 2 * k) if buffers else 16)
            c_t = np.zeros((rows, k))
            c_t[:k] = np.eye(k)
            c_t[k : 2 * k] = -np.eye(k)
            buffers = (c_t, np.zeros(rows))
            self._buffers[k] = buffers
        return buffers[0][: 2 * k + r], buffers[1][: 2 * k + r]

    def _reduced(
        self, desired: Vector, lo: Vector, hi: Vector, problem: _Problem
    ) -> tuple[BoolArray, Matrix, Vector] | None:
        """The joints to choose (``free``) with their rows and bounds.

        Joints whose box is a point (decelerating at the bound) are fixed
        there and moved to the right-hand side. ``None``: every joint is.
        """
        free = hi > lo
        if free.all():
            return free, problem.A, problem.b
        if not free.any():
            return None
        fixed = ~free
        return free, problem.A[:, free], problem.b - problem.A[:, fixed] @ lo[fixed]

    def _solve_hard_quadprog(
        self, desired: Vector, lo: Vector, hi: Vector, problem: _Problem
    ) -> Vector | None:
        """(1)-(4) with hard dampers by quadprog; ``None`` if they are inconsistent."""
        reduced = self._reduced(desired, lo, hi, problem)
        if reduced is None:
            return lo.copy()
        free, a_free, b_free = reduced
        everything = a_free is problem.A
        if everything:
            w, lo_f, hi_f, des_f, hessian = (
                self._weights,
                lo,
                hi,
                desired,
                self._hessian,
            )
        else:
            w, lo_f, hi_f, des_f = (
                self._weights[free],
                lo[free],
                hi[free],
                desired[free],
            )
            hessian = np.diag(w)
        k = des_f.shape[0]
        # quadprog: min 1/2 x^T H x - a^T x  s.t.  C^T x >= c.
        c_t, c_vec = self._constraints(k, b_free.shape[0])
        c_t[2 * k :] = a_free
        c_vec[:k] = lo_f
        np.negative(hi_f, out=c_vec[k : 2 * k])
        c_vec[2 * k :] = b_free
        linear = des_f if self._unit_weights else w * des_f
        try:
            solution = quadprog.solve_qp(hessian, linear, c_t.T, c_vec, 0)[0]
        except ValueError:
            return None  # inconsistent: the dampers cannot all hold in the box
        # Exactly inside the box (quadprog is exact only to rounding).
        x_f: Vector = np.minimum(np.maximum(solution, lo_f), hi_f)
        if everything:
            return x_f
        x = lo.copy()
        x[free] = x_f
        return x

    def _solve_slack_quadprog(
        self, desired: Vector, lo: Vector, hi: Vector, problem: _Problem
    ) -> Vector:
        """The least-violating command by quadprog: slack ``s >= 0`` on every row."""
        x = np.minimum(np.maximum(desired, lo), hi)
        reduced = self._reduced(desired, lo, hi, problem)
        if reduced is None:
            return x
        free, a_free, b_free = reduced
        w, lo_f, hi_f = self._weights[free], lo[free], hi[free]
        k, r = int(free.sum()), b_free.shape[0]
        # z = [x_f; s]: box on x_f, s >= 0, row + s >= bound.
        hessian = np.diag(np.concatenate([w, np.full(r, self.params.slack_weight)]))
        linear = np.concatenate([w * desired[free], np.zeros(r)])
        eye_r = np.eye(r)
        c_slack = np.zeros((k + r, 2 * k + 2 * r))
        c_slack[:k, :k] = np.eye(k)
        c_slack[:k, k : 2 * k] = -np.eye(k)
        c_slack[k:, 2 * k : 2 * k + r] = eye_r
        c_slack[:k, 2 * k + r :] = a_free.T
        c_slack[k:, 2 * k + r :] = eye_r
        c_vec = np.concatenate([lo_f, -hi_f, np.zeros(r), b_free])
        try:
            z = quadprog.solve_qp(hessian, linear, c_slack, c_vec, 0)[0]
        except ValueError:
            # Feasible by construction (s is unbounded above); a numerical
            # breakdown keeps the clipped command, which the box allows.
            return x
        x[free] = np.minimum(np.maximum(z[:k], lo_f), hi_f)
        return x

    def summary(self) -> dict[str, float | int]:
        """The counters, for a run's summary."""
        return {
            "safety_cycles": self.cycles,
            "safety_modified_cycles": self.modified_cycles,
            "safety_infeasible_cycles": self.infeasible_cycles,
            "safety_infeasible_episodes": self.infeasible_episodes,
            "safety_capped_cycles": self.capped_cycles,
            "safety_solver_fallbacks": self.solver_fallbacks,
            "safety_slack_max": self.slack_max,
        }
