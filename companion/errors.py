"""Errors the companion raises on purpose."""

from avalanche.errors import AvalancheError, ConfigError

__all__ = ["CompanionError", "ConfigError", "TrajectoryError"]


class CompanionError(AvalancheError):
    """Root of the companion's errors."""


class TrajectoryError(CompanionError):
    """Planning or setpoint generation failed (TOPPRA or Ruckig reported an error)."""
