"""The compile memo (enuvo_gen/io/compile_memo.py): a hit is what a compile gives, anything the compile read
that changed misses, a damaged entry is rebuilt, and a warm export runs no compiler."""
import base64
import filecmp
import hashlib
import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from enuvo_gen.io import compile_memo
from enuvo_gen.io.compile_memo import compile_memoised, toolchain

pytestmark = pytest.mark.needs_cc

MAIN = '#include <math.h>\n#include <stdio.h>\n#include "scale.h"\nint main(void) { printf("%g\\n", SCALE * sin(1.0)); return 0; }\n'
ARGS = ["-std=c99", "-O2", "main.c", "-lm"]


@pytest.fixture
def store(tmp_path, monkeypatch):
    """A design store of the test's own (entries are found by listing it)."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    return tmp_path / "cache" / "enuvo-gen" / "design"


@pytest.fixture
def sources(tmp_path):
    folder = tmp_path / "src"
    folder.mkdir()
    (folder / "main.c").write_text(MAIN)
    (folder / "scale.h").write_text("#define SCALE 2.0\n")
    return folder


def _cc():
    chain = toolchain(shutil.which("cc") or "gcc")
    assert chain is not None
    return chain


def _plain(folder, args, out):
    """The same compile without the memo (what a hit must equal)."""
    subprocess.run([shutil.which("cc") or "gcc", *args, "-o", out], cwd=folder, check=True)
    return (folder / out).read_bytes()


def _run(program: bytes, folder: Path) -> str:
    exe = folder / "prog"
    exe.write_bytes(program)
    exe.chmod(0o700)
    return subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout


def test_a_hit_gives_the_program_a_compile_gives(store, sources):
    first = compile_memoised(_cc(), ARGS, sources, ["prog"], link=True)
    again = compile_memoised(_cc(), ARGS, sources, ["prog"], link=True)
    assert not first.hit and again.hit and first.returncode == again.returncode == 0
    assert again.files == first.files and again.files["prog"] == _plain(sources, ARGS, "plain")
    assert not (sources / "prog").exists()       # written nowhere until asked
    exe = again.write(sources, "prog")
    assert os.stat(exe).st_mode & 0o777 == 0o700


def test_a_hit_gives_the_object_and_stack_usage_a_compile_gives(store, sources):
    (sources / "step.c").write_text('#include "scale.h"\ndouble step(double x) { double a[4] = {x, SCALE, x, x}; '
                                    'return a[0] * a[1] + a[2] - a[3]; }\n')
    args = ["-std=c99", "-O2", "-fstack-usage", "-c", "step.c"]
    first = compile_memoised(_cc(), args, sources, ["step.o", "step.su"], link=False)
    again = compile_memoised(_cc(), args, sources, ["step.o", "step.su"], link=False)
    assert again.hit and again.files == first.files
    assert again.files["step.o"] == _plain(sources, args, "step.o")
    assert again.files["step.su"] == (sources / "step.su").read_bytes()


def test_an_edited_header_misses(store, sources):
    first = compile_memoised(_cc(), ARGS, sources, ["prog"], link=True)
    (sources / "scale.h").write_text("#define SCALE 3.0\n")      # the .c is unchanged
    edited = compile_memoised(_cc(), ARGS, sources, ["prog"], link=True)
    assert not edited.hit and _run(edited.files["prog"], sources) != _run(first.files["prog"], sources)
    (sources / "scale.h").write_text("#define SCALE 2.0\n")      # back: the first variant is still stored
    back = compile_memoised(_cc(), ARGS, sources, ["prog"], link=True)
    assert back.hit and back.files == first.files


def test_a_changed_flag_misses(store, sources):
    compile_memoised(_cc(), ARGS, sources, ["prog"], link=True)
    assert not compile_memoised(_cc(), ["-std=c99", "-O1", "main.c", "-lm"], sources, ["prog"], link=True).hit
    assert compile_memoised(_cc(), ARGS, sources, ["prog"], link=True).hit


def test_a_changed_compiler_misses(store, sources, tmp_path):
    compile_memoised(_cc(), ARGS, sources, ["prog"], link=True)
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    wrapper = bin_dir / "cc"
    wrapper.write_text(f"#!/bin/sh\nexec {shutil.which('cc') or shutil.which('gcc')} \"$@\"\n")
    wrapper.chmod(0o700)
    other = toolchain(str(wrapper))
    assert other is not None and other.identity != _cc().identity
    first = compile_memoised(other, ARGS, sources, ["prog"], link=True)
    assert not first.hit and compile_memoised(other, ARGS, sources, ["prog"], link=True).hit
    # the same path rewritten (an upgrade in place): a new identity, so a miss
    wrapper.write_text(wrapper.read_text() + "# upgraded\n")
    upgraded = toolchain(str(wrapper))
    assert upgraded is not None and upgraded.identity != other.identity
    assert not compile_memoised(upgraded, ARGS, sources, ["prog"], link=True).hit


def test_a_damaged_entry_is_rebuilt_never_run(store, sources, monkeypatch):
    first = compile_memoised(_cc(), ARGS, sources, ["prog"], link=True)
    products = sorted(store.glob("compile-product_*.json"))
    assert len(products) == 1
    entry = json.loads(products[0].read_text())
    value = json.loads(entry["value_json"])
    digest, _ = value["prog"]
    value["prog"] = [digest, base64.b64encode(b"#!/bin/sh\necho ran\n").decode()]   # bytes != their hash
    # a valid store entry (format 2: its value's own sha256 matches), so the memo's check is what refuses it
    entry["value_json"] = json.dumps(value)
    entry["value_sha256"] = hashlib.sha256(entry["value_json"].encode("utf-8")).hexdigest()
    products[0].write_text(json.dumps(entry))
    rebuilt = compile_memoised(_cc(), ARGS, sources, ["prog"], link=True)
    assert not rebuilt.hit and rebuilt.files == first.files
    assert compile_memoised(_cc(), ARGS, sources, ["prog"], link=True).hit      # stored again, whole


def test_an_entry_others_can_write_is_not_used(store, sources):
    compile_memoised(_cc(), ARGS, sources, ["prog"], link=True)
    for entry in store.glob("compile-*.json"):
        entry.chmod(0o666)
    assert not compile_memoised(_cc(), ARGS, sources, ["prog"], link=True).hit


def test_a_failed_compile_is_not_stored(store, sources):
    (sources / "scale.h").write_text("#define SCALE (\n")
    for _ in range(2):
        failed = compile_memoised(_cc(), ARGS, sources, ["prog"], link=True)
        assert failed.returncode != 0 and not failed.hit and "error" in failed.stderr and not failed.files


def test_a_compiler_that_does_not_say_what_it_read_is_never_stored(store, sources, tmp_path):
    wrapper = tmp_path / "quiet-cc"
    wrapper.write_text(f"#!/bin/sh\nunset SUNPRO_DEPENDENCIES\nexec {shutil.which('cc') or shutil.which('gcc')} \"$@\"\n")
    wrapper.chmod(0o700)
    quiet = toolchain(str(wrapper))
    assert quiet is not None
    runs = [compile_memoised(quiet, ARGS, sources, ["prog"], link=True) for _ in range(2)]
    assert [r.hit for r in runs] == [False, False] and runs[0].files == runs[1].files


def test_linker_inputs_are_parsed(tmp_path):
    trace = ("/lib/x86_64-linux-gnu/libc.so.6\n(/usr/lib/x86_64-linux-gnu/libc_nonshared.a)elf-init.oS\n"
             f"/usr/lib/x86_64-linux-gnu/libc_nonshared.a(at_quick_exit.oS)\n{tmp_path}/cc0.o\n/no/such/file.o\n")
    (tmp_path / "cc0.o").write_bytes(b"")
    found = compile_memo._linker_inputs(trace, tmp_path)
    expected = [p for p in ("/lib/x86_64-linux-gnu/libc.so.6", "/usr/lib/x86_64-linux-gnu/libc_nonshared.a",
                            "/usr/lib/x86_64-linux-gnu/libc_nonshared.a") if os.path.isfile(p)]
    assert found == expected and expected      # the scratch folder's temporaries and missing files are not inputs


def test_make_dependencies_are_parsed():
    text = "target: /usr/include/stdio.h a\\ b.h \\\n  scale.h\ntarget: /usr/include/math.h\n"
    assert compile_memo._parse_dependencies(text) == ["/usr/include/stdio.h", "a b.h", "scale.h",
                                                      "/usr/include/math.h"]


def _no_compiler(monkeypatch):
    """subprocess.run that fails on any C compiler (cc, gcc, arm-none-eabi-gcc, by their resolved paths)."""
    compilers = {os.path.realpath(p) for p in (shutil.which(n) for n in ("cc", "gcc", "arm-none-eabi-gcc")) if p}
    real = subprocess.run
    ran = []

    def run(cmd, *args, **kwargs):
        program = shutil.which(str(cmd[0])) or str(cmd[0])
        ran.append(os.path.basename(program))
        assert os.path.realpath(program) not in compilers, f"a compiler ran: {cmd}"
        return real(cmd, *args, **kwargs)

    monkeypatch.setattr(subprocess, "run", run)
    return ran


def test_a_warm_export_runs_no_compiler(default_export, tmp_path, monkeypatch):
    """The default export again (the run's store is warm): the gate program and the size measurement come from
    the memo, the gate's rows from the store; the export is byte-identical to the first."""
    from enuvo_gen.export.pipeline import export_c

    ran = _no_compiler(monkeypatch)
    out = export_c(tmp_path / "again")
    assert "size" in ran     # the size tool (not a compiler) still reads the object
    diff = filecmp.dircmp(default_export, out)
    assert not diff.left_only and not diff.right_only
    assert all((Path(default_export) / n).read_bytes() == (out / n).read_bytes() for n in diff.common_files)


@pytest.mark.slow
def test_a_warm_nominal_gate_compiles_and_runs_nothing(tmp_path_factory, tmp_path, monkeypatch):
    """The paper modes' nominal 10 s gate (export.gate): a second gate of the same sources takes the program from
    the memo and its runs from the store (by the program's bytes), writes no program and gives the same result."""
    from shared_exports import paper_gains_export

    from enuvo_gen.export.config import ExportConfig
    from enuvo_gen.export.gate import gate

    folder = tmp_path / "work"
    shutil.copytree(paper_gains_export(tmp_path_factory, "float", "bs_sf"), folder)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))       # a store of its own: the first gate computes
    config = ExportConfig(precision="float", mode="bs_sf", gains="file", allow_unstable=True)
    first = gate(folder, config)
    assert (folder / "gate_example").exists() and not first.passed       # the paper's bs_sf gains fall
    (folder / "gate_example").unlink()
    ran = _no_compiler(monkeypatch)
    again = gate(folder, config)
    assert again == first and not (folder / "gate_example").exists() and ran == []
