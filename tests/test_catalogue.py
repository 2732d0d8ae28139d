"""Catalogue of bad inputs (tests/data/bad_inputs): every probe through every command it applies to.

Each must exit 2 with exactly one stderr line that names the key or path, no traceback, nothing on stdout,
every output folder and file byte-identical and no debris; a bad parameter file is refused before any
derivation work (file-level probes) or before any verification or code generation (derived probes).
Runs in-process through ``enuvo_gen.cli.main``; a few run through the real entry point as subprocesses.

Probe classes (issue 17): bad parameter files and options (including every numeric option's range), FIFO and
devices, a user's picture (also through a symbolic link), model-folder tampering (cli_probes.toml);
templates (sandbox escape, 1/0, not UTF-8, self-extending, undefined); ownership and permissions of the
cache; injection of a file name into the exported build files; N concurrent writers; signals at several
points (slow). Issue 31 adds odd environments: no usable temporary folder, matplotlib's folders unusable
(read-only HOME, XDG_CACHE_HOME or MPLCONFIGDIR a file), ASCII-only streams, file names that are not UTF-8 under
LC_ALL=C, and design-store entries of the wrong shape; and range edges: both edges of [hardware] rate answer within
60 s of CPU, and a parameter file is bounded in keys and key parts before it is parsed. tests/test_trust_*.py hold the unit tests of each protection.
"""
import fnmatch
import functools
import importlib
import os
import pkgutil
import re
import shutil
import signal
import stat
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import pytest

from enuvo_gen.cli import main
from enuvo_gen.export.config import EXPORT_MARKER
from enuvo_gen.params import default_parameter_file

#: The probed folders include an export (export_c compiles and runs its example).
pytestmark = pytest.mark.needs_cc

REPO_ROOT = Path(__file__).resolve().parent.parent   # the checkout (tests run from it)

DATA = Path(__file__).with_name("data") / "bad_inputs"
PAPER = default_parameter_file().read_text()
COMMANDS = ("params", "derive", "verify", "report", "generate", "check", "simulate", "sweep", "rates", "design",
            "export-c", "identify")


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
                           r"line \d+: a key of more than 16 dotted parts \(\[a\.a\.", "file"),
    # tomllib takes time quadratic in a dotted key's parts (10 000: 4.5 s, 40 000: 55 s): bounded before parsing
    "dotted_key": (PAPER + "\n" + "x." * 10000 + "y = 1\n", r"line \d+: a key of more than 16 dotted parts", "file"),
    "many_keys": (PAPER + "".join(f"k{j} = 1\n" for j in range(5000)), r"line \d+: more than 4096 keys", "file"),
    "oversized_file": (PAPER + ("#" * 1023 + "\n") * 1025, r"\d+ bytes; a parameter file is at most 1048576 bytes",
                       "file"),
}


#: (path, device, inode, size, mtime, ctime, mode) -> bytes of a file read before. Any write to a file, and any
#: chmod or rename over it, sets its ctime to the current time, so an unchanged stat means unchanged bytes;
#: only files whose ctime was at least _SETTLED_NS old when read are kept (a write in the same clock tick as
#: the read could otherwise keep the ctime).
_CONTENT: dict = {}
_SETTLED_NS = 200_000_000


def _read(path):
    st = os.stat(path)
    if not stat.S_ISREG(st.st_mode):
        return None, st.st_mode
    key = (path, st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_mode)
    blob = _CONTENT.get(key)
    if blob is None:
        with open(path, "rb") as f:
            blob = f.read()
        if time.time_ns() - st.st_ctime_ns > _SETTLED_NS:
            _CONTENT[key] = blob
    return blob, st.st_mode


def _tree(path):
    """A file's bytes, or {relative path: (bytes or None for a folder, st_mode)} of everything below a folder
    (as ``rglob("*")`` lists it: a linked folder is listed, not entered; links are followed for the content
    and mode). It runs twice per probe over several copies of generated/: os.scandir, and bytes read again only
    where the stat changed (:data:`_CONTENT`)."""
    path = os.fspath(path)
    if os.path.isfile(path):
        return _read(path)[0]
    out = {}

    def walk(top, prefix):
        try:
            entries = os.scandir(top)
        except OSError:   # not a folder (a FIFO): nothing below it, as os.walk says
            return
        with entries:
            for entry in entries:
                out[prefix + entry.name] = _read(entry.path)
                if entry.is_dir(follow_symlinks=False):
                    walk(entry.path, f"{prefix}{entry.name}/")
    walk(path, "")
    return out


def _debris(root):
    """Every name below ``root`` that looks like enuvo-gen's temporary debris (``.*enuvo-*``), as relative paths
    (os.walk and fnmatch: a little cheaper than ``Path.rglob``'s selectors, and this runs after every probe)."""
    root = os.fspath(root)
    return sorted(os.path.relpath(os.path.join(top, name), root)
                  for top, dirs, names in os.walk(root) for name in dirs + names
                  if fnmatch.fnmatchcase(name, ".*enuvo-*"))


@pytest.fixture(scope="module")
def places(tmp_path_factory):
    """Folders and files the probes point at: each must stay byte-identical (a previous export is added by
    :func:`places_with_export`, for the export-c probes only: building it is slow)."""
    root = tmp_path_factory.mktemp("catalogue")
    gen = root / "gen"
    shutil.copytree(REPO_ROOT / "generated", gen)
    gen_notes = root / "gen_notes"
    shutil.copytree(REPO_ROOT / "generated", gen_notes)
    (gen_notes / "notes.txt").write_text("my notes")
    report = root / "report.md"
    shutil.copy(REPO_ROOT / "generated" / "derivation_report.md", report)
    userdir = root / "userdir"
    userdir.mkdir()
    (userdir / "thesis.tex").write_text("\\chapter{Introduction}\n")
    (root / "f.txt").write_text("keep me\n")
    (root / "emptydir").mkdir()
    exported = root / "exported"                  # what export-c writes: C sources and its marker, no CasADi files
    exported.mkdir()
    (exported / EXPORT_MARKER).write_text("{}\n")
    (exported / "enuvo_controller.c").write_text("/* an export */\n")
    (root / "plots.png").mkdir()
    (root / "scratch").mkdir()
    (root / "large").mkdir()
    for name, (text, _, _) in LARGE.items():
        (root / "large" / f"{name}.toml").write_text(text)
    devices = root / "devices"
    devices.mkdir()
    os.mkfifo(devices / "p.toml")
    os.mkfifo(devices / "pipe.png")
    pictures = root / "pictures"
    pictures.mkdir()
    (pictures / "holiday.png").write_bytes(_USER_PNG)
    (pictures / "link.png").symlink_to(pictures / "holiday.png")
    models = {}
    for name in ("tampered", "swapped", "bad_manifest", "shared_model", "shared_file_model"):
        models[name] = root / name
        shutil.copytree(REPO_ROOT / "generated", models[name])
    cfg = models["tampered"] / "controller_config.json"
    text = cfg.read_text()
    first = text.index('"gains": [') + len('"gains": [')
    cfg.write_text(text[:first] + "1" + text[first:])   # a hand edit of one gain: 19.08 -> 119.08
    shutil.copy(models["swapped"] / "casadi" / "reduced.casadi", models["swapped"] / "casadi" / "wheel_term.casadi")
    (models["bad_manifest"] / "manifest.json").write_text("{ not json")
    os.chmod(models["shared_model"], 0o777)        # a .casadi file can make CasADi load a library
    os.chmod(models["shared_file_model"] / "casadi" / "plant_ode.casadi", 0o666)
    return {"root": root, "gen": gen, "gen_notes": gen_notes, "report": report,
            "userdir": userdir, "file": root / "f.txt", "emptydir": root / "emptydir", "pngdir": root / "plots.png",
            "exported": exported,
            "missing": root / "missing", "scratch": root / "scratch", "fifo": devices / "p.toml",
            "fifo_png": devices / "pipe.png", "holiday": pictures / "holiday.png",
            "holiday_link": pictures / "link.png", **models}


#: A user's 1x1 PNG without enuvo-gen's signature.
_USER_PNG = bytes.fromhex("89504e470d0a1a0a0000000d49484452000000010000000108000000003a7e9b55"
                          "0000000a49444154789c63600000000200017e21bc330000000049454e44ae426082")


@pytest.fixture(scope="module")
def places_with_export(places, default_export):
    """:func:`places` plus ``export``: a previous export of enuvo-gen (the default one, built once per run)."""
    export = places["root"] / "export"
    if not export.exists():
        shutil.copytree(default_export, export)
    return {**places, "export": export}


def _places_for(command, places, request):
    """The places a probe of ``command`` runs against: export-c's need the previous export (their params carry
    the slow mark, :func:`_by_command`)."""
    return request.getfixturevalue("places_with_export") if command == "export-c" else places


def _by_command(params, command_at):
    """pytest params of ``params``, the export-c ones marked slow (they need the default export built)."""
    return [pytest.param(*p, marks=pytest.mark.slow) if p[command_at] == "export-c" else p for p in params]


def _snapshot(places):
    return {k: _tree(v) for k, v in places.items() if k not in ("missing", "root") and Path(v).exists()}


#: The snapshot of each set of places as its fixture made them, taken by the first probe that reads it.
_PRISTINE: dict = {}


def _pristine(places):
    """:func:`_snapshot` of ``places`` as they were made: every probe must leave them so, so it is taken once per
    set of places (a probe that changes one fails, and so does every later probe of that set)."""
    key = tuple(sorted((k, str(v)) for k, v in places.items()))
    if key not in _PRISTINE:
        _PRISTINE[key] = _snapshot(places)
    return _PRISTINE[key]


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
        # a bad parameter file is refused before the log is opened (the log need not exist)
        "identify": ["identify", str(places["scratch"] / "wheel.csv"), *p, "--out",
                     str(places["scratch"] / "identified.toml")],
        "export-c": ["export-c", *p, "--out", str(places.get("export"))],   # _places_for gives it one
    }[command]


@functools.cache
def _import_every_module():
    """Import every enuvo_gen module, once per process: one imported while a stage is patched would keep the
    patch for good."""
    import enuvo_gen
    for info in pkgutil.walk_packages(enuvo_gen.__path__, "enuvo_gen."):
        if not info.name.endswith("__main__"):
            importlib.import_module(info.name)


#: The expensive stages a bad input must never reach: (module, name), and those a stage adds.
_FORBIDDEN = [("enuvo_gen.derive.verify", "verify_all"), ("enuvo_gen.codegen.specs", "build_specs"),
              ("enuvo_gen.sim.cli", "Simulator"), ("enuvo_gen.sim.cli", "simulate_scenario"),
              ("enuvo_gen.sim.cli", "simulate_scenario_checked"), ("enuvo_gen.sim.rates", "rates")]
_FORBIDDEN_BEFORE_DERIVATION = {
    "file": [("enuvo_gen.derive.model", "build_model"), ("enuvo_gen.sim.cli", "load_model")],
    "cli": [("enuvo_gen.derive.model", "build_model")]}


@functools.cache
def _holders(module_name, name):
    """Every enuvo_gen module that holds ``module_name.name``: the module itself and each that imported it by name
    (from derive.model import build_model). Found once per process, with every module imported (a probe's
    monkeypatch is undone after it, so the holders stay the same)."""
    _import_every_module()
    original = getattr(sys.modules[module_name], name)
    return tuple(mod for n, mod in sorted(sys.modules.items())
                 if n.startswith("enuvo_gen") and getattr(mod, name, None) is original)


@pytest.fixture
def no_work(monkeypatch):
    """Make the expensive stages fail loudly if a probe reaches them."""
    def install(stage):
        for module_name, name in _FORBIDDEN + _FORBIDDEN_BEFORE_DERIVATION.get(stage, []):
            def forbidden(*args, what=f"{module_name}.{name}", **kwargs):
                raise AssertionError(f"a bad input reached {what}")
            for mod in _holders(module_name, name):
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


@pytest.mark.parametrize("name, command, expected, stage", _by_command(_file_probes(), 1),
                         ids=[f"{p[0]}-{p[1]}" for p in _file_probes()])
def test_bad_parameter_file(places, capfd, no_work, name, command, expected, stage, request):
    places = _places_for(command, places, request)
    before = _pristine(places)
    no_work(stage)
    path = DATA / f"{name}.toml"
    rc = main(_argv(command, path, places))
    out, err = capfd.readouterr()
    _assert_one_line(rc, out, err, expected, command)
    assert str(path) in err or path.name in err   # names the file
    assert _snapshot(places) == before
    assert _debris(places["root"]) == [] and not (places["scratch"] / "fig5.png").exists()


@pytest.mark.parametrize("name, command", _by_command([(n, c) for n in LARGE for c in COMMANDS], 1))
def test_large_parameter_file(places, capfd, no_work, name, command, request):
    places = _places_for(command, places, request)
    text, expected, stage = LARGE[name]
    before = _pristine(places)
    no_work(stage)
    rc = main(_argv(command, places["root"] / "large" / f"{name}.toml", places))
    out, err = capfd.readouterr()
    _assert_one_line(rc, out, err, expected, command)
    assert _snapshot(places) == before and _debris(places["root"]) == []


CLI_PROBES = tomllib.loads((DATA / "cli_probes.toml").read_text())["probe"]


@pytest.mark.parametrize("probe", CLI_PROBES, ids=[p["name"] for p in CLI_PROBES])
def test_bad_command_line(places, capfd, no_work, probe):
    before = _pristine(places)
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
    before = _pristine(places)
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


# --- templates: sandboxed, every failure one line, exit 2, the generation untouched --------------------------

TEMPLATE_PROBES = {
    "sandbox escape": ('{{ cycler.__init__.__globals__.os.system("touch {pwned}") }}', "refused by the sandbox"),
    "escape through a string": ("{{ ''.__class__.__mro__[1].__subclasses__() }}", "refused by the sandbox"),
    "division by zero": ("{{ 1/0 }}", "ZeroDivisionError: division by zero"),
    "extends itself": ('{% extends "controller.c.jinja" %}', "extends or includes itself"),
    "includes itself": ('{% include "controller.c.jinja" %}', "extends or includes itself"),
    "undefined name": ("{{ no_such_name }}", "'no_such_name' is undefined"),
    "syntax error": ("{% for %}", "line 1: "),
    "not UTF-8": (b"\xff\xfe{{ x }}", r"not UTF-8 text \(byte 0\)"),
}


@pytest.mark.parametrize("probe", sorted(TEMPLATE_PROBES))
def test_template_probes(places, capfd, tmp_path, probe):
    text, expected = TEMPLATE_PROBES[probe]
    pwned = tmp_path / "pwned"
    folder = tmp_path / "templates"
    folder.mkdir()
    blob = text if isinstance(text, bytes) else text.replace("{pwned}", str(pwned)).encode()
    (folder / "controller.c.jinja").write_bytes(blob)
    before = _pristine(places)
    rc = main(["generate", "--out", str(places["gen"]), "--templates", str(folder)])
    out, err = capfd.readouterr()
    _assert_one_line(rc, out, err, "template controller.c.jinja.*" + expected, "generate")
    assert not pwned.exists()
    assert _snapshot(places) == before and _debris(places["root"]) == []


# --- ownership and permissions: a cache others can write is not used (one warning line, the run goes on) --------

class _Planted:
    def __init__(self, flag):
        self.flag = flag

    def __reduce__(self):
        return (os.system, (f"touch {self.flag}",))


@pytest.mark.slow
@pytest.mark.parametrize("how", ["mode 0777", "other owner"])
def test_untrusted_cache_is_not_used(tmp_path, capfd, how):
    import hashlib
    import pickle

    from enuvo_gen.io.cache import CACHE_MAGIC, SymbolicCache

    folder = tmp_path / "cache"
    folder.mkdir()
    flag = tmp_path / "ran"
    cache = SymbolicCache(folder)
    payload = pickle.dumps({"key": cache.key, "value": _Planted(flag)})
    cache.path("model").write_bytes(CACHE_MAGIC + hashlib.sha256(payload).hexdigest().encode() + b"\n" + payload)
    if how == "mode 0777":
        os.chmod(folder, 0o777)
    elif os.geteuid() != 0:
        pytest.skip("giving a folder to another owner needs root")
    else:
        os.chown(folder, 65534, 65534)
    rc = main(["derive", "--json", "--cache-dir", str(folder)])
    out, err = capfd.readouterr()
    assert rc == 0 and out.startswith("{")
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("enuvo-gen derive: warning: cache ") and "without the cache" in lines[0]
    assert not flag.exists() and sorted(p.name for p in folder.iterdir()) == [cache.path("model").name]


# --- injection: a file name never becomes a Makefile/CMake directive, a C comment's end or TOML ---------------

INJECTED_NAME = "x*\nall:\n\ttouch pwned\n# \\"


@pytest.mark.slow
def test_file_name_injection(tmp_path):
    from enuvo_gen.design.lqr import design, design_toml
    from enuvo_gen.export.config import ExportConfig
    from enuvo_gen.export.context import template_namespace
    from enuvo_gen.export.pipeline import export_context
    from enuvo_gen.codegen.jinja_env import render_template

    folder = tmp_path / "x*"
    folder.mkdir()
    params = folder / "evil\nall:\n\ttouch pwned\n#.toml"
    params.write_text(PAPER)
    text = design_toml(design(str(params)))
    data = tomllib.loads(text)                       # the written TOML is TOML, and says where it came from
    assert data["design"]["source_parameter_file"] == str(params)
    design_file = tmp_path / "d.toml"
    design_file.write_text(text)
    assert main(["params", "--params", str(design_file)]) == 0
    from dataclasses import replace
    from enuvo_gen.export.integration import add_verdict
    ctx = export_context(ExportConfig(params_path=str(params)))
    verdict, _ = add_verdict(ctx)                    # as export_c does: main.c includes the verdict header
    context = template_namespace(replace(ctx, verdict=verdict))
    for template in ("export/Makefile.jinja", "export/CMakeLists.txt.jinja", "export/main.c.jinja"):
        rendered = render_template(template, context)
        assert "touch pwned" not in rendered and "\n\ttouch" not in rendered, template
    makefile = tmp_path / "Makefile"
    makefile.write_text(render_template("export/Makefile.jinja", context))
    done = subprocess.run(["make", "-n", "-f", str(makefile), "all"], cwd=tmp_path, capture_output=True, text=True)
    assert "touch pwned" not in done.stdout
    main_c = render_template("export/main.c.jinja", context)
    comment = main_c[main_c.index("/*"):main_c.index("*/") + 2]
    assert "Regenerate with" in comment             # the first comment is not closed early


# --- concurrency: N writers into one folder give one complete generation, no debris -------------------------

def test_concurrent_writers(tmp_path):
    from enuvo_gen.io import atomic

    out = tmp_path / "gen"
    errors = []

    def writer(tag):
        def fill(w):
            for k in range(5):
                w.write(f"f{k}.txt", tag.encode())
                time.sleep(0.01)
            w.write("m.json", b'{"generator": "enuvo-gen", "files": ["f0.txt", "f1.txt", "f2.txt", "f3.txt", '
                              b'"f4.txt"]}\n')
        try:
            atomic.replace_folder(out, "m.json", fill, "a test folder")
        except Exception as exc:   # noqa: BLE001 - collected and asserted below
            errors.append(exc)

    threads = [threading.Thread(target=writer, args=(f"run{j}",)) for j in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    tags = {(out / f"f{k}.txt").read_text() for k in range(5)}
    assert len(tags) == 1                                          # one complete generation, not a mixture
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gen"]  # no staging, no lock file left


# --- signals at several points: one line, 130/143, nothing half-written, the next run cleans up ------------------

SIGNAL_RUNS = [
    ("generate", signal.SIGINT, "started+0.5s"), ("generate", signal.SIGTERM, "started+1.5s"),
    ("simulate", signal.SIGINT, "started+0.3s"), ("simulate", signal.SIGTERM, "started+1.2s"),
    ("export-c", signal.SIGTERM, "started+1.5s"), ("export-c", signal.SIGINT, "compiling"),
]
#: A stage to signal in, instead of a delay: the signal is sent when the stage's first trace appears (so a faster
#: machine or a warmer cache cannot let the command finish first). "compiling": a build folder of the simulator.
#: "started": the run's private temporary folder, made once its signal handlers are in place (a signal before
#: that, during the interpreter's start, is the system's default; a fixed delay from the process start hit it on a
#: loaded machine, and the end of a 2.9 s generate, and of a 2.8 s simulate at 3 s, on a quiet one). "STAGE+Ns": N
#: seconds after STAGE shows, well inside the run (simulate fig5 --continuous runs about 2 s after it shows).
_STAGES = {"compiling": "xdg/enuvo-gen/sim/.build-*", "started": "systmp/enuvo-gen-tmp-*"}


def _wait_for(proc, root, when):
    """Sleep ``when`` seconds, or until the stage ``when`` shows (:data:`_STAGES`; at most 120 s), then the seconds
    after its ``+``."""
    if not isinstance(when, str):
        time.sleep(when)
        return
    stage, _, extra = when.partition("+")
    deadline = time.monotonic() + 120
    while not list(root.glob(_STAGES[stage])) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(float(extra.rstrip("s") or 0))


def _signal_argv(command, root):
    return {"generate": ["generate", "--out", str(root / "gen"), "--no-cache"],
            "simulate": ["simulate", "fig5", "--continuous", "--plot", str(root / "fig5.png")],
            "export-c": ["export-c", "--out", str(root / "export"), "--no-cache"]}[command]


@pytest.mark.slow
@pytest.mark.parametrize("command, signum, delay", SIGNAL_RUNS,
                         ids=[f"{c}-{signal.Signals(s).name}-{d if isinstance(d, str) else f'{d:g}s'}"
                              for c, s, d in SIGNAL_RUNS])
def test_signal_gives_one_line_and_leaves_nothing(tmp_path, command, signum, delay):
    systmp = tmp_path / "systmp"   # the system's temporary folder: the compilers' cc*.s must not stay there
    systmp.mkdir()
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path / "xdg"),   # the simulator compiles while we signal
               TMPDIR=str(systmp))
    proc = subprocess.Popen([sys.executable, "-m", "enuvo_gen", *_signal_argv(command, tmp_path)], cwd=tmp_path,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for(proc, tmp_path, delay)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    if proc.returncode == 0:
        pytest.skip(f"{command} finished before the signal ({delay})")
    assert proc.returncode == -signum, err   # ended by the signal itself, after its line: a shell shows 128 + signum
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    assert re.match(rf"enuvo-gen {command}: (interrupted \(Ctrl-C\)|terminated \(SIGTERM\))", err)
    leftovers = [p.name for p in tmp_path.iterdir() if ".enuvo-" in p.name]
    builds = list((tmp_path / "xdg").rglob(".build-*")) if (tmp_path / "xdg").exists() else []
    assert leftovers == [] and builds == []
    assert not (tmp_path / "fig5.png").exists() and not (tmp_path / "gen").exists() \
        and not (tmp_path / "export").exists()
    assert os.listdir(systmp) == []


@pytest.mark.slow
def test_after_sigkill_the_next_run_removes_the_temporaries(tmp_path):
    systmp = tmp_path / "systmp"
    systmp.mkdir()
    env = dict(os.environ, TMPDIR=str(systmp), XDG_CACHE_HOME=str(tmp_path / "xdg"))
    proc = subprocess.Popen([sys.executable, "-m", "enuvo_gen", "export-c", "--out", str(tmp_path / "export")],
                            cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(4.0)
    proc.kill()
    proc.wait()
    assert [p.name for p in systmp.iterdir() if p.name.startswith("enuvo-gen-tmp-")], "nothing to clean up"
    done = subprocess.run([sys.executable, "-m", "enuvo_gen", "params"], cwd=tmp_path, env=env, capture_output=True)
    assert done.returncode == 0
    assert os.listdir(systmp) == []
    assert not (tmp_path / "export").exists() and [p for p in tmp_path.iterdir() if ".enuvo-" in p.name] == []


# --- a value that passes every file check but makes SymPy's root finder fail: one line, exit 2 ----------------

@pytest.mark.slow
def test_no_convergence_gives_one_line(tmp_path, capfd):
    params = tmp_path / "a_1e30.toml"
    params.write_text(re.sub(r"(?m)^a   = \{ value = [^,]*", "a   = { value = 1e30", PAPER))
    assert "value = 1e30" in params.read_text()
    rc = main(["generate", "--params", str(params), "--out", str(tmp_path / "gen")])
    out, err = capfd.readouterr()
    _assert_one_line(rc, out, err, "a_1e30.toml: the closed-loop poles .* do not converge", "generate")
    assert not (tmp_path / "gen").exists()


@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_template_that_is_not_a_regular_file(places, capfd, tmp_path, kind):
    folder = tmp_path / "templates"
    folder.mkdir()
    if kind == "fifo":
        os.mkfifo(folder / "controller.c.jinja")
    else:
        (folder / "controller.c.jinja").symlink_to("/dev/zero")
    before = _pristine(places)
    rc = main(["generate", "--out", str(places["gen"]), "--templates", str(folder)])
    out, err = capfd.readouterr()
    _assert_one_line(rc, out, err, "controller.c.jinja: is a (FIFO|device)", "generate")
    assert _snapshot(places) == before


# --- odd environments (issue 31): no temporary folder, no matplotlib folder, ASCII-only streams, file names that
# are not UTF-8, wrong-shape store entries: the command works (or says one line), never a traceback --------------

def _enuvo(argv, env_changes, cwd, prefix=()):
    """Run the real entry point with the environment changed by ``env_changes`` (None removes a variable)."""
    env = dict(os.environ)
    for name, value in env_changes.items():
        if value is None:
            env.pop(name, None)
        else:
            env[name] = str(value)
    return subprocess.run([*prefix, sys.executable, "-m", "enuvo_gen", *argv], cwd=cwd, env=env,
                          capture_output=True, timeout=300)


def _no_traceback(done):
    """stderr holds only enuvo-gen's own lines (warnings, one error) or a progress bar: no traceback, no
    matplotlib or Python message at exit."""
    err = os.fsdecode(done.stderr)
    assert "Traceback" not in err and "Exception ignored" not in err and "Matplotlib" not in err, err
    lines = [line for line in err.replace("\r", "\n").splitlines() if line.strip() and "it/s]" not in line
             and "s/it]" not in line and not line.startswith(("rates:", "region of attraction:", "robustness:"))]
    assert all(line.startswith("enuvo-gen") for line in lines), err
    return lines


#: (argv with {w} for the writable folder, the exit codes allowed). generate --no-cache translates the CasADi
#: functions, which CasADi writes through a temporary folder: it may say so in one line (exit 2) instead.
_NO_TMP_RUNS = [(["params"], (0,)), (["params", "--template"], (0,)), (["derive", "--json"], (0,)),
                (["generate", "--no-cache", "--out", "{w}/gen"], (0, 2))]


@pytest.mark.slow
@pytest.mark.parametrize("tmpdir", ["nonexistent", "read-only"])
def test_no_usable_temporary_folder(tmp_path, tmpdir):
    """TMPDIR missing or read-only, /tmp and /var/tmp read-only and the current folder too (a private mount
    namespace): tempfile has no folder at all. The commands that need none run; one that needs one says so."""
    if shutil.which("unshare") is None:
        pytest.skip("unshare is not available")
    work = tmp_path / "w"
    (work / "ro").mkdir(parents=True)
    tmp = "/nonexistent" if tmpdir == "nonexistent" else work / "ro"
    script = (f"mount --bind /tmp /tmp && mount -o remount,bind,ro /tmp && mount --bind {work} {work} && "
              f"mount -o remount,bind,rw {work} && mount -t tmpfs -o ro tmpfs {work / 'ro'} && "
              "mount -t tmpfs -o ro tmpfs /var/tmp || exit 77\ncd /tmp && touch /tmp/.probe 2>/dev/null && exit 78\n")
    for argv, _ in _NO_TMP_RUNS:
        script += " ".join([f"TMPDIR={tmp}", sys.executable, "-m", "enuvo_gen", *argv]).format(w=work) + \
            " >/dev/null; echo rc=$?; echo =end= >&2\n"
    done = subprocess.run(["unshare", "-m", "sh", "-c", script], capture_output=True, text=True, timeout=600)
    if done.returncode in (77, 78) or "rc=" not in done.stdout:
        pytest.skip(f"cannot make every temporary folder read-only here: {done.stderr.strip()[:200]}")
    codes = [int(line[3:]) for line in done.stdout.splitlines() if line.startswith("rc=")]
    errs = done.stderr.split("=end=\n")
    for (argv, allowed), code, err in zip(_NO_TMP_RUNS, codes, errs):
        assert "Traceback" not in err and code in allowed, (argv, code, err)
        if code == 2:
            assert re.fullmatch(rf"enuvo-gen {argv[0]}: error: No usable temporary directory found in \[.*\]\n", err)
    assert len(codes) == len(_NO_TMP_RUNS) and _debris(work) == []
    assert (work / "gen" / "manifest.json").is_file() == (codes[-1] == 0)


def _drop_dac_override():
    """The command prefix that makes a read-only folder read-only for this user too (root: without
    CAP_DAC_OVERRIDE, through setpriv), or None when that is not possible."""
    if os.geteuid() != 0:
        return ()
    if shutil.which("setpriv") is None:
        return None
    prefix = ("setpriv", "--bounding-set=-dac_override,-dac_read_search")
    return prefix if subprocess.run([*prefix, "true"]).returncode == 0 else None


#: How matplotlib's own folders can be unusable: name -> environment changes ({w}: a writable folder).
MATPLOTLIB_FOLDERS = {
    "read-only HOME": {"HOME": "{w}/home", "XDG_CONFIG_HOME": None, "XDG_CACHE_HOME": None, "MPLCONFIGDIR": None},
    "XDG_CACHE_HOME a file": {"XDG_CACHE_HOME": "{w}/file", "MPLCONFIGDIR": None},
    "MPLCONFIGDIR a file": {"MPLCONFIGDIR": "{w}/file"},
}


@pytest.mark.slow
@pytest.mark.parametrize("how", sorted(MATPLOTLIB_FOLDERS))
def test_unusable_matplotlib_folders_still_plot(tmp_path, how):
    """The plot is written; at most enuvo-gen's own warning lines (its caches), no matplotlib warning and no
    traceback at exit (matplotlib's fallback folder lay in the run's private temporary folder, removed first)."""
    prefix = _drop_dac_override()
    if prefix is None:
        pytest.skip("cannot drop CAP_DAC_OVERRIDE (setpriv) to make a folder read-only for root")
    (tmp_path / "home").mkdir(mode=0o555)
    (tmp_path / "file").write_text("a file\n")
    env = {k: (v.format(w=tmp_path) if v else v) for k, v in MATPLOTLIB_FOLDERS[how].items()}
    done = _enuvo(["simulate", "fig5", "--duration", "0.1", "--plot", str(tmp_path / "fig5.png")], env, tmp_path,
                  prefix)
    _no_traceback(done)
    assert done.returncode == 0 and (tmp_path / "fig5.png").read_bytes().startswith(b"\x89PNG")


@pytest.mark.parametrize("how", ["PYTHONIOENCODING=ascii", "LC_ALL=C pipe"])
def test_ascii_only_streams_replace(tmp_path, how):
    """A line with an em dash (simulate's title) and an error naming a non-ASCII file: printed with the
    character replaced, never a UnicodeEncodeError."""
    env = {"PYTHONIOENCODING": "ascii"} if how.startswith("PYTHON") else \
        {"LC_ALL": "C", "LANG": None, "PYTHONIOENCODING": None, "PYTHONUTF8": "0"}
    done = _enuvo(["simulate", "fig5", "--duration", "0.1"], env, tmp_path)
    _no_traceback(done)
    assert done.returncode == 0 and b"Fig. 5: backstepping vs LQ" in done.stdout
    missing = tmp_path / "réglage—robot.toml"
    done = _enuvo(["params", "--params", str(missing)], env, tmp_path)
    (line,) = _no_traceback(done)
    assert done.returncode == 2 and line.startswith("enuvo-gen params: error: ") and "robot.toml" in line


#: A parameter file whose name is not UTF-8 (bytes 0xff, 0xfe), through each command that shows the name in a
#: file, a plot or a line: (argv after --params NAME, files it writes into the folder, where the name is shown).
UNDECODABLE_RUNS = {
    "params": ([], [], None),
    "report": (["--out", "r.md"], ["r.md"], "r.md"),
    "simulate --plot": (["--plot", "f.png"], ["f.png"], None),
    "sweep --plot": (["--samples", "1", "--plot", "s.png"], ["s.png"], None),
}


@pytest.mark.slow
@pytest.mark.parametrize("command", sorted(UNDECODABLE_RUNS))
def test_undecodable_file_name_is_shown_escaped(tmp_path, command):
    """Under LC_ALL=C: the command runs and shows the name's odd bytes as \\xHH."""
    name = b"robot\xff\xfe.toml"
    (tmp_path / os.fsdecode(name)).write_text(PAPER)
    extra, written, shown_in = UNDECODABLE_RUNS[command]
    argv = command.split()[:1] + (["fig5", "--duration", "0.1"] if command.startswith("simulate") else []) + \
        ["--params", os.fsdecode(name)] + extra
    done = _enuvo(argv, {"LC_ALL": "C", "LANG": None}, tmp_path)
    _no_traceback(done)
    assert done.returncode == 0, done.stderr
    for file in written:
        assert (tmp_path / file).stat().st_size > 0
    if shown_in is not None:
        assert "robot\\xff\\xfe.toml" in (tmp_path / shown_in).read_text(encoding="utf-8")
    if command == "params":   # and an error line naming it
        (tmp_path / os.fsdecode(name)).write_text("plant = 1\n")
        done = _enuvo(["params", "--params", os.fsdecode(name)], {"LC_ALL": "C", "LANG": None}, tmp_path)
        (line,) = _no_traceback(done)
        assert done.returncode == 2 and "robot\\xff\\xfe.toml: plant" in line, line


def test_the_loader_names_the_export_marker_export_c_writes():
    """sim/loader.py, which may not import export/, tells an export folder by export-c's own marker."""
    from enuvo_gen.sim.loader import EXPORT_MARKER as LOADER_MARKER

    assert LOADER_MARKER == EXPORT_MARKER


# --- range edges (issue 31): the documented edges of a range whose cost grows with the value answer in bounded
# time: finished, or one line naming the file and the key -----------------------------------------------------

def _rate_edges():
    from enuvo_gen.hardware import HARDWARE_KEYS

    (rate,) = [k for k in HARDWARE_KEYS if k.key == "rate"]
    return [rate.low, rate.high]


@pytest.mark.slow
@pytest.mark.parametrize("rate", _rate_edges())
def test_the_edges_of_the_hardware_rate_answer_within_a_minute(tmp_path, rate):
    """design --mode lqg at each edge of ``[hardware] rate``, from an empty cache (the design store would answer
    at once): at most 60 s of CPU (the wall time of a shared machine is not the program's; 10 Hz took 13 s, 2 kHz
    26 s of CPU; the former top, 100 kHz, ran 547 s and then failed naming neither file nor key). It either
    finishes or says one line naming the file and the key (10 Hz: the verdict changes with a halved substep)."""
    import resource

    from hardware_files import robot_with_hardware

    params = robot_with_hardware(tmp_path, rate=repr(rate))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    done = _enuvo(["design", "--mode", "lqg", "--params", str(params)], {"XDG_CACHE_HOME": tmp_path / "cache"},
                  tmp_path)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    assert cpu < 60.0, cpu
    lines = _no_traceback(done)
    if done.returncode != 0:
        assert done.returncode == 3 and len(lines) == 1, lines
        assert lines[0].startswith(f"enuvo-gen design: error: {params}: hardware.rate: design --mode lqg at "), lines
