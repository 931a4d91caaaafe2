"""Errors the simulator raises on purpose."""

from avalanche.errors import AvalancheError, ConfigError

__all__ = ["ConfigError", "SitlError"]


class SitlError(AvalancheError):
    """Root of the simulator's errors."""
