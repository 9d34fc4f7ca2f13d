"""The project's one exception tree, at the bottom of the layers.

Every error the project raises on purpose derives from :class:`PdgError`, and each also
subclasses the built-in it refines, so callers may catch either. This package imports nothing,
so every layer, the pure cores included, may use it. The protocol's errors
(:mod:`protocol.errors`) are a branch of the same tree.
"""


class PdgError(Exception):
    """Root of all project errors."""


class ConfigError(PdgError, ValueError):
    """A configuration, scenario or command-line value is invalid.

    ``field`` names the offending entry (``vehicle.isp_s``, ``--speed``), ``message`` says what
    is wrong with it, and ``source`` is the file it came from, if any.
    """

    def __init__(self, field: str, message: str, source: str | None = None) -> None:
        self.field = field
        self.message = message
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{field}: {message}")


class UnknownLawError(PdgError, KeyError):
    """A guidance law name that is not registered."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "unknown law"
