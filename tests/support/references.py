"""Task references for tests: a TCP point to reach and a rotation to hold."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from controller.strategies.base import TaskReference

__all__ = ["task_reference"]

_VECTOR3 = (3,)


def task_reference(
    position: npt.ArrayLike,
    velocity: npt.ArrayLike,
    rotation: npt.ArrayLike,
) -> TaskReference:
    """A reference that moves the TCP point and holds a rotation.

    Args:
        position: Desired TCP position ``P_d`` in the base frame [m], (3,).
        velocity: Planned TCP linear velocity ``v_d`` [m/s], shape (3,).
        rotation: Rotation ``R_d`` to hold, base frame, shape (3, 3); the
            planned angular velocity ``w_d`` is zero.

    Returns:
        The task reference.

    Raises:
        ValueError: If a shape is wrong or a value is not finite.
    """
    p_d = np.array(position, dtype=np.float64)
    v_d = np.array(velocity, dtype=np.float64)
    r_d = np.array(rotation, dtype=np.float64)
    if p_d.shape != _VECTOR3 or v_d.shape != _VECTOR3 or r_d.shape != (3, 3):
        msg = (
            "position and velocity must have shape (3,) and rotation (3, 3), got "
            f"{p_d.shape}, {v_d.shape}, {r_d.shape}"
        )
        raise ValueError(msg)
    if not (np.all(np.isfinite(p_d)) and np.all(np.isfinite(v_d))):
        msg = "position and velocity must be finite"
        raise ValueError(msg)
    if not np.all(np.isfinite(r_d)):
        msg = "rotation must be finite"
        raise ValueError(msg)
    return TaskReference(p_d=p_d, R_d=r_d, v_d=v_d, w_d=np.zeros(3))
