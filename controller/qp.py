r"""Small dense quadratic programs for the QP strategies: KKT solves and quadprog.

Every problem here has the shape

.. code-block:: text

    min_x  1/2 x^T H x + c^T x
    s.t.   G x = h                      (Equality; optionally regularised)
           lower <= x <= upper          (Bounds)

with ``H`` symmetric positive definite (the strategies add ``mu I``), a few
variables (the joints, ``n = 6`` or ``7``) and a few equality rows. It is
built as mink-style named tuples (:class:`Objective`, :class:`Equality`,
:class:`Bounds`) and solved in one of two ways:

* **Equality only** (:func:`solve_equality`): the KKT system
  ``[[H, G^T], [G, -delta I]] [x; nu] = [-c; h]`` by one LAPACK ``solve``
  (the linear system of eq. 5 of "With Proximity Servoing towards Safe
  Human-Robot-Interaction"). Its solution is linear in ``(c, h)``, so many
  right-hand sides sharing ``H`` and ``G`` are solved in one call (``c`` and
  ``h`` of shape ``(n, k)`` and ``(m, k)``): the orthogonal-QP strategy solves
  all its sampled avoidance directions at once. ``delta > 0`` regularises the
  equality into the penalty ``1 / (2 delta) |G x - h|^2`` (the second
  Lagrange condition becomes ``G x - delta nu = h``), which keeps the system
  quasi-definite, hence solvable, when ``G`` loses rank: it is the damped
  least squares of the equality rows, as ``J^T (J J^T + lambda^2 I)^-1`` is
  with ``delta = lambda^2``.
* **With bounds** (:func:`solve_qp`): ``quadprog`` (Goldfarb-Idnani dual
  active set; D. Goldfarb, A. Idnani, "A numerically stable dual method for
  solving strictly convex quadratic programs", Math. Programming 27:1-33,
  1983, doi:10.1007/BF02591962). A regularised equality (``delta > 0``) is
  folded into the objective first, so quadprog only sees hard equalities of
  full row rank.

:func:`solve_batch` combines the two: the KKT solution of every right-hand
side, and quadprog only for the columns whose KKT solution leaves the bounds
(the active-set compensation of the paper's eqs. 11-12).

Failure is typed: :class:`NoSolutionFound` (pink's convention), never an
``assert`` (mink's weak spot) and never a NaN. Callers in the control loop
catch it and fall back to a command of their own (the strategies document
theirs). Pure: no I/O; ``quadprog`` is imported here and nowhere else.
"""

from __future__ import annotations

from typing import NamedTuple, TypeAlias

import numpy as np
import numpy.typing as npt
import quadprog

from controller.arrays import Matrix, Vector
from controller.errors import ControllerError

__all__ = [
    "Bounds",
    "Equality",
    "Mask",
    "NoSolutionFound",
    "Objective",
    "QpBatch",
    "solve_batch",
    "solve_equality",
    "solve_qp",
]

Mask: TypeAlias = npt.NDArray[np.bool_]
"""A boolean array, one entry per right-hand side."""


class NoSolutionFound(ControllerError):  # noqa: N818 (pink's name)
    """A QP has no solution (inconsistent constraints) or the solve broke down.

    Attributes:
        reason: What went wrong, e.g. quadprog's message.
    """

    def __init__(self, reason: str) -> None:
        super().__init__(f"QP has no solution: {reason}")
        self.reason = reason


class Objective(NamedTuple):
    r"""The cost ``1/2 x^T H x + c^T x``.

    Attributes:
        H: Hessian, symmetric positive definite, shape (n, n).
        c: Linear term, shape (n,) (or (n, k) for :func:`solve_equality`).
    """

    H: Matrix
    c: Vector


class Equality(NamedTuple):
    r"""The constraint ``G x = h``, hard (``delta = 0``) or regularised.

    Attributes:
        G: Constraint matrix, shape (m, n); full row rank if ``delta = 0``.
        h: Right-hand side, shape (m,) (or (m, k) for :func:`solve_equality`).
        delta: Regularisation ``delta >= 0``: the constraint becomes the
            penalty ``1 / (2 delta) |G x - h|^2`` (``delta = lambda^2`` of
            damped least squares).
    """

    G: Matrix
    h: Vector
    delta: float = 0.0


class Bounds(NamedTuple):
    """The box ``lower <= x <= upper``.

    Attributes:
        lower: Lower bounds, shape (n,), finite.
        upper: Upper bounds, shape (n,), finite, ``>= lower``.
    """

    lower: Vector
    upper: Vector

    def contains(self, x: Matrix, tol: float = 1e-9) -> Mask:
        """Whether each column of ``x`` (n,) or (n, k) is inside (bool, () or (k,))."""
        lower, upper = self.lower - tol, self.upper + tol
        if x.ndim > 1:
            lower, upper = lower[:, None], upper[:, None]
        inside: Mask = np.asarray(((x >= lower) & (x <= upper)).all(axis=0))
        return inside


class QpBatch(NamedTuple):
    """Solutions of :func:`solve_batch`, one column per right-hand side.

    Attributes:
        x: Solutions, shape (n, k); zero in columns that are not feasible.
        feasible: Whether column ``i`` was solved, shape (k,) (bool).
        bounded: Whether column ``i`` needed the bounds (quadprog), (k,).
    """

    x: Matrix
    feasible: Mask
    bounded: Mask


def solve_equality(objective: Objective, equality: Equality) -> Matrix:
    r"""Solve the equality-constrained QP by its KKT system (no bounds).

    ``[[H, G^T], [G, -delta I]] [x; nu] = [-c; h]``. ``c`` and ``h`` may carry
    ``k`` right-hand sides as columns, solved in one LAPACK call.

    Args:
        objective: ``H`` (n, n) and ``c`` (n,) or (n, k).
        equality: ``G`` (m, n), ``h`` (m,) or (m, k), ``delta``.

    Returns:
        ``x`` of shape (n,) or (n, k).

    Raises:
        NoSolutionFound: If the KKT matrix is singular or the result is not
            finite (a hard equality of deficient rank).
    """
    h_mat, c = objective
    g, h, delta = equality
    n = h_mat.shape[0]
    m = g.shape[0]
    kkt = np.empty((n + m, n + m))
    kkt[:n, :n] = h_mat
    kkt[:n, n:] = g.T
    kkt[n:, :n] = g
    kkt[n:, n:] = 0.0
    if delta > 0.0:
        kkt[n:, n:][np.diag_indices(m)] = -delta
    rhs = np.concatenate([-c, h], axis=0)
    try:
        solution = np.linalg.solve(kkt, rhs)
    except np.linalg.LinAlgError as error:
        raise NoSolutionFound(f"singular KKT system ({error})") from None
    x: Matrix = solution[:n]
    if not np.isfinite(x).all():
        raise NoSolutionFound("non-finite KKT solution")
    return x


def solve_qp(objective: Objective, equality: Equality | None, bounds: Bounds) -> Vector:
    r"""Solve the QP with bounds by quadprog (Goldfarb-Idnani).

    quadprog minimises ``1/2 x^T H x - a^T x`` subject to ``C^T x >= b``,
    the first ``meq`` rows as equalities: here ``a = -c`` and
    ``C = [G^T, I, -I]``, ``b = [h, lower, -upper]``. A regularised equality
    (``delta > 0``) is folded into the objective as its penalty:
    ``H + G^T G / delta``, ``c - G^T h / delta``.

    Args:
        objective: ``H`` (n, n) positive definite and ``c`` (n,).
        equality: ``G x = h`` with ``h`` (m,), or ``None``.
        bounds: The box (n,) each; must satisfy ``lower <= upper``.

    Returns:
        ``x`` (n,).

    Raises:
        NoSolutionFound: If the constraints are inconsistent (quadprog:
            "constraints are inconsistent, no solution"), ``H`` is not
            positive definite, the box is empty, or the result is not finite.
    """
    h_mat, c = objective
    n = h_mat.shape[0]
    lower, upper = bounds
    if not np.all(lower <= upper):
        raise NoSolutionFound("empty box: lower > upper")
    hessian = np.array(h_mat, dtype=np.float64)
    linear = np.array(c, dtype=np.float64)
    blocks = [np.eye(n), -np.eye(n)]
    values = [lower, -upper]
    meq = 0
    if equality is not None:
        g, h, delta = equality
        if delta > 0.0:
            hessian = hessian + (g.T @ g) / delta
            linear = linear - (g.T @ h) / delta
        else:
            blocks.insert(0, g.T)
            values.insert(0, h)
            meq = g.shape[0]
    hessian = 0.5 * (hessian + hessian.T)
    try:
        x = quadprog.solve_qp(
            hessian,
            -linear,
            np.hstack(blocks),
            np.concatenate(values),
            meq,
        )[0]
    except ValueError as error:
        raise NoSolutionFound(str(error)) from None
    solution: Vector = np.asarray(x, dtype=np.float64)
    if not np.isfinite(solution).all():
        raise NoSolutionFound("non-finite quadprog solution")
    return solution


def solve_batch(
    objective: Objective, equality: Equality, bounds: Bounds | None = None
) -> QpBatch:
    r"""Solve ``k`` QPs sharing ``H``, ``G``, ``delta`` and the bounds.

    Every column first by the KKT system (:func:`solve_equality`, one call);
    a column whose solution leaves the box is solved again with the bounds
    (:func:`solve_qp`); a column that quadprog finds infeasible is marked so
    (and zero).

    Args:
        objective: ``H`` (n, n), ``c`` (n, k).
        equality: ``G`` (m, n), ``h`` (m, k), ``delta``.
        bounds: The box, or ``None`` for equality only.

    Returns:
        The solutions and which columns are feasible and bounded.

    Raises:
        NoSolutionFound: If the shared KKT system itself cannot be solved.
    """
    x = solve_equality(objective, equality)
    k = x.shape[1]
    feasible = np.ones(k, dtype=bool)
    bounded = np.zeros(k, dtype=bool)
    if bounds is None:
        return QpBatch(x, feasible, bounded)
    outside = np.flatnonzero(~bounds.contains(x))
    for i in outside.tolist():
        bounded[i] = True
        column = Equality(equality.G, equality.h[:, i], equality.delta)
        try:
            x[:, i] = solve_qp(
                Objective(objective.H, objective.c[:, i]), column, bounds
            )
        except NoSolutionFound:
            x[:, i] = 0.0
            feasible[i] = False
    return QpBatch(x, feasible, bounded)
