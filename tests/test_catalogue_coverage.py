"""The fault catalogue's reach (issue 31, item 6): every writer and every cache of enuvo_gen/ is one a fault class
runs, found from the source, so the next new writer or cache is covered without anyone remembering to.

- Every call that writes a file (``open``/``os.fdopen`` in a writing mode, ``write_text``/``write_bytes``,
  ``savefig``, ``mkstemp``, ``copyfile``/``copytree``, ``os.replace``/``os.rename``, CasADi's ``save``) is found by
  its module and enclosing function; each must be in :data:`WRITERS` with the catalogue tests that put it under a
  file-size limit, a full disk or a read-only tree (or the reason it needs none). A new one fails here until it is
  added, with its test.
- Every cache folder (a call of ``cache.user_cache_dir``) is in :data:`CACHES`, with the tests that give it
  entries of the wrong shape, cut or planted.
- Every kind of the design store (the first argument of ``cached_json``, ``lookup`` and ``keep``) gets the
  wrong-shape entries of tests/test_design_store.py: each is a miss, computed again, stored over.
"""
import ast
import functools
import json
import re
from pathlib import Path

import pytest

from enuvo_gen.io.store import cached_json

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "enuvo_gen"
TESTS = Path(__file__).resolve().parent

_EVERY_COMMAND = "test_catalogue_writes.py::test_every_command_under_a_file_size_limit_finishes_whole_or_names_the_file"
_FOLDER = ("test_catalogue_writes.py::test_generate_under_a_file_size_limit_names_the_file_and_a_healthy_run_serves_no_cut_file",
           "test_catalogue_writes.py::test_the_folder_writer_names_the_file_a_write_error_hit",
           "test_catalogue_writes.py::test_a_file_cut_after_it_was_written_stops_the_replace_and_names_it")
_FILE = ("test_catalogue_writes.py::test_replace_file_checks_the_bytes_on_disk", _EVERY_COMMAND)
_RECOVER = ("test_catalogue_writes.py::test_a_read_only_previous_generation_is_refused_up_front_and_recovers",
            "test_catalogue_writes.py::test_read_only_debris_of_an_earlier_version_is_removed")
_SYMBOLIC = ("test_catalogue_writes.py::test_a_cut_casadi_entry_in_the_cache_is_rebuilt_not_served",
             "test_catalogue_writes.py::test_the_cache_refuses_to_store_a_value_that_fails_its_check")
_STORE = ("test_design_store.py::test_an_entry_of_another_shape_is_a_miss",
          "test_catalogue_coverage.py::test_every_design_store_kind_refuses_entries_of_another_shape")
_SIM = ("test_catalogue_writes.py::test_simulate_under_a_file_size_limit_says_so_instead_of_compiler_errors",)
_GATE = ("test_catalogue_writes.py::test_a_compiler_that_cannot_write_its_output_names_the_file", _EVERY_COMMAND)

#: (module relative to enuvo_gen/, enclosing function) of every file write -> the tests that fault it, or the
#: reason none is needed (a string that is not a test).
WRITERS = {
    ("io/atomic.py", "_clean_debris_locked"): _RECOVER, ("io/atomic.py", "_remove_ours"): _RECOVER,
    ("io/atomic.py", "_restore"): _RECOVER, ("io/atomic.py", "locked_folder"): _RECOVER,
    ("io/atomic.py", "_replace_folder_locked"): _FOLDER + _RECOVER, ("io/atomic.py", "write"): _FOLDER,
    ("io/atomic.py", "_replace_file_locked"): _FILE,
    ("io/cache.py", "_write_framed"): _SYMBOLIC, ("io/cache.py", "_save_scans"): _SYMBOLIC,
    ("io/compile_memo.py", "write"): _GATE,
    ("io/store.py", "keep"): _STORE + (_EVERY_COMMAND,),
    ("design_report.py", "plot_design"): "a maintainer's script (python -m enuvo_gen.design_report: docs figures)",
    ("design_report.py", "lq_est_under_hardware"): "a maintainer's script, into its private temporary folder",
    ("io/compile.py", "_build"): _SIM,
    # the gate's scratch sources and harness (export/pipeline.run_gate, export/gate.run_harness), the simulator's C
    ("io/atomic.py", "write_checked"): _SIM + _GATE + ("test_catalogue_writes.py::test_export_with_a_full_tmpdir_names_the_file_in_one_line_and_writes_nothing",),
    ("sim/plots.py", "save_figure"): _EVERY_COMMAND,
    ("certify/report.py", "plot_png"): "renders the PNG into memory (BytesIO); certify's report folder is written "
                                      "whole by atomic.replace_folder (FolderWriter)",
    ("sim/supervised.py", "plot_drive"): ("export-c's drive.png, into a private temporary folder: " + _EVERY_COMMAND,),
}

#: Modules that keep a cache under the user's cache folder -> the tests that plant, cut or reshape its entries.
CACHES = {
    "cli.py": _SYMBOLIC,          # --cache-dir's default: the symbolic cache (cache.SymbolicCache)
    "io/store.py": _STORE,
    "io/compile.py": _SIM + ("test_catalogue.py::test_untrusted_cache_is_not_used",),
}

_WRITING_CALLS = {"write_text", "write_bytes", "savefig", "mkstemp", "copyfile", "copytree", "copy2", "save"}


@functools.cache
def _modules():
    """(module relative to enuvo_gen/, its calls: see :func:`_calls`) of every module, parsed once per process
    (the kinds are found at collection, the tests reuse them)."""
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE)
        if rel.parts[0] not in ("derive", "generated", "templates"):
            out.append((rel.as_posix(), _calls(ast.parse(path.read_text(encoding="utf-8")))))
    return tuple(out)


def _writes_mode(call):
    modes = call.args[1:2] + [k.value for k in call.keywords if k.arg == "mode"]
    return any(isinstance(m, ast.Constant) and isinstance(m.value, str) and set(m.value) & set("wax+") for m in modes)


def _calls(tree):
    """(enclosing function or None, call name, the value it is called on if a plain name, the call) of every call."""
    out = []

    def visit(node, function):
        for child in ast.iter_child_nodes(node):
            inner = child.name if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)) else function
            if isinstance(child, ast.Call):
                f = child.func
                name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else None
                base = f.value.id if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) else None
                out.append((inner, name, base, child))
            visit(child, inner)
    visit(tree, None)
    return out


def _writers():
    found = set()
    for rel, calls in _modules():
        for function, name, base, call in calls:
            if (name in ("open", "fdopen") and _writes_mode(call)) or name in _WRITING_CALLS \
                    or (name in ("replace", "rename") and base == "os"):
                found.add((rel, function))
    return found


def _test_exists(ref):
    file, _, name = ref.partition("::")
    path = TESTS / file
    return path.is_file() and re.search(rf"^def {re.escape(name)}\(", path.read_text(encoding="utf-8"), re.M)


def test_every_file_writer_is_one_a_fault_class_runs():
    found = _writers()
    assert len(found) > 15                                          # the scan sees the writers there are
    new = sorted(found - set(WRITERS))
    assert not new, (f"{new} write files but the fault catalogue does not know them: add each to WRITERS with the "
                     f"tests that run it under a file-size limit, a full disk or a read-only tree")
    gone = sorted(set(WRITERS) - found)
    assert not gone, f"{gone} no longer write files: remove them from WRITERS"


def test_every_cache_folder_is_one_a_fault_class_reshapes():
    found = {rel for rel, calls in _modules() for _, name, _, _ in calls if name == "user_cache_dir"} - {"io/cache.py"}
    assert sorted(found) == sorted(CACHES), "a new cache: add it to CACHES with the tests that give it wrong entries"


@pytest.mark.parametrize("table", ["WRITERS", "CACHES"])
def test_the_named_fault_tests_exist(table):
    refs = [r for v in globals()[table].values() for r in ((v,) if isinstance(v, str) else v) if "::" in r
            and " " not in r]
    assert refs and all(_test_exists(r) for r in refs), [r for r in refs if not _test_exists(r)]


def _store_kinds():
    kinds = set()
    for _, calls in _modules():
        for _, name, _, call in calls:
            if name in ("cached_json", "lookup", "keep") and call.args and isinstance(call.args[0], ast.Constant) \
                    and isinstance(call.args[0].value, str):
                kinds.add(call.args[0].value)
    return sorted(kinds)


def test_the_store_kinds_are_found():
    assert {"verdict", "weights", "roa", "bound", "gate", "compile-product", "drive"} <= set(_store_kinds())


@pytest.mark.parametrize("kind", _store_kinds())
def test_every_design_store_kind_refuses_entries_of_another_shape(tmp_path, monkeypatch, kind):
    """The wrong-shape entries of tests/test_design_store.py, for every kind the source stores."""
    from test_design_store import _counting, _wrong_shapes

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    build, calls = _counting({"value": [1, 2]})
    cached_json(kind, b"key", build)
    (entry,) = (tmp_path / "xdg" / "enuvo-gen" / "design").glob(f"{kind}_*.json")
    good = entry.read_text()
    shapes = _wrong_shapes(good)
    shapes["another kind"] = json.dumps(dict(json.loads(good), kind=f"not {kind}"))   # its own is "roa"
    for name, text in shapes.items():
        entry.write_text(text)
        before = len(calls)
        assert cached_json(kind, b"key", build) == {"value": [1, 2]} and len(calls) == before + 1, name
        assert entry.read_text() == good, name
