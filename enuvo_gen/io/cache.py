"""On-disk cache of the parameter-independent symbolic results (derived model, verdicts, report LaTeX).

The derivation and the verdicts on the printed equations do not depend on the parameter values (the
only exceptions, the sign claims and the mass-matrix check, are evaluated fresh at every run). They
depend on ``derive/``'s sources, on SymPy, on the Python version and on the few enuvo-gen modules that
build cached content; the cache key is a SHA-256 of all of these, so a change to any of them is a miss.

An entry is one file ``<name>-<key>.pickle``: a header line, the SHA-256 of the payload, the payload
(a pickle of ``{"key": ..., "value": ...}``). It is written to a temporary file in the same folder and
moved into place with ``os.replace``, so a reader sees a whole entry or none, and two processes filling
the same entry at once each write their own temporary file (the last rename wins; both are equal). Any
problem reading an entry (missing, truncated, wrong header or checksum, unpickling error, other key) is a
miss: the value is rebuilt and the entry rewritten. Only files this cache wrote are ever unpickled, and
only from the folder the caller names, and only when that folder is private to the user (owned by the user,
writable by no one else, as ssh treats its keys; :mod:`enuvo_gen.io.trusted`) and the entry is a regular file owned
by the user that no one else can write: otherwise the cache is not used (every lookup is a miss, nothing is
stored) and :attr:`SymbolicCache.untrusted` says why. The folder is created mode 0700 whatever the umask.

Besides the entries, the folder holds :data:`IMPORT_SCANS`, the import scans the key is computed from
(:class:`_ImportScans`: JSON in the same frame, same trust rules, not keyed).

The library never picks a folder on its own: callers pass ``directory`` (the command line passes
``--cache-dir``, default :func:`user_cache_dir`).
"""
import argparse
import functools
import hashlib
import json
import os
import pickle
import sys
import tempfile
from importlib.resources import files
from pathlib import Path
from typing import Any, Callable, TypeVar

from .. import __version__
from .atomic import fill_lock
from .resources import derive_sources
from .trusted import UnreadableInput, make_private_dir, private_dir_problem, private_file_problem, read_bounded

T = TypeVar("T")

__all__ = ["CACHE_FORMAT", "CACHE_MAGIC", "IMPORT_SCANS", "ImportScan", "builder_sources", "builder_modules", "SymbolicCache", "cache_key", "user_cache_dir", "cached", "command_cache"]

#: Bumped when the layout of the cached values changes.
CACHE_FORMAT = 1
#: The first line of every cache file (then the payload's sha256).
CACHE_MAGIC = b"enuvo-gen symbolic cache %d\n" % CACHE_FORMAT
#: Largest entry read (the largest real one is tens of kB).
MAX_ENTRY_BYTES = 64 << 20
#: The modules that build or store cached values (besides all of derive/): the cache itself and every module
#: that calls it (:func:`cached`, ``lookup``/``put``). What they import from enuvo_gen, transitively, shapes the
#: values too and is found by :func:`builder_modules` (nothing else is listed by hand).
_CACHE_USERS = ("io/cache.py", "numbers.py", "report.py", "codegen/generate.py")


def user_cache_dir() -> Path:
    """The per-user cache folder: ``$XDG_CACHE_HOME/enuvo-gen``, else ``~/.cache/enuvo-gen``."""
    base = os.environ.get("XDG_CACHE_HOME")
    if not base or not os.path.isabs(base):   # the XDG spec: a relative value is invalid, ignore it
        base = os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "enuvo-gen"


def builder_sources(scan: "ImportScan | None" = None) -> dict[str, bytes]:
    """{name: bytes} of derive/'s sources and of the enuvo-gen modules that build cached values
    (``scan``: see :func:`builder_modules`)."""
    out = {f"derive/{name}": blob for name, blob in derive_sources().items()}
    out.update({f"enuvo_gen/{name}": blob for name, blob in builder_modules(scan).items()})
    return out


@functools.cache
def _imported_modules(source: bytes, name: str) -> frozenset[str]:
    """enuvo_gen modules (``codegen/specs.py`` form) that the module ``name`` imports anywhere in its code.

    Imports are statements, so only statement lists are walked (a function's lazy import included), not the
    expressions inside them: the same set as ``ast.walk`` over every node, at a tenth of the cost (it runs for
    each builder module in every command that opens the cache). Memoised on the exact bytes.
    """
    import ast

    package = ["enuvo_gen"] + name.split("/")[:-1]
    found: set[str] = set()
    todo: list[ast.AST] = [ast.parse(source)]
    while todo:
        node = todo.pop()
        if isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            dotted = base + (node.module.split(".") if node.module else [])
            candidates = [dotted + [alias.name] for alias in node.names] + [dotted]
        elif isinstance(node, ast.Import):
            candidates = [alias.name.split(".") for alias in node.names]
        else:
            for field in ("body", "orelse", "finalbody", "handlers", "cases"):
                todo.extend(getattr(node, field, ()))
            continue
        found |= {"/".join(c[1:]) for c in candidates if c[:1] == ["enuvo_gen"] and len(c) > 1}
    return frozenset(found)


def builder_modules(scan: "ImportScan | None" = None) -> dict[str, bytes]:
    """{``codegen/specs.py``-style name: bytes} of :data:`_CACHE_USERS` and of every enuvo_gen module they
    import, transitively, but derive/ (:func:`builder_sources` takes all of it); read through
    importlib.resources, so it works from a wheel.

    ``scan(source, name)``: the enuvo_gen modules ``source`` imports (default: :func:`_imported_modules`;
    :class:`SymbolicCache` passes its folder's memo of earlier scans, :class:`_ImportScans`).
    """
    scan = _imported_modules if scan is None else scan
    pkg = files("enuvo_gen")
    out: dict[str, bytes] = {}
    todo, seen = list(_CACHE_USERS), set()
    while todo:
        name = todo.pop()
        # each name is looked up once (a module imported by many would cost a file-system probe for each)
        if name in seen or name in out or name.split("/")[0] in ("derive", "derive.py"):   # derive/: whole
            continue
        seen.add(name)
        for candidate in (f"{name}.py" if not name.endswith(".py") else name, f"{name}/__init__.py"):
            path = pkg.joinpath(*candidate.split("/"))
            if path.is_file():
                out[candidate] = path.read_bytes()
                todo += [m for m in sorted(scan(out[candidate], candidate)) if m not in out]
                break
    return dict(sorted(out.items()))


def cache_key(sources: dict[str, bytes] | None = None, sympy_version: str | None = None,
              python_version: str | None = None, scan: "ImportScan | None" = None) -> str:
    """SHA-256 (hex) over the builder sources, the SymPy and Python versions and enuvo-gen's version.

    Defaults: the installed sources (read through importlib.resources, so it works from a wheel; ``scan``
    as in :func:`builder_modules`), the imported SymPy's version and the running interpreter's version.
    """
    if sources is None:
        sources = builder_sources(scan)
    if sympy_version is None:
        import sympy

        sympy_version = sympy.__version__
    if python_version is None:
        python_version = f"{sys.implementation.name}-{sys.version_info[0]}.{sys.version_info[1]}." \
                         f"{sys.version_info[2]}-pickle{pickle.HIGHEST_PROTOCOL}"
    h = hashlib.sha256()
    for part in (f"format {CACHE_FORMAT}", f"enuvo-gen {__version__}", f"sympy {sympy_version}",
                 f"python {python_version}"):
        h.update(part.encode() + b"\0")
    for name in sorted(sources):
        h.update(name.encode() + b"\0" + hashlib.sha256(sources[name]).digest())
    return h.hexdigest()


def _unpickle(payload: bytes) -> Any:
    """``pickle.loads`` with SymPy's evaluation off.

    SymPy pickles a node as its class and its ``args`` and unpickles it by calling the constructor, which
    by default evaluates: every Add and Mul is flattened, sorted and combined again, every function's
    ``eval`` runs (most of the time of loading an entry). The args of a stored node are already its
    canonical args, so building it unevaluated gives the equal object without redoing that work, and a node
    its writer built unevaluated on purpose comes back as written (evaluating would change it). SymPy
    memoises constructors on their args alone, not on the flag; it clears that cache whenever the flag
    changes (``global_parameters.__setattr__``), so no node built here is served to a later evaluating call.
    """
    from sympy.core.parameters import evaluate

    with evaluate(False):
        return pickle.loads(payload)


def _framed(payload: bytes) -> bytes:
    """An entry's bytes: :data:`CACHE_MAGIC`, the payload's sha256 (hex) and a newline, the payload."""
    return CACHE_MAGIC + hashlib.sha256(payload).hexdigest().encode() + b"\n" + payload


def _read_framed(path: Path) -> tuple[bool, bytes | str]:
    """``(True, payload)`` of the entry ``path`` when it is a private regular file (:mod:`enuvo_gen.io.trusted`)
    with a whole header and a matching checksum, else ``(False, reason)`` (``"miss"``: there is none)."""
    problem = private_file_problem(path)
    if problem == "missing":
        return False, "miss"
    if problem is not None:
        return False, f"entry not used: {problem}"
    try:
        blob = read_bounded(path, MAX_ENTRY_BYTES)
    except FileNotFoundError:
        return False, "miss"
    except UnreadableInput as exc:
        return False, f"entry not used: {exc}"
    except OSError as exc:
        return False, f"unreadable ({exc.strerror})"
    head = len(CACHE_MAGIC)
    if not blob.startswith(CACHE_MAGIC) or len(blob) < head + 65 or blob[head + 64:head + 65] != b"\n":
        return False, "bad header"
    payload = blob[head + 65:]
    if hashlib.sha256(payload).hexdigest().encode() != blob[head:head + 64]:
        return False, "checksum mismatch (truncated or corrupted)"
    return True, payload


def _write_framed(directory: Path, name: str, file_name: str, payload: bytes) -> Path:
    """Write ``payload`` framed (:func:`_framed`) as ``directory/file_name`` (a private folder), atomically:
    a temporary file ``.<name>-*.tmp`` moved into place with ``os.replace``. Returns the path."""
    target = directory / file_name
    fd, tmp = tempfile.mkstemp(prefix=f".{name}-", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(_framed(payload))
        # No fsync: after a crash a torn entry fails its checksum and is rebuilt, which costs
        # one slow run; an fsync per entry would cost every cold run.
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return target


#: ``scan(source, name)``: the enuvo_gen modules the module ``name`` with bytes ``source`` imports.
ImportScan = Callable[[bytes, str], frozenset[str]]
#: The file of :class:`_ImportScans` in a cache folder (not keyed: it is what the key is computed with).
IMPORT_SCANS = "import-scans.json"


class _ImportScans:
    """The import scans of the builder modules, remembered in the cache folder by each module's name and bytes.

    Finding the enuvo_gen modules in the key parses every builder module (:func:`_imported_modules`), about
    half the time of computing the key, in every command that opens the cache. The result depends only on
    the module's name and bytes and on the scanner (this module's bytes, recorded in the file), so it is kept
    in :data:`IMPORT_SCANS`: JSON (read as data, never as code) framed and checksummed as an entry, read only
    from a private folder and a private file like the pickles. A missing, damaged, foreign or other-scanner
    file is ignored: every module is scanned again and the file rewritten, holding the current modules only.
    """

    def __init__(self, directory: Path) -> None:
        self.path = directory / IMPORT_SCANS
        self.scanner = hashlib.sha256(files("enuvo_gen").joinpath("io", "cache.py").read_bytes()).hexdigest()
        self.stored = self._read()
        self.used: dict[str, list[str]] = {}

    def _read(self) -> dict[str, list[str]]:
        ok, payload = _read_framed(self.path)
        if not ok or not isinstance(payload, bytes):
            return {}
        try:
            data = json.loads(payload)
        except ValueError:
            return {}
        scans = data.get("scans") if isinstance(data, dict) and data.get("scanner") == self.scanner else None
        if not isinstance(scans, dict):
            return {}
        return {digest: found for digest, found in scans.items()
                if isinstance(found, list) and all(isinstance(m, str) for m in found)}

    def __call__(self, source: bytes, name: str) -> frozenset[str]:
        digest = hashlib.sha256(name.encode() + b"\0" + source).hexdigest()
        found = self.stored.get(digest)
        if found is None:
            found = sorted(_imported_modules(source, name))
        self.used[digest] = found
        return frozenset(found)

    def save(self) -> None:
        """Rewrite the file when this computation scanned anything anew (or used fewer modules); only into a
        folder that exists, and a folder that cannot be written is fine."""
        if self.used == self.stored or not self.path.parent.is_dir():
            return
        payload = json.dumps({"scanner": self.scanner, "scans": dict(sorted(self.used.items()))}, indent=0)
        try:
            if make_private_dir(self.path.parent) is None:
                _write_framed(self.path.parent, "import-scans", self.path.name, payload.encode())
        except OSError:
            pass


class SymbolicCache:
    """Entries by name in ``directory``, valid for one :func:`cache_key`.

    ``events`` records what happened to each entry this process asked for (hit, miss, or why an entry
    was rejected), for ``--verbose``.
    """

    def __init__(self, directory: "str | Path", key: str | None = None) -> None:
        self.directory = Path(directory)
        self.events: list[tuple[str, str]] = []
        self._values: dict[str, Any] = {}   # name -> value already served in this process
        self._trust: str | None | bool = False   # False: not checked yet; None: private; str: why not
        self._scans: _ImportScans | None = None   # to save once this cache is used (a hit or a store)
        self._key = key

    @property
    def key(self) -> str:
        """The :func:`cache_key` of the installed sources, computed when first needed (a command refused for
        its input never reads the builder sources)."""
        if self._key is None:
            self._scans = _ImportScans(self.directory) if self.untrusted is None else None
            self._key = cache_key(scan=self._scans)
        return self._key

    @property
    def untrusted(self) -> str | None:
        """Why the folder must not be used (another owner, writable by others, ...), or None (checked once;
        a folder that does not exist yet is fine: :meth:`store` creates it private)."""
        if self._trust is False:
            self._trust = private_dir_problem(self.directory) if os.path.lexists(self.directory) else None
        return self._trust if isinstance(self._trust, str) else None

    def path(self, name: str) -> Path:
        return self.directory / f"{name}-{self.key[:32]}.pickle"

    def load(self, name: str) -> tuple[bool, Any]:
        """``(True, value)`` for a valid entry, else ``(False, reason)``."""
        if self.untrusted is not None:
            return False, f"cache folder not used: {self.untrusted}"
        ok, payload = _read_framed(self.path(name))
        if not ok or not isinstance(payload, bytes):
            return False, payload
        try:
            record = _unpickle(payload)
        except Exception as exc:  # noqa: BLE001 - any unpickling failure is a miss, never a crash
            return False, f"unpickling failed ({type(exc).__name__})"
        if not isinstance(record, dict) or record.get("key") != self.key:
            return False, "written for another key"
        if record.get("value") is None:
            return False, "holds no value"
        return True, record["value"]

    def store(self, name: str, value: Any) -> Path:
        """Write the entry atomically (temporary file + ``os.replace``); returns its path."""
        payload = pickle.dumps({"key": self.key, "value": value}, protocol=pickle.HIGHEST_PROTOCOL)
        problem = make_private_dir(self.directory)
        if problem is not None:
            self._trust = problem
            raise PermissionError(1, f"cache folder not used: {problem}", str(self.directory))
        target = _write_framed(self.directory, name, self.path(name).name, payload)
        self._save_scans()
        return target

    def _save_scans(self) -> None:
        """Save the import scans the key was computed with (:meth:`_ImportScans.save`), once, when the folder is
        in use: opening a cache that is never read or written leaves the folder as it was."""
        if self._scans is not None:
            scans, self._scans = self._scans, None
            scans.save()

    def lookup(self, name: str) -> tuple[bool, Any]:
        """``(True, value)`` for a valid entry (memoised per process), else ``(False, None)``; recorded in events."""
        if name in self._values:
            return True, self._values[name]
        ok, value = self.load(name)
        if ok:
            self._save_scans()
            self.events.append((name, "hit"))
            self._values[name] = value
            return True, value
        self.events.append((name, value if value == "miss" else f"rebuilt: {value}"))
        return False, None

    def put(self, name: str, value: Any) -> None:
        """Store ``value`` (see :meth:`store`); a folder that cannot be written only costs the next run time."""
        self._values[name] = value
        try:
            self.store(name, value)
        except OSError as exc:
            self.events.append((name, f"not stored ({exc.strerror})"))

    def get(self, name: str, build: Callable[[], T], valid: "Callable[[Any], bool] | None" = None) -> T:
        """The cached value of ``name``, or ``build()`` stored for next time (memoised per process).

        A miss builds under the entry's lock (``<entry>.lock``, as the design store's entries:
        :func:`enuvo_gen.io.atomic.fill_lock`), so two runs that miss at once build it once: the second waits,
        then reads what the first stored. With ``valid``, a stored value is served only if ``valid(value)``
        (else it is rebuilt, as a corrupt entry), and a built value is stored only if it is valid: a value that
        a full disk or a broken library cut never enters the cache, so no later run serves it."""
        def check(found: bool, value: Any) -> bool:
            if found and valid is not None and not valid(value):
                self._values.pop(name, None)
                self.events.append((name, "rebuilt: content failed its check"))
                return False
            return found

        ok, value = self.lookup(name)
        if check(ok, value):
            return value
        entry = self.path(name) if self.untrusted is None and make_private_dir(self.directory) is None else None
        with fill_lock(entry):
            ok, value = self.load(name)
            if check(ok, value):            # stored by another run while this one waited
                self._values[name] = value
                self.events[-1] = (name, "hit")
                return value
            value = build()
            if valid is not None and not valid(value):
                raise RuntimeError(f"internal error: the {name} entry built in this run failed its check")
            self.put(name, value)
        return value


def cached(cache: "SymbolicCache | None", name: str, build: Callable[[], T],
           valid: "Callable[[Any], bool] | None" = None) -> T:
    """``cache.get(name, build, valid)``, or just ``build()`` when ``cache`` is None (no disk cache)."""
    return build() if cache is None else cache.get(name, build, valid)


def command_cache(args: argparse.Namespace) -> "SymbolicCache | None":
    """The :class:`SymbolicCache` a command's ``--cache-dir``/``--no-cache`` ask for, or None.

    One object per parsed command line (kept on ``args``), so ``--verbose`` can report its events.
    """
    if getattr(args, "no_cache", False) or getattr(args, "cache_dir", None) is None:
        return None
    if getattr(args, "symbolic_cache", None) is None:
        args.symbolic_cache = SymbolicCache(args.cache_dir)
    return args.symbolic_cache
