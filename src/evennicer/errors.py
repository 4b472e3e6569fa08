"""User-facing errors. The CLI prints ``str(err)`` on one line and exits with code 2."""


class EvennicerError(Exception):
    """A problem the user can fix: bad input file, bad config value, missing data."""


class ConfigError(EvennicerError):
    """A config file or ``--set`` override is invalid."""


class DataError(EvennicerError):
    """A dataset, image, pose or event file is missing or malformed."""


class RunError(EvennicerError):
    """A run directory problem (exists without --force, nothing to resume, ...)."""
