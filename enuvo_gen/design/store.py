"""A small on-disk store of deterministic design results (weights, regions, bounds, gate rows), by content key.

Each entry is a JSON file ``<user cache>/design/<kind>_<sha256 of the key>.json``, written to a temporary
name and swapped in (two runs at once never see half a file). Only results that are a pure function of the
key are stored (same numbers in, same runs, same answer), so a hit is what a fresh computation would give;
an unreadable or read-only store only costs the computation.
"""
import hashlib
import json
import os
from typing import Any, Callable

__all__ = ["cached_json"]


def cached_json(kind: str, key: bytes, build: Callable[[], Any]) -> Any:
    """The stored value of (kind, key), else ``build()`` (stored for next time); values are JSON data."""
    from ..cache import user_cache_dir

    path = user_cache_dir() / "design" / f"{kind}_{hashlib.sha256(key).hexdigest()[:24]}.json"
    try:
        return json.loads(path.read_text(encoding="utf-8"))["value"]
    except (OSError, ValueError, KeyError, TypeError):
        pass
    value = build()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps({"value": value}), encoding="utf-8")
        os.replace(tmp, path)
    except OSError:
        pass
    return value
