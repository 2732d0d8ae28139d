"""The atomic folder writer: never replaces what enuvo-gen did not write, keeps the mode, swaps in one step."""
import json
import os
import stat

import pytest

from enuvo_gen.io import atomic
from enuvo_gen.io.atomic import OLD_TAG, SENTINEL, STAGING_TAG, clean_debris, debris, replace_file, replace_folder
from enuvo_gen.cli import main
from enuvo_gen.errors import OutputError

MARKER = "marker.json"


def _tree(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _fill(files):
    def fill(writer):
        for name, blob in files.items():
            writer.write(name, blob)
        writer.write(MARKER, json.dumps({"generator": "enuvo-gen", "files": sorted(files)}).encode())
    return fill


NEW = {"a.txt": b"new a", "sub/b.txt": b"new b"}


@pytest.fixture(params=["exchange", "two renames"])
def swap_mode(request, monkeypatch):
    if request.param == "two renames":
        monkeypatch.setattr(atomic, "_exchange", lambda a, b: False)
    elif not atomic.exchange_supported():
        pytest.skip("renameat2 is not available here")
    return request.param


def test_new_folder_gets_the_umask_mode_and_the_files(tmp_path, swap_mode):
    out = replace_folder(tmp_path / "out", MARKER, _fill(NEW), "a test folder")
    assert {k: v for k, v in _tree(out).items() if k != MARKER} == NEW
    umask = os.umask(0o022)
    os.umask(umask)
    assert stat.S_IMODE(out.stat().st_mode) == 0o777 & ~umask
    assert debris(out) == []


def test_replace_keeps_the_folder_mode_and_leaves_no_debris(tmp_path, swap_mode):
    out = replace_folder(tmp_path / "out", MARKER, _fill({"old.txt": b"old"}), "a test folder")
    os.chmod(out, 0o750)
    replace_folder(out, MARKER, _fill(NEW), "a test folder")
    assert set(_tree(out)) == {"a.txt", "sub/b.txt", MARKER}
    assert stat.S_IMODE(out.stat().st_mode) == 0o750
    assert debris(out) == [] and sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_exchange_is_used_where_the_file_system_supports_it(tmp_path, monkeypatch):
    if not atomic.exchange_supported():
        pytest.skip("renameat2 is not available here")
    points = []
    monkeypatch.setattr(atomic, "fault_hook", points.append)
    out = replace_folder(tmp_path / "out", MARKER, _fill(NEW), "a test folder")
    replace_folder(out, MARKER, _fill(NEW), "a test folder")
    assert "exchanged" in points and "renamed old" not in points


def test_an_empty_folder_is_replaced(tmp_path, swap_mode):
    out = tmp_path / "out"
    out.mkdir(mode=0o700)
    replace_folder(out, MARKER, _fill(NEW), "a test folder")
    assert stat.S_IMODE(out.stat().st_mode) == 0o700 and (out / "a.txt").read_bytes() == b"new a"


@pytest.mark.parametrize("content", [
    {"thesis.tex": b"\\chapter{1}"},                                         # a user's folder
    {MARKER: b'{"generator": "someone-else"}', "x": b"1"},                   # a foreign marker
    {MARKER: b'{"generator": "enuvo-gen", "files": ["a.txt"]}', "a.txt": b"1", "notes.txt": b"mine"},
    {MARKER: b'{"generator": "enuvo-gen"}', "my_firmware.c": b"mine"},      # an old marker without a file list
])
def test_a_folder_enuvo_gen_did_not_write_is_refused_and_untouched(tmp_path, content):
    out = tmp_path / "out"
    for name, blob in content.items():
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_bytes(blob)
    with pytest.raises(OutputError, match=r"--out .*out: ") as info:
        replace_folder(out, MARKER, _fill(NEW), "a test folder")
    assert "\n" not in str(info.value)
    assert _tree(out) == content and debris(out) == []


def test_a_file_as_out_is_refused(tmp_path):
    f = tmp_path / "f.txt"
    f.write_bytes(b"keep")
    with pytest.raises(OutputError, match="exists and is not a folder"):
        replace_folder(f, MARKER, _fill(NEW), "a test folder")
    assert f.read_bytes() == b"keep" and sorted(p.name for p in tmp_path.iterdir()) == ["f.txt"]


def test_the_current_folder_is_refused(tmp_path, monkeypatch):
    out = replace_folder(tmp_path / "out", MARKER, _fill(NEW), "a test folder")
    monkeypatch.chdir(out)
    with pytest.raises(OutputError, match="current folder"):
        replace_folder(".", MARKER, _fill(NEW), "a test folder")


def test_a_failing_writer_leaves_the_old_folder_and_no_staging(tmp_path, swap_mode):
    out = replace_folder(tmp_path / "out", MARKER, _fill({"old.txt": b"old"}), "a test folder")
    before = _tree(out)

    def fill(writer):
        writer.write("half.txt", b"x")
        raise RuntimeError("boom")
    with pytest.raises(RuntimeError):
        replace_folder(out, MARKER, fill, "a test folder")
    assert _tree(out) == before and debris(out) == []


def test_a_failing_second_rename_puts_the_old_folder_back(tmp_path, monkeypatch):
    """Fallback swap: out -> old succeeded, staging -> out failed: out holds the old content, no debris."""
    out = replace_folder(tmp_path / "out", MARKER, _fill({"old.txt": b"old"}), "a test folder")
    before = _tree(out)
    monkeypatch.setattr(atomic, "_exchange", lambda a, b: False)
    rename = os.rename

    def second_rename_fails(src, dst):
        if STAGING_TAG in os.path.basename(src):
            raise OSError(28, "No space left on device")
        rename(src, dst)
    monkeypatch.setattr(atomic.os, "rename", second_rename_fails)
    with pytest.raises(OutputError, match="No space left"):
        replace_folder(out, MARKER, _fill(NEW), "a test folder")
    monkeypatch.setattr(atomic.os, "rename", rename)
    assert _tree(out) == before and debris(out) == []


def _debris_folder(parent, name, tag, files):
    path = parent / f".{name}{tag}abcd1234"
    path.mkdir()
    for n, blob in files.items():
        (path / n).write_bytes(blob)
    return path


def test_cleanup_restores_the_new_folder_after_a_kill_between_the_renames(tmp_path):
    ours = json.dumps({"generator": "enuvo-gen"}).encode()
    _debris_folder(tmp_path, "out", OLD_TAG, {MARKER: ours, "v": b"old"})
    _debris_folder(tmp_path, "out", STAGING_TAG, {MARKER: ours, "v": b"new"})
    clean_debris(tmp_path / "out", MARKER)
    assert (tmp_path / "out" / "v").read_bytes() == b"new" and debris(tmp_path / "out") == []


def test_cleanup_restores_the_old_folder_when_the_staging_one_is_partial(tmp_path):
    ours = json.dumps({"generator": "enuvo-gen"}).encode()
    _debris_folder(tmp_path, "out", OLD_TAG, {MARKER: ours, "v": b"old"})
    _debris_folder(tmp_path, "out", STAGING_TAG, {SENTINEL: b"", "v": b"ne"})
    clean_debris(tmp_path / "out", MARKER)
    assert (tmp_path / "out" / "v").read_bytes() == b"old" and debris(tmp_path / "out") == []


def test_cleanup_never_removes_a_folder_without_our_marker(tmp_path):
    (tmp_path / "out").mkdir()
    user = _debris_folder(tmp_path, "out", OLD_TAG, {"thesis.tex": b"mine"})
    clean_debris(tmp_path / "out", MARKER)
    assert (user / "thesis.tex").read_bytes() == b"mine"


def test_replace_file_refuses_a_file_it_did_not_write_and_keeps_the_mode(tmp_path):
    ours = lambda head: head.startswith(b"<!-- ours")  # noqa: E731
    user = tmp_path / "notes.md"
    user.write_bytes(b"my notes")
    with pytest.raises(OutputError, match="was not written by enuvo-gen"):
        replace_file(user, b"<!-- ours -->", ours)
    assert user.read_bytes() == b"my notes"
    mine = tmp_path / "r.md"
    replace_file(mine, b"<!-- ours 1 -->", ours)
    os.chmod(mine, 0o640)
    replace_file(mine, b"<!-- ours 2 -->", ours)
    assert mine.read_bytes() == b"<!-- ours 2 -->" and stat.S_IMODE(mine.stat().st_mode) == 0o640
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.md", "r.md"]


# --- the commands -------------------------------------------------------------------------------

def test_generate_refuses_a_user_folder_before_any_work(tmp_path, capsys):
    out = tmp_path / "userdir"
    out.mkdir()
    (out / "thesis.tex").write_text("keep me")
    assert main(["generate", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "userdir: is a non-empty folder that is not a previous generation" in err[0]
    assert (out / "thesis.tex").read_text() == "keep me" and sorted(os.listdir(tmp_path)) == ["userdir"]


def test_generate_refuses_the_current_folder(tmp_path, capsys, monkeypatch):
    (tmp_path / "notes.txt").write_text("keep")
    monkeypatch.chdir(tmp_path)
    assert main(["generate", "--out", "."]) == 2
    assert (tmp_path / "notes.txt").read_text() == "keep"
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_generate_out_that_is_a_file(tmp_path, capsys):
    f = tmp_path / "f.txt"
    f.write_text("keep")
    assert main(["generate", "--out", str(f)]) == 2
    assert "f.txt: exists and is not a folder" in capsys.readouterr().err
    assert f.read_text() == "keep" and sorted(os.listdir(tmp_path)) == ["f.txt"]


@pytest.mark.parametrize("make, match", [
    (lambda p: p.mkdir(), "is a folder; give a file name"),
    (lambda p: p.write_text("# my notes"), "exists and was not written by enuvo-gen"),
    (None, "does not exist"),
])
def test_report_out_is_checked_before_the_work(tmp_path, capsys, make, match):
    out = tmp_path / "r.md" if make else tmp_path / "missing" / "r.md"
    if make:
        make(out)
    before = sorted(os.listdir(tmp_path))
    assert main(["report", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0]
    assert sorted(os.listdir(tmp_path)) == before


def test_an_interrupted_report_temporary_does_not_block_the_next_generation(tmp_path, swap_mode):
    out = replace_folder(tmp_path / "out", MARKER, _fill({"r.md": b"<!-- r -->"}), "a test folder")
    (out / f".r.md{STAGING_TAG}abcd1234").write_bytes(b"<!-- r, half")   # killed report --out
    replace_folder(out, MARKER, _fill(NEW), "a test folder")
    assert set(_tree(out)) == {"a.txt", "sub/b.txt", MARKER}


@pytest.mark.slow
@pytest.mark.needs_cc
def test_export_refuses_a_previous_export_holding_build_products(tmp_path, capsys):
    from enuvo_gen.export.config import EXPORT_MARKER
    from enuvo_gen.export.pipeline import export_c

    out = export_c(tmp_path / "pkg", precision="double", mode="lq_est", allow_unstable=True)
    capsys.readouterr()      # the --allow-unstable warning (lq_est drifts under the declared hardware)
    listed = json.loads((out / EXPORT_MARKER).read_text())["files"]
    assert sorted(listed) == sorted(p.relative_to(out).as_posix() for p in out.rglob("*")
                                    if p.is_file() and p.name != EXPORT_MARKER)
    (out / "enuvo_controller.o").write_bytes(b"\x7fELF")
    before = _tree(out)
    assert main(["export-c", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "holds enuvo_controller.o, which enuvo-gen did not write" in err[0]
    assert "make clean" in err[0] and _tree(out) == before
    (out / "enuvo_controller.o").unlink()
    assert main(["export-c", "--out", str(out)]) == 0


def test_a_new_locked_folder_is_never_taken_for_a_dead_one(tmp_path, monkeypatch):
    """Another run's clean-up just before locked_folder takes its lock, and again just before and after the lock
    file gets its name, leaves the live folder alone; once its run ends (the fd closed), the folder is removed.
    Three exports started at once once lost their temporary folder: the lock file existed, unlocked, for an
    instant (created as ``lock``, locked after)."""
    import fcntl

    import enuvo_gen.io.atomic as atomic_module
    from enuvo_gen.io.atomic import locked_folder, remove_dead_folders

    real_flock, real_rename, busy = fcntl.flock, os.rename, []

    def clean_up():
        if not busy:                # the clean-up's own flock calls go straight through
            busy.append(1)
            try:
                remove_dead_folders(tmp_path, ("run-",), 600.0)
            finally:
                busy.pop()

    def flock_after_a_clean_up(fd, operation):
        clean_up()
        return real_flock(fd, operation)

    def rename_between_clean_ups(src, dst):
        clean_up()
        real_rename(src, dst)
        clean_up()

    monkeypatch.setattr(atomic_module.fcntl, "flock", flock_after_a_clean_up)
    monkeypatch.setattr(atomic_module.os, "rename", rename_between_clean_ups)
    folder, fd = locked_folder(tmp_path, "run-")
    monkeypatch.undo()
    assert folder.is_dir() and sorted(p.name for p in folder.iterdir()) == ["lock"]
    remove_dead_folders(tmp_path, ("run-",), 600.0)
    assert folder.is_dir()
    os.close(fd)
    remove_dead_folders(tmp_path, ("run-",), 600.0)
    assert not folder.exists()
