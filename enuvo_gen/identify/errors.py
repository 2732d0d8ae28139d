"""The identification's domain errors: a log that cannot be used, an estimate that cannot be made (exit 2)."""
from ..errors import EnuvoError

__all__ = ["LogError", "IdentificationError"]


class LogError(EnuvoError, ValueError):
    """A log file that cannot be used: one line ``FILE:LINE: column NAME: problem`` (exit 2).

    The line is the file's line number (1 is the format line), so an editor jumps to it; a problem of the
    whole file (too short, too quiet) names the last line and the column that lacks what is needed.
    """

    exit_code = 2


class IdentificationError(EnuvoError, ValueError):
    """An estimate the log cannot give: a parameter it does not determine, a regression without rank (exit 2).

    The message names the log, what is missing and the experiment that would supply it.
    """

    exit_code = 2
