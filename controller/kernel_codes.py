"""The numbers the compiled kernels exchange with Python: status codes, table rows.

Apart from :mod:`controller.kernels` (which compiles with numba) so that the
controller can read them without importing numba when it runs the kernels'
ahead-of-time build (:mod:`controller.native`).
"""

from __future__ import annotations

__all__ = [
    "FILTER_CLIPPED",
    "FILTER_FALLBACK",
    "FILTER_NONFINITE_COMMAND",
    "FILTER_NONFINITE_Q",
    "FILTER_SLACK",
    "FILTER_SOLVED",
    "FILTER_UNCHANGED",
    "GUARD_ACCEL_CLAMPED",
    "GUARD_NONFINITE",
    "GUARD_SPEED_CLAMPED",
    "JOINT_ROWS",
    "QP_DEGENERATE",
    "QP_INFEASIBLE",
    "QP_OK",
    "SCALARS",
    "SHAPE_BOX",
    "SHAPE_CAPSULE",
    "SHAPE_SPHERE",
    "TABLE_COLUMNS",
]

QP_OK = 0
""":func:`controller.kernels.box_qp` found the minimiser."""
QP_INFEASIBLE = 1
"""The constraints cannot all hold (no step can reduce the violation)."""
QP_DEGENERATE = 2
"""A constraint to add was linearly dependent on the active ones, or the
iterations ran out: the caller should use another solver."""

FILTER_UNCHANGED = 0
"""The command met every constraint and is returned as it is.

Returned by :func:`controller.kernels.layer_filter`, as are the others."""
FILTER_CLIPPED = 1
"""No damper in reach: the command clipped into the box."""
FILTER_SOLVED = 2
"""The QP with hard dampers solved."""
FILTER_SLACK = 3
"""The dampers could not all hold: the least-violating command (slack)."""
FILTER_FALLBACK = 4
"""The compiled solver reported a breakdown: solve again with quadprog."""
FILTER_NONFINITE_COMMAND = 5
"""The desired or the previous command is not finite."""
FILTER_NONFINITE_Q = 6
"""The joint positions are not finite."""

GUARD_SPEED_CLAMPED = 1
"""Bit of :func:`controller.kernels.guard_clamp`'s result: scaled onto the speeds."""
GUARD_ACCEL_CLAMPED = 2
"""Bit of the same: the change scaled onto ``qdd_max dt``."""
GUARD_NONFINITE = 4
"""The command was not finite (or of another length): refused, nothing else done."""

JOINT_ROWS = (
    "qd_max", "dqd", "dqd_inner", "q_mid", "q_free", "q_min", "q_max",
    "joint_influence", "joint_gain", "weights",
)  # fmt: skip
"""The rows of :func:`controller.kernels.layer_filter`'s ``joints`` table, in order."""
SCALARS = (
    "d_influence", "gain", "gain_d_safe", "joint_margin", "cap_distance",
    "active_tol", "check_tol", "cap_top", "cap_floor", "cap_slope", "d_safe",
    "slack_weight", "cap_horizon_s",
)  # fmt: skip
"""The entries of :func:`controller.kernels.layer_filter`'s ``scalars``, in order."""

SHAPE_SPHERE = 0
"""Column 0 of :func:`controller.kernels.obstacle_table`'s ``raw`` rows: a sphere."""
SHAPE_CAPSULE = 1
"""The same: a capsule (its axis is its local z)."""
SHAPE_BOX = 2
"""The same: a box (its pairs are measured apart: its segment is its centre)."""
TABLE_COLUMNS = (
    "shape", "x", "y", "z", "qx", "qy", "qz", "qw", "vx", "vy", "vz", "id",
    "size_0", "size_1", "size_2",
)  # fmt: skip
"""The columns of :func:`controller.kernels.obstacle_table`'s ``raw`` rows, in
order: shape code, centre [m], quaternion ``(x, y, z, w)``, velocity [m/s],
feed id, and the shape's size fields [m] padded with zeros."""
