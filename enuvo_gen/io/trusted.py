"""Trust checks on what enuvo-gen reads: regular files read with a size limit, and private folders and entries.

Reading: a file is opened without blocking (a FIFO or a device never hangs a command), must be a regular
file, and is read up to its limit, checked while reading (a file that grows or lies about its size is cut
at the limit and refused).

Private (as ssh treats its keys): a folder whose contents enuvo-gen will load as code or pickles must be
owned by the user, writable by no one else, and every folder above it owned by the user or root and
writable by no one else unless it is sticky (as /tmp is: others cannot rename or delete what is ours in it).
Folders enuvo-gen creates for that are made mode 0700 whatever the umask. Each entry must be a regular file
(not a symbolic link) owned by the user and writable by no one else.
"""
import hashlib
import os
import stat
from pathlib import Path

__all__ = ["UnreadableInput", "read_bounded", "private_dir_problem", "make_private_dir", "private_file_problem",
           "foreign_write_problem", "sha256_file"]


class UnreadableInput(ValueError):
    """A file that is not a regular file, or larger than its limit; the message is the problem, without the path."""


def read_bounded(path: "str | Path", limit: int) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them (else :class:`UnreadableInput`).

    Raises OSError when it cannot be opened or read.
    """
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | getattr(os, "O_NOCTTY", 0))
    with os.fdopen(fd, "rb") as fh:
        mode = os.fstat(fh.fileno()).st_mode
        if stat.S_ISDIR(mode):
            raise UnreadableInput("is a folder, not a file")
        if not stat.S_ISREG(mode):
            kind = "a FIFO (named pipe)" if stat.S_ISFIFO(mode) else \
                "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else \
                "a socket" if stat.S_ISSOCK(mode) else "not a regular file"
            raise UnreadableInput(f"is {kind}, not a regular file")
        os.set_blocking(fh.fileno(), True)
        blob = fh.read(limit + 1)
    if len(blob) > limit:
        raise UnreadableInput(f"more than {limit} bytes; at most {limit} bytes are read")
    return blob


def _others_can_write(st: os.stat_result) -> bool:
    return bool(st.st_mode & (stat.S_IWGRP | stat.S_IWOTH))


def _describe_owner(st: os.stat_result) -> str:
    return f"owned by uid {st.st_uid}, not by you (uid {os.geteuid()})"


def _owner_problem(st: os.stat_result, hint: str = "") -> str | None:
    """Why an entry with status ``st`` is not the user's alone: another owner, or writable by others."""
    if st.st_uid != os.geteuid():
        return _describe_owner(st)
    if _others_can_write(st):
        return f"can be written by others (mode {stat.S_IMODE(st.st_mode):04o}{hint})"
    return None


def private_dir_problem(folder: "str | Path") -> str | None:
    """Why ``folder`` (an existing folder) is not private to the user, or None when it is (see module doc)."""
    folder = Path(os.path.abspath(folder))
    try:
        st = os.lstat(folder)
    except OSError as exc:
        return f"cannot be read ({exc.strerror})"
    if stat.S_ISLNK(st.st_mode):
        try:
            st = os.stat(folder)
        except OSError as exc:
            return f"cannot be read ({exc.strerror})"
        folder = folder.resolve()
    if not stat.S_ISDIR(st.st_mode):
        return "is not a folder"
    problem = _owner_problem(st, "; chmod go-w it")
    if problem:
        return problem
    for parent in folder.resolve().parents:
        try:
            pst = os.stat(parent)
        except OSError as exc:
            return f"{parent} cannot be read ({exc.strerror})"
        if pst.st_uid not in (os.geteuid(), 0):
            return f"{parent} is {_describe_owner(pst)} or root"
        if _others_can_write(pst) and not pst.st_mode & stat.S_ISVTX:
            return f"{parent} can be written by others (mode {stat.S_IMODE(pst.st_mode):04o})"
    return None


def make_private_dir(folder: "str | Path") -> str | None:
    """Create ``folder`` (and missing parents) mode 0700 whatever the umask; then :func:`private_dir_problem`.

    Returns the problem, or None when the folder is private. Never changes the mode of an existing folder.
    """
    folder = Path(os.path.abspath(folder))
    missing = []
    current = folder
    while not os.path.lexists(current) and current.parent != current:
        missing.append(current)
        current = current.parent
    for path in reversed(missing):
        try:
            os.mkdir(path, 0o700)
            os.chmod(path, 0o700)   # mkdir's mode is masked by the umask; 0700 is what we want
        except FileExistsError:
            pass
        except OSError as exc:
            return f"cannot be created ({exc.strerror})"
    return private_dir_problem(folder)


def private_file_problem(path: "str | Path") -> str | None:
    """Why the entry ``path`` must not be loaded (symbolic link, not a file, another owner, writable by
    others), or None; a missing file is ``"missing"``."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return "missing"
    except OSError as exc:
        return f"cannot be read ({exc.strerror})"
    if stat.S_ISLNK(st.st_mode):
        return "is a symbolic link"
    if not stat.S_ISREG(st.st_mode):
        return "is not a regular file"
    return _owner_problem(st)


def foreign_write_problem(path: "str | Path") -> str | None:
    """Why others could have changed ``path`` (a model folder or one of its files, which CasADi may turn into
    library loads): owned by someone other than the user or root, or writable by everyone (without the sticky
    bit). None when only the user (or root) can have written it. Group write is accepted: a folder generated
    under umask 002 is group-writable."""
    try:
        st = os.stat(path)
    except OSError as exc:
        return f"cannot be read ({exc.strerror})"
    if st.st_uid not in (os.geteuid(), 0):
        return _describe_owner(st) + " or root"
    if st.st_mode & stat.S_IWOTH and not st.st_mode & stat.S_ISVTX:
        return f"can be written by everyone (mode {stat.S_IMODE(st.st_mode):04o})"
    return None


def sha256_file(path: "str | Path", limit: int) -> tuple[int, str]:
    """(size, sha256 hex) of the regular file ``path`` read with :func:`read_bounded`."""
    blob = read_bounded(path, limit)
    return len(blob), hashlib.sha256(blob).hexdigest()
