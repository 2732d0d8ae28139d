"""Replace an output folder or file so that it always holds the old or the new content, never a user's lost files.

A folder is written into a staging sibling ``.<name>.enuvo-staging-XXXXXXXX`` and swapped with the target in one
step (Linux ``renameat2(RENAME_EXCHANGE)``); where the file system cannot exchange, the target is renamed to
``.<name>.enuvo-old-XXXXXXXX`` and the staging folder into its place (a short window in which the target is
missing, which the next run repairs). Only a folder that enuvo-gen wrote (its marker file says
``"generator": "enuvo-gen"``) or an empty one is ever replaced, and the folder's mode is kept. Every run first
completes or removes the debris of an interrupted earlier run, and only debris that carries our marker or our
staging sentinel (never a user's file).

Concurrent runs into one target serialise on an advisory lock (``fcntl.flock``) of the sibling
``.<name>.enuvo-lock``: a writer holds it from before its debris clean-up until its swap is done, a second
writer waits for it (at most :data:`LOCK_WAIT_S`, then refuses with one line, exit 2). Debris is removed only
under the lock, so only staging of a dead run (one that no longer holds the lock) is ever removed; a clean-up
that finds the lock held by a live run leaves everything to that run. The lock file is removed by the holder
when it is done (after a crash the next run's lock reuses it).
"""
import contextlib
import ctypes
import errno
import fcntl
import hashlib
import json
import os
import platform
import shutil
import stat
import tempfile
import threading
import time
from collections.abc import Callable, Collection, Iterator
from typing import Any
from pathlib import Path

from ..errors import OutputError, os_error_reason

__all__ = ["fill_lock", "FILL_LOCK_SUFFIX", "FILL_WAIT_S", "locked_folder", "fault_hook", "stop_check", "STAGING_TAG", "OLD_TAG", "SENTINEL", "FolderWriter", "is_ours", "check_folder",
           "check_file_destination", "clean_debris", "debris", "replace_folder", "replace_file",
           "exchange_supported", "LOCK_TAG", "LOCK_WAIT_S", "output_lock", "lock_path", "flock_fd",
           "remove_dead_folders", "write_checked"]

#: Test-only fault injection: when set, called with the name of every point of a replace
#: ("wrote <file>", "staged", "exchanged", "renamed old", "swapped", "removed <entry>"). None in normal use.
fault_hook: Callable[[str], None] | None = None
#: Called just before an output is swapped into place (None: nothing to check). The command line sets it to raise
#: a Ctrl-C or SIGTERM that arrived but whose exception something swallowed, so no output is written after a
#: signal (enuvo_gen/cli.py, ``_signals_end_cleanly``).
stop_check: Callable[[], None] | None = None

#: Name parts of the siblings a replace creates next to the target ``.<name><tag>XXXXXXXX``.
STAGING_TAG = ".enuvo-staging-"
OLD_TAG = ".enuvo-old-"
#: File inside a staging folder until it is complete, and inside a folder being deleted (marks it as ours).
SENTINEL = ".enuvo-partial"
_SENTINEL_TEXT = b'{"generator": "enuvo-gen", "state": "partial"}\n'
_MARKER_MAX_BYTES = 1 << 20
#: How much of an existing output file is read to decide whether enuvo-gen wrote it.
_OURS_MAX_BYTES = 32 << 20
#: Name part of the lock file beside a target: ``.<name>.enuvo-lock``.
LOCK_TAG = ".enuvo-lock"
#: How long a run waits for another run writing the same target before it refuses [s].
LOCK_WAIT_S = 300.0
#: Locks this thread holds: lock path -> [fd, depth]; a nested acquire of the same path is re-entrant (another
#: thread takes the lock through its own open file, so threads exclude each other as processes do).
_THREAD = threading.local()

_AT_FDCWD = -100
_RENAME_EXCHANGE = 2
_SYS_RENAMEAT2 = {"x86_64": 316, "aarch64": 276, "arm64": 276}
_NO_EXCHANGE = {errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EXDEV}
#: renameat2, resolved lazily: a callable (src, dst, flags) -> (rc, errno), False if unavailable, None not yet.
_renameat2: Callable[[Path, Path, int], tuple[int, int]] | bool | None = None


def _point(name: str) -> None:
    if fault_hook is not None:
        fault_hook(name)


def _resolve_renameat2() -> Any:
    global _renameat2
    if _renameat2 is not None:
        return _renameat2
    _renameat2 = False
    if platform.system() != "Linux":
        return _renameat2
    try:
        libc = ctypes.CDLL(None, use_errno=True)
    except (OSError, TypeError):
        return _renameat2
    func = getattr(libc, "renameat2", None)
    if func is not None:
        func.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
        func.restype = ctypes.c_int

        def call(src: "str | Path", dst: "str | Path", flags: int) -> tuple[int, int]:
            rc = func(_AT_FDCWD, os.fsencode(src), _AT_FDCWD, os.fsencode(dst), flags)
            return rc, ctypes.get_errno()
    else:
        number = _SYS_RENAMEAT2.get(platform.machine())
        syscall = getattr(libc, "syscall", None)
        if number is None or syscall is None:
            return _renameat2
        syscall.restype = ctypes.c_long

        def call(src: "str | Path", dst: "str | Path", flags: int) -> tuple[int, int]:
            rc = syscall(ctypes.c_long(number), ctypes.c_int(_AT_FDCWD), ctypes.c_char_p(os.fsencode(src)),
                         ctypes.c_int(_AT_FDCWD), ctypes.c_char_p(os.fsencode(dst)), ctypes.c_uint(flags))
            return rc, ctypes.get_errno()
    _renameat2 = call
    return _renameat2


def exchange_supported() -> bool:
    """True when this platform offers renameat2 (the file system may still refuse RENAME_EXCHANGE)."""
    return bool(_resolve_renameat2())


def _exchange(a: Path, b: Path) -> bool:
    """Swap the paths ``a`` and ``b`` in one step; False when the platform or file system cannot."""
    call = _resolve_renameat2()
    if not call:
        return False
    rc, err = call(a, b, _RENAME_EXCHANGE)
    if rc == 0:
        return True
    if err in _NO_EXCHANGE:
        return False
    raise OSError(err, os.strerror(err), str(b))


def lock_path(out: Path) -> Path:
    """The lock file of the target ``out``: ``.<name>.enuvo-lock`` beside it."""
    out = Path(os.path.abspath(out))
    return out.parent / f".{out.name}{LOCK_TAG}"


def flock_fd(path: Path, blocking: bool = False, create: bool = True) -> int | None:
    """An fd holding ``flock(LOCK_EX)`` on the file ``path`` (created 0600 when ``create``), or None when
    another process holds it and not ``blocking``. Raises OSError when it cannot be opened."""
    flags = os.O_RDWR | os.O_NOFOLLOW | os.O_CLOEXEC | (os.O_CREAT if create else 0)
    fd = os.open(path, flags, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
    except BlockingIOError:
        os.close(fd)
        return None
    except BaseException:
        os.close(fd)
        raise
    return fd


#: Suffix of the lock file beside a cache entry (``<entry>.lock``) held while the entry is computed (:func:`fill_lock`).
FILL_LOCK_SUFFIX = ".lock"
#: How long a run waits for another run's computation of the same cache entry before it computes it too [s]
#: (far above the longest entry, a weight search: a stopped or hung holder must not hang this run).
FILL_WAIT_S = 600.0


@contextlib.contextmanager
def fill_lock(entry: "Path | None") -> Iterator[None]:
    """Hold the exclusive lock ``<entry>.lock`` while the body computes the cache entry ``entry``, so that two runs
    (or threads: flock locks open files, not processes) that miss it at once compute it once; the second waits,
    then finds the entry. No lock when there is no usable cache (``entry`` None), when the lock file cannot be
    opened, or after :data:`FILL_WAIT_S` of waiting: then both compute, as without the lock (each entry is written
    whole). A killed holder releases the lock; a signal interrupts the wait."""
    fd = None
    if entry is not None:
        lock, deadline, pause = entry.with_name(entry.name + FILL_LOCK_SUFFIX), time.monotonic() + FILL_WAIT_S, 0.01
        try:
            while (fd := flock_fd(lock)) is None and time.monotonic() < deadline:
                time.sleep(pause)
                pause = min(2 * pause, 0.2)
        except OSError:
            fd = None
    try:
        yield
    finally:
        if fd is not None:
            os.close(fd)


def locked_folder(parent: "str | Path", prefix: str) -> tuple[Path, int]:
    """A new folder ``parent/<prefix>XXXXXXXX`` and an fd holding the flock of its file ``lock``, for
    :func:`remove_dead_folders` to tell a live run's folder from a dead one's.

    The lock file appears already locked: it is created and locked under another name, then renamed to ``lock``
    (a lock belongs to the file, not to its name). Created as ``lock`` and locked after, it would be, for an
    instant, a lock file nobody holds: another run's clean-up starting in that instant would remove the live
    folder (seen with three exports started at once)."""
    folder = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    staging = folder / f".lock-{os.getpid()}"
    fd = flock_fd(staging, blocking=True)
    assert fd is not None   # a blocking flock returns an fd or raises
    try:
        os.rename(staging, folder / "lock")
    except BaseException:
        os.close(fd)
        raise
    return folder, fd


def remove_dead_folders(parent: Path, prefixes: tuple[str, ...], unlocked_age_s: float) -> None:
    """Remove the folders ``parent/<prefix>*`` of runs that died: those whose file ``lock`` nobody holds.

    A live run holds its folder's lock for the folder's whole life, so such a folder is never removed. A
    folder without a lock file (killed before it took one, or left by an earlier version) is removed once
    its modification time is ``unlocked_age_s`` old. Folders of other users are left alone.
    """
    try:
        entries = [Path(e.path) for e in os.scandir(parent)
                   if e.name.startswith(prefixes) and e.is_dir(follow_symlinks=False)]
    except OSError:
        return
    for folder in entries:
        try:
            st = os.stat(folder)
            if st.st_uid != os.geteuid():
                continue
            if not os.path.lexists(folder / "lock"):
                if time.time() - st.st_mtime > unlocked_age_s:
                    shutil.rmtree(folder, ignore_errors=True)
                continue
            fd = flock_fd(folder / "lock", create=False)
        except OSError:
            continue
        if fd is not None:
            shutil.rmtree(folder, ignore_errors=True)
            os.close(fd)


def _try_lock(path: Path) -> int | None:
    """An fd holding the lock file ``path``, or None when another run holds it.

    The lock is on the file that is at ``path`` once it is held (a holder that finished may have removed
    the file it locked, so a lock on an unlinked file is retried on the new one).
    """
    while True:
        fd = flock_fd(path)
        if fd is None:
            return None
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(path, follow_symlinks=False))
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)


@contextlib.contextmanager
def output_lock(out: Path, option: str = "--out", wait: float | None = None) -> Iterator[bool]:
    """Hold the lock of the target ``out`` (re-entrant in one process); yields True.

    Waits up to ``wait`` seconds (default :data:`LOCK_WAIT_S`) for another run that holds it, then raises
    :class:`OutputError`. With ``wait=0`` it yields False at once instead when the lock is held elsewhere.
    """
    path = lock_path(out)
    key = str(path)
    held: dict[str, list[int]] = _THREAD.__dict__.setdefault("held", {})
    if key in held:
        held[key][1] += 1
        try:
            yield True
        finally:
            held[key][1] -= 1
        return
    limit = LOCK_WAIT_S if wait is None else wait
    deadline = time.monotonic() + limit
    pause = 0.01
    try:
        fd = _try_lock(path)
        while fd is None and limit > 0:
            if time.monotonic() >= deadline:
                raise OutputError(f"{option} {out}: another enuvo-gen run is writing it (lock {path.name} held "
                                  f"for more than {limit:g} s); try again when it has finished")
            time.sleep(pause)
            pause = min(2 * pause, 0.2)
            fd = _try_lock(path)
    except OSError as exc:
        raise OutputError(f"{option} {out}: cannot lock {path}: {exc.strerror or exc}") from None
    if fd is None:
        yield False
        return
    held[key] = [fd, 1]
    try:
        yield True
    finally:
        del held[key]
        try:
            os.unlink(path)   # while still holding it: a waiter then retries on a fresh file
        except OSError:
            pass
        os.close(fd)


def _umask() -> int:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _read_marker(path: Path) -> dict | None:
    try:
        if not path.is_file() or path.is_symlink() or path.stat().st_size > _MARKER_MAX_BYTES:
            return None
        data = json.loads(path.read_bytes())
    except (OSError, ValueError, RecursionError):
        return None
    return data if isinstance(data, dict) and data.get("generator") == "enuvo-gen" else None


def is_ours(folder: Path, marker: str) -> bool:
    """True when ``folder/marker`` is a JSON object with ``"generator": "enuvo-gen"``."""
    return _read_marker(Path(folder) / marker) is not None


def _unlisted_file(folder: Path, marker: str, listed: Collection[str]) -> str | None:
    """The first file under ``folder`` the marker's file list does not name (a file enuvo-gen did not write)."""
    for path in sorted(folder.rglob("*")):
        rel = path.relative_to(folder).as_posix()
        if rel == marker or (path.is_dir() and not path.is_symlink()):
            continue
        if rel not in listed and not _our_temporary(rel, listed):
            return rel
    return None


def _our_temporary(rel: str, listed: Collection[str]) -> bool:
    """``.name.enuvo-staging-XXXX`` beside a listed ``name``: the temporary of an interrupted replace_file."""
    folder, _, base = rel.rpartition("/")
    if not base.startswith(".") or STAGING_TAG not in base:
        return False
    name = base[1:base.index(STAGING_TAG)]
    return (f"{folder}/{name}" if folder else name) in listed


def check_folder(out: Path, marker: str, what: str, option: str = "--out", hint: str = "") -> None:
    """Refuse an ``out`` that is a file, or a non-empty folder enuvo-gen did not write (OutputError, exit 2).

    A folder is ours when ``out/marker`` says ``"generator": "enuvo-gen"``; when the marker lists its
    ``files``, every file in the folder must be listed (so a user's file put into it is never deleted).
    """
    out = Path(out)
    _check_destination_path(out, option)
    if out.is_dir() and not _is_empty(out, option):
        _check_ours(out, marker, what, option, hint)


def _check_destination_path(out: Path, option: str) -> None:
    """``out`` can be made or replaced where it is: no dangling link, no file, not the root or the current
    folder, and its nearest existing ancestor a folder we may write into."""
    if out.is_symlink() and not out.exists():
        raise OutputError(f"{option} {out}: is a dangling symbolic link")
    if out.exists() and not out.is_dir():
        raise OutputError(f"{option} {out}: exists and is not a folder")
    if out.parent == out:
        raise OutputError(f"{option} {out}: cannot replace the root folder")
    try:
        cwd = Path.cwd().resolve()
    except OSError:
        cwd = None
    if cwd is not None and (cwd == out.resolve() or out.resolve() in cwd.parents):
        raise OutputError(f"{option} {out}: is the current folder or contains it; run from outside it")
    existing = out.parent
    while not existing.exists() and existing.parent != existing:
        existing = existing.parent
    if not existing.is_dir():
        raise OutputError(f"{option} {out}: {existing} is not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputError(f"{option} {out}: cannot write into {existing} (read-only or no permission)")


def _is_empty(out: Path, option: str) -> bool:
    try:
        return not any(out.iterdir())
    except OSError as exc:
        raise OutputError(f"{option} {out}: cannot read: {exc.strerror}") from None


def _check_ours(out: Path, marker: str, what: str, option: str, hint: str) -> None:
    """A non-empty ``out`` is replaced only when its marker says enuvo-gen wrote it, every file in it is listed
    there, and nothing in it is read-only."""
    manifest = _read_marker(out / marker)
    if manifest is None:
        raise OutputError(f"{option} {out}: is a non-empty folder that is not {what} (no {marker} written by "
                          f"enuvo-gen); choose an empty or new folder")
    listed = manifest.get("files")
    # A marker without its file list (an export written before enuvo-gen listed its files) vouches for
    # nothing but itself: every other file in the folder counts as the user's.
    extra = _unlisted_file(out, marker, listed if isinstance(listed, (dict, list)) else ())
    if extra is not None:
        raise OutputError(f"{option} {out}: holds {extra}, which enuvo-gen did not write (or did not list); move "
                          f"it away{hint} or choose another folder")
    locked = _read_only_folder(out)
    if locked is not None:
        # Replacing it would swap the new content in and then fail to delete the old one (a read-only folder's
        # entries cannot be removed): refused before any work, and nothing of the user's permissions is changed.
        raise OutputError(f"{option} {out}: cannot replace {what}: {locked} is read-only; make it writable "
                          f"(chmod -R u+w {_shell_quote(out)}) or choose another folder")


def _read_only_folder(out: Path) -> Path | None:
    """The first folder of the tree ``out`` (itself included, symbolic links not followed) this process cannot
    write into, or None."""
    for folder, subfolders, _ in os.walk(out):
        if not os.access(folder, os.W_OK | os.X_OK):
            return Path(folder)
        subfolders.sort()
    return None


def _shell_quote(path: Path) -> str:
    import shlex

    return shlex.quote(str(path))


def check_file_destination(path: Path, option: str, suffixes: tuple[str, ...] = (),
                           ours: Callable[[bytes], bool] | None = None) -> Path:
    """Validate a file to be written, before any work: an existing parent folder (writable), not a folder,
    one of ``suffixes`` (lower case, with the dot), and, with ``ours``, an existing file only if it is ours."""
    path = Path(path)
    if suffixes and path.suffix.lower() not in suffixes:
        raise OutputError(f"{option} {path}: must end in {' or '.join(suffixes)}")
    if path.is_dir():
        raise OutputError(f"{option} {path}: is a folder; give a file name")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(f"{option} {path}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{option} {path}: cannot write into {parent} (read-only or no permission)")
    if ours is not None and path.exists():
        try:
            head = _head(path)
        except OSError as exc:
            raise OutputError(f"{option} {path}: cannot read: {exc.strerror}") from None
        if not path.is_file() or not ours(head):
            raise OutputError(f"{option} {path}: exists and was not written by enuvo-gen; "
                              f"choose another file name")
    return path


def _head(path: Path) -> bytes:
    """What ``ours`` sees of an existing file: its first :data:`_OURS_MAX_BYTES` bytes (a PDF's metadata
    is at its end, so a whole plot is read); a FIFO or device gives b"" (never ours, never blocks)."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    with os.fdopen(fd, "rb") as fh:
        if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
            return b""
        return fh.read(_OURS_MAX_BYTES)


def debris(out: Path) -> list[Path]:
    """The siblings of ``out`` left by interrupted replaces (ours or not), sorted."""
    out = Path(out)
    prefixes = (f".{out.name}{STAGING_TAG}", f".{out.name}{OLD_TAG}")
    try:
        return sorted(p for p in out.parent.iterdir() if p.name.startswith(prefixes))
    except OSError:
        return []


def _complete(folder: Path, marker: str) -> bool:
    return folder.is_dir() and not folder.is_symlink() and not (folder / SENTINEL).exists() \
        and is_ours(folder, marker)


def _removable(path: Path, marker: str) -> bool:
    if path.is_symlink() or not path.is_dir():
        return False
    return (path / SENTINEL).exists() or is_ours(path, marker) or not any(path.iterdir())


def _writable(folder: Path) -> None:
    """Give the owner write and search permission on ``folder`` (one of ours being removed: a staging folder that
    got a read-only mode copied from its target) so that its entries can be removed; a folder of someone else's is
    left as it is (chmod fails, and so will the removal, which then names it)."""
    if not os.access(folder, os.W_OK | os.X_OK):
        try:
            os.chmod(folder, stat.S_IMODE(os.lstat(folder).st_mode) | stat.S_IRWXU)
        except OSError:
            pass


def _remove_ours(folder: Path, announce: bool = False) -> None:
    """Delete a folder of ours so that, if interrupted, what is left still carries the sentinel."""
    _writable(folder)
    sentinel = folder / SENTINEL
    if not sentinel.exists() and any(folder.iterdir()):
        sentinel.write_bytes(_SENTINEL_TEXT)
    for entry in sorted(folder.iterdir()):
        if entry.name == SENTINEL:
            continue
        if entry.is_dir() and not entry.is_symlink():
            _remove_tree(entry)
        else:
            entry.unlink()
        if announce:
            _point(f"removed {entry.name}")
    if sentinel.exists():
        sentinel.unlink()
    folder.rmdir()


def _remove_tree(folder: Path) -> None:
    _writable(folder)
    for entry in folder.iterdir():
        if entry.is_dir() and not entry.is_symlink():
            _remove_tree(entry)
        else:
            entry.unlink()
    folder.rmdir()


def clean_debris(out: Path, marker: str) -> None:
    """Complete or undo a replace of ``out`` that was interrupted, then remove our debris next to it.

    If ``out`` is missing (killed between the two renames of the fallback), a complete staging folder
    takes its place (the new content), else the old folder goes back. Siblings that carry neither our
    marker nor our sentinel and are not empty are left alone.
    """
    out = Path(out)
    if not debris(out):
        return
    with output_lock(out, wait=0) as held:
        if held:   # a run that holds the lock is alive and owns what it staged: leave it to that run
            _clean_debris_locked(out, marker)


def _clean_debris_locked(out: Path, marker: str) -> None:
    found = debris(out)
    path = out
    try:
        if not os.path.lexists(out):
            staged = [p for p in found if STAGING_TAG in p.name and _complete(p, marker)]
            old = [p for p in found if OLD_TAG in p.name and _complete(p, marker)]
            for candidate in staged[:1] or old[:1]:
                path = candidate
                os.rename(candidate, out)
                found.remove(candidate)
        for path in found:
            if _removable(path, marker):
                _remove_ours(path)
    except OSError as exc:
        raise OutputError(f"{out}: cannot clean up an interrupted earlier run ({exc.strerror}: {exc.filename}); "
                          f"remove {path} yourself (rm -rf {_shell_quote(path)})") from None


class FolderWriter:
    """Writes files into a staging folder; each write is a fault-injection point ``wrote <name>``.

    It remembers the size and SHA-256 of every file it wrote, and :meth:`verify` reads them back before the swap:
    a file that a full disk or a file-size limit cut (or that anything else changed) stops the replace with the
    file's name, whatever the writer of the bytes did or did not check.
    """

    def __init__(self, root: Path) -> None:
        self.root = root
        self.names: list[str] = []   # what was written, relative to root (for a marker's file list)
        self._written: dict[str, tuple[int, str]] = {}

    def write(self, name: str, data: bytes) -> Path:
        path = self.root / name
        self.names.append(name)
        self._written[name] = (len(data), hashlib.sha256(data).hexdigest())
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            with open(path, "wb") as fh:
                fh.write(data)
        except OSError as exc:   # a failed write() names no file: name it
            raise _named(exc, path) from None
        _point(f"wrote {name}")
        return path

    def verify(self) -> None:
        """Raise OSError (EIO, naming the file) unless every written file holds exactly the bytes written."""
        for name, (size, digest) in sorted(self._written.items()):
            path = self.root / name
            with open(path, "rb") as fh:
                blob = fh.read(size + 1)
            if len(blob) != size or hashlib.sha256(blob).hexdigest() != digest:
                raise OSError(errno.EIO, f"holds {len(blob)} of the {size} bytes written, or other bytes (cut by a "
                              "full disk or a file-size limit?)", str(path))


def _sync_tree(folder: Path) -> None:
    """Flush the staged files to disk before the swap (one syncfs on Linux, else an fsync per file)."""
    try:
        syncfs = getattr(ctypes.CDLL(None, use_errno=True), "syncfs", None) if platform.system() == "Linux" else None
    except (OSError, TypeError):
        syncfs = None
    if syncfs is not None:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
        try:
            if syncfs(fd) == 0:
                return
        finally:
            os.close(fd)
    for path in folder.rglob("*"):
        if path.is_file() and not path.is_symlink():
            fd = os.open(path, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _target_path(out: Path, where: "str | Path") -> Path:
    """The user's path for ``where``: a path inside our staging (or old) sibling of ``out`` is named as the same
    path inside ``out``; the lock file, as ``out`` itself."""
    path = Path(where)
    prefixes = (f".{out.name}{STAGING_TAG}", f".{out.name}{OLD_TAG}")
    for k, part in enumerate(path.parts):
        if part.startswith(prefixes):
            return out.joinpath(*path.parts[k + 1:])
        if LOCK_TAG in part:
            return out
    return path


def _os_error(option: str, out: Path, exc: OSError) -> OutputError:
    where = _target_path(out, exc.filename or out)   # the user's target, never our temporary beside it
    return OutputError(f"{option} {out}: cannot write {where}: {os_error_reason(exc)}")


def replace_folder(out: Path, marker: str, fill: Callable[[FolderWriter], None], what: str,
                   option: str = "--out", hint: str = "") -> Path:
    """Write the folder ``out`` with ``fill(writer)`` (which must write ``marker``) and swap it in.

    Raises :class:`OutputError` (exit 2) for a target that is not ours, or one that cannot be written;
    whatever happens, ``out`` keeps its old content or has the new one, and no staging folder remains.
    """
    out = Path(os.path.abspath(out))
    if out.is_symlink() and out.is_dir():
        out = out.resolve()
    check_folder(out, marker, what, option, hint)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _os_error(option, out, exc) from None
    with output_lock(out, option):
        return _replace_folder_locked(out, marker, fill, what, option, hint)


def _replace_folder_locked(out: Path, marker: str, fill: Callable[[FolderWriter], None], what: str,
                           option: str, hint: str) -> Path:
    try:
        clean_debris(out, marker)
        check_folder(out, marker, what, option, hint)
        mode = stat.S_IMODE(out.stat().st_mode) if out.is_dir() else 0o777 & ~_umask()
        staging = Path(tempfile.mkdtemp(prefix=f".{out.name}{STAGING_TAG}", dir=out.parent))
    except OSError as exc:
        raise _os_error(option, out, exc) from None
    old: Path | None = None
    try:
        (staging / SENTINEL).write_bytes(_SENTINEL_TEXT)
        writer = FolderWriter(staging)
        fill(writer)
        if not is_ours(staging, marker):
            raise RuntimeError(f"internal error: the writer of {out} did not write {marker}")
        writer.verify()
        (staging / SENTINEL).unlink()
        _sync_tree(staging)
        os.chmod(staging, mode)   # last: a mode without write would have kept the sentinel in (debris for good)
        check_folder(out, marker, what, option, hint)  # again: the folder may have changed while we rendered
        if stop_check is not None:
            stop_check()
        _point("staged")
        if out.is_dir() and _exchange(staging, out):
            _point("exchanged")
            _fsync_dir(out.parent)
            _point("swapped")
            _remove_old(out, staging)
        elif out.is_dir():
            old = out.with_name(f".{out.name}{OLD_TAG}{staging.name.rsplit('-', 1)[-1]}")
            os.rename(out, old)
            _point("renamed old")
            os.rename(staging, out)
            _fsync_dir(out.parent)
            _point("swapped")
            _remove_old(out, old)
        else:
            os.rename(staging, out)
            _fsync_dir(out.parent)
            _point("swapped")
    except OSError as exc:
        _restore(out, old)
        _discard(staging)
        raise _os_error(option, out, exc) from None
    except BaseException:
        _restore(out, old)
        _discard(staging)
        raise
    return out


def _remove_old(out: Path, old: Path) -> None:
    """Remove the previous content ``old`` once the new one is in ``out``. It cannot fail the run: the new output
    is in place. What cannot be removed (its permissions changed under the run) is named in one warning line; the
    next run removes it as debris once it can."""
    try:
        _remove_ours(old, announce=True)
    except OSError as exc:
        import sys

        print(f"enuvo-gen: warning: {out} is written, but its previous content could not be removed "
              f"({exc.strerror}: {exc.filename}); remove {old} (rm -rf {_shell_quote(old)})", file=sys.stderr)


def _restore(out: Path, old: "Path | None") -> None:
    """After a failed second rename of the fallback: put the old content back, so ``out`` is never missing."""
    if old is not None and not os.path.lexists(out) and old.is_dir():
        os.rename(old, out)


def _discard(staging: Path) -> None:
    try:
        if staging.is_dir() and not (staging / SENTINEL).exists() and not any(staging.iterdir()):
            staging.rmdir()
        elif staging.is_dir():
            _remove_ours(staging)
    except OSError:
        pass


def _named(exc: OSError, path: Path) -> OSError:
    """``exc`` with ``path`` as its file name when it names none (``write`` and ``flush`` errors do not)."""
    if exc.filename:
        return exc
    return OSError(exc.errno, exc.strerror or str(exc), str(path))


def write_checked(path: Path, data: bytes) -> Path:
    """Write ``data`` to the private scratch file ``path`` (a temporary folder's, not a user's output: those go
    through :func:`replace_file` or :class:`FolderWriter`) and read it back. OSError naming ``path`` when it
    cannot be written or does not hold ``data`` (a full disk, a file-size limit)."""
    try:
        with open(path, "wb") as fh:
            fh.write(data)
    except OSError as exc:   # a failed write() names no file: name it
        raise _named(exc, path) from None
    _verify_file(path, data)
    return path


def _verify_file(path: Path, data: bytes) -> None:
    """Raise OSError (EIO, naming ``path``) unless the file holds exactly ``data`` (see FolderWriter.verify)."""
    with open(path, "rb") as fh:
        blob = fh.read(len(data) + 1)
    if blob != data:
        raise OSError(errno.EIO, f"holds {len(blob)} of the {len(data)} bytes written, or other bytes (cut by a "
                      "full disk or a file-size limit?)", str(path))


def replace_file(out: Path, data: bytes, ours: Callable[[bytes], bool], option: str = "--out") -> Path:
    """Write the file ``out`` atomically (temporary sibling, fsync, rename), keeping an existing file's mode.

    An existing ``out`` must satisfy ``ours(first bytes)``; leftovers ``.<name>.enuvo-staging-*`` of an
    interrupted earlier run are removed when they are ours too.
    """
    out = Path(os.path.abspath(out))
    check_file_destination(out, option, ours=ours)
    with output_lock(out, option):
        return _replace_file_locked(out, data, ours, option)


def _replace_file_locked(out: Path, data: bytes, ours: Callable[[bytes], bool], option: str) -> Path:
    check_file_destination(out, option, ours=ours)   # again, under the lock: another run may have written it
    prefix = f".{out.name}{STAGING_TAG}"
    try:
        for stale in out.parent.iterdir():
            if stale.name.startswith(prefix) and stale.is_file() and not stale.is_symlink():
                head = _head(stale)
                if not head or ours(head):
                    stale.unlink()
        mode = stat.S_IMODE(out.stat().st_mode) if out.exists() else 0o666 & ~_umask()
        fd, tmp_name = tempfile.mkstemp(prefix=prefix, dir=out.parent)
    except OSError as exc:
        raise _os_error(option, out, exc) from None
    tmp = Path(tmp_name)
    try:
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fchmod(fh.fileno(), mode)
                os.fsync(fh.fileno())
        except OSError as exc:   # a failed write() names no file: name it
            raise _named(exc, out) from None
        _verify_file(tmp, data)
        _point(f"wrote {out.name}")
        if stop_check is not None:
            stop_check()
        os.replace(tmp, out)
        _fsync_dir(out.parent)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise _os_error(option, out, exc) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return out
