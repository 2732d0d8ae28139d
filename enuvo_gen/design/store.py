"""A small on-disk store of deterministic design results (weights, regions, bounds, gate rows), by content key.

Each entry is a JSON file ``<user cache>/design/<kind>_<sha256 of the key>.json``, written to a temporary
name and swapped in (two runs at once never see half a file). Only results that are a pure function of the
key are stored (same numbers in, same runs, same answer), so a hit is what a fresh computation would give;
an unreadable or read-only store only costs the computation.

A stored gate row or region decides what an export claims, so the store is trusted as the symbolic cache is
(:mod:`enuvo_gen.trusted`): the folder is created mode 0700 and used only when it is private to the user, and an
entry is read only when it is a regular file of the user's that no one else can write. Otherwise the result is
computed and not stored, with one warning line per folder and process.
"""
import functools
import hashlib
import json
import os
import sys
from typing import Any, Callable

__all__ = ["cached_json"]


def cached_json(kind: str, key: bytes, build: Callable[[], Any]) -> Any:
    """The stored value of (kind, key), else ``build()`` (stored for next time); values are JSON data."""
    from ..cache import user_cache_dir
    from ..trusted import make_private_dir, private_file_problem

    folder = user_cache_dir() / "design"
    problem = make_private_dir(folder)
    if problem is not None:
        _warn_not_private(str(folder), problem)
        return build()
    path = folder / f"{kind}_{hashlib.sha256(key).hexdigest()[:24]}.json"
    if private_file_problem(path) is None:
        try:
            return json.loads(path.read_text(encoding="utf-8"))["value"]
        except (OSError, ValueError, KeyError, TypeError):
            pass
    value = build()
    try:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps({"value": value}), encoding="utf-8")
        os.replace(tmp, path)
    except OSError:
        pass
    return value


@functools.cache
def _warn_not_private(folder: str, problem: str) -> None:
    """One warning line per folder and process."""
    print(f"enuvo-gen: warning: design store {folder} {problem}; running without it", file=sys.stderr)
