"""Type aliases for the numpy arrays of the controller's computational core.

numpy's typing cannot express shapes, so every alias is a float64 (or intp)
array of any rank; each use site states the shape, units and frame in its
docstring (``(3,)`` [m] in the base frame, ``(6, n)``, ...).
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
import numpy.typing as npt

__all__ = ["IndexArray", "Matrix", "Vector"]

Vector: TypeAlias = npt.NDArray[np.float64]
"""A 1-D float64 array, e.g. ``q`` (n,) [rad] or a point (3,) [m]."""

Matrix: TypeAlias = npt.NDArray[np.float64]
"""A 2-D (or stacked 3-D) float64 array, e.g. ``J`` (6, n) or ``R`` (3, 3)."""

IndexArray: TypeAlias = npt.NDArray[np.intp]
"""A 1-D integer array of indices, e.g. the capsule of every distance pair."""

BoolArray: TypeAlias = npt.NDArray[np.bool_]
"""A 1-D boolean array, e.g. which pairs set the speed cap."""
