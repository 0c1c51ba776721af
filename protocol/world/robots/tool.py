"""Tool and payload capsules: what the arm carries, avoided like its links.

A description's capsules stop at the flange. A gripper, a tool or a part in
the gripper is added as more capsules on the flange frame (the last DH frame,
``link = dof``: origin at the flange centre, z out of the flange along the tool
axis), each given as seven numbers ``[x0, y0, z0, x1, y1, z1, radius]`` [m]:
the segment's two endpoints in the flange frame and the radius. The controller
(``tool_capsules``, its distance scene and the safety layer) and the emulator
(the same key, its ground truth) read the same list, so a tool is avoided and
judged as the links are.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Final

from protocol.world.robots.description import Capsule, RobotDescription

__all__ = ["TOOL_CAPSULE_FIELDS", "check_tool", "with_tool"]

TOOL_CAPSULE_FIELDS: Final = 7
"""Numbers per tool capsule: two endpoints (3 + 3) and the radius."""


def check_tool(capsules: Sequence[Sequence[float]]) -> None:
    """Raise if ``capsules`` is not a list of tool capsules (see :func:`with_tool`).

    Raises:
        ValueError: A capsule that is not seven finite numbers with a radius
            > 0 (the message names which).
    """
    _tool_capsules(0, capsules)


def _tool_capsules(link: int, capsules: Sequence[Sequence[float]]) -> list[Capsule]:
    added = []
    for i, numbers in enumerate(capsules):
        values = tuple(float(x) for x in numbers)
        if len(values) != TOOL_CAPSULE_FIELDS or not all(map(math.isfinite, values)):
            msg = (
                f"tool capsule {i}: need {TOOL_CAPSULE_FIELDS} finite numbers "
                f"[x0, y0, z0, x1, y1, z1, radius] in the flange frame, got {numbers!r}"
            )
            raise ValueError(msg)
        added.append(Capsule(link, values[0:3], values[3:6], values[6], f"tool_{i}"))
    return added


def with_tool(
    description: RobotDescription, capsules: Sequence[Sequence[float]]
) -> RobotDescription:
    """``description`` with ``capsules`` added on its flange frame.

    Args:
        description: The arm.
        capsules: One ``[x0, y0, z0, x1, y1, z1, radius]`` per capsule, in the
            flange frame [m]; named ``tool_0``, ``tool_1``, ...

    Returns:
        ``description`` itself when there are none, else a copy with the
        capsules appended.

    Raises:
        ValueError: As :func:`check_tool`.
    """
    if not capsules:
        return description
    added = _tool_capsules(description.dof, capsules)
    return dataclasses.replace(description, capsules=(*description.capsules, *added))
