"""User-facing errors. The CLI prints ``str(err)`` on one line and exits with code 2 (as it does
for an OS error on a named path). Exit codes of ``evennicer``: 0 success; 1 the work ran but did not
succeed (``run``: tracking lost or failed; ``bench``: some job failed); 2 bad input."""


class EvennicerError(Exception):
    """A problem the user can fix: bad input file, bad config value, missing data."""


class ConfigError(EvennicerError):
    """A config file or ``--set`` override is invalid."""


class DataError(EvennicerError):
    """A dataset, image, pose or event file is missing or malformed."""


class RunError(EvennicerError):
    """A run directory problem (exists without --force, nothing to resume, ...)."""
