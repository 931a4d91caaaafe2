"""The project's exception root."""


class AvalancheError(Exception):
    """Root of every error this project raises on purpose."""


class ConfigError(AvalancheError, ValueError):
    """A configuration value is missing, malformed or impossible.

    The message is one line that names the field and the reason, ready for a CLI to print.
    """

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason
