"""Exceptions that the CLI turns into one-paragraph messages (never a traceback)."""


class SphbenchError(Exception):
    """Base class for user-facing errors: bad config, unknown plugin, unreadable file."""


class ConfigError(SphbenchError):
    """A run config or weights file is invalid; the message names the field and the allowed values."""


class RegistryError(SphbenchError):
    """A plugin name is unknown, duplicated, or its module failed to import."""


class RunFileError(SphbenchError):
    """A run file is missing, unreadable or of an unknown schema."""
