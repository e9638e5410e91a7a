"""Exceptions that the CLI turns into one-paragraph messages (never a traceback)."""


class SphbenchError(Exception):
    """Base class for user-facing errors: bad config, unknown plugin, unreadable file."""


class ConfigError(SphbenchError):
    """A run config or weights file is invalid; the message names the field and the allowed values."""


class RegistryError(SphbenchError):
    """A plugin name is unknown, duplicated, or its module failed to import."""


class RunFileError(SphbenchError):
    """A run file is missing, unreadable or of an unknown schema."""


class RunClaimedError(SphbenchError):
    """A run is being computed by another live sphbench process (it holds the run's lock file).

    Not a failure of the input: a sweep executor waits for the other process and reuses its file."""

    def __init__(self, message: str, path: object = None) -> None:
        super().__init__(message)
        self.path = path

    def __reduce__(self):  # picklable across worker processes with its path
        return (type(self), (str(self), self.path))
