"""Compile a CasADi function to C once and reuse the shared library, cached by content hash.

A library is loaded (its constructors run) only from a folder private to the user (:mod:`enuvo_gen.io.trusted`:
owned by the user, writable by no one else; created mode 0700 whatever the umask), only when it is a regular
file of the user's that no one else can write, and only when its size and SHA-256 match the record written
beside it at build time (``<lib>.so.sha256``): a truncated, replaced or foreign library is rebuilt, never
loaded. When the folder is not private, the library is built in a private temporary folder for this run
only, with one warning line. Each build happens in its own folder ``.build-XXXXXXXX`` under the cache,
locked (flock) while it lives, with the compiler's TMPDIR pointed into it; the next run removes the build
folders whose lock nobody holds (left by a killed run). A library is checked and built under a lock of its own
(``<lib>.so.lock``, flock), so threads or processes that ask for the same library at once build it once.
"""
import atexit
import functools
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import casadi as ca

from ..errors import CompileError, compile_failure
from .atomic import FILL_LOCK_SUFFIX, fill_lock, locked_folder, remove_dead_folders, write_checked
from .cache import user_cache_dir
from .trusted import UnreadableInput, make_private_dir, private_file_problem, read_bounded, sha256_file

__all__ = ["default_cache_dir", "find_compiler", "compiled", "compiled_library", "library_problem", "BUILD_PREFIX",
           "RECORD_SUFFIX", "LOCK_SUFFIX"]

#: Name prefix of the per-build folders under the cache.
BUILD_PREFIX = ".build-"
#: Suffix of the record "<size> <sha256>" written beside each library at build time.
RECORD_SUFFIX = ".sha256"
#: Suffix of the lock file beside each library, held (flock) while it is checked and built.
LOCK_SUFFIX = FILL_LOCK_SUFFIX
#: Largest library loaded (the real ones are tens of kB).
MAX_LIBRARY_BYTES = 64 << 20
#: Build folders of earlier versions (``tempfile`` names, no lock): removed once old enough.
_LEGACY_PREFIX = "tmp"
#: A build folder without its lock file (killed before it took it) older than this is dead [s].
_UNLOCKED_BUILD_AGE_S = 600.0


def default_cache_dir() -> Path:
    """Compiled simulator libraries live in the user cache folder (``~/.cache/enuvo-gen/sim``)."""
    return user_cache_dir() / "sim"


def find_compiler() -> str | None:
    """The first of cc, gcc, clang on PATH, or None (then the simulator uses CasADi's VM)."""
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return path
    return None


#: The private temporary folders of this process (used when the cache is not private), removed at exit.
_SCRATCH: list[Path] = []


def library_problem(lib: Path) -> str | None:
    """Why the library ``lib`` must not be loaded (see the module doc), or None when it may be."""
    for path in (lib, lib.with_name(lib.name + RECORD_SUFFIX)):
        problem = private_file_problem(path)
        if problem is not None:
            return f"{path.name} {problem}"
    try:
        record = read_bounded(lib.with_name(lib.name + RECORD_SUFFIX), 200).decode("ascii").split()
        size, digest = sha256_file(lib, MAX_LIBRARY_BYTES)
    except (OSError, UnreadableInput, UnicodeDecodeError) as exc:
        return f"{lib.name} cannot be checked ({exc})"
    if record != [str(size), digest]:
        return f"{lib.name} differs from what was built (size or checksum)"
    return None


def _remove_dead_builds(cache: Path) -> None:
    """Remove the build folders of killed runs: those whose lock nobody holds (never a live build's)."""
    remove_dead_folders(cache, (BUILD_PREFIX, _LEGACY_PREFIX), _UNLOCKED_BUILD_AGE_S)


def _build(function: ca.Function, lib: Path, compiler: str | None, extra_source: str = "",
           also: Sequence[ca.Function] = ()) -> None:
    """Compile ``function`` and ``also`` (and ``extra_source``, C appended to CasADi's) into ``lib`` (and its
    record) through a locked build folder beside it."""
    compiler = compiler or find_compiler()
    if compiler is None:
        raise CompileError("no C compiler found (cc, gcc or clang)")
    name = function.name()
    build, fd = locked_folder(lib.parent, BUILD_PREFIX)
    try:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        for f in (function, *also):
            gen.add(f)
        # The source is made in memory and written here, checked (CasADi's own generate() writes it unchecked:
        # a full disk or a file-size limit cut it, and the compiler then reported the cut as syntax errors).
        write_checked(build / f"{name}.c", (gen.dump() + extra_source).encode("utf-8"))
        out = build / lib.name
        # The compiler's own temporaries (cc*.s, ...) go into the build folder too, removed with it.
        env = dict(os.environ, TMPDIR=str(build))
        proc = subprocess.run([compiler, "-O2", "-shared", "-fPIC", "-o", str(out), f"{name}.c", "-lm"],
                              cwd=build, env=env, capture_output=True, text=True)
        if proc.returncode != 0:   # could it not write its output, that, not its log, is the error
            raise compile_failure(f"compiling {name} failed", proc.stderr, proc.returncode, str(out))
        os.chmod(out, 0o700)
        blob = out.read_bytes()
        record = build / "record"
        record.write_text(f"{len(blob)} {hashlib.sha256(blob).hexdigest()}\n", encoding="ascii")
        os.chmod(record, 0o600)
        os.replace(out, lib)
        os.replace(record, lib.with_name(lib.name + RECORD_SUFFIX))
    finally:
        shutil.rmtree(build, ignore_errors=True)
        if fd is not None:
            os.close(fd)


def _scratch_dir() -> Path:
    """A private folder for this process's libraries, removed at exit (used when the cache is not private)."""
    if not _SCRATCH or not _SCRATCH[-1].is_dir():   # (a run's temporary folder may have been removed)
        _SCRATCH.append(Path(tempfile.mkdtemp(prefix="enuvo-gen-sim-")))
        atexit.register(shutil.rmtree, _SCRATCH[-1], True)
    return _SCRATCH[-1]


def compiled(function: ca.Function, cache_dir: str | Path | None = None, compiler: str | None = None) -> ca.Function:
    """``function`` as a CasADi external from a cached ``-O2`` shared library.

    The cache key is the SHA-256 of the function's serialisation, so a changed model recompiles.
    Raises :class:`CompileError` with the compiler's stderr if compilation fails.
    """
    digest = hashlib.sha256(function.serialize().encode()).hexdigest()
    return _loaded(_Content(digest, function), None if cache_dir is None else os.path.abspath(cache_dir), compiler)


@dataclass(frozen=True)
class _Content:
    """A CasADi function, equal to and hashed as the SHA-256 of its serialisation (its library's cache key)."""

    digest: str
    function: ca.Function = field(compare=False)


@functools.cache
def _loaded(content: _Content, cache_dir: str | None, compiler: str | None) -> ca.Function:
    """The external of ``content``'s function, built (or found) in ``cache_dir``.

    Cached for the process by the function's content, not by an object's id. It must be process-wide: a library
    that ``ca.external`` has loaded stays mapped until the process exits (CasADi keeps the handle, and unloading
    code a live Function may call is unsafe), so it is checked and loaded once and shared by every caller; loading
    it again would map the same file twice, and a file changed on disk must never be loaded into a process that
    already maps it (module doc: a truncated library, once loaded, is a SIGBUS).
    """
    function = content.function
    return ca.external(function.name(), str(compiled_library(function, cache_dir, compiler)))


def compiled_library(function: ca.Function, cache_dir: str | Path | None = None, compiler: str | None = None,
                     extra_source: str = "", also: Sequence[ca.Function] = ()) -> Path:
    """The checked shared library of ``function`` and the functions ``also`` (CasADi's C, each exported by its
    name, plus ``extra_source``), built when missing: the path :func:`compiled` loads as a CasADi external, and
    ``sim/batch.py`` loads with ctypes."""
    blob = "".join(f.serialize() for f in (function, *also)) + extra_source
    key = hashlib.sha256(blob.encode()).hexdigest()[:16]
    name = function.name()
    cache = Path(os.path.abspath(cache_dir if cache_dir is not None else default_cache_dir()))
    problem = make_private_dir(cache)
    if problem is not None:
        _warn_not_private(str(cache), problem)
        cache = _scratch_dir()
    else:
        _remove_dead_builds(cache)
    lib = cache / f"{name}_{key}.so"
    if library_problem(lib) is not None:
        # One build of a library however many threads or processes (the suite's workers share the cache)
        # ask at once: the others wait on its lock (atomic.fill_lock, as the caches' entries) and find it built.
        with fill_lock(lib):
            if library_problem(lib) is not None:
                _build(function, lib, compiler, extra_source, also)
    return lib


@functools.cache
def _warn_not_private(cache: str, problem: str) -> None:
    """One warning line per folder and process (cached: said once)."""
    print(f"enuvo-gen: warning: simulator cache {cache} {problem}; compiling into a private temporary "
          "folder for this run", file=sys.stderr)
