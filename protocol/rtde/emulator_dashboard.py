"""The emulator's own dashboard commands: what tells it from a real arm.

UR's Dashboard Server answers a command it does not know with ``could not
understand: '<command>'``. swerve's emulator adds commands that start with
:data:`EMULATOR_PREFIX` (docs/emulator.md, "Robot stops"); one of them,
:data:`IDENTIFY_COMMAND`, lets the controller know whether it talks to the
emulator (which writes its ground-truth clearance into an output register) or
to a real arm (where that register means nothing), before anything moves.
"""

from __future__ import annotations

from typing import Final

__all__ = ["EMULATOR_PREFIX", "IDENTIFY_COMMAND", "IDENTITY_REPLY"]

EMULATOR_PREFIX: Final = "emulator"
"""Every emulator-only dashboard command starts with this word."""

IDENTIFY_COMMAND: Final = f"{EMULATOR_PREFIX} identify"
"""Asks the dashboard whether it is swerve's emulator."""

IDENTITY_REPLY: Final = "Emulator: swerve robot_emulator"
"""The emulator's reply to :data:`IDENTIFY_COMMAND` (a real arm: ``could not
understand``)."""
