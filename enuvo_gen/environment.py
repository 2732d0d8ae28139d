"""The odd environments one run must survive: an output stream that cannot encode a character, and no usable
matplotlib configuration folder (read-only HOME, XDG_CACHE_HOME a file).

The command line (:mod:`enuvo_gen.cli`) reads the environment and calls these; library code never does.
"""
import codecs
import io
import logging
import os
import sys
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

__all__ = ["replacing_streams", "usable_folder", "matplotlib_folders", "matplotlib_fallback", "quiet_font_cache"]


#: Error handlers that cannot fail on any text.
_SAFE_ERRORS = frozenset({"replace", "backslashreplace", "xmlcharrefreplace", "namereplace", "ignore"})


def _safe_errors(encoding: str, errors: str) -> "str | None":
    """The error handler a stream of ``encoding`` needs so that no text makes it raise, or None if it has one.
    UTF-8 can encode every character but a file name's undecodable byte (a lone surrogate): that byte is written
    as it came (surrogateescape). Another encoding (ASCII, Latin-1) replaces what it cannot encode with ``?``."""
    if errors in _SAFE_ERRORS:
        return None
    try:
        utf8 = codecs.lookup(encoding).name == "utf-8"
    except LookupError:
        utf8 = False
    if utf8:
        return None if errors == "surrogateescape" else "surrogateescape"
    return "replace"


@contextmanager
def replacing_streams() -> Iterator[None]:
    """While a command runs, stdout and stderr never raise UnicodeEncodeError (an em dash on an ASCII terminal,
    ``PYTHONIOENCODING=ascii``, a pipe under ``LC_ALL=C``): :func:`_safe_errors`. Put back after, so an
    embedding program keeps its streams as they were."""
    changed = []
    for stream in (sys.stdout, sys.stderr):
        if not isinstance(stream, io.TextIOWrapper):
            continue
        errors = _safe_errors(stream.encoding, stream.errors or "strict")
        if errors is None:
            continue
        previous = stream.errors
        try:
            stream.reconfigure(errors=errors)
        except (ValueError, OSError):   # closed, or a stream that cannot be reconfigured: leave it
            continue
        changed.append((stream, previous))
    try:
        yield
    finally:
        for stream, previous in changed:
            try:
                stream.reconfigure(errors=previous)
            except (ValueError, OSError):
                pass


def usable_folder(path: Path) -> bool:
    """True when ``path`` is a writable folder, or could be made as one (its nearest existing ancestor is a
    writable folder): the test matplotlib applies to its folders (``mkdir -p``, then writable), without
    making anything."""
    probe = path
    while not os.path.lexists(probe):
        if probe.parent == probe:
            return False
        probe = probe.parent
    return probe.is_dir() and os.access(probe, os.W_OK | os.X_OK)


def matplotlib_folders(environ: Mapping[str, str]) -> tuple[Path, ...]:
    """The folders matplotlib would use under ``environ`` (Linux): ``MPLCONFIGDIR`` for both its configuration
    and its cache, else ``$XDG_CONFIG_HOME/matplotlib`` and ``$XDG_CACHE_HOME/matplotlib`` (each defaulting to
    below HOME). An empty tuple when HOME is not known either (matplotlib then has none of its own)."""
    if environ.get("MPLCONFIGDIR"):
        return (Path(environ["MPLCONFIGDIR"]),)
    try:
        home = Path(environ["HOME"]) if environ.get("HOME") else Path.home()
    except (RuntimeError, KeyError):
        return ()
    return (Path(environ.get("XDG_CONFIG_HOME") or home / ".config", "matplotlib"),
            Path(environ.get("XDG_CACHE_HOME") or home / ".cache", "matplotlib"))


def matplotlib_fallback(environ: Mapping[str, str], private: "str | Path") -> "str | None":
    """The ``MPLCONFIGDIR`` to set for this run, or None to leave matplotlib's folders as they are.

    When one of :func:`matplotlib_folders` is not usable, matplotlib would print two warnings and make its own
    temporary folder, registering its removal at exit, after the run's private temporary folder (where it
    would make it) is gone: a traceback at exit. Pointing ``MPLCONFIGDIR`` into ``private`` (the run's private
    temporary folder, removed with it) gives matplotlib a working cache, with its defaults (no matplotlibrc of
    the user's: enuvo-gen's plots set their own style)."""
    folders = matplotlib_folders(environ)
    if folders and all(usable_folder(folder) for folder in folders):
        return None
    return str(Path(private) / "matplotlib")


def quiet_font_cache() -> None:
    """matplotlib warns on stderr when it cannot save its font cache (a full disk, a file-size limit): harmless
    (it scans the fonts again next time), and it made a second line beside the one that names the file enuvo-gen
    could not write. Its font manager's warnings are dropped; its errors, and every other logger's, stay."""
    logging.getLogger("matplotlib.font_manager").setLevel(logging.ERROR)
