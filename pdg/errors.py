"""The project's one exception tree.

Every error the project raises on purpose derives from :class:`PdgError`, and each also
subclasses the built-in it refines, so callers may catch either. This module imports nothing,
so every layer, the pure cores included, may use it.
"""


class PdgError(Exception):
    """Root of all project errors."""


class ConfigError(PdgError, ValueError):
    """A configuration or scenario file is invalid. ``field`` names the offending entry."""

    def __init__(self, field: str, message: str, source: str | None = None) -> None:
        self.field = field
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{field}: {message}")


class UnknownLawError(PdgError, KeyError):
    """A guidance law name that is not registered."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "unknown law"
