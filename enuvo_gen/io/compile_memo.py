"""A compile memo in the design store: the files a C compile makes, by everything the compile reads.

export-c compiles its gate program and its size measurement in every run, even for sources it compiled before
(the gate rows are stored by the built program's bytes, so a warm export still compiled to find their key).
This memo answers such a compile without running the compiler, in the spirit of ccache's "depend mode":

- **key** (the manifest's): the toolchain's identity (the driver's resolved path and ``--version`` text, the
  resolved paths and stat signatures of the programs it runs: cc1, as, collect2, ld), the exact argument list
  (relative file names, without ``-o``), the product names, the environment variables the driver reads for
  paths (``CPATH``, ``LIBRARY_PATH``, ...), and the bytes of the files named on the command line;
- **dependencies** (one manifest holds up to :data:`MAX_VARIANTS` variants): every other file the compile read,
  as the compiler itself reports it (``SUNPRO_DEPENDENCIES``, the environment form of ``-MD``: system headers
  included, and appended per translation unit, where ``-MD -MF`` keeps only the last unit of a multi-file link)
  and, for a link, every file the linker opened (``-Wl,-t``: crt objects, libc, libm, libgcc); each with its
  SHA-256. A variant is a hit only when every one of them still has its recorded bytes;
- **value** (the product's entry): the bytes of each output file (the program; the object and its ``.su``)
  with their SHA-256. What the driver says of itself (``--version``, ``-dumpversion``, its programs' paths) is
  an entry of its own, by the driver's stat signature, so a warm process runs no compiler at all.

Neither ``SUNPRO_DEPENDENCIES`` nor ``-Wl,-t`` changes what is built (the program's bytes are the same with and
without them, and with another ``-o`` folder). A compile whose dependency changed while it ran (mtime not older
than its start) is used but not stored, as ccache does; a compiler that reports no dependencies is used and
never stored; a failed compile is never stored. A changed header therefore misses, and so do a changed flag
or compiler. As in ccache, a header that appears later in a folder searched before the one a compile read it
from is not seen; export-c's compiles search only the export's folder and the system's.

Trust. Running a stored program is running a file from the store, as loading a compiled simulator library
(``io/compile.py``) runs its constructors, and it is checked at least as much: the entry is read only from the
user's private store folder (``io/store.py``: mode 0700, owned by the user, no one else can write it or a
folder above it unless sticky) and only when it is a regular file of the user's that no one else can write
(``io/compile.py``: the same two checks on a library); each product's bytes must match the SHA-256 recorded
at build time (``io/compile.py``'s ``.sha256`` record beside a library): a truncated or damaged entry is
rebuilt, never run. And a program is never run from the store: it is written, mode 0700, into the gate's build folder
(export-c's: a fresh private ``tempfile`` folder), and only when a condition must actually run. Whoever could
replace an entry could equally replace a cached simulator library or the user's own files; no one else can.
"""
import base64
import functools
import hashlib
import os
import re
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

from ..errors import compile_failure
from .store import keep, lookup

__all__ = ["Compiled", "Toolchain", "toolchain", "compile_memoised", "MAX_VARIANTS"]

#: Format of the entries (a new one is a new key, never a misread entry).
FORMAT = b"compile-memo 1"
#: Dependency variants one manifest keeps (the newest first): headers that differ for the same sources.
MAX_VARIANTS = 8
#: Environment variables the driver reads for its search paths (their values are part of the key).
PATH_VARIABLES = ("CPATH", "C_INCLUDE_PATH", "GCC_EXEC_PREFIX", "COMPILER_PATH", "LIBRARY_PATH",
                  "SOURCE_DATE_EPOCH", "GCC_COMPARE_DEBUG")
#: The programs a gcc driver runs (their resolved paths and stat signatures identify the toolchain).
_PROGRAMS = ("cc1", "as", "collect2", "ld")
#: Largest file hashed as a dependency (libc is 2 MB).
_MAX_DEPENDENCY_BYTES = 256 << 20
#: A linker trace line naming an archive member: "archive(member)" (GNU ld 2.40) or "(archive)member" (older).
_MEMBER = re.compile(r"^(.*)\([^()]*\)$|^\(([^()]*)\).*$")
#: A file changed less than this long ago is hashed again in every lookup [ns]: a file written twice within the
#: file system's timestamp granularity, with the same size, keeps its stat, so only settled files are remembered.
_SETTLED_NS = 2_000_000_000


@dataclass(frozen=True)
class Toolchain:
    """A C compiler driver: its resolved path, ``-dumpversion`` and identity (the key part of every compile)."""

    path: str
    dumpversion: str
    identity: bytes = field(repr=False)


@dataclass(frozen=True)
class Compiled:
    """What a compile gave: its exit status and stderr, and on success the bytes of its output files (by name).

    ``hit``: taken from the memo (no compiler ran)."""

    returncode: int
    stderr: str
    files: Mapping[str, bytes]
    hit: bool

    def write(self, folder: Path, name: str, mode: int = 0o700) -> Path:
        """Write the output ``name`` into ``folder`` (written whole, then swapped in; ``mode`` 0700: a program)."""
        path = folder / name
        tmp = folder / f".{name}.{os.getpid()}.tmp"
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, mode)
        try:
            with os.fdopen(fd, "wb") as out:
                out.write(self.files[name])
        except OSError as exc:   # a failed write() names no file (a full disk, a file-size limit): name it
            tmp.unlink(missing_ok=True)
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from None
        os.chmod(tmp, mode)
        os.replace(tmp, path)
        return path


def _stat_signature(path: str) -> str:
    st = os.stat(path)
    return f"{path} {st.st_size} {st.st_mtime_ns} {st.st_ino}"


def _resolved(program: str) -> str | None:
    """The real path of ``program`` (a path, or a name on PATH), or None when there is none."""
    found = program if os.sep in program else shutil.which(program)
    return os.path.realpath(found) if found and os.path.isfile(found) else None


def toolchain(compiler: str) -> "Toolchain | None":
    """The toolchain of ``compiler`` (a name on PATH or a path), or None when it is not found.

    What the driver says of itself (``--version``, ``-dumpversion``, where its programs are) is kept in the store
    by the driver's resolved path and stat signature, so a warm process runs no compiler to learn it; the
    identity adds the stat signatures of the programs, read fresh (an upgraded assembler is a new toolchain)."""
    path = _resolved(compiler)
    if path is None:
        return None
    try:
        signature = _stat_signature(path)
        return _toolchain(path, signature, tuple(_stat_signature(p) for p in _programs(path, signature)))
    except OSError:
        return None


def _programs(path: str, signature: str) -> list[str]:
    """The resolved programs of the driver (those it can name)."""
    return [p for p in _described(path, signature)["programs"] if os.path.isfile(p)]


@functools.cache
def _toolchain(path: str, signature: str, programs: tuple[str, ...]) -> Toolchain:
    described = _described(path, signature)
    identity = b"\0".join([FORMAT, signature.encode(), described["version"].encode(), *(p.encode() for p in programs)])
    return Toolchain(path, described["dumpversion"], identity)


@functools.cache
def _described(path: str, signature: str) -> dict:
    """{version, dumpversion, programs} of the driver ``path``: from the store, else asked (then stored)."""
    key = b"\0".join([FORMAT, signature.encode()])
    hit, value = lookup("compiler", key)
    if hit and isinstance(value, dict) and set(value) == {"version", "dumpversion", "programs"}:
        return value

    def ask(*args: str) -> str:
        return subprocess.run([path, *args], capture_output=True, text=True).stdout

    programs = [_resolved(ask(f"-print-prog-name={name}").strip() or name) for name in _PROGRAMS]
    value = {"version": ask("--version"), "dumpversion": ask("-dumpversion").strip(),
             "programs": [p for p in programs if p is not None]}
    keep("compiler", key, value)
    return value


#: Digests of settled dependency files (system headers, libraries) this process has hashed, by their stat.
_DIGESTS: dict[tuple, str] = {}


def _digest(path: Path) -> str | None:
    """SHA-256 of the file ``path``, or None when it cannot be read."""
    try:
        st = os.stat(path)
        stamp = (str(path), st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino)
        if stamp in _DIGESTS:
            return _DIGESTS[stamp]
        if st.st_size > _MAX_DEPENDENCY_BYTES:
            return None
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        if time.time_ns() - max(st.st_mtime_ns, st.st_ctime_ns) > _SETTLED_NS:
            _DIGESTS[stamp] = digest
        return digest
    except OSError:
        return None


def _manifest_key(chain: Toolchain, args: Sequence[str], outputs: Sequence[str], link: bool, cwd: Path) -> bytes | None:
    """The manifest key of a compile (module doc), or None when a file named on its command line is unreadable."""
    named = []
    for arg in args:
        if not arg.startswith("-") and (cwd / arg).is_file():
            digest = _digest(cwd / arg)
            if digest is None:
                return None
            named.append(f"{arg} {digest}")
    env = [f"{name}={os.environ.get(name, '')}" for name in PATH_VARIABLES]
    return b"\0".join([chain.identity, "\x1f".join(args).encode(), "\x1f".join(outputs).encode(),
                       b"link" if link else b"compile", "\x1f".join(env).encode(), "\x1f".join(named).encode()])


def _product_key(manifest: bytes, deps: Sequence[Sequence[str]]) -> bytes:
    return manifest + b"\0" + "\x1f".join(f"{p} {d}" for p, d in deps).encode()


def _recalled(manifest: bytes, cwd: Path, outputs: Sequence[str]) -> dict[str, bytes] | None:
    """The outputs of the first stored variant whose dependencies all still have their recorded bytes, checked
    against their recorded SHA-256; None when there is none (or its product is damaged)."""
    hit, variants = lookup("compile-manifest", manifest)
    if not hit or not isinstance(variants, list):
        return None
    for deps in variants:
        if all(_digest(cwd / path) == digest for path, digest in deps):
            found, product = lookup("compile-product", _product_key(manifest, deps))
            return _checked(product, outputs) if found else None
    return None


def _checked(product: object, outputs: Sequence[str]) -> dict[str, bytes] | None:
    """The outputs of a stored product when each one's bytes match its recorded SHA-256, else None."""
    if not isinstance(product, dict) or set(product) != set(outputs):
        return None
    files = {}
    for name in outputs:
        try:
            digest, text = product[name]
            blob = base64.b64decode(text, validate=True)
        except (TypeError, ValueError):
            return None
        if hashlib.sha256(blob).hexdigest() != digest:
            return None
        files[name] = blob
    return files


def _parse_dependencies(text: str) -> list[str]:
    """The prerequisites of make rules ("target: a b \\" lines, ``\\ `` an escaped space)."""
    names: list[str] = []
    for rule in text.replace("\\\n", " ").splitlines():
        _, _, prerequisites = rule.partition(": ")
        for word in re.split(r"(?<!\\)\s+", prerequisites.strip()):
            if word:
                names.append(word.replace("\\ ", " "))
    return names


def _linker_inputs(stdout: str, scratch: Path) -> list[str]:
    """The files ``-Wl,-t`` says the linker opened (archives for their members; not the compile's temporaries)."""
    names = []
    for line in stdout.splitlines():
        line = line.strip()
        member = _MEMBER.match(line)
        name = (member.group(1) or member.group(2)) if member else line
        if os.path.isabs(name) and os.path.isfile(name) and not name.startswith(str(scratch) + os.sep):
            names.append(name)
    return names


def compile_memoised(chain: Toolchain, args: Sequence[str], cwd: Path, outputs: Sequence[str],
                     link: bool) -> Compiled:
    """``chain.path args -o outputs[0]`` run in ``cwd``, or its outputs from the memo.

    ``args``: the arguments without ``-o`` (files named relative to ``cwd``, so the key does not depend on the
    folder); ``outputs``: the ``-o`` name, then the other files the compile writes beside it (``x.su`` of
    ``-fstack-usage``); ``link``: the command links a program (its linker inputs are dependencies). On a miss the
    compiler writes into a private scratch folder (its TMPDIR too); the outputs are returned as bytes, written
    nowhere (:meth:`Compiled.write`)."""
    manifest = _manifest_key(chain, args, outputs, link, cwd)
    if manifest is not None:
        files = _recalled(manifest, cwd, outputs)
        if files is not None:
            return Compiled(0, "", files, True)
    scratch = Path(tempfile.mkdtemp(prefix="enuvo-gen-cc-"))
    try:
        deps_file = scratch / "dependencies.d"
        cmd = [chain.path, *args, "-o", str(scratch / outputs[0]), *(["-Wl,-t"] if link else [])]
        env = dict(os.environ, TMPDIR=str(scratch), SUNPRO_DEPENDENCIES=f"{deps_file} target")
        start = time.time_ns()
        done = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, errors="replace")
        if done.returncode != 0:
            failed = compile_failure("", done.stderr, done.returncode, str(scratch / outputs[0]))
            if isinstance(failed, OSError):   # a full disk or a file-size limit: that, not the log, is the error
                raise failed
            return Compiled(done.returncode, done.stderr, {}, False)
        files = {name: (scratch / name).read_bytes() for name in outputs}
        if not deps_file.is_file():     # a compiler that does not report what it read: used, never stored
            return Compiled(0, done.stderr, files, False)
        names = _parse_dependencies(deps_file.read_text(encoding="utf-8", errors="surrogateescape"))
        if link:
            names += _linker_inputs(done.stdout, scratch)
        if manifest is not None:
            _remember(manifest, cwd, list(dict.fromkeys(names)), files, start)
        return Compiled(0, done.stderr, files, False)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _remember(manifest: bytes, cwd: Path, names: Sequence[str], files: Mapping[str, bytes], start: int) -> None:
    """Store the outputs and their dependency variant, unless a dependency is unreadable or changed during the
    compile (its mtime not older than the compile's start)."""
    deps = []
    for name in names:
        path = cwd / name
        digest = _digest(path)
        try:
            fresh = os.stat(path).st_mtime_ns >= start
        except OSError:
            return
        if digest is None or fresh:
            return
        deps.append([name, digest])
    keep("compile-product", _product_key(manifest, deps),
         {name: [hashlib.sha256(blob).hexdigest(), base64.b64encode(blob).decode("ascii")]
          for name, blob in files.items()})
    hit, variants = lookup("compile-manifest", manifest)
    kept = [v for v in variants if v != deps] if hit and isinstance(variants, list) else []
    keep("compile-manifest", manifest, [deps, *kept][:MAX_VARIANTS])
