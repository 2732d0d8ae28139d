"""Concurrent runs into one output: they serialise on the sibling lock, the result is one complete generation,
and a run's debris clean-up never removes a live run's staging (enuvo_gen.io.atomic)."""
import fcntl
import os
import subprocess
import sys
from pathlib import Path

import pytest

from enuvo_gen.io import atomic
from enuvo_gen.io.cache import user_cache_dir
from enuvo_gen.errors import OutputError

MARKER = "marker.json"


def _ours(text: str = "") -> bytes:
    return ('{"generator": "enuvo-gen", "files": ["a.txt"]%s}\n' % text).encode()


def _fill(tag: str):
    def fill(writer):
        writer.write("a.txt", tag.encode())
        writer.write(MARKER, _ours())
    return fill


def _hold(out: Path) -> int:
    """Hold ``out``'s lock from another open file description, as another process would."""
    fd = os.open(atomic.lock_path(out), os.O_RDWR | os.O_CREAT, 0o600)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    return fd


def _live_staging(out: Path) -> Path:
    staging = out.parent / f".{out.name}{atomic.STAGING_TAG}live1234"
    staging.mkdir()
    (staging / atomic.SENTINEL).write_bytes(b'{"generator": "enuvo-gen", "state": "partial"}\n')
    (staging / "a.txt").write_text("half")
    return staging


def test_live_staging_survives_another_runs_cleanup(tmp_path):
    out = tmp_path / "gen"
    atomic.replace_folder(out, MARKER, _fill("old"), "a test folder")
    staging = _live_staging(out)
    fd = _hold(out)
    try:
        atomic.clean_debris(out, MARKER)
        assert staging.is_dir() and (staging / "a.txt").read_text() == "half"
    finally:
        os.close(fd)
    atomic.clean_debris(out, MARKER)   # now nobody holds the lock: the staging is provably dead
    assert not staging.exists() and atomic.debris(out) == []


def test_second_writer_waits_then_refuses_with_one_line(tmp_path, monkeypatch):
    out = tmp_path / "gen"
    atomic.replace_folder(out, MARKER, _fill("old"), "a test folder")
    monkeypatch.setattr(atomic, "LOCK_WAIT_S", 0.3)
    fd = _hold(out)
    try:
        with pytest.raises(OutputError, match=r"gen: another enuvo-gen run is writing it .*0\.3 s") as err:
            atomic.replace_folder(out, MARKER, _fill("new"), "a test folder")
        assert "\n" not in str(err.value)
    finally:
        os.close(fd)
    report = tmp_path / "report.md"
    fd = _hold(report)
    try:
        with pytest.raises(OutputError, match="report.md: another enuvo-gen run"):
            atomic.replace_file(report, b"x", lambda head: True)
    finally:
        os.close(fd)
    assert not report.exists()
    assert (out / "a.txt").read_text() == "old" and atomic.debris(out) == []
    atomic.replace_folder(out, MARKER, _fill("new"), "a test folder")
    assert (out / "a.txt").read_text() == "new"
    assert not atomic.lock_path(out).exists()   # the holder removes its lock file


def test_lock_is_reentrant_and_released(tmp_path):
    out = tmp_path / "gen"
    with atomic.output_lock(out) as outer:
        with atomic.output_lock(out, wait=0) as inner:
            assert outer and inner
        fd = os.open(atomic.lock_path(out), os.O_RDWR)
        with pytest.raises(BlockingIOError):
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.close(fd)
    with atomic.output_lock(out, wait=0) as again:
        assert again


def _enuvo(*argv, cwd):
    return subprocess.Popen([sys.executable, "-m", "enuvo_gen", *argv], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _no_debris(root: Path) -> list[str]:
    return sorted(p.name for p in root.iterdir() if ".enuvo-" in p.name)


@pytest.mark.slow
def test_concurrent_generates_give_one_complete_generation(tmp_path):
    # the session's cache (tests/conftest.py), warm when another test filled it: what is tested is the output
    # folder under four writers (tests/test_cache.py has the cache's own concurrency)
    cache = user_cache_dir()
    warm = _enuvo("generate", "--out", str(tmp_path / "warm"), "--cache-dir", str(cache), cwd=tmp_path)
    assert warm.wait(timeout=300) == 0, warm.stderr.read()
    out = tmp_path / "gen"
    procs = [_enuvo("generate", "--out", str(out), "--cache-dir", str(cache), cwd=tmp_path) for _ in range(4)]
    for proc in procs:
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
    assert not (out / atomic.SENTINEL).exists()
    check = _enuvo("check", "--out", str(out), "--cache-dir", str(cache), cwd=tmp_path)
    _, err = check.communicate(timeout=300)
    assert check.returncode == 0, err
    assert _no_debris(tmp_path) == []


@pytest.mark.slow
@pytest.mark.needs_cc
def test_concurrent_exports_into_one_folder(tmp_path):
    out = tmp_path / "export"
    cache = user_cache_dir()   # the session's, as above (the design store is the session's already)
    procs = [_enuvo("export-c", "--out", str(out), "--cache-dir", str(cache), cwd=tmp_path) for _ in range(3)]
    for proc in procs:
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err
    marker = out / "enuvo_export.json"
    assert marker.is_file() and not (out / atomic.SENTINEL).exists()
    assert _no_debris(tmp_path) == []


def test_lock_file_of_a_killed_run_is_reused(tmp_path):
    """A holder killed by SIGKILL leaves its lock file, but not its lock: the next run takes it and removes it."""
    out = tmp_path / "gen"
    code = ("import os, sys, fcntl; fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT, 0o600); "
            "fcntl.flock(fd, fcntl.LOCK_EX); os.kill(os.getpid(), 9)")
    subprocess.run([sys.executable, "-c", code, str(atomic.lock_path(out))], timeout=60)
    assert atomic.lock_path(out).exists()
    atomic.replace_folder(out, MARKER, _fill("new"), "a test folder")
    assert (out / "a.txt").read_text() == "new" and not atomic.lock_path(out).exists()
