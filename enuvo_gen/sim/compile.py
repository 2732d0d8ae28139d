"""Compile a CasADi function to C once and reuse the shared library, cached by content hash."""
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
from typing import Any

from enuvo_gen.errors import CompileError

__all__ = ["default_cache_dir", "find_compiler", "compiled"]


def default_cache_dir() -> Path:
    """Compiled simulator libraries live in the user cache folder (``~/.cache/enuvo-gen/sim``)."""
    from enuvo_gen.cache import user_cache_dir

    return user_cache_dir() / "sim"


def find_compiler() -> str | None:
    """The first of cc, gcc, clang on PATH, or None (then the simulator uses CasADi's VM)."""
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return path
    return None


_LOADED: dict[Any, Any] = {}


def compiled(function: ca.Function, cache_dir: str | Path | None = None, compiler: str | None = None) -> ca.Function:
    """``function`` as a CasADi external from a cached ``-O2`` shared library.

    The cache key is the SHA-256 of the function's serialisation, so a changed model recompiles.
    Raises :class:`CompileError` with the compiler's stderr if compilation fails.
    """
    key = hashlib.sha256(function.serialize().encode()).hexdigest()[:16]
    name = function.name()
    if (name, key) in _LOADED:
        return _LOADED[(name, key)]
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    lib = cache / f"{name}_{key}.so"
    if not lib.is_file():
        compiler = compiler or find_compiler()
        if compiler is None:
            raise CompileError("no C compiler found (cc, gcc or clang)")
        cache.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=cache) as tmp:
            src = f"{name}.c"
            gen = ca.CodeGenerator(src, {"with_header": False})
            gen.add(function)
            gen.generate(tmp + os.sep)
            out = Path(tmp) / lib.name
            proc = subprocess.run([compiler, "-O2", "-shared", "-fPIC", "-o", str(out), src, "-lm"],
                                  cwd=tmp, capture_output=True, text=True)
            if proc.returncode != 0:
                raise CompileError(f"compiling {name} failed", proc.stderr)
            os.replace(out, lib)
    ext = ca.external(name, str(lib))
    _LOADED[(name, key)] = ext
    return ext
