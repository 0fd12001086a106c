"""The one exception family of maggie-hw.

Every error the package raises on purpose derives from :class:`MaggieError`, so that an
entry point can catch it, print one clear line and exit non-zero, the way python-can's
``CanError`` family lets its users catch everything the library means to say.
"""

from __future__ import annotations


class MaggieError(Exception):
    """Base class of every error maggie-hw raises on purpose."""


class FileError(MaggieError):
    """Something in a file is wrong: names the file, its line, the key and what was expected."""

    def __init__(self, source: str, key: str, message: str, line: int | None = None) -> None:
        self.source = source
        self.key = key
        self.line = line
        self.detail = message
        where = f"{source}:{line}" if line else source
        super().__init__(f"{where}: {key}: {message}" if key else f"{where}: {message}")


class ScenarioError(FileError):
    """A scenario file is malformed."""


class StateFileError(MaggieError):
    """A saved learning state is corrupt, truncated or belongs to another scenario."""


class StateAccessError(MaggieError):
    """The state directory cannot be used as it is: read-only, full, not a directory, or in
    use by another service. Starting afresh would not help. ``temporary``: a condition that
    passes by itself — a full disk (``disk_full``) once space is freed, a filesystem mounted
    read-only after an error once it is remounted, an I/O error, a lock a predecessor still
    holds as it ends — which systemd should try again (exit 75); otherwise the directory
    needs seeing to (its permissions, what it is: exit 2)."""

    def __init__(self, message: str, disk_full: bool = False, temporary: bool = False) -> None:
        super().__init__(message)
        self.disk_full = disk_full
        self.temporary = temporary or disk_full


class StateWriteError(StateAccessError):
    """Writing the state failed (disk full, an I/O error). What was durable stays durable;
    the write that failed left nothing behind and can be tried again."""

    def __init__(self, message: str, disk_full: bool, temporary: bool = False) -> None:
        super().__init__(message, disk_full, temporary)


class HardwareUnavailable(MaggieError):
    """The robot's hardware cannot be reached now (adapter unplugged, boards silent): worth
    trying again later, unlike a configuration error."""


class InfeasibleActionError(MaggieError):
    """An action was asked for in a state where the scenario does not allow it."""


class ImpossibleTransition(MaggieError):
    """An object machine was asked to move where the scenario says no change of the world
    leads: the scenario misses a change the world made, or a sensor misread."""


class ConfigError(MaggieError):
    """A command-line option or configuration value is not acceptable."""


class ConfigFileError(FileError, ConfigError):
    """A configuration file is malformed."""
