"""Domain exceptions of enuvo-gen, each a subclass of the built-in it refines."""

__all__ = ["EnuvoError", "ParameterError", "TemplateError", "CompileError", "StaleError"]


class EnuvoError(Exception):
    """Base of enuvo-gen's own errors; the CLI turns these into one-line messages."""

    exit_code = 1


class ParameterError(EnuvoError, ValueError):
    """A parameter file that cannot be used: names the file, the key and the problem (exit 2)."""

    exit_code = 2


class TemplateError(EnuvoError, RuntimeError):
    """A template that fails to render (missing name, syntax error)."""

    exit_code = 2


class CompileError(EnuvoError, RuntimeError):
    """A C compiler run that failed; carries the compiler's stderr."""

    def __init__(self, message, stderr=""):
        super().__init__(message if not stderr else f"{message}\n{stderr}")
        self.stderr = stderr


class StaleError(EnuvoError, RuntimeError):
    """generated/ differs from what the committed inputs generate."""
