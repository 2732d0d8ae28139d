"""Catalogue of bad inputs (tests/data/bad_inputs): every probe through every command it applies to.

Each must exit 2 with exactly one stderr line that names the key or path, no traceback, nothing on stdout,
every output folder and file byte-identical and no debris; a bad parameter file is refused before any
derivation work (file-level probes) or before any verification or code generation (derived probes).
Runs in-process through ``enuvo_gen.cli.main``; a few run through the real entry point as subprocesses.
"""
import importlib
import os
import pkgutil
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from enuvo_gen.cli import main
from enuvo_gen.params import default_parameter_file

#: The probed folders include an export (export_c compiles and runs its example).
pytestmark = pytest.mark.needs_cc

REPO_ROOT = Path(__file__).resolve().parent.parent   # the checkout (tests run from it)

DATA = Path(__file__).with_name("data") / "bad_inputs"
PAPER = default_parameter_file().read_text()
COMMANDS = ("params", "derive", "verify", "report", "generate", "check", "simulate", "sweep", "rates", "design",
            "export-c")


def _header(path):
    fields = {}
    for line in path.read_bytes().split(b"\n")[:6]:
        m = re.match(rb"# (probe|expect|commands|stage): (.*)", line)
        if m:
            fields[m.group(1).decode()] = m.group(2).decode()
    return fields


def _file_probes():
    probes = []
    for path in sorted(DATA.glob("*.toml")):
        if path.name == "cli_probes.toml":
            continue
        h = _header(path)
        commands = COMMANDS if h["commands"] == "all" else tuple(h["commands"].split())
        probes += [(path.stem, command, h["expect"], h["stage"]) for command in commands]
    return probes


#: Probes too large to commit, built at test time: name -> (text, expected message, stage).
LARGE = {
    "deep_array": (PAPER.replace("K = { value = [19.0876, 0.1732, 2.25220, 0.1991]",
                                 "K = { value = " + "[" * 100000 + "]" * 100000), "nested too deeply", "file"),
    "deep_inline_tables": (PAPER.replace("m   = { value = 0.5392,", "m   = { value = " + "{ a = " * 5000 + "1"
                                         + " }" * 5000 + ",", 1), "nested too deeply", "file"),
    "deep_table_headers": (PAPER + "\n[" + ".".join(["a"] * 5000) + "]\n",
                           r"a: unknown section \(did you mean 'plant'\?\)", "file"),
    "oversized_file": (PAPER + ("#" * 1023 + "\n") * 1025, r"\d+ bytes; a parameter file is at most 1048576 bytes",
                       "file"),
}


def _tree(path):
    path = Path(path)
    if path.is_file():
        return path.read_bytes()
    return {p.relative_to(path).as_posix(): (p.read_bytes() if p.is_file() else None, p.stat().st_mode)
            for p in sorted(path.rglob("*"))}


def _debris(root):
    return sorted(str(p.relative_to(root)) for p in Path(root).rglob(".*enuvo-*"))


@pytest.fixture(scope="module")
def places(tmp_path_factory, default_export):
    """Folders and files the probes point at: each must stay byte-identical."""
    root = tmp_path_factory.mktemp("catalogue")
    gen = root / "gen"
    shutil.copytree(REPO_ROOT / "generated", gen)
    gen_notes = root / "gen_notes"
    shutil.copytree(REPO_ROOT / "generated", gen_notes)
    (gen_notes / "notes.txt").write_text("my notes")
    export = root / "export"
    shutil.copytree(default_export, export)   # a previous export of enuvo-gen (built once per run)
    report = root / "report.md"
    shutil.copy(REPO_ROOT / "generated" / "derivation_report.md", report)
    userdir = root / "userdir"
    userdir.mkdir()
    (userdir / "thesis.tex").write_text("\\chapter{Introduction}\n")
    (root / "f.txt").write_text("keep me\n")
    (root / "emptydir").mkdir()
    (root / "plots.png").mkdir()
    (root / "scratch").mkdir()
    (root / "large").mkdir()
    for name, (text, _, _) in LARGE.items():
        (root / "large" / f"{name}.toml").write_text(text)
    return {"root": root, "gen": gen, "gen_notes": gen_notes, "export": export, "report": report,
            "userdir": userdir, "file": root / "f.txt", "emptydir": root / "emptydir", "pngdir": root / "plots.png",
            "missing": root / "missing", "scratch": root / "scratch"}


def _snapshot(places):
    return {k: _tree(v) for k, v in places.items() if k not in ("missing", "root") and Path(v).exists()}


def _argv(command, params, places):
    p = ["--params", str(params)]
    return {
        "derive": ["derive", *p, "--json"],
        "verify": ["verify", *p],
        "report": ["report", *p, "--out", str(places["report"])],
        "generate": ["generate", *p, "--out", str(places["gen"])],
        "check": ["check", *p, "--out", str(places["gen"])],
        "simulate": ["simulate", "fig5", *p, "--duration", "0.1", "--plot", str(places["scratch"] / "fig5.png")],
        "sweep": ["sweep", *p, "--samples", "1", "--plot", str(places["scratch"] / "sweep.png")],
        "rates": ["rates", *p, "--json"],
        "design": ["design", *p, "--out", str(places["scratch"] / "design.toml")],
        "params": ["params", *p],
        "export-c": ["export-c", *p, "--out", str(places["export"])],
    }[command]


@pytest.fixture
def no_work(monkeypatch):
    """Make the expensive stages fail loudly if a probe reaches them."""
    def install(stage):
        # import every module first: one imported while a stage is patched would keep the patch for good
        import enuvo_gen
        for info in pkgutil.walk_packages(enuvo_gen.__path__, "enuvo_gen."):
            if not info.name.endswith("__main__"):
                importlib.import_module(info.name)
        import derive.model
        import derive.verify
        import enuvo_gen.codegen.specs
        import enuvo_gen.sim.cli
        import enuvo_gen.sim.rates
        targets = [(derive.verify, "verify_all"), (enuvo_gen.codegen.specs, "build_specs"),
                   (enuvo_gen.sim.cli, "Simulator"), (enuvo_gen.sim.cli, "simulate_scenario"),
                   (enuvo_gen.sim.cli, "simulate_scenario_checked"), (enuvo_gen.sim.rates, "rates")]
        if stage in ("file", "cli"):
            targets.append((derive.model, "build_model"))
        if stage == "file":
            targets.append((enuvo_gen.sim.cli, "load_model"))
        for module, name in targets:
            original = getattr(module, name)

            def forbidden(*args, what=f"{module.__name__}.{name}", **kwargs):
                raise AssertionError(f"a bad input reached {what}")
            # also where it was imported by name (from derive.model import build_model)
            for mod in [module] + [m for n, m in list(sys.modules.items()) if n.startswith("enuvo_gen")]:
                if getattr(mod, name, None) is original:
                    monkeypatch.setattr(mod, name, forbidden)
    return install


def _assert_one_line(rc, out, err, expected, command):
    assert "Traceback" not in err
    assert rc == 2, err
    assert out == ""
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"enuvo-gen {command}: error: " if command else "enuvo-gen"), lines[0]
    assert re.search(expected, lines[0]), (expected, lines[0])


@pytest.mark.parametrize("name, command, expected, stage", _file_probes(),
                         ids=[f"{p[0]}-{p[1]}" for p in _file_probes()])
def test_bad_parameter_file(places, capfd, no_work, name, command, expected, stage):
    before = _snapshot(places)
    no_work(stage)
    path = DATA / f"{name}.toml"
    rc = main(_argv(command, path, places))
    out, err = capfd.readouterr()
    _assert_one_line(rc, out, err, expected, command)
    assert str(path) in err or path.name in err   # names the file
    assert _snapshot(places) == before
    assert _debris(places["root"]) == [] and not (places["scratch"] / "fig5.png").exists()


@pytest.mark.parametrize("name, command", [(n, c) for n in LARGE for c in COMMANDS])
def test_large_parameter_file(places, capfd, no_work, name, command):
    text, expected, stage = LARGE[name]
    before = _snapshot(places)
    no_work(stage)
    rc = main(_argv(command, places["root"] / "large" / f"{name}.toml", places))
    out, err = capfd.readouterr()
    _assert_one_line(rc, out, err, expected, command)
    assert _snapshot(places) == before and _debris(places["root"]) == []


CLI_PROBES = tomllib.loads((DATA / "cli_probes.toml").read_text())["probe"]


@pytest.mark.parametrize("probe", CLI_PROBES, ids=[p["name"] for p in CLI_PROBES])
def test_bad_command_line(places, capfd, no_work, probe):
    before = _snapshot(places)
    listing = sorted(os.listdir(places["root"]))
    no_work("cli")   # --model is read (that is the check), nothing is derived, simulated or generated
    argv = [a.format(**{k: str(v) for k, v in places.items()}) for a in probe["argv"]]
    try:
        rc = main(argv)
    except SystemExit as exc:   # argparse
        rc = exc.code
    out, err = capfd.readouterr()
    command = argv[0] if argv[0] in COMMANDS else None
    _assert_one_line(rc, out, err, probe["expect"], command)
    assert _snapshot(places) == before
    assert sorted(os.listdir(places["root"])) == listing and _debris(places["root"]) == []
    assert os.listdir(places["scratch"]) == []


# --- the real entry point: no traceback there either ---------------------------------------------

@pytest.mark.parametrize("argv, expected", [
    (["derive", "--json", "--params", "{large}/deep_array.toml"], "nested too deeply"),
    (["generate", "--params", str(DATA / "int_400_digits.toml"), "--out", "{gen}"], "integer of 400 digits"),
    (["sweep", "--seed", "-1"], "--seed: must be a whole number"),
    (["generate", "--out", "{file}"], "exists and is not a folder"),
])
def test_entry_point_gives_one_line(places, argv, expected):
    before = _snapshot(places)
    argv = [a.format(large=places["root"] / "large", **{k: str(v) for k, v in places.items()}) for a in argv]
    done = subprocess.run([sys.executable, "-m", "enuvo_gen", *argv], capture_output=True, text=True)
    assert done.returncode == 2 and done.stdout == "" and "Traceback" not in done.stderr
    assert len(done.stderr.splitlines()) == 1 and expected in done.stderr
    assert _snapshot(places) == before


def _read_only_run(mount, commands):
    """Run ``commands`` (argv lists) with ``mount`` a read-only tmpfs, in a private mount namespace."""
    script = f"mount -t tmpfs -o ro tmpfs {mount} || exit 77\n"
    for argv in commands:
        script += " ".join([sys.executable, "-m", "enuvo_gen", *argv]) + "; echo rc=$?\n"
    return subprocess.run(["unshare", "-m", "sh", "-c", script], capture_output=True, text=True)


@pytest.mark.slow
def test_read_only_file_system_gives_one_line(tmp_path):
    if shutil.which("unshare") is None:
        pytest.skip("unshare is not available")
    ro = tmp_path / "ro"
    ro.mkdir()
    done = _read_only_run(ro, [["generate", "--out", f"{ro}/gen"], ["export-c", "--out", f"{ro}/exp"],
                               ["report", "--out", f"{ro}/r.md"]])
    if done.returncode == 77 or "rc=" not in done.stdout:
        pytest.skip(f"cannot mount a read-only tmpfs here: {done.stderr.strip()[:200]}")
    assert done.stdout.split() == ["rc=2"] * 3
    lines = done.stderr.splitlines()
    assert len(lines) == 3 and "Traceback" not in done.stderr
    for command, line in zip(("generate", "export-c", "report"), lines):
        assert line.startswith(f"enuvo-gen {command}: error: --out {ro}/"), line
        assert "read-only" in line, line
