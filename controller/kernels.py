r"""Compiled inner loops of the control cycle (numba, ahead of the first cycle).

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
* the rest of the cycle's small arithmetic, where numpy's calls cost more than
  the numbers: the distance scene (:func:`capsule_ends`,
  :func:`obstacle_table`, :func:`obstacle_pairs` around :func:`segment_pairs`,
  :func:`box_pairs`), ``clik_repulsive``'s step (:func:`clik_step`,
  :func:`gram_solve`), the point rate basis (:func:`rate_basis`), the command
  guard (:func:`guard_clamp`) and the blocked monitor's progress ratio
  (:func:`progress_ratio`); each is held by the unit tests to the numpy form
  it replaced.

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
    GUARD_ACCEL_CLAMPED,
    GUARD_NONFINITE,
    GUARD_SPEED_CLAMPED,
    QP_DEGENERATE,
    QP_INFEASIBLE,
    QP_OK,
    SHAPE_BOX,
    SHAPE_CAPSULE,
)

# The status codes and table layouts are controller.kernel_codes'.
__all__ = [
    "box_pairs",
    "box_qp",
    "capsule_ends",
    "clik_step",
    "gram_solve",
    "guard_clamp",
    "layer_cycle",
    "layer_filter",
    "layer_problem",
    "obstacle_pairs",
    "obstacle_rows",
    "obstacle_table",
    "progress_ratio",
    "rate_basis",
    "segment_pairs",
    "self_pairs",
]

_TINY_DISTANCE = 1e-12
"""As :mod:`controller.geometry`: below this distance [m] a pair has no normal."""
_SELF_TINY_DISTANCE = 1e-9
"""As :mod:`controller.self_collision`: the same for two capsule axes [m]."""
_NOT_ALONG_X = 0.9
_TINY_DENOMINATOR = 1e-30
"""As :func:`controller.geometry.segment_parameters`."""
_TINY_LENGTH2 = 1e-24
"""As :mod:`controller.geometry`: a shorter segment [m^2] is a point."""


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


@numba.njit(
    "void(float64[:, :], float64[:, :], float64[:], float64[:], float64[:, :], "
    "float64[:, :], float64[:, :], float64[:, :], float64[:, :])",
    cache=True,
    nogil=True,
)
def segment_pairs(  # noqa: PLR0917 (compiled calls are positional)
    p0: np.ndarray,
    d_l: np.ndarray,
    l2: np.ndarray,
    inv_l2: np.ndarray,
    q0: np.ndarray,
    d2: np.ndarray,
    x: np.ndarray,
    t: np.ndarray,
    d_o: np.ndarray,
) -> None:
    """Every (obstacle axis, link axis) pair's closest points, in one pass.

    The loop form of ``controller.geometry._capsule_pairs`` (Ericson's clamped
    parameters, ``_closest_parameters``) for the links ``p0 + s d_l`` (m) and
    the obstacle axes ``q0 + t d2`` (N); a sphere is an axis of length 0
    (``d2 = 0``), for which it gives the paper's eqs. 4-6
    (``controller.geometry._sphere_pairs``). Writes ``x`` (= ``s``, on the
    link), ``t`` (on the obstacle axis) and the axis distance ``d_o`` [m],
    each (N, m).
    """
    m = p0.shape[0]
    for j in range(q0.shape[0]):
        qx, qy, qz = q0[j, 0], q0[j, 1], q0[j, 2]
        ex, ey, ez = d2[j, 0], d2[j, 1], d2[j, 2]
        e = ex * ex + ey * ey + ez * ez
        inv_e = 0.0 if e < _TINY_LENGTH2 else 1.0 / max(e, _TINY_LENGTH2)
        for k in range(m):
            lx, ly, lz = d_l[k, 0], d_l[k, 1], d_l[k, 2]
            rx, ry, rz = p0[k, 0] - qx, p0[k, 1] - qy, p0[k, 2] - qz
            a = l2[k]
            b = lx * ex + ly * ey + lz * ez
            c = lx * rx + ly * ry + lz * rz
            f = ex * rx + ey * ry + ez * rz
            denom = max(a * e - b * b, _TINY_DENOMINATOR)
            s0 = min(max((b * f - c * e) / denom, 0.0), 1.0)
            tt = min(max((b * s0 + f) * inv_e, 0.0), 1.0)
            s = min(max((b * tt - c) * inv_l2[k], 0.0), 1.0)
            dx = rx + s * lx - tt * ex
            dy = ry + s * ly - tt * ey
            dz = rz + s * lz - tt * ez
            x[j, k] = s
            t[j, k] = tt
            d_o[j, k] = math.sqrt(dx * dx + dy * dy + dz * dz)


@numba.njit(
    "void(float64[:, :], intp[:], float64[:, :], float64[:, :], float64[:, :])",
    cache=True,
    nogil=True,
)
def capsule_ends(
    placements: np.ndarray,
    frame: np.ndarray,
    local: np.ndarray,
    ends: np.ndarray,
    d_l: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """Every capsule endpoint in the base frame, and the segment vectors.

    The loop form of :meth:`controller.model.RobotModel.capsule_segments`:
    endpoint ``r`` is ``R_f p_r + t_f`` of its frame ``f``.

    Args:
        placements: The frames' placements (F, 12): per frame its rotation
            column by column (``R[i, c]`` at ``3 c + i``), then its
            translation [m] (pinocchio's ``data.oMf`` as it lies in memory).
        frame: Each endpoint's row of ``placements``, -1 for the base frame
            (2m,): ``[p0; p1]`` order.
        local: Each endpoint in its frame [m], (2m, 3).
        ends: Written: the endpoints in the base frame [m], (2m, 3).
        d_l: Written: ``p1 - p0`` per capsule [m], (m, 3).
    """
    for r in range(frame.shape[0]):
        f = frame[r]
        px, py, pz = local[r, 0], local[r, 1], local[r, 2]
        if f < 0:
            ends[r, 0], ends[r, 1], ends[r, 2] = px, py, pz
            continue
        for i in range(3):
            ends[r, i] = (
                placements[f, i] * px
                + placements[f, 3 + i] * py
                + placements[f, 6 + i] * pz
                + placements[f, 9 + i]
            )
    m = d_l.shape[0]
    for k in range(m):
        for i in range(3):
            d_l[k, i] = ends[m + k, i] - ends[k, i]


@numba.njit(
    "boolean(float64[:, :], float64[:], float64[:, :], float64[:, :], "
    "float64[:, :], float64[:], float64[:], float64[:, :], intp[:])",
    cache=True,
    nogil=True,
)
def obstacle_table(  # noqa: PLR0917 (compiled calls are positional)
    raw: np.ndarray,
    radii: np.ndarray,
    q0: np.ndarray,
    d2: np.ndarray,
    velocity: np.ndarray,
    speed: np.ndarray,
    rho: np.ndarray,
    radius_sum: np.ndarray,
    ids: np.ndarray,
) -> bool:  # pragma: no cover - compiled
    """The per-obstacle arrays of ``controller.geometry.SceneBuilder`` from raw rows.

    A capsule's reference segment is its axis, from ``centre - h k`` along
    ``2 h k`` (``k`` the third column of its rotation, ``h`` its half
    length); a sphere's and a box's is its centre with no length. Radius
    about the segment: the sphere's or capsule's radius, 0 for a box.

    Args:
        raw: One row per obstacle, columns
            :data:`~controller.kernel_codes.TABLE_COLUMNS` (N, 15).
        radii: The arm's capsule radii [m], (m,).
        q0: Written: the segment starts [m], (N, 3).
        d2: Written: the segment vectors [m], (N, 3).
        velocity: Written: the velocities [m/s], (N, 3).
        speed: Written: the speeds [m/s], (N,).
        rho: Written: the radii about the segment [m], (N,).
        radius_sum: Written: ``radii[k] + rho[j]`` [m], (N, m).
        ids: Written: the feed ids, (N,).

    Returns:
        Whether any obstacle has a velocity.
    """
    moving = False
    for j in range(raw.shape[0]):
        shape = int(raw[j, 0])
        x, y, z = raw[j, 1], raw[j, 2], raw[j, 3]
        vx, vy, vz = raw[j, 8], raw[j, 9], raw[j, 10]
        if shape == SHAPE_CAPSULE:
            # k: the third column of the rotation of (qx, qy, qz, qw).
            qx, qy, qz, qw = raw[j, 4], raw[j, 5], raw[j, 6], raw[j, 7]
            half = raw[j, 13]
            kx = 2.0 * (qx * qz + qw * qy) * half
            ky = 2.0 * (qy * qz - qw * qx) * half
            kz = (1.0 - 2.0 * (qx * qx + qy * qy)) * half
            q0[j, 0], q0[j, 1], q0[j, 2] = x - kx, y - ky, z - kz
            d2[j, 0], d2[j, 1], d2[j, 2] = 2.0 * kx, 2.0 * ky, 2.0 * kz
        else:
            q0[j, 0], q0[j, 1], q0[j, 2] = x, y, z
            d2[j, 0], d2[j, 1], d2[j, 2] = 0.0, 0.0, 0.0
        rho[j] = 0.0 if shape == SHAPE_BOX else raw[j, 12]
        velocity[j, 0], velocity[j, 1], velocity[j, 2] = vx, vy, vz
        speed[j] = math.sqrt(vx * vx + vy * vy + vz * vz)
        moving = moving or speed[j] > 0.0
        ids[j] = int(raw[j, 11])
        for k in range(radii.shape[0]):
            radius_sum[j, k] = radii[k] + rho[j]
    return moving


@numba.njit(
    "void(float64[:, :], float64[:, :], float64[:], float64[:], float64[:, :], "
    "float64[:, :], float64[:, :], float64, float64[:, :], float64[:, :], "
    "float64[:, :], float64[:, :], float64[:, :], float64[:, :])",
    cache=True,
    nogil=True,
)
def obstacle_pairs(  # noqa: PLR0917 (compiled calls are positional)
    p0: np.ndarray,
    d_l: np.ndarray,
    l2: np.ndarray,
    inv_l2: np.ndarray,
    q0: np.ndarray,
    d2: np.ndarray,
    velocity: np.ndarray,
    lead_s: float,
    radius_sum: np.ndarray,
    q0_now: np.ndarray,
    x: np.ndarray,
    t: np.ndarray,
    d_o: np.ndarray,
    d: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """:func:`segment_pairs` of the obstacles moved on by a lead, and the clearances.

    ``q0_now = q0 + lead_s velocity`` (the segments where they are now: the
    data's age ``lead_s`` [s]; orientation and length kept), then
    :func:`segment_pairs` against them, then the surface clearance
    ``d = d_o - radius_sum`` [m]. Shapes as :func:`segment_pairs` and
    :func:`obstacle_table`; ``q0_now`` (N, 3) and ``d`` (N, m) are written.
    """
    for j in range(q0.shape[0]):
        for i in range(3):
            q0_now[j, i] = q0[j, i] + lead_s * velocity[j, i]
    segment_pairs(p0, d_l, l2, inv_l2, q0_now, d2, x, t, d_o)
    for j in range(d.shape[0]):
        for k in range(d.shape[1]):
            d[j, k] = d_o[j, k] - radius_sum[j, k]


@numba.njit(
    "float64(float64[:, :], float64[:], float64[:], float64[:], float64[:], "
    "float64, float64)",
    cache=True,
    nogil=True,
)
def progress_ratio(  # noqa: PLR0917 (compiled calls are positional)
    jac: np.ndarray,
    qd: np.ndarray,
    v_d: np.ndarray,
    p_d: np.ndarray,
    p: np.ndarray,
    gain: float,
    no_task_speed: float,
) -> float:  # pragma: no cover - compiled
    """``controller.policy.BlockedMonitor.progress``: how much of the task ``qd`` does.

    ``v_task = v_d + gain (p_d - p)`` [m/s]; the ratio is ``(J_p qd) .
    v_task / |v_task|^2``, and 1 when ``|v_task| < no_task_speed``.

    Args:
        jac: The TCP Jacobian ``[J_p; J_r]``, base frame, (6, n).
        qd: The command [rad/s], (n,).
        v_d: The reference's linear velocity [m/s], (3,).
        p_d: The reference position [m], (3,).
        p: The TCP position [m], (3,).
        gain: The position error's gain [1/s].
        no_task_speed: Below this task speed [m/s] every command is progress.
    """
    vx = v_d[0] + gain * (p_d[0] - p[0])
    vy = v_d[1] + gain * (p_d[1] - p[1])
    vz = v_d[2] + gain * (p_d[2] - p[2])
    norm2 = vx * vx + vy * vy + vz * vz
    if norm2 < no_task_speed * no_task_speed:
        return 1.0
    ux = uy = uz = 0.0
    for c in range(qd.shape[0]):
        ux += jac[0, c] * qd[c]
        uy += jac[1, c] * qd[c]
        uz += jac[2, c] * qd[c]
    ratio: float = (ux * vx + uy * vy + uz * vz) / norm2
    return ratio


@numba.njit("void(float64[:, :], float64[:, :])", cache=True, nogil=True)
def rate_basis(jac: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """:meth:`controller.model.RobotModel.point_rate_basis`: ``B = M J`` (12, n).

    ``M`` (``controller.model._point_rate_map``) copies the linear rows of
    pinocchio's world-frame joint Jacobian ``jac`` (6, n) and spreads the
    angular rows ``w`` so that row ``3 + 3 a + b`` is ``sum_c eps_acb w_c``:
    each entry of ``B`` is an entry of ``jac``, its negative, or zero, so the
    loop gives the product's numbers without a product.
    """
    for c in range(jac.shape[1]):
        wx, wy, wz = jac[3, c], jac[4, c], jac[5, c]
        out[0, c], out[1, c], out[2, c] = jac[0, c], jac[1, c], jac[2, c]
        out[3, c], out[4, c], out[5, c] = 0.0, -wz, wy
        out[6, c], out[7, c], out[8, c] = wz, 0.0, -wx
        out[9, c], out[10, c], out[11, c] = -wy, wx, 0.0


@numba.njit(cache=True, nogil=True)
def _cholesky(g: np.ndarray, k: int) -> bool:
    """``G = L L^T`` in place (lower triangle of ``g[:k, :k]``); False unless PD."""
    for j in range(k):
        diag = g[j, j]
        for c in range(j):
            diag -= g[j, c] * g[j, c]
        if not diag > 0.0:
            return False
        diag = math.sqrt(diag)
        g[j, j] = diag
        for i in range(j + 1, k):
            acc = g[i, j]
            for c in range(j):
                acc -= g[i, c] * g[j, c]
            g[i, j] = acc / diag
    return True


@numba.njit(cache=True, nogil=True)
def _cholesky_solve(g: np.ndarray, k: int, b: np.ndarray, y: np.ndarray) -> None:
    """``y = (L L^T)^-1 b`` with ``L`` from :func:`_cholesky` (``y`` may be ``b``)."""
    for i in range(k):
        acc = b[i]
        for c in range(i):
            acc -= g[i, c] * y[c]
        y[i] = acc / g[i, i]
    for i in range(k - 1, -1, -1):
        acc = y[i]
        for c in range(i + 1, k):
            acc -= g[c, i] * y[c]
        y[i] = acc / g[i, i]


@numba.njit(cache=True, nogil=True)
def _gram(a: np.ndarray, k: int, n: int, shift: float, g: np.ndarray) -> None:
    """Lower triangle of ``a[:k] a[:k]^T - shift I`` into ``g``."""
    for i in range(k):
        for j in range(i + 1):
            acc = 0.0
            for c in range(n):
                acc += a[i, c] * a[j, c]
            g[i, j] = acc - shift if i == j else acc


@numba.njit(cache=True, nogil=True)
def _undamped_solve(  # noqa: PLR0917 (compiled calls are positional)
    a: np.ndarray,
    k: int,
    epsilon: float,
    gram: np.ndarray,
    b: np.ndarray,
    y: np.ndarray,
) -> bool:
    """``y = (a a^T)^-1 b`` if ``sigma_min(a[:k]) >= epsilon``, else False.

    ``lambda = 0`` of eq. 2 exactly when ``a a^T - epsilon^2 I`` is positive
    definite: one Cholesky factorisation decides, a second one solves.
    """
    n = a.shape[1]
    if k > n:
        return False
    _gram(a, k, n, epsilon * epsilon, gram)
    if not _cholesky(gram, k):
        return False
    _gram(a, k, n, 0.0, gram)
    if not _cholesky(gram, k):
        return False
    _cholesky_solve(gram, k, b, y)
    return True


@numba.njit(
    "intp(float64[:, :], float64[:], float64, float64[:, :], float64[:])",
    cache=True,
    nogil=True,
)
def gram_solve(
    a: np.ndarray, b: np.ndarray, epsilon: float, gram: np.ndarray, y: np.ndarray
) -> int:
    """``y = (J J^T)^-1 b`` with ``J = a`` (k, n), when eq. 2 needs no damping.

    ``lambda = 0`` exactly when ``sigma_min(J) >= epsilon``, i.e. when ``J J^T
    - epsilon^2 I`` is positive definite: one Cholesky factorisation of it
    decides, and a second one of ``J J^T`` solves. Returns 1 with ``y``
    written, or 0 when damping (or the pseudo-inverse) is needed or ``k >
    n``: the caller then takes the general path
    (``controller.strategies.clik._gram_solve_lapack``), which
    finds ``sigma_min`` itself. ``gram`` (k, k) is scratch.
    """
    return 1 if _undamped_solve(a, a.shape[0], epsilon, gram, b, y) else 0


@numba.njit(
    "intp(float64[:, :], float64[:, :], float64[:], float64[:, :], float64[:], "
    "float64[:, :], float64[:], float64[:], float64[:], float64[:], "
    "float64[:], float64[:], float64[:], float64[:], "
    "float64[:, :], float64[:, :], intp[:], float64[:, :], float64[:, :], "
    "float64[:], boolean[:], float64[:, :], "
    "float64[:], float64[:], float64[:], float64[:], float64[:])",
    cache=True,
    nogil=True,
)
def clik_step(  # noqa: PLR0917 (compiled calls are positional)
    jac: np.ndarray,
    joint_jac: np.ndarray,
    p: np.ndarray,
    rot: np.ndarray,
    p_d: np.ndarray,
    rot_d: np.ndarray,
    v_d: np.ndarray,
    w_d: np.ndarray,
    gains: np.ndarray,
    limit: np.ndarray,
    d: np.ndarray,
    d_o: np.ndarray,
    x: np.ndarray,
    t: np.ndarray,
    seg_p0: np.ndarray,
    seg_dl: np.ndarray,
    link: np.ndarray,
    q0: np.ndarray,
    d2: np.ndarray,
    speed: np.ndarray,
    explicit: np.ndarray,
    explicit_normal: np.ndarray,
    params: np.ndarray,
    qd: np.ndarray,
    qd_nominal: np.ndarray,
    e: np.ndarray,
    diag: np.ndarray,
) -> int:
    """``controller.strategies.clik_repulsive.ClikRepulsive.step`` in one pass.

    For a :class:`~controller.geometry.DistanceScene` (pairs obstacle-major,
    ``m`` links), with the TCP Jacobian ``jac`` (6, n) and pinocchio's
    world-frame joint Jacobian ``joint_jac`` (6, n): the task error (eq. 8),
    ``qd_clik`` (eq. 2), the critical pair (least ``d - r(v)``), ``a_v``,
    the critical point's ``J_0p`` (eq. 3, from ``joint_jac``), the mode's
    ``J_M`` and the push-gain damped repulsion (``repulsion_solve``), and
    the saturations. Only the undamped case is done here (``sigma_min >=
    epsilon`` for ``J`` and ``J_M``, ``lambda_max > 0``): otherwise it
    returns 0 and the caller runs the numpy form, which finds the damping
    itself. ``explicit`` may be empty (no box pairs).

    ``params``: ``epsilon, lambda_max, r_inf, r_sup, v_inf, v_sup, d_full,
    v_rep, push_epsilon, push_damping, use_surface_distance, mode_rows``
    (the mode's rows of ``jac`` below the push rows: 0 in I, 2 in II, 3 in
    III). Writes ``qd``, ``qd_nominal`` (n), ``e`` (6) and ``diag``: ``d_min,
    a_v, r, saturation, nominal saturation, critical pair index`` (-1: none).
    Returns 1 when done.
    """
    n = jac.shape[1]
    epsilon, lambda_max = params[0], params[1]
    r_inf, r_sup, v_inf, v_sup = params[2], params[3], params[4], params[5]
    d_full, v_rep, push_epsilon = params[6], params[7], params[8]
    push_damping = params[9] != 0.0
    surface = params[10] != 0.0
    extra = int(params[11])
    if lambda_max <= 0.0:
        return 0
    # e = [P_d - P; 1/2 vee(R_d R^T - R R_d^T)] (eq. 8), b = x_dot + K e.
    m_rot = np.empty((3, 3))  # R_d R^T
    for i in range(3):
        for j in range(3):
            m_rot[i, j] = (
                rot_d[i, 0] * rot[j, 0]
                + rot_d[i, 1] * rot[j, 1]
                + rot_d[i, 2] * rot[j, 2]
            )
    for i in range(3):
        e[i] = p_d[i] - p[i]
    e[3] = 0.5 * (m_rot[2, 1] - m_rot[1, 2])
    e[4] = 0.5 * (m_rot[0, 2] - m_rot[2, 0])
    e[5] = 0.5 * (m_rot[1, 0] - m_rot[0, 1])
    b = np.empty(6)
    for i in range(3):
        b[i] = v_d[i] + gains[i] * e[i]
        b[3 + i] = w_d[i] + gains[3 + i] * e[3 + i]
    gram = np.empty((6, 6))
    y = np.empty(6)
    if not _undamped_solve(jac, 6, epsilon, gram, b, y):
        return 0
    qd_clik = np.empty(n)
    for c in range(n):
        acc = 0.0
        for i in range(6):
            acc += jac[i, c] * y[i]
        qd_clik[c] = acc
    ratio = 0.0
    for c in range(n):
        ratio = max(ratio, abs(qd_clik[c]) / limit[c])
    scale = 1.0 if ratio <= 1.0 else 1.0 / ratio
    for c in range(n):
        qd_nominal[c] = qd_clik[c] * scale
        qd[c] = qd_nominal[c]
    diag[0] = math.inf
    diag[1] = 0.0
    diag[2] = math.nan
    diag[3] = scale
    diag[4] = scale
    diag[5] = -1.0
    pairs = d.shape[0]
    if pairs == 0:
        return 1
    # The critical pair: argmin(d - r(v)) (the first, as numpy's argmin).
    m = seg_p0.shape[0]
    slope = (r_sup - r_inf) / (v_sup - v_inf)
    best = math.inf
    index = 0
    r_best = r_inf
    d_min = math.inf
    for i in range(pairs):
        j = i // m
        v = min(max(speed[j], v_inf), v_sup)
        radius = r_inf + slope * (v - v_inf)
        d_min = min(d_min, d[i])
        depth = (d[i] if surface else d_o[i]) - radius
        if depth < best:
            best, index, r_best = depth, i, radius
    d_c = d[index] if surface else d_o[index]
    if d_c >= r_best:
        a_v = 0.0
    elif d_c <= d_full:
        a_v = 1.0
    else:
        a_v = 0.5 * (1.0 + math.cos(math.pi * (d_c - d_full) / (r_best - d_full)))
    diag[0] = d_min
    diag[2] = r_best
    diag[5] = index
    if a_v == 0.0:
        return 1
    diag[1] = a_v
    # The critical point P_r on its link axis and the push direction.
    j, k = index // m, index % m
    s = x[index]
    px = seg_p0[k, 0] + s * seg_dl[k, 0]
    py = seg_p0[k, 1] + s * seg_dl[k, 1]
    pz = seg_p0[k, 2] + s * seg_dl[k, 2]
    if explicit.shape[0] > 0 and explicit[index]:
        nx, ny, nz = (
            explicit_normal[index, 0],
            explicit_normal[index, 1],
            explicit_normal[index, 2],
        )
    else:
        tt = t[index]
        dx = px - (q0[j, 0] + tt * d2[j, 0])
        dy = py - (q0[j, 1] + tt * d2[j, 1])
        dz = pz - (q0[j, 2] + tt * d2[j, 2])
        length = math.sqrt(dx * dx + dy * dy + dz * dz)
        if length >= _TINY_DISTANCE:
            nx, ny, nz = dx / length, dy / length, dz / length
        else:
            nx, ny, nz = _perpendicular(seg_dl[k, 0], seg_dl[k, 1], seg_dl[k, 2])
    # J_M = [J_0p; mode rows of J]; J_0p column c = J_v + omega x P_r (c < link).
    rows = 3 + extra
    j_m = np.zeros((rows, n))
    for c in range(min(link[k], n)):
        wx, wy, wz = joint_jac[3, c], joint_jac[4, c], joint_jac[5, c]
        j_m[0, c] = joint_jac[0, c] + wy * pz - wz * py
        j_m[1, c] = joint_jac[1, c] + wz * px - wx * pz
        j_m[2, c] = joint_jac[2, c] + wx * py - wy * px
    for row in range(extra):
        for c in range(n):
            j_m[3 + row, c] = jac[3 + row, c]
    n_tilde = np.zeros(rows)
    n_tilde[0], n_tilde[1], n_tilde[2] = nx, ny, nz
    y_m = np.empty(rows)
    if not _undamped_solve(j_m, rows, epsilon, gram, n_tilde, y_m):
        return 0
    gain2 = 0.0
    for i in range(rows):
        gain2 += n_tilde[i] * y_m[i]
    alpha = 1.0 / math.sqrt(gain2) if gain2 > 0.0 else math.inf
    if push_damping and alpha < push_epsilon:
        # Only the push rows get lambda_a (repulsion_solve); lambda_p = 0 here.
        lam_a2 = (push_epsilon - alpha) * (push_epsilon + alpha)
        _gram(j_m, rows, n, 0.0, gram)
        for i in range(3):
            gram[i, i] += lam_a2
        if not _cholesky(gram, rows):
            return 0
        _cholesky_solve(gram, rows, n_tilde, y_m)
    push = a_v * v_rep
    ratio = 0.0
    for c in range(n):
        acc = 0.0
        for row in range(rows):
            acc += j_m[row, c] * y_m[row]
        qd[c] = qd_clik[c] + push * acc
        ratio = max(ratio, abs(qd[c]) / limit[c])
    scale = 1.0 if ratio <= 1.0 else 1.0 / ratio
    for c in range(n):
        qd[c] *= scale
    diag[3] = scale
    return 1


@numba.njit(
    "intp(float64[:, :], float64[:, :], float64[:], float64[:, :], float64[:], "
    "float64[:], float64[:], float64[:], float64[:, :], float64[:, :], boolean[:])",
    cache=True,
    nogil=True,
)
def box_pairs(  # noqa: PLR0917 (compiled calls are positional)
    p0: np.ndarray,
    d_l: np.ndarray,
    centre: np.ndarray,
    rot: np.ndarray,
    half: np.ndarray,
    d_o: np.ndarray,
    x: np.ndarray,
    dist2: np.ndarray,
    normal: np.ndarray,
    witness: np.ndarray,
    inside: np.ndarray,
) -> int:
    """Every link axis (m) against one box: closest points, exactly.

    In the box frame (``rot``: box to base, ``centre``, half extents
    ``half``) the link axis is ``a + s u``, ``s`` in [0, 1], and the squared
    distance to the box, ``f(s) = sum_i max(0, |a_i + s u_i| - h_i)^2``, is
    convex and piecewise quadratic, with a break wherever ``a_i + s u_i =
    +-h_i``. Each piece's minimum is in closed form, so the least over the
    pieces is the exact minimum (no iteration). Writes per link ``d_o`` (axis
    to box surface [m]), ``x`` (= ``s``), ``dist2``, the unit normal from the
    box to the axis point and the box's witness point (base frame). An axis
    that meets the box (``f = 0``: a capsule in penetration) has no normal
    here: ``inside`` is set, and the caller measures that pair by coal's
    signed distance. Returns how many are inside.
    """
    m = p0.shape[0]
    hx, hy, hz = half[0], half[1], half[2]
    count = 0
    cuts = np.empty(8)
    for k in range(m):
        # The axis in the box frame: a = R^T (p0 - c), u = R^T d_l.
        rx, ry, rz = p0[k, 0] - centre[0], p0[k, 1] - centre[1], p0[k, 2] - centre[2]
        ax = rot[0, 0] * rx + rot[1, 0] * ry + rot[2, 0] * rz
        ay = rot[0, 1] * rx + rot[1, 1] * ry + rot[2, 1] * rz
        az = rot[0, 2] * rx + rot[1, 2] * ry + rot[2, 2] * rz
        lx, ly, lz = d_l[k, 0], d_l[k, 1], d_l[k, 2]
        ux = rot[0, 0] * lx + rot[1, 0] * ly + rot[2, 0] * lz
        uy = rot[0, 1] * lx + rot[1, 1] * ly + rot[2, 1] * lz
        uz = rot[0, 2] * lx + rot[1, 2] * ly + rot[2, 2] * lz
        a = (ax, ay, az)
        u = (ux, uy, uz)
        h = (hx, hy, hz)
        n = 0
        cuts[n] = 0.0
        n += 1
        for i in range(3):
            if u[i] != 0.0:
                for bound in (h[i], -h[i]):
                    s_cut = (bound - a[i]) / u[i]
                    if 0.0 < s_cut < 1.0:
                        cuts[n] = s_cut
                        n += 1
        cuts[n] = 1.0
        n += 1
        cuts[:n].sort()
        best_f = math.inf
        best_s = 0.0
        for piece in range(n - 1):
            lo, hi = cuts[piece], cuts[piece + 1]
            mid = 0.5 * (lo + hi)
            quad = 0.0
            lin = 0.0
            for i in range(3):
                p_i = a[i] + mid * u[i]
                if p_i > h[i]:
                    quad += u[i] * u[i]
                    lin += u[i] * (a[i] - h[i])
                elif p_i < -h[i]:
                    quad += u[i] * u[i]
                    lin += u[i] * (a[i] + h[i])
            s_opt = lo
            if quad > 0.0:
                s_opt = min(max(-lin / quad, lo), hi)
            f = 0.0
            for i in range(3):
                p_i = a[i] + s_opt * u[i]
                excess = abs(p_i) - h[i]
                if excess > 0.0:
                    f += excess * excess
            if f < best_f:
                best_f, best_s = f, s_opt
        px, py, pz = ax + best_s * ux, ay + best_s * uy, az + best_s * uz
        bx, by, bz = min(max(px, -hx), hx), min(max(py, -hy), hy), min(max(pz, -hz), hz)
        x[k] = best_s
        dist2[k] = best_f
        wx = centre[0] + rot[0, 0] * bx + rot[0, 1] * by + rot[0, 2] * bz
        wy = centre[1] + rot[1, 0] * bx + rot[1, 1] * by + rot[1, 2] * bz
        wz = centre[2] + rot[2, 0] * bx + rot[2, 1] * by + rot[2, 2] * bz
        witness[k, 0], witness[k, 1], witness[k, 2] = wx, wy, wz
        dist = math.sqrt(best_f)
        if not dist > _TINY_DISTANCE:
            inside[k] = True
            count += 1
            d_o[k] = 0.0
            normal[k, 0], normal[k, 1], normal[k, 2] = 0.0, 0.0, 0.0
            continue
        inside[k] = False
        d_o[k] = dist
        nx, ny, nz = (px - bx) / dist, (py - by) / dist, (pz - bz) / dist
        normal[k, 0] = rot[0, 0] * nx + rot[0, 1] * ny + rot[0, 2] * nz
        normal[k, 1] = rot[1, 0] * nx + rot[1, 1] * ny + rot[1, 2] * nz
        normal[k, 2] = rot[2, 0] * nx + rot[2, 1] * ny + rot[2, 2] * nz
    return count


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
    gradient: np.ndarray,
    drift: np.ndarray,
    previous: np.ndarray,
    horizon: float,
    cap_distance: float,
    cap_top: float,
    cap_floor: float,
    cap_slope: float,
    d_safe: float,
) -> tuple[float, float]:  # pragma: no cover - compiled
    """The speed cap [rad/s] from the ``capped`` rows, and the least row distance [m].

    The cap is :meth:`controller.safety.SafetyLayer.speed_cap`, branch for
    branch, at :meth:`~controller.safety.SafetyLayer.cap_distance_ahead`
    (each capping row ``horizon`` [s] ahead at the previous command's rate,
    an opening one where it is); ``d_min`` is the rows' distance now, ``inf``
    without rows.
    """
    d_min = math.inf
    d_capped = math.inf
    n = previous.shape[0]
    for i in range(d.shape[0]):
        d_min = min(d_min, d[i])
        if capped[i]:
            rate = drift[i]
            for j in range(n):
                rate += gradient[i, j] * previous[j]
            d_capped = min(d_capped, d[i] + horizon * min(rate, 0.0))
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
            :data:`controller.kernel_codes.SCALARS`, (13,).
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
    horizon = scalars[12]
    cap, d_min = _cap_and_d_min(
        d, capped, gradient, drift, previous, horizon, cap_distance, cap_top, cap_floor,
        cap_slope, d_safe,
    )  # fmt: skip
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


@numba.njit(
    "intp(float64[:], float64[:], float64[:], float64[:], float64[:])",
    cache=True,
    nogil=True,
)
def guard_clamp(
    cmd: np.ndarray,
    previous: np.ndarray,
    qd_max: np.ndarray,
    dqd_max: np.ndarray,
    out: np.ndarray,
) -> int:  # pragma: no cover - compiled
    """:meth:`controller.command_guard.CommandGuard.__call__`'s rules, whole.

    The same IEEE operations in the same order as the guard's scalar and
    array forms (so the same bits): the speed ratio ``max_j |cmd_j| /
    qd_max_j``, above 1 the command divided by it; then the change from
    ``previous``, ``max_j |change_j| / dqd_max_j``, above 1 ``previous +
    change / ratio``.

    Args:
        cmd: The command [rad/s], shape (n,).
        previous: The last command sent [rad/s], shape (n,); set to ``out``
            unless refused.
        qd_max: Joint speed limits [rad/s], shape (n,), > 0.
        dqd_max: Per-period change limits ``qdd_max dt`` [rad/s], (n,), > 0.
        out: The command to send, written [rad/s], shape (n,) (zeros when
            refused).

    Returns:
        :data:`~controller.kernel_codes.GUARD_NONFINITE` for a non-finite
        command (or one of another length; ``previous`` kept), else the bits
        :data:`~controller.kernel_codes.GUARD_SPEED_CLAMPED` and
        :data:`~controller.kernel_codes.GUARD_ACCEL_CLAMPED` of what acted.
    """
    n = out.shape[0]
    if cmd.shape[0] != n:
        out[:] = 0.0
        return GUARD_NONFINITE
    for j in range(n):
        if not math.isfinite(cmd[j]):
            out[:] = 0.0
            return GUARD_NONFINITE
    verdict = 0
    speed_ratio = abs(cmd[0]) / qd_max[0]
    for j in range(1, n):
        speed_ratio = max(speed_ratio, abs(cmd[j]) / qd_max[j])
    for j in range(n):
        out[j] = cmd[j] / speed_ratio if speed_ratio > 1.0 else cmd[j]
    if speed_ratio > 1.0:
        verdict |= GUARD_SPEED_CLAMPED
    accel_ratio = abs(out[0] - previous[0]) / dqd_max[0]
    for j in range(1, n):
        accel_ratio = max(accel_ratio, abs(out[j] - previous[j]) / dqd_max[j])
    if accel_ratio > 1.0:
        for j in range(n):
            out[j] = previous[j] + (out[j] - previous[j]) / accel_ratio
        verdict |= GUARD_ACCEL_CLAMPED
    for j in range(n):
        previous[j] = out[j]
    return verdict


@numba.njit(
    "Tuple((intp, intp, intp))(float64[:], float64[:], float64[:], float64[:, :], "
    "float64[:, :], float64[:, :], float64[:, :], intp[:], float64[:, :], intp[:], "
    "float64[:, :], float64, boolean, boolean[:], float64[:, :], float64, "
    "float64[:, :], intp[:, :], float64[:, :], float64[:], float64[:], "
    "float64[:], float64[:, :], float64[:], float64[:, :], float64[:, :], "
    "intp[:, :], boolean[:], float64[:], float64[:])",
    cache=True,
    nogil=True,
)
def layer_cycle(  # noqa: PLR0917 (compiled calls are positional)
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
    ends: np.ndarray,
    pair_index: np.ndarray,
    pair_values: np.ndarray,
    q: np.ndarray,
    desired: np.ndarray,
    previous: np.ndarray,
    joints: np.ndarray,
    scalars: np.ndarray,
    gradient: np.ndarray,
    rows_values: np.ndarray,
    rows_index: np.ndarray,
    capped: np.ndarray,
    out: np.ndarray,
    result: np.ndarray,
) -> tuple[int, int, int]:  # pragma: no cover - compiled
    r"""One cycle of the layer in one call: the rows, then the filter.

    :func:`obstacle_rows`, :func:`self_pairs` and :func:`layer_filter`, the
    same functions on the same numbers as the three calls one after the
    other (so the same bits), without the arrays of each crossing into Python
    and back. The self pairs' constants come packed, one row per pair; the
    rows' outputs are written packed as well.

    Args:
        d: As :func:`obstacle_rows` (a scene of no pairs: size 0).
        x: As :func:`obstacle_rows`.
        t: As :func:`obstacle_rows`.
        q0: As :func:`obstacle_rows`.
        d2: As :func:`obstacle_rows`.
        p0: As :func:`obstacle_rows`.
        d_l: As :func:`obstacle_rows`.
        link: As :func:`obstacle_rows`.
        velocity: As :func:`obstacle_rows`.
        obstacle_ids: As :func:`obstacle_rows`.
        basis: As :func:`obstacle_rows` and :func:`self_pairs`.
        d_influence: As :func:`obstacle_rows` and :func:`self_pairs` [m].
        has_explicit: As :func:`obstacle_rows`.
        explicit: As :func:`obstacle_rows`.
        explicit_normal: As :func:`obstacle_rows`.
        drift_offset: As :func:`obstacle_rows` [m/s].
        ends: The capsules' ``[p0; p1]`` [m], (2m, 3).
        pair_index: Per self pair ``(a, b, link_a, link_b, partner_id)``,
            (P_s, 5); no rows: no self pairs this cycle.
        pair_values: Per self pair ``(l2_a, l2_b, inv_l2_a, inv_l2_b,
            radius_sum)``, (P_s, 5).
        q: As :func:`layer_filter` [rad].
        desired: As :func:`layer_filter` [rad/s].
        previous: As :func:`layer_filter` [rad/s].
        joints: As :func:`layer_filter`.
        scalars: As :func:`layer_filter`.
        gradient: Output: the rows' gradients [m/rad], (>= rows, n).
        rows_values: Output: per row ``(d, drift)`` [m, m/s], (>= rows, 2).
        rows_index: Output: per row ``(obstacle, capsule)``, (>= rows, 2).
        capped: Output: whether each row sets the speed cap, (>= rows,).
        out: Output: the command [rad/s], (n,).
        result: Output: ``(d_self, cap, d_min, slack_max)``: the least self
            distance [m] (``inf`` without self pairs) and
            :func:`layer_filter`'s numbers.

    Returns:
        ``(rows, status, active)``: the rows written, then
        :func:`layer_filter`'s status and active rows.
    """
    count = obstacle_rows(
        d, x, t, q0, d2, p0, d_l, link, velocity, obstacle_ids, basis, d_influence,
        has_explicit, explicit, explicit_normal, drift_offset, rows_values[:, 0],
        gradient, rows_values[:, 1], rows_index[:, 0], rows_index[:, 1], capped,
    )  # fmt: skip
    d_self = math.inf
    if pair_index.shape[0]:
        written, d_self = self_pairs(
            ends, pair_index[:, 0], pair_index[:, 1], pair_index[:, 2],
            pair_index[:, 3], pair_values[:, 0], pair_values[:, 1],
            pair_values[:, 2], pair_values[:, 3], pair_values[:, 4],
            pair_index[:, 4], basis, d_influence, rows_values[count:, 0],
            gradient[count:], rows_values[count:, 1], rows_index[count:, 0],
            rows_index[count:, 1], capped[count:],
        )  # fmt: skip
        count += written
    status, active, cap, d_min, slack_max = layer_filter(
        q, desired, previous, rows_values[:count, 0], gradient[:count],
        rows_values[:count, 1], capped[:count], joints, scalars, out,
    )  # fmt: skip
    result[0] = d_self
    result[1] = cap
    result[2] = d_min
    result[3] = slack_max
    return count, status, active
