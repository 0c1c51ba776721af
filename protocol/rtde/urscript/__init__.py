"""URScript programs shipped with swerve, as text.

``swerve_control.script`` implements :mod:`protocol.rtde.command_channel` on a real UR
arm. It lives here, with the register map it spells, because two processes need
it: the controller uploads it to the robot's port 30003, and the emulator
recognises it by name and emulates it natively.
"""

from __future__ import annotations

from importlib import resources
from typing import Final

__all__ = ["SWERVE_PROGRAM_FILE", "load_swerve_program"]

SWERVE_PROGRAM_FILE: Final = "swerve_control.script"
"""File name of the shipped program inside this package."""


def load_swerve_program() -> str:
    """The text of ``swerve_control.script``, as shipped with the package."""
    return (
        resources.files(__name__)
        .joinpath(SWERVE_PROGRAM_FILE)
        .read_text(encoding="utf-8")
    )
