"""A small on-disk store of deterministic design results (weights, regions, bounds, gate rows), by content key.

Each entry is a JSON file ``<user cache>/design/<kind>_<sha256 of the key>.json``, written to a temporary
name and swapped in (two runs at once never see half a file). Only results that are a pure function of the
key are stored (same numbers in, same runs, same answer), so a hit is what a fresh computation would give;
an unreadable or read-only store only costs the computation.

An entry holds the value's JSON text with its sha256 and the kind and sha256 of the key it was stored for
(:data:`ENTRY_FORMAT`); it is a hit only when all three agree, so an entry cut short, edited by hand, copied
from another key or written by another version (valid JSON of another shape, which the caller would fail on)
is a miss, computed again and stored over.

Two runs (or threads) that miss the same entry at once compute it once: the first takes an exclusive lock
on ``<entry>.lock`` while it computes, and the others wait for that lock and then read its entry
(:func:`cached_json`). The lock is ``flock``, so a killed run releases it; a signal interrupts the wait.

A stored gate row or region decides what an export claims, so the store is trusted as the symbolic cache is
(:mod:`enuvo_gen.io.trusted`): the folder is created mode 0700 and used only when it is private to the user, and an
entry is read only when it is a regular file of the user's that no one else can write. Otherwise the result is
computed and not stored, with one warning line per folder and process.
"""
import functools
import hashlib
import json
import os
import sys
from pathlib import Path
from typing import Any, Callable

from .atomic import fill_lock
from .cache import user_cache_dir
from .trusted import make_private_dir, private_file_problem

__all__ = ["cached_json", "lookup", "keep", "sources", "ENTRY_FORMAT"]

#: The format of an entry: {"format": ENTRY_FORMAT, "kind": kind, "key_sha256": sha256 of the key,
#: "value_sha256": sha256 of value_json, "value_json": the value as JSON text}.
ENTRY_FORMAT = "enuvo-gen design store 2"


def sources(*modules: Any) -> bytes:
    """The source bytes of ``modules`` (modules or file paths) for a key: a stored result names the code that
    computed it, so a changed source is a new entry, never a stale hit."""
    return b"\0".join(Path(m if isinstance(m, (str, Path)) else str(m.__file__)).read_bytes() for m in modules)


def cached_json(kind: str, key: bytes, build: Callable[[], Any]) -> Any:
    """The stored value of (kind, key), else ``build()`` (stored for next time); values are JSON data.

    A miss computes under the entry's lock (module doc), so a run that missed while another was computing the
    same entry waits and reads it instead of computing it again."""
    hit, value = lookup(kind, key)
    if hit:
        return value
    with fill_lock(_entry(kind, key)):
        hit, value = lookup(kind, key)
        if hit:
            return value
        value = build()
        keep(kind, key, value)
    return value


def lookup(kind: str, key: bytes) -> tuple[bool, Any]:
    """(True, the stored value) of (kind, key), or (False, None) when there is none or it may not be read."""
    path = _entry(kind, key)
    if path is not None and private_file_problem(path) is None:
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
            text = doc["value_json"]
            if (doc["format"] == ENTRY_FORMAT and doc["kind"] == kind and doc["key_sha256"] == _sha256(key)
                    and doc["value_sha256"] == _sha256(text.encode("utf-8"))):
                return True, json.loads(text)
        except (OSError, ValueError, KeyError, TypeError, AttributeError):   # AttributeError: text not a string
            pass
    return False, None


def _sha256(blob: bytes) -> str:
    return hashlib.sha256(blob).hexdigest()


def keep(kind: str, key: bytes, value: Any) -> None:
    """Store ``value`` (JSON data) as (kind, key), written whole or not at all; a store that cannot be used
    keeps nothing."""
    path = _entry(kind, key)
    if path is None:
        return
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    try:
        text = json.dumps(value)
        tmp.write_text(json.dumps({"format": ENTRY_FORMAT, "kind": kind, "key_sha256": _sha256(key),
                                   "value_sha256": _sha256(text.encode("utf-8")), "value_json": text}),
                       encoding="utf-8")
        os.replace(tmp, path)
    except OSError:   # a full disk: nothing kept, and no cut temporary left in the store
        tmp.unlink(missing_ok=True)


def _entry(kind: str, key: bytes) -> "Path | None":
    """The entry's path in the user's store, or None (with one warning) when the store is not private."""
    folder = user_cache_dir() / "design"
    problem = make_private_dir(folder)
    if problem is not None:
        _warn_not_private(str(folder), problem)
        return None
    return folder / f"{kind}_{hashlib.sha256(key).hexdigest()[:24]}.json"


@functools.cache
def _warn_not_private(folder: str, problem: str) -> None:
    """One warning line per folder and process."""
    print(f"enuvo-gen: warning: design store {folder} {problem}; running without it", file=sys.stderr)
