"""The symbolic cache never serves a stale or broken entry, and a warm run writes what a cold one does."""
import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from enuvo_gen.io.cache import IMPORT_SCANS, SymbolicCache, builder_sources, cache_key, user_cache_dir
from enuvo_gen.cli import main
from enuvo_gen.codegen.generate import GenerateConfig, render_all

ROOT = Path(__file__).resolve().parent.parent


# --- the key ----------------------------------------------------------------------------------------

def test_key_reads_the_installed_derive_sources():
    """The real key computation hashes exactly the files of derive/ (as installed) and the builder modules."""
    sources = builder_sources()
    on_disk = {f"derive/{p.name}": p.read_bytes() for p in (ROOT / "derive").glob("*.py")}
    assert {k: v for k, v in sources.items() if k.startswith("derive/")} == on_disk
    assert {"enuvo_gen/io/cache.py", "enuvo_gen/report.py", "enuvo_gen/codegen/c_printer.py"} <= set(sources)
    assert cache_key() == cache_key(sources=sources)


def test_builder_modules_are_what_the_cache_users_import():
    """The enuvo_gen part of the key is derived from the imports of the modules that use the cache, transitively
    (no hand-kept list): a module they reach is in, the runtime simulator is not."""
    from enuvo_gen.io.cache import _imported_modules, builder_modules

    names = set(builder_modules())
    assert {"io/cache.py", "numbers.py", "report.py", "codegen/generate.py", "codegen/specs.py",
            "codegen/c_printer.py", "codegen/c_context.py", "c_names.py", "params.py", "conventions.py"} <= names
    assert "sim/simulate.py" not in names and "export/pipeline.py" not in names
    assert not [n for n in names if n.startswith("derive/")]             # derive/ is in the key whole, once
    code = b"from . import x\nfrom ..c_names import c_name\nfrom .specs import y\nimport enuvo_gen.errors\n"
    assert _imported_modules(code, "codegen/c_sources.py") == {"codegen/x", "codegen", "c_names/c_name", "c_names",
                                                               "codegen/specs/y", "codegen/specs", "errors"}


def test_import_scan_finds_every_import_a_full_ast_walk_finds():
    """The scan walks statements only (imports are statements); on every enuvo_gen module, and on a module
    with imports nested in a function, a class, try/except/finally, with, if/else and match, it finds exactly
    what ``ast.walk`` over every node finds."""
    import ast
    from enuvo_gen.io.cache import _imported_modules

    def full(source, name):
        package = ["enuvo_gen"] + name.split("/")[:-1]
        found = set()
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.ImportFrom):
                base = package[:len(package) - node.level + 1] if node.level else []
                dotted = base + (node.module.split(".") if node.module else [])
                found |= {"/".join(c[1:]) for c in [dotted + [a.name] for a in node.names] + [dotted]
                          if c[:1] == ["enuvo_gen"] and len(c) > 1}
            elif isinstance(node, ast.Import):
                found |= {"/".join(a.name.split(".")[1:]) for a in node.names
                          if a.name.split(".")[0] == "enuvo_gen" and "." in a.name}
        return found

    nested = textwrap.dedent("""
        def f():
            from . import a
            class C:
                from .b import x
            try:
                import enuvo_gen.c
            except ImportError:
                from .d import y
            else:
                from .e import z
            finally:
                from .f import w
            with open("x"):
                if True:
                    from .g import v
                else:
                    from .h import u
            match 1:
                case 1:
                    from .i import t
        """).encode()
    package = Path(__file__).resolve().parent.parent / "enuvo_gen"
    modules = {p.relative_to(package).as_posix(): p.read_bytes() for p in package.rglob("*.py")
               if "derive" not in p.parts}
    modules["sim/nested.py"] = nested
    assert {"sim/a", "sim/b/x", "c", "sim/d/y", "sim/e/z", "sim/f/w", "sim/g/v", "sim/h/u", "sim/i/t"} \
        <= _imported_modules(nested, "sim/nested.py")
    for name, source in modules.items():
        assert _imported_modules(source, name) == full(source, name), name


def _no_parsing(monkeypatch):
    """Make every fresh import scan fail (the functools memo of this process is bypassed too)."""
    import enuvo_gen.io.cache as cache_module

    def refuse(source, name):
        raise AssertionError(f"{name} was parsed again")
    monkeypatch.setattr(cache_module, "_imported_modules", refuse)


def test_import_scans_are_remembered_in_the_cache_folder(tmp_path, monkeypatch):
    """Using a cache (a store or a hit) writes the import scans of the key's modules into the folder (a
    checksummed JSON file); the next opening computes the same key from them without parsing any module.
    Opening a cache alone writes nothing."""
    (tmp_path / "c").mkdir()
    first = SymbolicCache(tmp_path / "c")
    assert first.key == cache_key()
    memo = tmp_path / "c" / IMPORT_SCANS
    assert not memo.exists()
    first.store("entry", 1)
    head, payload = memo.read_bytes().split(b"\n", 2)[1:]
    scans = json.loads(payload)["scans"]
    assert len(scans) == len([n for n in builder_sources() if n.startswith("enuvo_gen/")])
    assert SymbolicCache(tmp_path / "new").key == first.key and not (tmp_path / "new").exists()   # no folder made
    _no_parsing(monkeypatch)
    assert SymbolicCache(tmp_path / "c").key == first.key
    assert memo.read_bytes().split(b"\n", 2)[2] == payload      # nothing new: not rewritten


@pytest.mark.parametrize("damage", ["truncate", "flip", "not json", "other scanner", "wrong types", "empty"])
def test_damaged_import_scans_are_scanned_again_and_rewritten(tmp_path, monkeypatch, damage):
    """A damaged memo of the import scans is never trusted: the key is still the true one and the file is
    rewritten whole."""
    import hashlib

    from enuvo_gen.io.cache import CACHE_MAGIC

    SymbolicCache(tmp_path).store("entry", 1)
    true_key = SymbolicCache(tmp_path).key
    memo = tmp_path / IMPORT_SCANS
    blob = memo.read_bytes()
    data = json.loads(blob.split(b"\n", 2)[2])

    def framed(payload):
        return CACHE_MAGIC + hashlib.sha256(payload).hexdigest().encode() + b"\n" + payload
    if damage == "truncate":
        memo.write_bytes(blob[: len(blob) // 2])
    elif damage == "flip":   # one imported module renamed, the checksum left as it was
        memo.write_bytes(blob.replace(b'[\n"', b'[\n"x', 1))
        assert memo.read_bytes() != blob
    elif damage == "not json":
        memo.write_bytes(framed(b"{not json"))
    elif damage == "other scanner":   # written by another version of the scanner: its scans are not used
        memo.write_bytes(framed(json.dumps({"scanner": "0" * 64,
                                            "scans": {k: [] for k in data["scans"]}}).encode()))
    elif damage == "wrong types":
        memo.write_bytes(framed(json.dumps({"scanner": data["scanner"],
                                            "scans": {k: "codegen/specs.py" for k in data["scans"]}}).encode()))
    else:
        memo.write_bytes(b"")
    reopened = SymbolicCache(tmp_path)
    assert reopened.key == true_key and reopened.lookup("entry") == (True, 1)
    assert memo.read_bytes() == blob                                 # rewritten (at the hit), whole
    _no_parsing(monkeypatch)
    assert SymbolicCache(tmp_path).key == true_key


def test_editing_a_derive_source_changes_the_key():
    sources = builder_sources()
    edited = dict(sources)
    edited["derive/reduced.py"] = sources["derive/reduced.py"] + b"\n# an edit\n"
    added = {**sources, "derive/new_step.py": b"x = 1\n"}
    keys = {cache_key(sources=s) for s in (sources, edited, added)}
    assert len(keys) == 3


def test_other_sympy_or_python_version_changes_the_key():
    base = cache_key()
    assert cache_key(sympy_version="0.0.0") != base
    assert cache_key(python_version="cpython-3.99.0") != base


def test_entry_written_for_another_key_is_a_miss(tmp_path):
    SymbolicCache(tmp_path).store("model", "real")
    other = SymbolicCache(tmp_path, key=cache_key(sympy_version="0.0.0"))
    assert other.load("model") == (False, "miss")          # different file name
    # even a file renamed by hand to the other key's name is refused: the key is inside the payload
    shutil.copy(SymbolicCache(tmp_path).path("model"), other.path("model"))
    assert other.load("model") == (False, "written for another key")
    assert other.get("model", lambda: "rebuilt") == "rebuilt"
    assert other.load("model") == (True, "rebuilt")


@pytest.mark.slow
def test_edited_derive_tree_misses_end_to_end(tmp_path):
    """A process whose `enuvo_gen.derive` is an edited copy (first on sys.path) does not get the original's
    entries."""
    cache = tmp_path / "cache"
    copy = tmp_path / "edited"
    # the whole package, links followed (derive/, templates/, generated/ as the wheel lays them out)
    shutil.copytree(ROOT / "enuvo_gen", copy / "enuvo_gen", ignore=shutil.ignore_patterns("__pycache__"))
    with open(copy / "enuvo_gen" / "derive" / "reduced.py", "a", encoding="utf-8") as fh:
        fh.write("\n# an edit that changes nothing but the source\n")
    probe = textwrap.dedent("""
        import json, sys
        from enuvo_gen.io.cache import SymbolicCache
        import enuvo_gen.derive as derive
        c = SymbolicCache(sys.argv[1])
        value = c.get("probe", lambda: derive.__file__)
        print(json.dumps({"events": c.events, "value": value, "derive": derive.__file__}))
    """)

    def run(pythonpath=None):
        env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
        if pythonpath:
            env["PYTHONPATH"] = str(pythonpath)
        out = subprocess.run([sys.executable, "-c", probe, str(cache)], env=env, cwd=tmp_path,
                             capture_output=True, text=True, check=True).stdout
        return json.loads(out)

    first, again, edited = run(), run(), run(copy)
    assert first["events"] == [["probe", "miss"]] and again["events"] == [["probe", "hit"]]
    assert edited["derive"].startswith(str(copy))
    assert edited["events"] == [["probe", "miss"]] and edited["value"] == edited["derive"]


# --- broken entries -----------------------------------------------------------------------------------

@pytest.mark.parametrize("damage", ["truncate", "flip", "header", "garbage-pickle", "empty"])
def test_damaged_entry_is_ignored_and_rebuilt(tmp_path, damage):
    cache = SymbolicCache(tmp_path)
    path = cache.store("entry", {"value": list(range(1000))})
    blob = path.read_bytes()
    if damage == "truncate":
        path.write_bytes(blob[: len(blob) // 2])
    elif damage == "flip":
        path.write_bytes(blob[:-10] + bytes([blob[-10] ^ 0xFF]) + blob[-9:])
    elif damage == "header":
        path.write_bytes(b"X" + blob[1:])
    elif damage == "garbage-pickle":   # a valid checksum over a payload that does not unpickle
        import hashlib

        from enuvo_gen.io.cache import CACHE_MAGIC
        payload = b"\x80\x05not a pickle"
        path.write_bytes(CACHE_MAGIC + hashlib.sha256(payload).hexdigest().encode() + b"\n" + payload)
    else:
        path.write_bytes(b"")
    ok, reason = SymbolicCache(tmp_path).load("entry")
    assert not ok and reason != "miss"
    fresh = SymbolicCache(tmp_path)
    assert fresh.get("entry", lambda: "rebuilt") == "rebuilt"
    assert fresh.events[0][1].startswith("rebuilt:")
    assert SymbolicCache(tmp_path).load("entry") == (True, "rebuilt")


def test_entry_is_loaded_as_stored_without_evaluating_and_leaves_sympy_cache_clean(tmp_path):
    """Entries are unpickled with SymPy's evaluation off (the stored args are already canonical): an evaluated
    expression comes back equal, one stored unevaluated comes back as stored, and the nodes built that way do
    not stay in SymPy's constructor cache (keyed on args alone), where a later evaluating call would get them."""
    import sympy as sp

    x, y = sp.symbols("x y")
    evaluated = sp.sin(x) ** 2 + 3 * x * y - sp.Rational(1, 2) * sp.cos(y)
    SymbolicCache(tmp_path).store("entry", {"evaluated": evaluated, "as_written": sp.Add(x, x, evaluate=False)})
    ok, value = SymbolicCache(tmp_path).load("entry")
    assert ok and value["evaluated"] == evaluated and sp.srepr(value["evaluated"]) == sp.srepr(evaluated)
    assert value["as_written"].args == (x, x)
    assert sp.Add(x, x) == 2 * x and sp.Mul(x, x) == x ** 2 and sp.Add(*value["as_written"].args) == 2 * x


def test_unwritable_cache_folder_still_builds(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    cache = SymbolicCache(blocker / "cache")
    assert cache.get("entry", lambda: 42) == 42
    assert any(event.startswith("not stored") for _, event in cache.events)


_WRITER = textwrap.dedent("""
    import hashlib, sys
    from enuvo_gen.io.cache import SymbolicCache
    folder, tag = sys.argv[1], sys.argv[2]
    for n in range(25):
        body = (tag * 200_000 + str(n)).encode()
        c = SymbolicCache(folder)
        c.store("shared", (hashlib.sha256(body).hexdigest(), body))
        ok, value = SymbolicCache(folder).load("shared")
        assert ok, value
        digest, data = value
        assert hashlib.sha256(data).hexdigest() == digest
    print("ok")
""")


@pytest.mark.slow
def test_two_processes_filling_at_once_are_safe(tmp_path):
    """Both write the same entry 25 times while reading it back: every read is whole and consistent."""
    procs = [subprocess.Popen([sys.executable, "-c", _WRITER, str(tmp_path), tag], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for tag in ("a", "b")]
    for p in procs:
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
        assert out.strip() == "ok"
    ok, (digest, data) = SymbolicCache(tmp_path).load("shared")
    assert ok and data[:1] in (b"a", b"b")
    entries = sorted(p.name for p in tmp_path.iterdir())
    assert entries == sorted([SymbolicCache(tmp_path).path("shared").name, IMPORT_SCANS])


def test_two_runs_that_miss_at_once_build_once(tmp_path):
    """The second run waits for the first's entry lock and serves its entry (recorded as a hit); without the lock
    both would build (the sleep makes them overlap). Two cache objects, as two processes have."""
    calls = []

    def build():
        calls.append(1)
        time.sleep(0.3)
        return ("built", len(calls))

    caches = [SymbolicCache(tmp_path), SymbolicCache(tmp_path)]
    with ThreadPoolExecutor(max_workers=2) as pool:
        values = list(pool.map(lambda c: c.get("shared", build), caches))
    assert values == [("built", 1)] * 2 and len(calls) == 1
    assert sorted(event for c in caches for _, event in c.events) == ["hit", "miss"]


# --- what it serves ---------------------------------------------------------------------------------

@pytest.mark.slow
def test_warm_render_equals_cold_and_committed(tmp_path):
    """render_all from cached entries (a new process would load the same files) is byte-identical."""
    cold = SymbolicCache(tmp_path)
    cold_files = render_all(GenerateConfig(cache=cold))
    names = {name for name, _ in cold.events}
    casadi = {name for name in names if name.startswith("casadi-")}   # named for the CasADi version and code
    import jinja2

    assert len(casadi) == 1 and names - casadi == {"model", "verification", "report-sections", "c-bodies",
                                                   f"template-references-{jinja2.__version__}", "numpy-functions",
                                                   "C-slope", "floor-specs"}
    warm = SymbolicCache(tmp_path)
    warm_files = render_all(GenerateConfig(cache=warm))
    assert {event for _, event in warm.events} == {"hit"}
    assert warm_files == cold_files == render_all()
    for name, blob in warm_files.items():
        assert (ROOT / "generated" / name).read_bytes() == blob, name


@pytest.mark.slow
def test_template_references_are_served_from_the_cache_and_rebuilt_when_damaged(tmp_path, monkeypatch):
    """A warm render parses no template for its provenance (the references come from the cache entry, by the
    templates' text) and writes the same manifest and banners; a damaged entry is parsed afresh and rewritten."""
    import jinja2

    from enuvo_gen.codegen import jinja_env
    from enuvo_gen.codegen.c_sources import C_FILES

    cold = render_all(GenerateConfig(cache=SymbolicCache(tmp_path)))
    entry = SymbolicCache(tmp_path).path(f"template-references-{jinja2.__version__}")
    name = entry.name.rsplit("-", 1)[0]
    ok, references = SymbolicCache(tmp_path).load(name)
    assert ok and len(references) >= len({row.template for row in C_FILES})
    parse = jinja_env._referenced

    def refuse(templates_dir, name, source):
        raise AssertionError(f"{name} parsed again")
    monkeypatch.setattr(jinja_env, "_referenced", refuse)
    assert render_all(GenerateConfig(cache=SymbolicCache(tmp_path))) == cold
    monkeypatch.setattr(jinja_env, "_referenced", parse)
    entry.write_bytes(entry.read_bytes()[:-20])
    warm = SymbolicCache(tmp_path)
    assert render_all(GenerateConfig(cache=warm)) == cold
    assert (name, "rebuilt: checksum mismatch (truncated or corrupted)") in warm.events
    assert SymbolicCache(tmp_path).load(name) == (True, references)


def test_numpy_functions_are_compiled_from_the_cached_code_and_rebuilt_when_damaged(tmp_path, monkeypatch):
    """The derived NumPy functions of a warm run come from the printed code in the cache (no lambdify) and
    give exactly the numbers of the freshly printed ones at seeded random points; a damaged entry is printed
    afresh and rewritten."""
    import numpy as np
    import sympy as sp

    from enuvo_gen import numbers

    SymbolicCache(tmp_path).store("model", numbers.build_model())
    cold_cache = SymbolicCache(tmp_path)
    model = cold_cache.get("model", None)   # an object of its own (build_model's is shared by the process)
    fresh = numbers.derived_functions(model, cold_cache)
    assert cold_cache.load("numpy-functions")[0]
    other = SymbolicCache(tmp_path / "other")   # functions already built for this model: still stored there
    assert numbers.derived_functions(model, other) is fresh and other.load("numpy-functions") == \
        cold_cache.load("numpy-functions")
    p0 = np.array(numbers.load_derive_side(None).plant_vector())
    points = [(th, p0 * f) for th, f in zip(np.random.default_rng(3).uniform(-1.5, 1.5, 8),
                                               np.random.default_rng(4).uniform(0.5, 2.0, (8, len(p0))))]

    def values(functions):
        return [np.concatenate([np.ravel(functions.mass_matrix(th, p)), [functions.g(th, p), functions.delta(p)],
                                *[np.ravel(m) for m in functions.linearization(p)]]) for th, p in points]
    expected = values(fresh)

    def refuse(*args, **kwargs):
        raise AssertionError("lambdify ran in a warm run")
    with monkeypatch.context() as patched:
        patched.setattr(sp, "lambdify", refuse)
        warm = SymbolicCache(tmp_path)
        warm_model = warm.get("model", None)
        assert warm_model is not model
        assert [v.tolist() for v in values(numbers.derived_functions(warm_model, warm))] == \
            [v.tolist() for v in expected]
    entry = SymbolicCache(tmp_path).path("numpy-functions")
    entry.write_bytes(entry.read_bytes()[:-5])
    damaged = SymbolicCache(tmp_path)
    again = numbers.derived_functions(damaged.get("model", None), damaged)
    assert ("numpy-functions", "rebuilt: checksum mismatch (truncated or corrupted)") in damaged.events
    assert [v.tolist() for v in values(again)] == [v.tolist() for v in expected]
    assert SymbolicCache(tmp_path).load("numpy-functions")[0]


def test_numbers_from_a_cached_derivative_equal_fresh_ones_and_a_damaged_entry_is_rebuilt(tmp_path, monkeypatch):
    """model_numbers takes dC/dtheta from the cache (entry C-slope): a warm call differentiates nothing and
    gives exactly the numbers of an uncached call, at the paper's and at changed parameters; a damaged entry
    is differentiated afresh."""
    import sympy as sp

    from enuvo_gen import numbers
    from enuvo_gen.params import default_parameter_file

    params = [numbers.load_derive_side(None)]
    changed = tmp_path / "robot.toml"
    changed.write_text(default_parameter_file().read_text().replace("m   = { value = 0.5392,", "m   = { value = 0.61,"))
    params.append(numbers.load_derive_side(changed))
    model = numbers.build_model()
    fresh = [numbers.model_numbers(model, p) for p in params]
    numbers.model_numbers(model, params[0], SymbolicCache(tmp_path / "c"))   # fills the entry

    def refuse(*args, **kwargs):
        raise AssertionError("differentiated in a warm call")
    with monkeypatch.context() as patched:
        patched.setattr(sp, "diff", refuse)
        warm = SymbolicCache(tmp_path / "c")
        assert [numbers.model_numbers(model, p, warm) for p in params] == fresh
        assert ("C-slope", "hit") in warm.events
    entry = SymbolicCache(tmp_path / "c").path("C-slope")
    entry.write_bytes(b"X" + entry.read_bytes()[1:])
    damaged = SymbolicCache(tmp_path / "c")
    assert numbers.model_numbers(model, params[1], damaged) == fresh[1]
    assert ("C-slope", "rebuilt: bad header") in damaged.events
    assert SymbolicCache(tmp_path / "c").load("C-slope")[0]


@pytest.mark.slow
def test_sign_verdicts_are_evaluated_at_the_parameters(tmp_path):
    """A cached verification evaluates the sign claims at each parameter set: at a much longer body the
    paper's K no longer stabilises, and the cached verdicts equal an uncached evaluation there."""
    from enuvo_gen.derive.verify import verify_all
    from enuvo_gen.derive_cmd import verification
    from enuvo_gen.numbers import load_checked

    cache = SymbolicCache(tmp_path)
    model, params = load_checked(None, cache)
    paper = {v.id: v for v in verification(model, params, cache)[0]}
    # Same cache, other numbers: the sign entries must agree with an uncached evaluation at those numbers.
    values = dict(zip(model.parameters, params.plant_vector()))
    values[model.parameters[5]] = 0.5          # l: a much longer body changes A_lin's entries
    cached_verdicts = verify_all(values, symbolic=cache.get("verification", None)[0], model=model)
    fresh = {v.id: v for v in verify_all(values)}
    for v in cached_verdicts:
        assert v == fresh[v.id], v.id
    # at the paper's own numbers too (the suite's verdicts fixture takes them from the cache: tests/conftest.py)
    assert list(paper.values()) == verify_all(dict(zip(model.parameters, params.plant_vector())))
    assert set(paper) == set(fresh)
    assert paper["lq_gain"].verdict == "holds" and fresh["lq_gain"].verdict == "erratum"


# --- command line -------------------------------------------------------------------------------------

def test_no_cache_writes_nothing_and_verbose_says_where(tmp_path, capsys):
    cache = tmp_path / "c"
    assert main(["derive", "--json", "--no-cache", "--cache-dir", str(cache), "--verbose"]) == 0
    assert not cache.exists()
    assert "cache: off (--no-cache)" in capsys.readouterr().err
    assert main(["derive", "--json", "--cache-dir", str(cache), "--verbose"]) == 0
    err = capsys.readouterr().err
    assert f"cache: {cache}" in err and "model: " in err
    assert any(cache.glob("model-*.pickle"))


def test_user_cache_dir_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert user_cache_dir() == tmp_path / "enuvo-gen"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/ignored")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert user_cache_dir() == tmp_path / "home" / ".cache" / "enuvo-gen"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert user_cache_dir() == tmp_path / "home" / ".cache" / "enuvo-gen"
