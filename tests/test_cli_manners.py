"""Command-line manners: help texts give defaults and units, one-line errors, quiet broken pipes, templates."""
import argparse
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from enuvo_gen.hardware import HARDWARE_KEYS
from enuvo_gen.cli import EXIT_BROKEN_PIPE, EXIT_INTERRUPTED, EXIT_TERMINATED, build_parser, main
from enuvo_gen.params import load_parameters
from enuvo_gen.params_cmd import parameter_template

ROOT = Path(__file__).resolve().parent.parent
#: How many files a generation writes (those of the committed generated/).
GENERATED_FILES = sum(p.is_file() for p in (ROOT / "generated").rglob("*"))
_UNIT_METAVARS = {"S": "[s]", "HZ": "[Hz]", "AMPS": "[A]"}


def _subcommands():
    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return sub.choices


@pytest.mark.parametrize("command", sorted(_subcommands()))
def test_every_option_help_gives_its_default_and_unit(command):
    for action in _subcommands()[command]._actions:
        if not action.option_strings or isinstance(action, argparse._HelpAction):
            continue
        text = action.help or ""
        assert "default" in text or action.required, f"{command} {action.option_strings[0]}: no default in help"
        if action.required:
            assert "required" in text
        unit = _UNIT_METAVARS.get(action.metavar)
        if unit:
            assert unit in text, f"{command} {action.option_strings[0]}: help has no unit {unit}"


def test_readme_command_table_lists_every_command_and_every_exit_code():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    for command in _subcommands():
        assert re.search(rf"^\| `enuvo-gen {re.escape(command)}\b", readme, re.M), command
    table = readme.split("### Exit codes", 1)[1].split("\n\n", 2)[1]
    codes = {int(m) for m in re.findall(r"^\| (\d+) \|", table, re.M)}
    assert codes == {0, 1, 2, 3, EXIT_INTERRUPTED, EXIT_BROKEN_PIPE, EXIT_TERMINATED}


def test_help_describes_the_tool_and_every_command_and_matches_the_exit_code_table():
    """`--help` opens with what the tool does for a user, each command with one line, the epilog's exit codes
    are README's (3 for design too), and no help points into docs/ (the wheel does not carry it)."""
    parser = build_parser()
    assert parser.description.startswith("enuvo-gen turns the paper")
    meanings = dict(re.findall(r"(?:: |; )(\d+) ([^;]*)", parser.epilog))
    assert set(map(int, meanings)) == {0, 1, 2, 3, EXIT_INTERRUPTED, EXIT_BROKEN_PIPE, EXIT_TERMINATED}
    assert "export-c" in meanings["3"] and "design" in meanings["3"]
    texts = [parser.format_help()]
    for name, sub in _subcommands().items():
        assert sub.description and "\n" not in sub.description, name
        texts.append(sub.format_help())
    assert not any("docs/" in text for text in texts)


def test_every_numeric_option_has_a_range_in_its_help_and_is_held_to_it():
    """No option can make a command run for hours: every float option is parsed by cli.ranged, its help says
    the range, and a value just outside it is refused (exit 2)."""
    for command, parser in _subcommands().items():
        for action in parser._actions:
            if action.type is float:
                raise AssertionError(f"{command} {action.option_strings[0]}: a float option without a range")
            if getattr(action.type, "__name__", "") != "number":
                continue
            assert re.search(r"in [\[(]", action.help or ""), f"{command} {action.option_strings[0]}: no range"
            low, high = re.search(r"in [\[(]([^,]+), ([^\]]+)\]", action.help).groups()
            with pytest.raises(argparse.ArgumentTypeError):
                action.type(repr(float(high) * 1.01))
            with pytest.raises(argparse.ArgumentTypeError):
                action.type("1e-300" if float(low) > 0 else "-1")


def test_parameter_template_loads_back_to_the_paper_values(tmp_path):
    text = parameter_template()
    path = tmp_path / "robot.toml"
    path.write_text(text, encoding="utf-8")
    got, paper = load_parameters(path), load_parameters()
    assert (got.plant, got.gains, got.K) == (paper.plant, paper.gains, paper.K)
    # every entry carries its unit twice: checked in the table, readable in the comment above it
    table = paper.table
    units = table.units() | {table.lq.key: table.lq.unit} | {spec.key: spec.unit for spec in HARDWARE_KEYS}
    lines = text.splitlines()
    entries = [j for j, line in enumerate(lines) if re.match(r"^\w+\s*= \{", line)]
    assert len(entries) == len(table.plant) + len(table.gain_sets) * len(table.controller) + 1 + len(HARDWARE_KEYS)
    assert got.hardware == paper.hardware
    for j in entries:
        key = lines[j].split("=")[0].strip()
        assert f'unit = "{units[key]}"' in lines[j] and 'source = "' in lines[j]
        assert lines[j - 1].startswith(f"# {key}: [{units[key]}] ")
    assert tomllib.loads(text)["plant"]["m"]["unit"] == "kg"


def test_params_command_prints_the_template_and_checks_a_file(tmp_path, capsys):
    assert main(["params", "--template"]) == 0
    assert capsys.readouterr().out == parameter_template()
    bad = tmp_path / "bad.toml"
    bad.write_text(parameter_template().replace("m   = { value = 0.5392", "m   = { value = -1"), encoding="utf-8")
    assert main(["params", "--params", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "plant.m" in err[0] and "positive" in err[0]


def test_check_missing_folder_is_one_line_naming_the_command(tmp_path, capsys):
    missing = tmp_path / "robot_gen"
    robot = tmp_path / "robot.toml"
    robot.write_text(parameter_template(), encoding="utf-8")
    assert main(["check", "--out", str(missing), "--params", str(robot), "--no-cache"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert f"enuvo-gen generate --out {missing} --params {robot}" in err[0]


@pytest.mark.slow
def test_check_stale_folder_names_the_command_for_that_folder(tmp_path, capsys):
    out = tmp_path / "gen"
    assert main(["generate", "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {out}{os.sep} ({GENERATED_FILES} files)"
    (out / "c" / "enuvo_model.h").write_text("edited")
    assert main(["check", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "stale: c/enuvo_model.h (hand edit" in err
    assert f"run 'enuvo-gen generate --out {out}'" in err.splitlines()[-1]


@pytest.mark.slow
@pytest.mark.parametrize("argv", [["params", "--template"], ["verify"]])
def test_closed_stdout_ends_quietly(argv, tmp_path):
    """The reader closed the pipe before enuvo-gen wrote (as `| head` does): no traceback, exit 141."""
    read_end, write_end = os.pipe()
    os.close(read_end)
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path)}
    proc = subprocess.run([sys.executable, "-m", "enuvo_gen", *argv], stdout=write_end, stderr=subprocess.PIPE,
                          text=True, env=env, cwd=tmp_path)
    os.close(write_end)
    assert proc.stderr == ""
    assert proc.returncode == EXIT_BROKEN_PIPE


def test_head_reads_the_first_lines_quietly(tmp_path):
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path)}
    proc = subprocess.run(f"'{sys.executable}' -m enuvo_gen params --template | head -n 2", shell=True,
                          capture_output=True, text=True, env=env, cwd=tmp_path)
    assert proc.returncode == 0 and proc.stderr == ""
    assert proc.stdout.splitlines() == parameter_template().splitlines()[:2]


@pytest.mark.parametrize("argv, heavy", [
    (["params", "--template"], ("sympy", "casadi", "numpy", "jinja2", "enuvo_gen.derive")),
    (["--version"], ("sympy", "casadi", "numpy", "jinja2", "enuvo_gen.derive")),
])
def test_commands_import_only_what_they_need(argv, heavy, tmp_path):
    code = ("import sys, contextlib, io\nfrom enuvo_gen.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try:\n        main(sys.argv[1:])\n    except SystemExit:\n        pass\n"
            "print(','.join(sorted({m.split('.')[0] for m in sys.modules} | {m for m in sys.modules if m.startswith('enuvo_gen.derive')})))")
    out = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, check=True,
                         cwd=tmp_path).stdout
    loaded = set(out.strip().split(","))
    assert not loaded & set(heavy), loaded & set(heavy)


def test_params_listing_is_aligned_in_columns(capsys):
    """`params --params`: every scalar row has its value and its unit in the same column."""
    assert main(["params"]) == 0
    rows = capsys.readouterr().out.splitlines()[1:-1]          # without the header and the lq.K row
    assert len(rows) > 20
    value_columns = {len(row) - len(row[2:].split("  ", 1)[1].lstrip()) for row in rows}
    unit_columns = {row.rindex(row.split()[-1]) if len(row.split()) == 3 else None for row in rows}
    assert len(value_columns) == 1 and len({c for c in unit_columns if c is not None}) == 1


def test_ctrl_c_during_an_extension_import_is_the_interrupt(monkeypatch, capsys):
    """Ctrl-C while SciPy's compiled modules initialise surfaces as ImportError caused by KeyboardInterrupt (seen
    in CI): it ends as an interrupt (one line, 130), not as an error with a traceback."""
    import enuvo_gen.cli as cli

    def importing(args):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            raise ImportError("initialization failed") from exc

    monkeypatch.setattr(cli, "_run", importing)
    assert main(["derive"]) == EXIT_INTERRUPTED
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["enuvo-gen derive: interrupted (Ctrl-C); no output is left half-written"]

    def broken(args):
        raise ImportError("no module named x")

    monkeypatch.setattr(cli, "_run", broken)
    with pytest.raises(ImportError):
        main(["derive"])


@pytest.mark.parametrize("signum, code", [("SIGINT", EXIT_INTERRUPTED), ("SIGTERM", EXIT_TERMINATED)])
def test_a_signal_whose_exception_is_swallowed_still_stops_before_the_output(monkeypatch, capsys, tmp_path, signum,
                                                                             code):
    """A library may swallow the handler's exception (an ``except ImportError`` around a C extension's
    initialisation that Ctrl-C interrupted, an exception raised in a destructor): the signal is recorded and acted on
    before the output is swapped in, so generate writes nothing and ends as the signal does."""
    import signal

    from enuvo_gen.codegen import generate

    real = generate.render_all

    def swallowing(config):
        files = real(config)
        try:
            os.kill(os.getpid(), getattr(signal, signum))
            for _ in range(1000):   # the handler runs between bytecodes of this loop, and its exception is lost
                pass
        except KeyboardInterrupt:
            pass
        return files

    monkeypatch.setattr(generate, "render_all", swallowing)
    out = tmp_path / "gen"
    assert main(["generate", "--out", str(out)]) == code
    assert not out.exists() and os.listdir(tmp_path) == []
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("enuvo-gen generate: ")
