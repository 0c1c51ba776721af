r"""Compiled inner loops of the safety layer (numba, ahead of the first cycle).

Why compiled: the layer's work per cycle is a few hundred floating-point
operations on arrays of 1-30 rows, and in numpy every operation is a call of
0.5-1.3 us on this project's 2-core development VM, so the rows of 16 pairs
cost ~35 us and the self pairs ~70 us in calls, not in arithmetic. The same
loops compiled by numba cost ~2 us (docs/performance.md, "Why the layer's
inner loops are compiled"). What is here:

* :func:`obstacle_rows` and :func:`self_pairs`: the damper rows, the loop
  form of :func:`controller.geometry.DistanceScene.points_and_normals` with
  :func:`controller.self_collision.distance_gradient_rows`, and of
  :class:`controller.self_collision.SelfDistanceScene`; the unit tests hold
  them to those numpy forms to 1e-12 (``tests/unit/controller/test_kernels.py``).
* :func:`layer_problem`: the QP's box and damper rows, the one definition of
  the layer's constraints; :func:`layer_filter` first tests the strategy's
  command against them (the common cycle: it already meets them all).
* :func:`box_qp`: the QP itself, Goldfarb and Idnani's dual active-set method
  (quadprog's), held to quadprog's answers by the tests; quadprog stays the
  fallback when it reports a numerical breakdown.

Compilation: ``cache=True`` keeps the machine code beside this file
(``__pycache__``), so only the first import after an install or an edit
compiles (10-25 s on the 2-core VM). Every public kernel has one explicit
signature, so compiling happens at import, never inside a control cycle. The
controller itself does not import this module: it runs the same functions
compiled ahead of time by ``make kernels`` (:mod:`controller.native`,
:mod:`controller.native_build`), which saves it numba's import (about 2 s per
start). Set ``NUMBA_DISABLE_JIT=1`` with ``SWERVE_KERNELS=jit`` to run them as
plain Python (for a debugger).

Conventions as in :mod:`controller.geometry`: base frame, metres, pair ``i``
of a scene is obstacle ``i // m`` against capsule ``i % m``; distance-rate
rows use :meth:`controller.model.RobotModel.point_rate_basis` ``B`` (12, n)
with ``u . J_P[:, c] = [u, vec(u P^T)] . B[:, c]`` for joints ``c < link``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from controller.kernel_codes import (
    FILTER_CLIPPED,
    FILTER_FALLBACK,
    FILTER_NONFINITE_COMMAND,
    FILTER_NONFINITE_Q,
    FILTER_SLACK,
    FILTER_SOLVED,
    FILTER_UNCHANGED,
    QP_DEGENERATE,
    QP_INFEASIBLE,
    QP_OK,
)

# The status codes and table layouts are controller.kernel_codes'.
__all__ = [
    "box_qp",
    "layer_filter",
    "layer_problem",
    "obstacle_rows",
    "self_pairs",
]

_TINY_DISTANCE = 1e-12
"""As :mod:`controller.geometry`: below this distance [m] a pair has no normal."""
_SELF_TINY_DISTANCE = 1e-9
"""As :mod:`controller.self_collision`: the same for two capsule axes [m]."""
_NOT_ALONG_X = 0.9
_TINY_DENOMINATOR = 1e-30
"""As :func:`controller.geometry.segment_parameters`."""


@numba.njit(cache=True, nogil=True)
def _rate_row(  # noqa: PLR0917 (compiled: scalars, not a 3-vector object)
    ux: float,
    uy: float,
    uz: float,
    px: float,
    py: float,
    pz: float,
    link: int,
    basis: np.ndarray,
    sign: float,
    out: np.ndarray,
    row: int,
) -> None:  # pragma: no cover - compiled
    """``out[row, c] += sign * u . J_P[:, c]`` for ``c < link`` (module doc)."""
    for c in range(min(link, basis.shape[1])):
        out[row, c] += sign * (
            ux * (basis[0, c] + px * basis[3, c] + py * basis[4, c] + pz * basis[5, c])
            + uy
            * (basis[1, c] + px * basis[6, c] + py * basis[7, c] + pz * basis[8, c])
            + uz
            * (basis[2, c] + px * basis[9, c] + py * basis[10, c] + pz * basis[11, c])
        )


@numba.njit(cache=True, nogil=True)
def _perpendicular(ax: float, ay: float, az: float) -> tuple[float, float, float]:
    """As ``controller.geometry._perpendicular``: a unit vector normal to ``a``."""
    norm = math.sqrt(ax * ax + ay * ay + az * az)
    if norm == 0.0:
        return 0.0, 0.0, 1.0
    # axis x helper, helper e_x unless the axis is nearly along x.
    if abs(ax) < _NOT_ALONG_X * norm:
        vx, vy, vz = 0.0, az, -ay
    else:
        vx, vy, vz = -az, 0.0, ax
    length = math.sqrt(vx * vx + vy * vy + vz * vz)
    return vx / length, vy / length, vz / length


_OUT = "float64[:], float64[:, :], float64[:], intp[:], intp[:], boolean[:]"
"""The rows' outputs: distance, gradient, drift, obstacle id, capsule, capped.

Array types in the signatures are of any layout (``[:]``): the inputs are
often views of the scene's and the model's arrays."""


@numba.njit(
    "intp(float64[:], float64[:], float64[:], float64[:, :], float64[:, :], "
    "float64[:, :], float64[:, :], intp[:], float64[:, :], intp[:], "
    "float64[:, :], float64, boolean, boolean[:], float64[:, :], float64, "
    + _OUT
    + ")",
    cache=True,
    nogil=True,
)
def obstacle_rows(  # noqa: PLR0917 (compiled calls are positional)
    d: np.ndarray,
    x: np.ndarray,
    t: np.ndarray,
    q0: np.ndarray,
    d2: np.ndarray,
    p0: np.ndarray,
    d_l: np.ndarray,
    link: np.ndarray,
    velocity: np.ndarray,
    obstacle_ids: np.ndarray,
    basis: np.ndarray,
    d_influence: float,
    has_explicit: bool,
    explicit: np.ndarray,
    explicit_normal: np.ndarray,
    drift_offset: float,
    d_out: np.ndarray,
    gradient: np.ndarray,
    drift: np.ndarray,
    obstacle: np.ndarray,
    capsule: np.ndarray,
    capped: np.ndarray,
) -> int:  # pragma: no cover - compiled
    r"""The robot-obstacle pairs with ``d < d_influence`` as damper rows.

    Selects the pairs (the closest one alone when none is that close), and
    for each writes its distance, gradient row ``u^T J_P``, drift ``-u .
    v_obstacle + drift_offset``, obstacle id and capsule, with ``P_r = p0 +
    x d_l`` and the normal ``u`` from ``P_o = q0 + t d2`` to ``P_r`` (or
    ``explicit_normal`` for a box pair; for ``|P_r - P_o| < 1e-12`` m a unit
    vector normal to the link), in pair order.

    Args:
        d: The scene's surface distances [m], shape (P,).
        x: ``P_r`` parameters along the links, (P,).
        t: ``P_o`` parameters along the obstacle axes, (P,).
        q0: Obstacle reference points [m], (N, 3).
        d2: Obstacle reference axes [m], (N, 3) (zero for spheres).
        p0: Capsule start points [m], (m, 3).
        d_l: Capsule axes [m], (m, 3).
        link: DH frame of each capsule, (m,).
        velocity: Obstacle velocities [m/s], (N, 3).
        obstacle_ids: Feed ids of the obstacles, (N,).
        basis: ``point_rate_basis`` (12, n).
        d_influence: Selection distance [m].
        has_explicit: Whether any pair has an explicit normal.
        explicit: Per pair, whether its normal is explicit, (P,) or (0,).
        explicit_normal: Those normals, (P, 3) or (0, 3).
        drift_offset: Added to every drift [m/s] (stale data: the inflation).
        d_out: Output: distances [m], (>= rows,).
        gradient: Output: rows [m/rad], (>= rows, n).
        drift: Output: drifts [m/s].
        obstacle: Output: obstacle ids.
        capsule: Output: capsule indices.
        capped: Output: True (robot-obstacle rows set the speed cap).

    Returns:
        The number of rows written (0 for an empty scene).
    """
    total = d.shape[0]
    m = p0.shape[0]
    n = gradient.shape[1]
    best = 0
    near = 0
    for i in range(total):
        if d[i] < d_influence:
            near += 1
        if d[i] < d[best]:
            best = i
    count = 0
    for i in range(total):
        if not (d[i] < d_influence or (near == 0 and i == best)):
            continue
        j = i // m
        k = i - j * m
        xi = x[i]
        px = p0[k, 0] + xi * d_l[k, 0]
        py = p0[k, 1] + xi * d_l[k, 1]
        pz = p0[k, 2] + xi * d_l[k, 2]
        if has_explicit and explicit[i]:
            ux, uy, uz = explicit_normal[i, 0], explicit_normal[i, 1], explicit_normal[i, 2]  # fmt: skip  # noqa: E501
        else:
            ti = t[i]
            ux = px - (q0[j, 0] + ti * d2[j, 0])
            uy = py - (q0[j, 1] + ti * d2[j, 1])
            uz = pz - (q0[j, 2] + ti * d2[j, 2])
            length = math.sqrt(ux * ux + uy * uy + uz * uz)
            if length < _TINY_DISTANCE:
                ux, uy, uz = _perpendicular(d_l[k, 0], d_l[k, 1], d_l[k, 2])
            else:
                ux, uy, uz = ux / length, uy / length, uz / length
        for c in range(n):
            gradient[count, c] = 0.0
        _rate_row(ux, uy, uz, px, py, pz, link[k], basis, 1.0, gradient, count)
        d_out[count] = d[i]
        v = ux * velocity[j, 0] + uy * velocity[j, 1] + uz * velocity[j, 2]
        drift[count] = drift_offset - v
        obstacle[count] = obstacle_ids[j]
        capsule[count] = k
        capped[count] = True
        count += 1
    return count


@numba.njit(
    "Tuple((intp, float64))(float64[:, :], intp[:], intp[:], intp[:], intp[:], "
    "float64[:], float64[:], float64[:], float64[:], float64[:], intp[:], "
    "float64[:, :], float64, " + _OUT + ")",
    cache=True,
    nogil=True,
)
def self_pairs(  # noqa: PLR0917 (compiled calls are positional)
    ends: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    link_a: np.ndarray,
    link_b: np.ndarray,
    l2_a: np.ndarray,
    l2_b: np.ndarray,
    inv_l2_a: np.ndarray,
    inv_l2_b: np.ndarray,
    radius_sum: np.ndarray,
    partner_ids: np.ndarray,
    basis: np.ndarray,
    d_influence: float,
    d_out: np.ndarray,
    gradient: np.ndarray,
    drift: np.ndarray,
    obstacle: np.ndarray,
    capsule: np.ndarray,
    capped: np.ndarray,
) -> tuple[int, float]:  # pragma: no cover - compiled
    r"""Every self pair's distance, and the rows of those within ``d_influence``.

    Ericson's clamped segment-segment parameters from the dot products
    (:func:`controller.geometry.segment_parameters`), ``C_1 = P_1 + s d_1``,
    ``C_2 = P_2 + t d_2``, ``d = |C_1 - C_2| - R_1 - R_2`` and, for the pairs
    kept, ``u_0^T (J_a(C_1) - J_b(C_2))`` with ``u_0 = (C_1 - C_2) / |C_1 -
    C_2|`` (a unit vector normal to ``d_1`` for crossing axes): the numbers of
    :class:`controller.self_collision.SelfDistanceScene` and its
    ``gradient_rows``.

    Args:
        ends: The capsules' ``[p0; p1]`` [m], (2m, 3).
        a: Capsule of ``C_1`` of each pair, (P,).
        b: Capsule of ``C_2``, (P,).
        link_a: DH frame of capsule ``a``, (P,).
        link_b: DH frame of capsule ``b``, (P,).
        l2_a: ``|d_1|^2`` [m^2], (P,).
        l2_b: ``|d_2|^2`` [m^2], (P,).
        inv_l2_a: ``1 / |d_1|^2`` (0 for a point) [1/m^2], (P,).
        inv_l2_b: ``1 / |d_2|^2`` (0 for a point) [1/m^2], (P,).
        radius_sum: ``R_1 + R_2`` [m], (P,).
        partner_ids: ``self_obstacle_id(b)`` of each pair, (P,).
        basis: ``point_rate_basis`` (12, n).
        d_influence: Rows for pairs with ``d < d_influence`` [m].
        d_out: Output: distances [m], (>= rows,).
        gradient: Output: rows [m/rad], (>= rows, n).
        drift: Output: 0 (both sides are the arm's).
        obstacle: Output: ``partner_ids`` of the rows.
        capsule: Output: capsule ``a`` of the rows.
        capped: Output: False (self pairs do not set the speed cap).

    Returns:
        ``(rows written, least distance over every pair [m])`` (``inf``
        without pairs).
    """
    m = ends.shape[0] // 2
    n = gradient.shape[1]
    count = 0
    d_min = math.inf
    for i in range(a.shape[0]):
        ia, ib = a[i], b[i]
        p1x, p1y, p1z = ends[ia, 0], ends[ia, 1], ends[ia, 2]
        p2x, p2y, p2z = ends[ib, 0], ends[ib, 1], ends[ib, 2]
        q1, q2 = m + ia, m + ib
        d1x, d1y, d1z = ends[q1, 0] - p1x, ends[q1, 1] - p1y, ends[q1, 2] - p1z
        d2x, d2y, d2z = ends[q2, 0] - p2x, ends[q2, 1] - p2y, ends[q2, 2] - p2z
        rx, ry, rz = p1x - p2x, p1y - p2y, p1z - p2z
        aa, e = l2_a[i], l2_b[i]
        bb = d1x * d2x + d1y * d2y + d1z * d2z
        c = d1x * rx + d1y * ry + d1z * rz
        f = d2x * rx + d2y * ry + d2z * rz
        denom = max(aa * e - bb * bb, _TINY_DENOMINATOR)
        s0 = min(max((bb * f - c * e) / denom, 0.0), 1.0)
        t = min(max((bb * s0 + f) * inv_l2_b[i], 0.0), 1.0)
        s = min(max((bb * t - c) * inv_l2_a[i], 0.0), 1.0)
        c1x, c1y, c1z = p1x + s * d1x, p1y + s * d1y, p1z + s * d1z
        c2x, c2y, c2z = p2x + t * d2x, p2y + t * d2y, p2z + t * d2z
        ux, uy, uz = c1x - c2x, c1y - c2y, c1z - c2z
        d_o = math.sqrt(ux * ux + uy * uy + uz * uz)
        dist = d_o - radius_sum[i]
        d_min = min(d_min, dist)
        if not dist < d_influence:
            continue
        if d_o < _SELF_TINY_DISTANCE:
            ux, uy, uz = _perpendicular(d1x, d1y, d1z)
        else:
            ux, uy, uz = ux / d_o, uy / d_o, uz / d_o
        for col in range(n):
            gradient[count, col] = 0.0
        _rate_row(ux, uy, uz, c1x, c1y, c1z, link_a[i], basis, 1.0, gradient, count)
        _rate_row(ux, uy, uz, c2x, c2y, c2z, link_b[i], basis, -1.0, gradient, count)
        d_out[count] = dist
        drift[count] = 0.0
        obstacle[count] = partner_ids[i]
        capsule[count] = ia
        capped[count] = False
        count += 1
    return count, d_min


@numba.njit(cache=True, nogil=True)
def _cap_and_d_min(  # noqa: PLR0917 (compiled calls are positional)
    d: np.ndarray,
    capped: np.ndarray,
    cap_distance: float,
    cap_top: float,
    cap_floor: float,
    cap_slope: float,
    d_safe: float,
) -> tuple[float, float]:  # pragma: no cover - compiled
    """The speed cap [rad/s] from the ``capped`` rows, and the least row distance [m].

    As :meth:`controller.safety.SafetyLayer.speed_cap`, branch for branch (its
    exact values); ``d_min`` is ``inf`` without rows.
    """
    d_min = math.inf
    d_capped = math.inf
    for i in range(d.shape[0]):
        d_min = min(d_min, d[i])
        if capped[i]:
            d_capped = min(d_capped, d[i])
    if d_capped >= cap_distance:
        cap = cap_top
    elif d_capped <= d_safe:
        cap = cap_floor
    else:
        cap = cap_floor + cap_slope * (d_capped - d_safe)
    return cap, d_min


@numba.njit(
    "intp(float64[:], float64[:], float64[:], float64[:, :], float64[:], "
    "float64[:], float64[:], float64[:], float64, float64[:], float64[:], "
    "float64[:], float64[:], float64[:], float64[:], float64, float64, float64, "
    "float64[:, :], float64[:], float64[:], float64[:])",
    cache=True,
    nogil=True,
)
def layer_problem(  # noqa: PLR0917 (compiled calls are positional)
    q: np.ndarray,
    previous: np.ndarray,
    d: np.ndarray,
    gradient: np.ndarray,
    drift: np.ndarray,
    v: np.ndarray,
    qd_max: np.ndarray,
    dqd_inner: np.ndarray,
    d_influence: float,
    q_mid: np.ndarray,
    q_free: np.ndarray,
    q_min: np.ndarray,
    q_max: np.ndarray,
    joint_influence: np.ndarray,
    joint_gain: np.ndarray,
    gain: float,
    gain_d_safe: float,
    joint_margin: float,
    a_out: np.ndarray,
    b_out: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
) -> int:  # pragma: no cover - compiled
    r"""The QP of :meth:`controller.safety.SafetyLayer.filter`: box and damper rows.

    The box (2): ``[-v_j, v_j]`` met with the acceleration window around the
    previous command (clipped to the speed limits), ``previous_j +-
    dqd_inner_j``; where they do not meet, the window's near end. The rows
    ``A qd >= b``: (3) for every pair with ``d < d_influence``, ``gradient qd
    >= gain d_s - gain d - drift``; (4) for every joint within ``rho_j`` of a
    limit, ``+-qd_j >= -xi_j / (rho_j - rho_s) (m_j - rho_s)``.

    Args:
        q: Joint positions [rad], (n,), finite.
        previous: The previous command [rad/s], (n,), finite.
        d: Row distances [m], (P,).
        gradient: Row gradients [m/rad], (P, n).
        drift: Row drifts [m/s], (P,).
        v: Speed bound per joint (limit and cap) [rad/s], (n,).
        qd_max: Joint speed limits [rad/s], (n,).
        dqd_inner: The acceleration window per cycle, shrunk [rad/s], (n,).
        d_influence: Rows at or beyond this [m] carry no damper.
        q_mid: Mid-range of each joint [rad], (n,).
        q_free: Half range less ``rho_j`` [rad], (n,).
        q_min: Lower joint limits [rad], (n,).
        q_max: Upper joint limits [rad], (n,).
        joint_influence: ``rho_j`` [rad], (n,).
        joint_gain: ``xi_j / (rho_j - rho_s)`` [1/s], (n,).
        gain: ``xi / (d_i - d_s)`` [1/s].
        gain_d_safe: ``gain d_s`` [m/s].
        joint_margin: ``rho_s`` [rad].
        a_out: Output: the rows, (>= P + 2n, n).
        b_out: Output: their bounds, (>= P + 2n,).
        lo: Output: the box's lower ends [rad/s], (n,).
        hi: Output: its upper ends [rad/s], (n,).

    Returns:
        The number of rows written.
    """
    n = q.shape[0]
    for j in range(n):
        p = min(max(previous[j], -qd_max[j]), qd_max[j])
        lo[j] = min(max(-v[j], p - dqd_inner[j]), p + dqd_inner[j])
        hi[j] = min(max(v[j], p - dqd_inner[j]), p + dqd_inner[j])
    count = 0
    for i in range(d.shape[0]):
        if not d[i] < d_influence:
            continue
        for j in range(n):
            a_out[count, j] = gradient[i, j]
        b_out[count] = gain_d_safe - gain * d[i] - drift[i]
        count += 1
    for j in range(n):
        if abs(q[j] - q_mid[j]) <= q_free[j]:
            continue
        for side, room in ((1.0, q[j] - q_min[j]), (-1.0, q_max[j] - q[j])):
            if room < joint_influence[j]:
                for c in range(n):
                    a_out[count, c] = 0.0
                a_out[count, j] = side
                b_out[count] = -joint_gain[j] * (room - joint_margin)
                count += 1
    return count


_QP_FEASIBLE_TOL = 1e-12
"""A constraint violated by less than this [its units] counts as met."""
_QP_ZERO = 1e-14
"""Below this a primal step direction counts as zero."""


@numba.njit(cache=True, nogil=True)
def _add_constraint(
    r_mat: np.ndarray, j_mat: np.ndarray, d: np.ndarray, iq: int, r_norm: float
) -> tuple[bool, float]:  # pragma: no cover - compiled
    """Goldfarb-Idnani's update of ``J`` and ``R`` for one more active row.

    Givens rotations zero ``d[iq+1:]`` (rotating the columns of ``J`` with
    them), then ``d[:iq+1]`` becomes column ``iq`` of ``R``. False when the
    new row is (numerically) dependent on the active ones.
    """
    n = j_mat.shape[0]
    for j in range(n - 1, iq, -1):
        cc = d[j - 1]
        ss = d[j]
        h = math.hypot(cc, ss)
        if h == 0.0:
            continue
        d[j] = 0.0
        ss /= h
        cc /= h
        if cc < 0.0:
            cc, ss = -cc, -ss
            d[j - 1] = -h
        else:
            d[j - 1] = h
        xny = ss / (1.0 + cc)
        for k in range(n):
            t1 = j_mat[k, j - 1]
            t2 = j_mat[k, j]
            j_mat[k, j - 1] = t1 * cc + t2 * ss
            j_mat[k, j] = xny * (t1 + j_mat[k, j - 1]) - t2
    for i in range(iq + 1):
        r_mat[i, iq] = d[i]
    if abs(d[iq]) <= 1e-14 * r_norm:
        return False, r_norm
    return True, max(r_norm, abs(d[iq]))


@numba.njit(cache=True, nogil=True)
def _delete_constraint(  # noqa: PLR0917 (compiled calls are positional)
    r_mat: np.ndarray,
    j_mat: np.ndarray,
    active: np.ndarray,
    u: np.ndarray,
    iq: int,
    qq: int,
) -> None:  # pragma: no cover - compiled
    """Drop the active row at position ``qq`` (of ``iq``), keeping ``R`` triangular.

    Givens rotations restore ``R`` (and rotate ``J``'s columns with it).
    Position ``iq`` (the row being added, with its multiplier) moves down
    with the others.
    """
    n = j_mat.shape[0]
    for i in range(qq, iq - 1):
        active[i] = active[i + 1]
        u[i] = u[i + 1]
        for j in range(n):
            r_mat[j, i] = r_mat[j, i + 1]
    active[iq - 1] = active[iq]
    u[iq - 1] = u[iq]
    active[iq] = 0
    u[iq] = 0.0
    for j in range(iq):
        r_mat[j, iq - 1] = 0.0
    iq -= 1
    for j in range(qq, iq):
        cc = r_mat[j, j]
        ss = r_mat[j + 1, j]
        h = math.hypot(cc, ss)
        if h == 0.0:
            continue
        cc /= h
        ss /= h
        r_mat[j + 1, j] = 0.0
        if cc < 0.0:
            r_mat[j, j] = -h
            cc, ss = -cc, -ss
        else:
            r_mat[j, j] = h
        xny = ss / (1.0 + cc)
        for k in range(j + 1, iq):
            t1 = r_mat[j, k]
            t2 = r_mat[j + 1, k]
            r_mat[j, k] = t1 * cc + t2 * ss
            r_mat[j + 1, k] = xny * (t1 + r_mat[j, k]) - t2
        for k in range(n):
            t1 = j_mat[k, j]
            t2 = j_mat[k, j + 1]
            j_mat[k, j] = t1 * cc + t2 * ss
            j_mat[k, j + 1] = xny * (j_mat[k, j] + t1) - t2


@numba.njit(
    "intp(float64[:, :], float64[:], float64[:], float64[:], float64[:], "
    "float64[:], float64[:])",
    cache=True,
    nogil=True,
)
def box_qp(  # noqa: PLR0917 (compiled calls are positional)
    a_mat: np.ndarray,
    b: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    desired: np.ndarray,
    w: np.ndarray,
    x_out: np.ndarray,
) -> int:  # pragma: no cover - compiled
    r"""``min 1/2 (x - d)^T W (x - d)`` s.t. ``lo <= x <= hi``, ``A x >= b``.

    D. Goldfarb, A. Idnani, "A numerically stable dual method for solving
    strictly convex quadratic programs", Math. Programming 27:1-33, 1983
    (the method quadprog implements; the update steps follow L. Di Gaspero's
    QuadProg++): start at the unconstrained minimiser ``x = d``, add the most
    violated constraint, step in the primal and dual spaces, drop a
    constraint whose multiplier would turn negative, until none is violated.
    ``W = diag(w)``, so ``J = W^{-1/2}`` to begin with. A joint whose box is
    a point (``hi == lo``) is fixed there and leaves the problem.

    Args:
        a_mat: Damper rows, (r, n).
        b: Their bounds, (r,).
        lo: Lower box, (n,).
        hi: Upper box, (n,), ``>= lo``.
        desired: ``d``, (n,).
        w: Weights, (n,), > 0.
        x_out: Output: the minimiser, (n,) (``lo`` for fixed joints).

    Returns:
        :data:`QP_OK`, :data:`QP_INFEASIBLE` or :data:`QP_DEGENERATE`.
    """
    n_all = desired.shape[0]
    free = np.empty(n_all, dtype=np.intp)
    n = 0
    for j in range(n_all):
        x_out[j] = lo[j]
        if hi[j] > lo[j]:
            free[n] = j
            n += 1
    r = b.shape[0]
    m = 2 * n + r
    normals = np.zeros((m, n))
    bound = np.empty(m)
    for i in range(n):
        j = free[i]
        normals[i, i] = 1.0
        bound[i] = lo[j]
        normals[n + i, i] = -1.0
        bound[n + i] = -hi[j]
    for k in range(r):
        shift = 0.0
        for j in range(n_all):
            if not hi[j] > lo[j]:
                shift += a_mat[k, j] * lo[j]
        for i in range(n):
            normals[2 * n + k, i] = a_mat[k, free[i]]
        bound[2 * n + k] = b[k] - shift
    x = np.empty(n)
    j_mat = np.zeros((n, n))
    for i in range(n):
        j_mat[i, i] = 1.0 / math.sqrt(w[free[i]])
        x[i] = desired[free[i]]
    r_mat = np.zeros((n, n))
    d = np.empty(n)
    z = np.empty(n)
    step = np.empty(n + 1)
    u = np.zeros(n + 1)
    act = np.zeros(n + 1, dtype=np.intp)
    in_set = np.zeros(m, dtype=np.bool_)
    s = np.empty(m)
    iq = 0
    r_norm = 1.0
    for _ in range(10 * (m + 1)):
        # Step 1: the most violated constraint not in the active set.
        ip = -1
        worst = -_QP_FEASIBLE_TOL
        for i in range(m):
            if in_set[i]:
                continue
            v = -bound[i]
            for k in range(n):
                v += normals[i, k] * x[k]
            s[i] = v
            if v < worst:
                worst = v
                ip = i
        if ip < 0:
            for i in range(n):
                x_out[free[i]] = x[i]
            return QP_OK
        u[iq] = 0.0
        act[iq] = ip
        # Step 2: until constraint ip is added (full step) or dropped.
        for _ in range(10 * (m + 1)):
            for i in range(n):
                acc = 0.0
                for k in range(n):
                    acc += j_mat[k, i] * normals[ip, k]
                d[i] = acc
            zz = 0.0
            zn = 0.0
            for k in range(n):
                acc = 0.0
                for i in range(iq, n):
                    acc += j_mat[k, i] * d[i]
                z[k] = acc
                zz += acc * acc
                zn += acc * normals[ip, k]
            for i in range(iq - 1, -1, -1):
                acc = d[i]
                for j in range(i + 1, iq):
                    acc -= r_mat[i, j] * step[j]
                step[i] = acc / r_mat[i, i]
            t1 = math.inf
            drop = -1
            for k in range(iq):
                if step[k] > 0.0 and u[k] / step[k] < t1:
                    t1 = u[k] / step[k]
                    drop = k
            t2 = -s[ip] / zn if zz > _QP_ZERO and zn > 0.0 else math.inf
            t = min(t1, t2)
            if t == math.inf:
                return QP_INFEASIBLE
            if t2 == math.inf:  # no primal step: a dual step, then drop
                for k in range(iq):
                    u[k] -= t * step[k]
                u[iq] += t
                in_set[act[drop]] = False
                _delete_constraint(r_mat, j_mat, act, u, iq, drop)
                iq -= 1
                continue
            for k in range(n):
                x[k] += t * z[k]
            for k in range(iq):
                u[k] -= t * step[k]
            u[iq] += t
            if t2 <= t1:  # full step: ip joins the active set
                ok, r_norm = _add_constraint(r_mat, j_mat, d, iq, r_norm)
                if not ok:
                    return QP_DEGENERATE
                in_set[ip] = True
                iq += 1
                break
            # Partial step: a multiplier reached zero; drop its constraint.
            in_set[act[drop]] = False
            _delete_constraint(r_mat, j_mat, act, u, iq, drop)
            iq -= 1
            v = -bound[ip]
            for k in range(n):
                v += normals[ip, k] * x[k]
            s[ip] = v
        else:
            return QP_DEGENERATE
    return QP_DEGENERATE


@numba.njit(cache=True, nogil=True)
def _residual(
    a_mat: np.ndarray, b: np.ndarray, x: np.ndarray, active_tol: float
) -> tuple[float, int]:  # pragma: no cover - compiled
    """``min(A x - b)`` and how many rows are within ``active_tol`` of their bound."""
    worst = math.inf
    active = 0
    for i in range(b.shape[0]):
        acc = 0.0
        for j in range(x.shape[0]):
            acc += a_mat[i, j] * x[j]
        acc -= b[i]
        worst = min(worst, acc)
        if acc <= active_tol:
            active += 1
    return worst, active


@numba.njit(
    "Tuple((intp, intp, float64, float64, float64))(float64[:], float64[:], "
    "float64[:], float64[:], float64[:, :], float64[:], boolean[:], "
    "float64[:, :], float64[:], float64[:])",
    cache=True,
    nogil=True,
)
def layer_filter(  # noqa: PLR0917 (compiled calls are positional)
    q: np.ndarray,
    desired: np.ndarray,
    previous: np.ndarray,
    d: np.ndarray,
    gradient: np.ndarray,
    drift: np.ndarray,
    capped: np.ndarray,
    joints: np.ndarray,
    scalars: np.ndarray,
    out: np.ndarray,
) -> tuple[int, int, float, float, float]:  # pragma: no cover - compiled
    r"""One cycle of :meth:`controller.safety.SafetyLayer.filter`, whole.

    The speed cap; :func:`layer_problem`'s box and rows; if the command passes
    the guard's tests (``|qd_j| <= min(qd_max_j, cap)``, ``|qd_j -
    previous_j| / dqd_j <= 1``) and meets every row, it is returned as it is
    (the fast path); else :func:`box_qp` with hard dampers, the solution
    checked against the rows;
    if they cannot all hold, the slack problem (``z = [qd; s]``, weights
    ``[W, slack_weight]``, box ``[lo, hi] x [0, inf)``, rows ``A qd + s >=
    b``).

    Args:
        q: Joint positions [rad], (n,).
        desired: The strategy's command [rad/s], (n,).
        previous: The previous command [rad/s], (n,).
        d: Row distances [m], (P,).
        gradient: Row gradients [m/rad], (P, n).
        drift: Row drifts [m/s], (P,).
        capped: Whether each row sets the speed cap, (P,).
        joints: The per-joint constants, rows in the order of
            :data:`controller.kernel_codes.JOINT_ROWS`, (10, n).
        scalars: The layer's constants in the order of
            :data:`controller.kernel_codes.SCALARS`, (12,).
        out: Output: the command [rad/s], (n,).

    Returns:
        ``(status, active, cap, d_min, slack_max)``: one of the ``FILTER_*``
        codes; damper rows within ``active_tol`` of their bound; the speed cap
        [rad/s]; the least row distance [m]; the largest damper violation
        accepted [m/s or rad/s] (0 unless ``FILTER_SLACK``).
    """
    n = q.shape[0]
    qd_max, dqd, dqd_inner = joints[0], joints[1], joints[2]
    q_mid, q_free, q_min, q_max = joints[3], joints[4], joints[5], joints[6]
    joint_influence, joint_gain, weights = joints[7], joints[8], joints[9]
    d_influence, gain, gain_d_safe = scalars[0], scalars[1], scalars[2]
    joint_margin, cap_distance, active_tol = scalars[3], scalars[4], scalars[5]
    check_tol, cap_top, cap_floor = scalars[6], scalars[7], scalars[8]
    cap_slope, d_safe, slack_weight = scalars[9], scalars[10], scalars[11]
    cap, d_min = _cap_and_d_min(
        d, capped, cap_distance, cap_top, cap_floor, cap_slope, d_safe
    )
    # The guard's exact tests ("not <=" so that a NaN fails).
    within = True
    for j in range(n):
        if not (
            abs(desired[j]) <= min(qd_max[j], cap)
            and abs(desired[j] - previous[j]) / dqd[j] <= 1.0
        ):
            within = False
            break
    for j in range(n):
        if not (math.isfinite(desired[j]) and math.isfinite(previous[j])):
            return FILTER_NONFINITE_COMMAND, 0, cap, d_min, 0.0
        if not math.isfinite(q[j]):
            return FILTER_NONFINITE_Q, 0, cap, d_min, 0.0
    v = np.empty(n)
    for j in range(n):
        v[j] = min(qd_max[j], cap)
    size = d.shape[0] + 2 * n
    a_all = np.empty((size, n))
    b_all = np.empty(size)
    lo = np.empty(n)
    hi = np.empty(n)
    count = layer_problem(
        q, previous, d, gradient, drift, v, qd_max, dqd_inner, d_influence,
        q_mid, q_free, q_min, q_max, joint_influence, joint_gain, gain,
        gain_d_safe, joint_margin, a_all, b_all, lo, hi,
    )  # fmt: skip
    a_mat = a_all[:count]
    b = b_all[:count]
    if within:
        # The fast path: every damper already holds; the command goes as it is.
        worst, active = _residual(a_mat, b, desired, active_tol)
        if worst >= 0.0:
            for j in range(n):
                out[j] = desired[j]
            return FILTER_UNCHANGED, active, cap, d_min, 0.0
    if count == 0:
        for j in range(n):
            out[j] = min(max(desired[j], lo[j]), hi[j])
        return FILTER_CLIPPED, 0, cap, d_min, 0.0
    x = np.empty(n)
    status = box_qp(a_mat, b, lo, hi, desired, weights, x)
    if status == QP_DEGENERATE:
        return FILTER_FALLBACK, 0, cap, d_min, 0.0
    if status == QP_OK:
        for j in range(n):
            x[j] = min(max(x[j], lo[j]), hi[j])
        worst, active = _residual(a_mat, b, x, active_tol)
        if worst >= -check_tol:
            for j in range(n):
                out[j] = x[j]
            return FILTER_SOLVED, active, cap, d_min, 0.0
    # The least-violating command.
    a_z = np.zeros((count, n + count))
    lo_z = np.zeros(n + count)
    hi_z = np.full(n + count, math.inf)
    des_z = np.zeros(n + count)
    w_z = np.full(n + count, slack_weight)
    for i in range(count):
        for j in range(n):
            a_z[i, j] = a_mat[i, j]
        a_z[i, n + i] = 1.0
    for j in range(n):
        lo_z[j], hi_z[j], des_z[j], w_z[j] = lo[j], hi[j], desired[j], weights[j]
    z = np.empty(n + count)
    if box_qp(a_z, b, lo_z, hi_z, des_z, w_z, z) != QP_OK:
        return FILTER_FALLBACK, 0, cap, d_min, 0.0
    for j in range(n):
        x[j] = min(max(z[j], lo[j]), hi[j])
        out[j] = x[j]
    worst, active = _residual(a_mat, b, x, active_tol)
    return FILTER_SLACK, active, cap, d_min, max(0.0, -worst)
