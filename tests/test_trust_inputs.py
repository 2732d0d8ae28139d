"""Quoting of user strings for generated files, messages that name the user's file, the optional cross
compiler, and warnings that never precede the error line."""
import os
import stat
import subprocess
import sys
import tomllib

import pytest

from enuvo_gen.io import atomic
from enuvo_gen.cli import main
from enuvo_gen.errors import OutputError
from enuvo_gen.io.quoting import shell_word, toml_string

NAMES = ["plain.toml", "with space.toml", "a*/b.toml", "new\nline.toml", "tab\tand\\back\\", "dollar$(id)`id`.toml",
         "quote'\"#.toml", "\x7fdel\x01", "caf\u00e9 \U0001f600.toml", "bad\udcffbyte.toml", "", "-rf"]


@pytest.mark.parametrize("name", NAMES, ids=range(len(NAMES)))
def test_shell_word_is_one_safe_line_the_shell_reads_back(name):
    word = shell_word(name)
    assert "\n" not in word and "*/" not in word and "#" not in word and not word.endswith("\\")
    assert word.isascii() and word.isprintable()
    if "\udcff" in name:
        return   # an undecodable byte: the shell gives back the byte, not the surrogate
    done = subprocess.run(["bash", "-c", f"printf %s {word}"], capture_output=True)
    assert done.stdout.decode("utf-8") == name


@pytest.mark.parametrize("name", NAMES, ids=range(len(NAMES)))
def test_toml_string_reads_back(name):
    value = tomllib.loads(f"key = {toml_string(name)}\n")["key"]
    assert value == name.replace("\udcff", "\ufffd")


def test_staging_path_never_named(tmp_path, monkeypatch):
    """A failure while staging names the user's target, not .NAME.enuvo-staging-XXXX."""
    def failing(writer):
        raise OSError(28, "No space left on device", str(writer.root / "c" / "x.c"))
    with pytest.raises(OutputError) as err:
        atomic.replace_folder(tmp_path / "gen", "m.json", failing, "a test folder")
    assert atomic.STAGING_TAG not in str(err.value) and str(tmp_path / "gen") in str(err.value)
    assert "No space left on device" in str(err.value)


def test_runtime_warnings_never_precede_the_error_line(capfd, monkeypatch):
    import warnings

    import enuvo_gen.params_cmd as params_cmd

    def noisy(args):
        warnings.warn("overflow encountered in exp", RuntimeWarning)
        raise OutputError("--out x: the one line")
    monkeypatch.setattr(params_cmd, "run_params", noisy)
    assert main(["params"]) == 2
    err = capfd.readouterr().err
    assert err.splitlines() == ["enuvo-gen params: error: --out x: the one line"]


def test_exit_codes_130_and_143(capfd, monkeypatch):
    import enuvo_gen.params_cmd as params_cmd
    from enuvo_gen.cli import Terminated

    for raised, code, word in ((KeyboardInterrupt(), 130, "interrupted"), (Terminated(), 143, "terminated")):
        def stop(args, raised=raised):
            raise raised
        monkeypatch.setattr(params_cmd, "run_params", stop)
        assert main(["params"]) == code
        err = capfd.readouterr().err
        assert len(err.splitlines()) == 1 and err.startswith(f"enuvo-gen params: {word}")


@pytest.mark.slow
@pytest.mark.needs_cc
def test_cross_compiler_without_c_library_is_skipped(tmp_path, monkeypatch, capfd):
    fake = tmp_path / "bin"
    fake.mkdir()
    gcc = fake / "arm-none-eabi-gcc"
    gcc.write_text('#!/bin/sh\n[ "$1" = -dumpversion ] && { echo 13.2; exit 0; }\n'
                   'echo "fatal error: math.h: No such file or directory" >&2\nexit 1\n')
    gcc.chmod(gcc.stat().st_mode | stat.S_IXUSR)
    size = fake / "arm-none-eabi-size"
    size.write_text("#!/bin/sh\nexit 1\n")
    size.chmod(0o755)
    monkeypatch.setenv("PATH", f"{fake}{os.pathsep}{os.environ['PATH']}")
    assert main(["export-c", "--out", str(tmp_path / "exp")]) == 0
    err = capfd.readouterr().err
    assert "arm-none-eabi-gcc cannot compile the controller" in err and "Traceback" not in err
    assert (tmp_path / "exp" / "enuvo_export.json").is_file()
