"""The project's error hierarchy: messages a user can act on.

Command lines turn any :class:`PlatoonError` into exit status 2 and one line on stderr.
"""


class PlatoonError(Exception):
    """Base of every error the project raises on purpose."""


class ConfigError(PlatoonError):
    """An impossible or unknown setting (headway <= 0, an unknown scenario, ...)."""


class InputError(PlatoonError):
    """A file the user gave cannot be used (missing, empty, malformed, non-physical)."""
