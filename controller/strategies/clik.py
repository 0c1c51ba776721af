r"""The closed-loop inverse kinematics every CLIK-based strategy shares.

The UR5e paper's task control (its eqs. 2 and 8) and the helpers around it,
used by ``clik_repulsive``, ``null_space``, ``task_switching``,
``orthogonal_qp``, ``configuration_control`` and ``potential_field``:

* :func:`dls_solve`: eq. 2, the damped least-squares inverse
  ``J* = J^T (J J^T + lambda^2 I)^-1`` applied to a task velocity, with the
  damping of :func:`damping_factor` (Maciejewski & Klein 1988; Chiaverini
  1997) from the smallest singular value;
* :func:`task_error`: eq. 8's position and orientation error, convergent sign;
* :func:`activation`: the repulsion's activation ``a_v`` in [0, 1] against
  the distance and the influence radius;
* :func:`saturate`: the joint speed limit, by uniform scaling (direction kept).

They were ``clik_repulsive``'s own until the other strategies needed them;
a strategy imports them from here, not from another strategy.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np

from controller import native
from controller.arrays import Matrix, Vector

__all__ = [
    "activation",
    "damping_factor",
    "dls_solve",
    "gram_solve",
    "saturate",
    "task_error",
]

_POINT_ROWS: Final = 3
"""Rows of a point Jacobian ``J_0p``: the scalar fast path of :func:`dls_solve`."""
_TWO_THIRDS_PI: Final = 2.0 * math.pi / 3.0
_NEAR_THRESHOLD: Final = 4.0
"""Below ``_NEAR_THRESHOLD epsilon^2`` the 3x3 fast path hands over to LAPACK."""
_MIN_RATIO: Final = 1e-6
"""Smallest ``sigma_min^2 / tr(G)`` the 3x3 adjugate solve is trusted with."""


def damping_factor(sigma_min: float, epsilon: float, lambda_max: float) -> float:
    r"""Damping ``lambda`` of eq. 2 from the smallest singular value.

    ``lambda = 0`` for ``sigma_min >= epsilon`` (full rank: plain
    pseudo-inverse), else ``lambda^2 = (1 - (sigma_min / epsilon)^2)
    lambda_max^2`` (Maciejewski & Klein 1988; Chiaverini 1997), rising
    smoothly to ``lambda_max`` as ``sigma_min -> 0``.

    Args:
        sigma_min: Smallest singular value of the matrix to invert, >= 0.
        epsilon: Threshold ``epsilon`` > 0.
        lambda_max: Largest damping ``lambda_max`` >= 0.

    Returns:
        ``lambda`` >= 0.
    """
    if sigma_min >= epsilon:
        return 0.0
    ratio = sigma_min / epsilon
    return lambda_max * math.sqrt(1.0 - ratio * ratio)


def dls_solve(
    a: Matrix, b: Vector, epsilon: float, lambda_max: float
) -> tuple[Vector, float]:
    r"""``J* b`` with ``J* = J^T (J J^T + lambda^2 I)^-1`` (eq. 2) for ``J = a``.

    ``sigma_min^2`` is the smallest eigenvalue of the Gram matrix ``J J^T``
    (``eigvalsh``; 0 if ``J`` has more rows than columns), ``lambda`` follows
    from :func:`damping_factor`, and eq. 2 is applied as written: one
    symmetric solve and one product. ``lambda = 0`` only when ``sigma_min >=
    epsilon > 0``, so the system is never singular then; with ``lambda_max =
    0`` and a rank-deficient ``J`` the pseudo-inverse is used instead. This
    is cheaper than ``numpy.linalg.svd`` (docs/performance.md, "Costs of the
    parts").

    Args:
        a: The matrix ``J`` to invert, shape (k, n).
        b: Right-hand side (task-space velocity), shape (k,).
        epsilon: Singular value threshold ``epsilon`` > 0.
        lambda_max: Largest damping ``lambda_max`` >= 0.

    Returns:
        ``J* b`` (n,) and the ``lambda`` used.
    """
    y, lam = gram_solve(a, b, epsilon, lambda_max)
    solution: Vector = a.T @ y
    return solution, lam


def gram_solve(
    a: Matrix, b: Vector, epsilon: float, lambda_max: float
) -> tuple[Vector, float]:
    """``y = (J J^T + lambda^2 I)^-1 b`` of eq. 2, so that ``J* b = J^T y``.

    Returns ``y`` (k,) and ``lambda``; with ``lambda_max = 0`` and a
    rank-deficient ``J``, ``y = (J J^T)^+ b`` (then ``J^T y = J^+ b``).
    """
    rows, cols = a.shape
    if rows == _POINT_ROWS and cols >= _POINT_ROWS:
        return _gram_solve3(a, b, epsilon, lambda_max)
    if rows <= cols:
        # Undamped (sigma_min >= epsilon, the common case): two compiled
        # Cholesky factorisations decide and solve (kernels.gram_solve).
        y = np.empty(rows)
        if native.gram_solve(a, b, epsilon, np.empty((rows, rows)), y):
            return y, 0.0
    return _gram_solve_lapack(a, b, epsilon, lambda_max)


def _gram_solve_lapack(
    a: Matrix, b: Vector, epsilon: float, lambda_max: float
) -> tuple[Vector, float]:
    """:func:`gram_solve` through LAPACK (``eigvalsh``, ``solve``), any shape."""
    rows, cols = a.shape
    gram = a @ a.T
    sigma_min2 = float(np.linalg.eigvalsh(gram)[0]) if rows <= cols else 0.0
    lam = damping_factor(math.sqrt(max(sigma_min2, 0.0)), epsilon, lambda_max)
    if lam > 0.0:
        gram[np.diag_indices(rows)] += lam * lam
    elif sigma_min2 < epsilon * epsilon:
        # lambda_max = 0 and J rank-deficient: the Moore-Penrose limit,
        # J^+ b = J^T (J J^T)^+ b with (J J^T)^+ = (J^+)^T J^+.
        j_pinv = np.linalg.pinv(a)
        pinv: Vector = j_pinv.T @ (j_pinv @ b)
        return pinv, 0.0
    y: Vector = np.linalg.solve(gram, b).astype(np.float64, copy=False)
    return y, lam


def _gram_solve3(
    a: Matrix, b: Vector, epsilon: float, lambda_max: float
) -> tuple[Vector, float]:
    r""":func:`gram_solve` for a (3, n) ``J_0p`` (Mode I), with scalar algebra.

    The smallest eigenvalue of the symmetric 3x3 Gram matrix ``G = J J^T``
    comes from the closed form (O. K. Smith, "Eigenvalues of a symmetric 3 x 3
    matrix", Commun. ACM 4(4):168, 1961): with ``q = tr(G) / 3``, ``p^2 =
    |G - q I|_F^2 / 6`` and ``B = (G - q I) / p``, the eigenvalues are
    ``q + 2 p cos(phi + 2 pi j / 3)``, ``phi = acos(det(B) / 2) / 3``; ``j =
    1`` gives the smallest. Its error reaches ~1e-8 of ``tr(G)`` for
    (near-)repeated eigenvalues, and the adjugate solve is inaccurate for rank
    <= 1, so wherever ``sigma_min^2 < max(4 epsilon^2, 1e-6 tr(G))``
    (damping possible, or conditioning poor) the LAPACK path decides.
    Otherwise ``lambda = 0``, ``cond(G) <= 1e6``, and ``G y = b`` is solved by
    the adjugate: about 3x cheaper than the LAPACK path for these tiny
    matrices.
    """
    (g00, g01, g02), (_, g11, g12), (_, _, g22) = (a @ a.T).tolist()
    off = g01 * g01 + g02 * g02 + g12 * g12
    q = (g00 + g11 + g22) / 3.0
    d0, d1, d2 = g00 - q, g11 - q, g22 - q
    p2 = (d0 * d0 + d1 * d1 + d2 * d2 + 2.0 * off) / 6.0
    p = math.sqrt(p2)
    if p2 * p <= 0.0:
        sigma_min2 = q  # G = q I (or so small that p^3 underflows)
    else:
        det_b = (
            d0 * (d1 * d2 - g12 * g12)
            - g01 * (g01 * d2 - g12 * g02)
            + g02 * (g01 * g12 - d1 * g02)
        ) / (p2 * p)
        phi = math.acos(min(max(0.5 * det_b, -1.0), 1.0)) / 3.0
        sigma_min2 = q + 2.0 * p * math.cos(phi + _TWO_THIRDS_PI)
    if sigma_min2 < max(_NEAR_THRESHOLD * epsilon * epsilon, _MIN_RATIO * 3.0 * q):
        # Near (or below) the damping threshold, and ill-conditioned: the
        # closed form loses accuracy for (near-)repeated eigenvalues (acos
        # near +/-1) and the adjugate for rank <= 1; LAPACK decides there.
        return _gram_solve_lapack(a, b, epsilon, lambda_max)
    lam = 0.0
    # Here sigma_min >= 2 epsilon (lambda = 0) and cond(G) <= 1 / _MIN_RATIO.
    # Adjugate of the symmetric matrix, then y = adj(G) b / det(G).
    c00 = g11 * g22 - g12 * g12
    c01 = g02 * g12 - g01 * g22
    c02 = g01 * g12 - g02 * g11
    c11 = g00 * g22 - g02 * g02
    c12 = g01 * g02 - g00 * g12
    c22 = g00 * g11 - g01 * g01
    det = g00 * c00 + g01 * c01 + g02 * c02
    b0, b1, b2 = b.tolist()
    y = np.array(
        [
            (c00 * b0 + c01 * b1 + c02 * b2) / det,
            (c01 * b0 + c11 * b1 + c12 * b2) / det,
            (c02 * b0 + c12 * b1 + c22 * b2) / det,
        ]
    )
    return y, lam


def task_error(p: Vector, r: Matrix, p_d: Vector, r_d: Matrix) -> Vector:
    r"""The CLIK error ``e = [e_p; e_r]`` of eq. 8 (convergent sign).

    ``e_p = P_d - P`` (the paper prints ``P - P_d``; see Deviations) and
    ``e_r = 1/2 (i x i_d + j x j_d + k x k_d)`` with ``i, j, k`` the columns
    of ``R`` and ``i_d, j_d, k_d`` those of ``R_d``. Since
    ``sum_c a_c x b_c = vee(B A^T - A B^T)`` for matrices of columns, ``e_r =
    1/2 vee(R_d R^T - R R_d^T)``, which costs one 3x3 product.

    Args:
        p: TCP position ``P`` [m], base frame, shape (3,).
        r: TCP rotation ``R``, base frame, shape (3, 3).
        p_d: Desired position ``P_d`` [m], shape (3,).
        r_d: Desired rotation ``R_d``, shape (3, 3).

    Returns:
        ``[e_p [m]; e_r [rad]]``, base frame, shape (6,).
    """
    m = (r_d @ r.T).tolist()
    e = np.empty(6)
    e[:3] = p_d - p
    e[3] = 0.5 * (m[2][1] - m[1][2])
    e[4] = 0.5 * (m[0][2] - m[2][0])
    e[5] = 0.5 * (m[1][0] - m[0][1])
    return e


def activation(d: float, r: float, d_full: float) -> float:
    r"""Activation factor ``a_v(d)`` of eq. 7 (ours: a raised cosine).

    ``1`` for ``d <= d_full``, ``(1 + cos(pi (d - d_full) / (r - d_full))) /
    2`` for ``d_full < d < r``, ``0`` for ``d >= r``; C1 at both ends.

    Args:
        d: Distance to the critical obstacle [m] (negative: penetrating).
        r: Influence radius [m], ``> d_full``.
        d_full: Distance of full activation [m].

    Returns:
        ``a_v`` in [0, 1].
    """
    if d >= r:
        return 0.0
    if d <= d_full:
        return 1.0
    return 0.5 * (1.0 + math.cos(math.pi * (d - d_full) / (r - d_full)))


def saturate(qd: Vector, limit: Vector) -> tuple[Vector, float]:
    r"""Scale ``qd`` as a whole so that ``|qd_i| <= limit_i`` for every joint.

    Args:
        qd: Joint velocities [rad/s], shape (n,).
        limit: Per-joint speed limits [rad/s], shape (n,), > 0.

    Returns:
        The scaled velocities (same direction) and the factor in (0, 1].
    """
    ratio = float((np.abs(qd) / limit).max())
    if ratio <= 1.0:
        return qd, 1.0
    scale = 1.0 / ratio
    return qd * scale, scale


# ------------------------------------------------------------ the strategy
