"""Domain exceptions of enuvo-gen: all under :class:`EnuvoError`, each also the built-in it refines.

The command line turns every :class:`EnuvoError` into one line ``enuvo-gen CMD: error: ...`` and
exits with its ``exit_code`` (2: bad input from the user, 3: a controller that does not balance,
1: everything else), never a traceback.
"""

__all__ = ["EnuvoError", "UsageError", "FieldError", "ParameterError", "TemplateError", "CompileError", "StaleError",
           "SpecError", "CPrintError", "UntranslatableError", "OutputError", "UnstableError", "os_error_reason",
           "compile_failure", "write_failure"]


import errno as _errno
import os as _os
import re as _re

#: What a write error means for the user, beside the errno's own text.
_ERRNO_HINTS = {_errno.EFBIG: " (the process's file-size limit, ulimit -f, or the file system's)",
                _errno.ENOSPC: " (the disk or its quota is full)", _errno.EDQUOT: " (the disk quota is full)",
                _errno.EROFS: " (the file system is mounted read-only)"}


#: What a compiler or linker prints when it cannot write its output, by errno (collect2 reports a linker killed
#: by SIGXFSZ, the file-size limit's signal, as "File size limit exceeded").
_WRITE_FAILURES = ((_errno.EFBIG, "File too large"), (_errno.EFBIG, "File size limit exceeded"),
                   (_errno.ENOSPC, "No space left on device"), (_errno.EDQUOT, "Disk quota exceeded"),
                   (_errno.EROFS, "Read-only file system"))
#: SIGXFSZ: a compiler killed by it wrote past the file-size limit.
_SIGXFSZ = 25


def write_failure(stderr: str, returncode: int = 0) -> int | None:
    """The errno of a compiler run that failed because it could not write a file (its stderr says so, or it was
    killed by SIGXFSZ), or None: then the file, not the compiler's log, is what a message names."""
    if returncode == -_SIGXFSZ:
        return _errno.EFBIG
    return next((code for code, text in _WRITE_FAILURES if text in stderr), None)


def os_error_reason(exc: OSError) -> str:
    """The errno's meaning for a one-line message: its text, and for a full disk, a file-size limit or a read-only
    file system what that is."""
    return f"{exc.strerror or exc}{_ERRNO_HINTS.get(exc.errno or 0, '')}"


class EnuvoError(Exception):
    """Base of enuvo-gen's own errors; the CLI turns these into one-line messages."""

    exit_code = 1


class UsageError(EnuvoError, ValueError):
    """A command-line option that cannot be used: names the option and the problem (exit 2)."""

    exit_code = 2


class FieldError(UsageError):
    """A value library code cannot use, named by its field (``hardware.current_limit``, ``export.rate``), not by
    an option: the command line names its own option for the field (``cli.FIELD_OPTIONS``) (exit 2)."""

    def __init__(self, field: str, problem: str) -> None:
        super().__init__(f"{field}: {problem}")
        self.field = field
        self.problem = problem


class ParameterError(EnuvoError, ValueError):
    """A parameter file that cannot be used: names the file, the key and the problem (exit 2)."""

    exit_code = 2


class TemplateError(EnuvoError, RuntimeError):
    """A template that fails to render (missing name, syntax error)."""

    exit_code = 2


class CompileError(EnuvoError, RuntimeError):
    """A C compiler run that failed; carries the compiler's stderr."""

    def __init__(self, message: str, stderr: str = "") -> None:
        super().__init__(message if not stderr else f"{message}\n{stderr}")
        self.stderr = stderr


class StaleError(EnuvoError, RuntimeError):
    """generated/ differs from what the committed inputs generate."""


class SpecError(EnuvoError, ValueError):
    """A function spec that cannot be emitted (bad name, unbound symbol, duplicate input)."""


class CPrintError(EnuvoError, TypeError):
    """An expression node, symbol, name or port the C printer cannot print."""


class UntranslatableError(EnuvoError, TypeError):
    """A SymPy node or symbol the CasADi translator has no counterpart for."""


class OutputError(EnuvoError, ValueError):
    """An output path that cannot be used: a file where a folder is wanted, a folder or file enuvo-gen did
    not write, a missing parent folder, a wrong extension, an unwritable location (exit 2)."""

    exit_code = 2


class UnstableError(EnuvoError, RuntimeError):
    """A controller that does not balance the nominal plant in the sampled-data loop (exit 3).

    ``finding`` says what fails, ``remedy`` what to run instead; the message is both. A caller whose user
    has other options (export-c has no --u-max) keeps the finding and gives its own remedy.
    """

    exit_code = 3

    def __init__(self, finding: str, remedy: str = "") -> None:
        super().__init__(f"{finding}; {remedy}" if remedy else finding)
        self.finding = finding
        self.remedy = remedy



#: The file a compiler's write failure names (gcc: "error writing to F:", "error closing F:"; ld: "cannot open
#: output file F:").
_WRITTEN_FILE = _re.compile(r"(?:writing to|closing|output file|open) '?([^':\s]+)'?:")


def compile_failure(message: str, stderr: str, returncode: int = 0, output: str | None = None) -> "CompileError | OSError":
    """The error of a compiler run that failed: when it could not write (:func:`write_failure`), an OSError naming
    the file it names (else ``output``) with the errno's meaning (exit 2, one line, as every write error: the
    compiler's log would only repeat it for every source); else a :class:`CompileError` with the log."""
    code = write_failure(stderr, returncode)
    if code is None:
        return CompileError(message, stderr)
    named = _WRITTEN_FILE.search(stderr)
    return OSError(code, _os.strerror(code), named.group(1) if named else output)
