"""Errors of the robot emulator."""

from __future__ import annotations

__all__ = ["EmulatorError"]


class EmulatorError(Exception):
    """The emulator cannot start or go on (a port taken, a bad address).

    Configuration errors are :class:`protocol.process.config.ConfigError`.
    """
