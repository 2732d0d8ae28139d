"""The fault catalogue's write classes (issue 31): full disks, file-size limits, read-only trees, poisoned caches.

Every class runs the real command in a subprocess with the fault in place and asserts what a user is promised:
no command exits 0 with a cut file, a write error is one line naming the file and the errno's meaning (exit 2),
the previous output is intact, no debris is left, and a later run on a healthy disk neither serves a cut file nor
needs the user to clean up. Classes:

- a file-size limit (``RLIMIT_FSIZE``, what ``ulimit -f`` sets) on ``generate`` and ``simulate``;
- a full TMPDIR: a tiny tmpfs mounted in a private mount namespace (``unshare -m``; skipped where it cannot be);
- read-only trees, with the capability that lets root ignore permissions dropped (``setpriv``; skipped unless
  root with setpriv) — a read-only previous generation, a read-only ``c/``, debris an older version left read-only;
- a poisoned cache entry (valid frame, cut content) and a file that differs from its own manifest;
- every command of the CLI under a file-size limit (the commands are read from the parser), and a compiler that
  cannot write its output.
tests/test_catalogue_coverage.py finds every writer and cache in the source and fails until each is in its tables
with the tests here that fault it.
"""
import json
import os
import re
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from enuvo_gen.io import atomic
from enuvo_gen.io.atomic import FolderWriter, replace_file, replace_folder
from enuvo_gen.errors import OutputError

REPO = Path(__file__).resolve().parent.parent
GENERATED = REPO / "generated"
pytestmark = pytest.mark.needs_cc


def _run(argv, cwd, env_extra=None, fsize=None, prefix=()):
    env = dict(os.environ, **(env_extra or {}))

    def limit():
        if fsize is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))

    return subprocess.run([*prefix, sys.executable, "-m", "enuvo_gen", *argv], cwd=cwd, env=env,
                          capture_output=True, text=True, preexec_fn=limit, timeout=600)


def _files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _one_line(done):
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    return lines[0]


def _siblings(folder):
    return sorted(p.name for p in folder.iterdir())


# --- a file-size limit -------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_generate_under_a_file_size_limit_names_the_file_and_a_healthy_run_serves_no_cut_file(tmp_path):
    """20 KiB: below linearization.casadi (46 KB), above most files. The cache starts empty, so the limit meets
    CasADi's serialisation, the cache entries and the output alike."""
    cache = {"XDG_CACHE_HOME": str(tmp_path / "cache")}
    done = _run(["generate", "--out", "gen"], tmp_path, cache, fsize=20 << 10)
    line = _one_line(done)
    assert done.returncode == 2 and done.stdout == ""
    assert f"cannot write {tmp_path}/gen/casadi/" in line and "File too large" in line and "ulimit -f" in line, line
    assert _siblings(tmp_path) == ["cache"]            # no folder, no staging debris, no lock file left
    healthy = _run(["generate", "--out", "gen"], tmp_path, cache)
    assert healthy.returncode == 0, healthy.stderr
    assert _files(tmp_path / "gen") == _files(GENERATED)   # byte for byte what is committed: nothing cut
    assert _run(["check", "--out", "gen"], tmp_path, cache).returncode == 0


@pytest.mark.slow
def test_generate_under_a_file_size_limit_keeps_the_previous_generation(tmp_path):
    cache = {}   # the suite's cache (warm): the limit meets the output's writes
    assert _run(["generate", "--out", "gen"], tmp_path, cache).returncode == 0
    before = _files(tmp_path / "gen")
    params = tmp_path / "p.toml"
    params.write_text(_run(["params", "--template"], tmp_path, cache).stdout.replace("\nm = ", "\nm = 0.5 #", 1))
    done = _run(["generate", "--out", "gen", "--params", str(params)], tmp_path, cache, fsize=20 << 10)
    assert done.returncode == 2 and "File too large" in _one_line(done)
    assert _files(tmp_path / "gen") == before
    assert sorted(_siblings(tmp_path)) == ["gen", "p.toml"]


@pytest.mark.slow
def test_simulate_under_a_file_size_limit_says_so_instead_of_compiler_errors(tmp_path):
    """The simulator's C source was written by CasADi unchecked; cut, the compiler printed 32 lines of syntax
    errors. Now one line names the file and the limit."""
    cache = {"XDG_CACHE_HOME": str(tmp_path / "cache")}
    done = _run(["simulate", "fig3"], tmp_path, cache, fsize=30 << 10)
    line = _one_line(done)
    assert done.returncode == 2 and ".c: File too large" in line, line
    build_folders = [p for p in (tmp_path / "cache" / "enuvo-gen" / "sim").iterdir() if p.name.startswith(".build-")]
    assert build_folders == []


# --- a full TMPDIR -----------------------------------------------------------------------------------------------

def _in_small_tmpfs(tmp_path, argv, size="40k"):
    """``argv`` with TMPDIR a tmpfs of ``size`` (mounted in a private mount namespace), or None where that cannot
    be done here."""
    if shutil.which("unshare") is None:
        return None
    small = tmp_path / "small"
    small.mkdir(exist_ok=True)
    script = (f"mount -t tmpfs -o size={size} tmpfs {small} || exit 77\n"
              f"TMPDIR={small} XDG_CACHE_HOME={tmp_path}/cache exec {sys.executable} -m enuvo_gen {' '.join(argv)}\n")
    done = subprocess.run(["unshare", "-m", "sh", "-c", script], cwd=tmp_path, capture_output=True, text=True,
                          timeout=600)
    return None if done.returncode == 77 else done


@pytest.mark.slow
def test_generate_with_a_full_tmpdir_writes_whole_files_or_refuses(tmp_path):
    """CasADi's files were saved through TMPDIR: with 40 kB of it, generate said "wrote" and left them empty, and
    the cache kept them for every later run."""
    done = _in_small_tmpfs(tmp_path, ["generate", "--out", "gen"])
    if done is None:
        pytest.skip("cannot mount a tmpfs in a private mount namespace here")
    if done.returncode == 0:
        assert _files(tmp_path / "gen") == _files(GENERATED)
    else:
        assert done.returncode == 2 and not (tmp_path / "gen").exists(), done.stderr
    healthy = _run(["generate", "--out", "gen2"], tmp_path, {"XDG_CACHE_HOME": str(tmp_path / "cache")})
    assert healthy.returncode == 0 and _files(tmp_path / "gen2") == _files(GENERATED)


@pytest.mark.slow
def test_export_with_a_full_tmpdir_names_the_file_in_one_line_and_writes_nothing(tmp_path):
    """export-c builds and runs its gate in TMPDIR: full, the compiler's "error writing to ....s" came out as a
    page of compiler errors per source (exit 1), and a failed write of the gate's sources named no file. 12 kB
    fills while the sources are written, 64 kB while the compiler writes its assembly."""
    for size in ("12k", "64k"):
        done = _in_small_tmpfs(tmp_path, ["export-c", "--out", "out"], size)
        if done is None:
            pytest.skip("cannot mount a tmpfs in a private mount namespace here")
        line = _one_line(done)
        assert done.returncode == 2 and "No space left on device (the disk or its quota is full)" in line, line
        named = line.split(": error: ", 1)[1].split(": No space", 1)[0]
        assert named.startswith(str(tmp_path / "small")) and named != str(tmp_path / "small"), line
        assert _siblings(tmp_path) == ["cache", "small"]          # no out, no staging debris beside it


# --- a poisoned cache, a file that differs from its manifest -------------------------------------------------------

@pytest.mark.slow
def test_a_cut_casadi_entry_in_the_cache_is_rebuilt_not_served(tmp_path, derived_model):
    """A cache entry whose frame is valid but whose content was cut before it was stored (what a full disk did to
    CasADi's files) is not served: the files are made again, whole."""
    from enuvo_gen.io.cache import SymbolicCache
    from enuvo_gen.codegen.generate import _casadi_files
    from enuvo_gen.codegen.specs import build_floor_specs, build_specs

    specs = tuple(build_specs(derived_model)) + tuple(build_floor_specs())   # as generate makes them
    whole = _casadi_files(specs, SymbolicCache(tmp_path))
    assert whole == {name: blob for name, blob in _files(GENERATED).items() if name.startswith("casadi/")}
    [entry] = [p for p in tmp_path.glob("casadi-*.pickle")]
    name = entry.name.rsplit("-", 1)[0]
    cut = {key: blob[: len(blob) // 3] if "linearization" in key else b"" for key, blob in whole.items()}
    for poisoned in (cut, {key: blob + b"0x" for key, blob in whole.items()}, {"casadi/x.casadi": b"abc"}, ["x"]):
        SymbolicCache(tmp_path).put(name, poisoned)
        fresh = SymbolicCache(tmp_path)
        assert _casadi_files(specs, fresh) == whole
        assert (name, "rebuilt: content failed its check") in fresh.events


def test_the_cache_refuses_to_store_a_value_that_fails_its_check(tmp_path):
    from enuvo_gen.io.cache import SymbolicCache

    cache = SymbolicCache(tmp_path)
    with pytest.raises(RuntimeError, match="failed its check"):
        cache.get("entry", lambda: b"", valid=lambda value: bool(value))
    assert list(tmp_path.glob("entry-*.pickle")) == []
    assert cache.get("entry", lambda: b"whole", valid=bool) == b"whole"
    assert SymbolicCache(tmp_path).get("entry", lambda: b"other", valid=bool) == b"whole"   # stored, served


@pytest.mark.slow
def test_check_compares_each_file_with_the_hash_its_manifest_records(tmp_path):
    cache = {}   # the suite's cache
    assert _run(["generate", "--out", "gen"], tmp_path, cache).returncode == 0
    manifest = tmp_path / "gen" / "manifest.json"
    data = json.loads(manifest.read_text())
    data["files"]["casadi/plant_ode.casadi"] = "0" * 64
    manifest.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    done = _run(["check", "--out", "gen"], tmp_path, cache)
    assert done.returncode == 1
    assert "stale: casadi/plant_ode.casadi (differs from the hash its manifest records)" in done.stderr


# --- the writers check what they wrote ---------------------------------------------------------------------------

MARKER = "marker.json"


def _fill_then(action):
    def fill(writer):
        writer.write("a.txt", b"a" * 1000)
        writer.write("sub/b.txt", b"b" * 1000)
        writer.write(MARKER, json.dumps({"generator": "enuvo-gen", "files": ["a.txt", "sub/b.txt"]}).encode())
        action(writer.root)
    return fill


def test_a_file_cut_after_it_was_written_stops_the_replace_and_names_it(tmp_path):
    out = replace_folder(tmp_path / "out", MARKER, _fill_then(lambda root: None), "a test folder")
    before = _files(out)

    def cut(root):
        with open(root / "sub" / "b.txt", "r+b") as fh:
            fh.truncate(300)

    with pytest.raises(OutputError, match=rf"cannot write {out}/sub/b.txt: holds 300 of the 1000 bytes"):
        replace_folder(out, MARKER, _fill_then(cut), "a test folder")
    assert _files(out) == before and _siblings(tmp_path) == ["out"]


def test_the_folder_writer_names_the_file_a_write_error_hit(tmp_path, monkeypatch):
    real_open = open

    class Full:
        def __init__(self, fh):
            self.fh = fh

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

        def write(self, data):
            raise OSError(28, "No space left on device")

    monkeypatch.setattr("builtins.open", lambda path, mode="r", *a, **k: Full(real_open(path, mode, *a, **k))
                        if "w" in mode else real_open(path, mode, *a, **k))
    with pytest.raises(OSError) as caught:
        FolderWriter(tmp_path).write("x/y.txt", b"data")
    assert caught.value.filename == str(tmp_path / "x" / "y.txt") and caught.value.errno == 28


def test_replace_file_checks_the_bytes_on_disk(tmp_path, monkeypatch):
    target = tmp_path / "r.md"
    real = atomic._verify_file

    def cut_then_verify(path, data):
        with open(path, "r+b") as fh:
            fh.truncate(2)
        real(path, data)

    monkeypatch.setattr(atomic, "_verify_file", cut_then_verify)
    with pytest.raises(OutputError, match=rf"cannot write {target}: holds 2 of the 5 bytes"):
        replace_file(target, b"hello", ours=lambda head: True)
    assert _siblings(tmp_path) == []


# --- read-only trees ---------------------------------------------------------------------------------------------

_DROP = ("setpriv", "--inh-caps=-dac_override,-dac_read_search", "--bounding-set=-dac_override,-dac_read_search")


def _needs_setpriv():
    if os.geteuid() != 0 or shutil.which("setpriv") is None:
        pytest.skip("needs root and setpriv (to drop the capability that lets root write read-only folders)")


@pytest.fixture
def generation(tmp_path):
    _needs_setpriv()
    cache = {}   # the suite's cache (warm): written by the same user, who keeps DAC rights on their own files
    assert _run(["generate", "--out", "gen"], tmp_path, cache).returncode == 0
    yield tmp_path / "gen", cache
    for folder, _, _ in os.walk(tmp_path):
        os.chmod(folder, 0o755)


@pytest.mark.slow
@pytest.mark.parametrize("read_only", [".", "c"])
def test_a_read_only_previous_generation_is_refused_up_front_and_recovers(generation, read_only):
    gen, cache = generation
    before = _files(gen)
    os.chmod(gen / read_only, 0o555)
    done = _run(["generate", "--out", "gen"], gen.parent, cache, prefix=_DROP)
    line = _one_line(done)
    assert done.returncode == 2, line
    assert f"{(gen / read_only).resolve() if read_only != '.' else gen} is read-only" in line, line
    assert f"chmod -R u+w {gen}" in line
    assert _files(gen) == before and _siblings(gen.parent) == ["gen"]
    os.chmod(gen / read_only, 0o755)                  # the user fixes the permissions: the next run just works
    assert _run(["generate", "--out", "gen"], gen.parent, cache, prefix=_DROP).returncode == 0


@pytest.mark.slow
def test_read_only_debris_of_an_earlier_version_is_removed(generation):
    """An earlier version gave its staging folder the target's read-only mode before removing its sentinel, and
    could then never remove it: every later run failed with 'cannot clean up'."""
    gen, cache = generation
    staging = gen.with_name(f".gen{atomic.STAGING_TAG}abcd1234")
    shutil.copytree(gen, staging)
    (staging / atomic.SENTINEL).write_bytes(b'{"generator": "enuvo-gen", "state": "partial"}\n')
    for folder in (staging / "c", staging):
        os.chmod(folder, 0o555)
    done = _run(["generate", "--out", "gen"], gen.parent, cache, prefix=_DROP)
    assert done.returncode == 0, done.stderr
    assert _siblings(gen.parent) == ["gen"]


# --- every command under a file-size limit: found from the command line, so a new command is covered -------------

FSIZE = 20 << 10
#: The run of each command under the limit (outputs in the current folder; ``{generated}`` the committed folder).
#: A command added to the CLI must be added here: test_every_command_has_a_run_under_the_limit says so.
LIMITED_RUNS = {
    "params": ["params"], "derive": ["derive", "--json"], "verify": ["verify"], "report": ["report", "--out", "r.md"],
    "generate": ["generate", "--out", "gen"], "check": ["check", "--out", "{generated}"],
    "simulate": ["simulate", "fig5", "--duration", "0.1", "--plot", "s.png"],
    "sweep": ["sweep", "--samples", "1", "--plot", "w.png"], "rates": ["rates", "--json"],
    "export-c": ["export-c", "--out", "exp"], "design": ["design", "--out", "d.toml"],
    "identify": ["identify", "--simulate-bench", "bench"],
    "certify": ["certify", "--samples", "1", "--workers", "1", "--duration", "2", "--out", "cert"],
}


def _cli_commands():
    import argparse

    from enuvo_gen.cli import build_parser

    (sub,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return sorted(sub.choices)


def test_every_command_has_a_run_under_the_limit():
    assert sorted(LIMITED_RUNS) == _cli_commands()


@pytest.mark.slow
@pytest.mark.parametrize("command", sorted(LIMITED_RUNS))
def test_every_command_under_a_file_size_limit_finishes_whole_or_names_the_file(tmp_path, command):
    """Every command, the suite's (warm) cache, a 20 KiB file-size limit: it finishes with nothing cut (a write the
    limit cut leaves exactly FSIZE bytes), or says one line naming the file it could not write and why (exit 2);
    no traceback, no debris. (export-c said '/usr/bin/cc failed on the export's example' and printed the linker's
    'ld terminated with signal 25 [File size limit exceeded]', exit 1.)"""
    argv = [a.format(generated=GENERATED) for a in LIMITED_RUNS[command]]
    done = _run(argv, tmp_path, {}, fsize=FSIZE)
    assert "Traceback" not in done.stderr, done.stderr
    lines = [ln for ln in done.stderr.replace("\r", "\n").splitlines()
             if ln.strip() and "it/s]" not in ln and "s/it]" not in ln]
    if done.returncode != 0:
        assert done.returncode == 2 and len(lines) == 1, done.stderr
        assert re.search(r": error: .*/[^ /]+: File too large \(the process's file-size limit", lines[0]), lines[0]
    cut = [p for p in tmp_path.rglob("*") if p.is_file() and p.stat().st_size == FSIZE]
    assert cut == [] and [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_a_compiler_that_cannot_write_its_output_names_the_file(tmp_path):
    """compile_memoised (export-c's gate program and size measurement) under a file-size limit: an OSError
    naming the compiler's output and EFBIG, not a compile failure carrying the linker's log."""
    import errno

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler")
    (tmp_path / "main.c").write_text("int main(void) { return 0; }\n")
    script = ("import errno, sys\n"
              "from pathlib import Path\n"
              "from enuvo_gen.io.compile_memo import compile_memoised, toolchain\n"
              "try:\n"
              f"    compile_memoised(toolchain({cc!r}), ['-O2', 'main.c'], Path({str(tmp_path)!r}), ['prog'], link=True)\n"
              "except OSError as exc:\n"
              "    print(exc.errno, exc.filename)\n"
              "else:\n"
              "    print('built')\n")
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path / "cache"))

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (4 << 10, 4 << 10))

    done = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True,
                          preexec_fn=limit, timeout=300)
    code, name = done.stdout.split()
    assert int(code) == errno.EFBIG and name.endswith("/prog"), done.stdout + done.stderr
