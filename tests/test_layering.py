"""Data flows one way (docs/architecture.md), checked on the imports.

derive/ (the checkout's top folder) is installed as ``enuvo_gen.derive`` (issue 18: no top-level package
``derive`` that could collide with another one).

* derive/ never imports enuvo_gen: its imports are relative and stay inside it, and importing it loads no
  enuvo_gen module but the namespace package itself (``enuvo_gen/__init__.py``, which imports nothing);
* the runtime half (enuvo_gen.sim, the enuvo_gen.export package, the command line itself) imports neither SymPy
  nor derive, so `simulate` and `export-c` start without SymPy;
* the derive-side consumers import derive at module top, and only through the doors they are
  allowed: code generation and the numbers only through the frozen Model (derive.model), the report
  also the print and the verdicts (derive.paper, derive.verify).
"""
import ast
import functools
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "enuvo_gen"
#: The import name of derive/.
DERIVE = "enuvo_gen.derive"
#: The modules of enuvo_gen/ itself (derive/ reached through the enuvo_gen/derive link excluded).
OWN_FILES = sorted(p for p in PACKAGE.rglob("*.py") if p.relative_to(PACKAGE).parts[0] not in
                   ("derive", "generated", "templates"))
SIM_MODULES = sorted(f"enuvo_gen.sim.{p.stem}" for p in (PACKAGE / "sim").glob("*.py") if p.stem != "__init__")
#: The export package's modules (its command, export_cmd.py, sits above it and certify/).
EXPORT_MODULES = ["enuvo_gen.export"] + sorted(f"enuvo_gen.export.{p.stem}" for p in (PACKAGE / "export").glob("*.py")
                                               if p.stem != "__init__")
IDENTIFY_MODULES = sorted(f"enuvo_gen.identify.{p.stem}" for p in (PACKAGE / "identify").glob("*.py")
                          if p.stem != "__init__")
#: The certify package's modules: it runs the export's C and reads no derivation either.
CERTIFY_MODULES = sorted(f"enuvo_gen.certify.{p.stem}" for p in (PACKAGE / "certify").glob("*.py")
                         if p.stem != "__init__")
RUNTIME_MODULES = SIM_MODULES + EXPORT_MODULES + IDENTIFY_MODULES + CERTIFY_MODULES + ["enuvo_gen.cli", "enuvo_gen.params", "enuvo_gen.errors",
                                                  "enuvo_gen.conventions", "enuvo_gen.c_names",
                                                  "enuvo_gen.design.lqr", "enuvo_gen.design.verdict",
                                                  "enuvo_gen.design_report", "enuvo_gen.design.supervisor"]

#: module file (relative to enuvo_gen/) -> the derive modules it may import. Every other module of
#: enuvo_gen imports no derive module at all.
DERIVE_DOORS = {
    "numbers.py": {f"{DERIVE}.model"},
    "report.py": {f"{DERIVE}.model", f"{DERIVE}.paper", f"{DERIVE}.verify"},
    "derive_cmd.py": {f"{DERIVE}.verify"},
} | {f"codegen/{p.name}": {f"{DERIVE}.model"} for p in (PACKAGE / "codegen").glob("*.py")}


def _is_derive(name):
    return name == DERIVE or name.startswith(DERIVE + ".")


def _loaded_after(imports):
    code = ("import sys\n" + "".join(f"import {m}\n" for m in imports)
            + "print(','.join(sorted(k for k in sys.modules if k.split('.')[0] in ('sympy', 'enuvo_gen', 'derive'))))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    return set(r.stdout.strip().split(","))


def _derive_imports(path):
    """[(module, at module top?)] of every import of a derive module in the file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    top = {id(node) for node in tree.body}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        found += [(n, id(node) in top) for n in names if _is_derive(n)]
    return found


#: Third-party packages the runtime modules use, imported once before the fork (they load none of the watched
#: packages, which the forking process checks), so each child pays only for enuvo_gen's own modules.
_PRELOADED = ("numpy", "scipy.linalg", "casadi", "jinja2", "jinja2.sandbox")

#: Runs in one fresh interpreter: preload, check nothing watched is loaded, then fork once per module; each
#: child imports its module into the pristine parent's state and reports the watched modules then loaded.
_FORKED = """
import json, os, sys
WATCHED = ("sympy", "enuvo_gen", "derive")
def watched():
    return sorted(k for k in sys.modules if k.split(".")[0] in WATCHED)
for name in sys.argv[1].split(","):
    __import__(name)
assert not watched(), watched()
out = {}
for module in sys.argv[2].split(","):
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        __import__(module)
        os.write(w, json.dumps(watched()).encode())
        os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        data = f.read()
    _, status = os.waitpid(pid, 0)
    out[module] = json.loads(data) if status == 0 and data else None
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def loaded_by_runtime_module():
    """{module: the sympy/enuvo_gen/derive modules loaded after importing it alone into a fresh interpreter
    (NumPy, SciPy, CasADi and Jinja2 already loaded; None if the import failed)}: one process that forks per
    module instead of a new interpreter each (the same set: the fork is taken before any watched import)."""
    import json

    r = subprocess.run([sys.executable, "-c", _FORKED, ",".join(_PRELOADED), ",".join(RUNTIME_MODULES)],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_the_forked_import_check_sees_a_sympy_import(loaded_by_runtime_module):
    """The forked check is not blind: the derive-side module it does not list loads SymPy in a child, and a
    runtime module's own loaded set names the module itself."""
    import json

    r = subprocess.run([sys.executable, "-c", _FORKED, ",".join(_PRELOADED), "enuvo_gen.numbers"],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert "sympy" in json.loads(r.stdout)["enuvo_gen.numbers"]
    assert "enuvo_gen.sim.simulate" in loaded_by_runtime_module["enuvo_gen.sim.simulate"]


@pytest.mark.parametrize("module", RUNTIME_MODULES)
def test_runtime_module_imports_no_sympy_or_derive(module, loaded_by_runtime_module):
    loaded = loaded_by_runtime_module[module]
    assert loaded is not None, f"importing {module} failed"
    loaded = set(loaded)
    assert module in loaded
    assert not {m for m in loaded if m.split(".")[0] in ("sympy", "derive") or _is_derive(m)}


def test_derive_never_imports_enuvo_gen():
    modules = [f"{DERIVE}.{p.stem}" for p in (ROOT / "derive").glob("*.py") if p.stem != "__init__"]
    loaded = _loaded_after(modules)
    assert f"{DERIVE}.model" in loaded
    assert not {m for m in loaded if m.startswith("enuvo_gen") and m != "enuvo_gen" and not _is_derive(m)}
    # the namespace package it is loaded through imports nothing of its own (only the standard library's sys and
    # resource, for its guard against cut bytecode under a file-size limit), and derive/ reaches nothing outside
    imported = [a.name for n in ast.walk(ast.parse((PACKAGE / "__init__.py").read_text()))
                if isinstance(n, ast.Import) for a in n.names]
    assert set(imported) <= {"sys", "resource"}
    assert not [n for n in ast.walk(ast.parse((PACKAGE / "__init__.py").read_text())) if isinstance(n, ast.ImportFrom)]
    for path in (ROOT / "derive").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom):
                assert node.level <= 1 and not (node.level == 0 and (node.module or "").startswith(("enuvo_gen", "derive"))), \
                    f"derive/{path.name}: import from {'.' * node.level}{node.module or ''}"
            elif isinstance(node, ast.Import):
                assert not any(a.name.startswith(("enuvo_gen", "derive")) for a in node.names), f"derive/{path.name}"


def test_no_top_level_derive_package_is_installed(tmp_path):
    """The wheel ships derive/ inside enuvo_gen only (pyproject.toml): outside the checkout, `import derive`
    finds nothing of ours, while enuvo_gen.derive is the checkout's derive/."""
    import tomllib

    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert "derive" not in config["packages"] and DERIVE in config["packages"]
    assert config["package-dir"][DERIVE] == "derive"
    code = ("import importlib.util, enuvo_gen.derive as d; s = importlib.util.find_spec('derive'); "
            "print(s.origin if s else None); print(d.__file__)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    top, ours = r.stdout.split()
    assert top == "None" or not top.startswith(str(ROOT)), top
    assert Path(ours).resolve() == (ROOT / "derive" / "__init__.py").resolve()


@pytest.mark.parametrize("rel", [str(p.relative_to(PACKAGE)) for p in OWN_FILES])
def test_enuvo_gen_reaches_derive_only_through_its_doors_at_module_top(rel):
    imports = _derive_imports(PACKAGE / rel)
    allowed = DERIVE_DOORS.get(rel, set())
    assert {name for name, _ in imports} <= allowed, f"{rel} may import only {sorted(allowed) or 'no derive module'}"
    assert all(at_top for _, at_top in imports), f"{rel}: derive imports belong at module top"


def test_the_door_check_can_fail(tmp_path):
    """The static check sees a hidden import inside a function."""
    path = tmp_path / "m.py"
    path.write_text("def f():\n    from enuvo_gen.derive.backstepping import x_1\n    return x_1\n")
    assert _derive_imports(path) == [("enuvo_gen.derive.backstepping", False)]


def _architecture_doc():
    return (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")


def test_equation_index_points_at_code_that_exists():
    """Every `derive/<file>.py:<name>` of docs/architecture.md names an attribute of that module."""
    import importlib
    import re

    refs = re.findall(r"`(derive/\w+\.py):([A-Za-z_][\w.]*)", _architecture_doc())
    assert len(refs) >= 20
    for path, dotted in refs:
        obj = importlib.import_module("enuvo_gen." + path[:-3].replace("/", "."))
        for part in dotted.split("."):
            fields = getattr(obj, "__dataclass_fields__", {})
            assert hasattr(obj, part) or part in fields, f"{path}:{dotted} does not exist"
            obj = getattr(obj, part, None)


def test_equation_index_names_every_verify_id():
    from enuvo_gen.derive.paper import printed_equations

    doc = _architecture_doc()
    missing = [e.id for e in printed_equations() if f"`{e.id}`" not in doc]
    assert not missing, f"docs/architecture.md does not say where these are: {missing}"


@pytest.mark.parametrize("module", ["enuvo_gen.conventions", "enuvo_gen.c_names"])
def test_convention_and_c_name_tables_load_neither_numpy_nor_casadi(module):
    """The command line builds its choices from them before any command runs."""
    code = f"import sys, {module}; print(sorted(m for m in ('numpy', 'casadi', 'sympy') if m in sys.modules))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr


def test_every_module_is_on_the_architecture_map():
    """Every module of derive/ and enuvo_gen/ appears on docs/architecture.md's map (its first code block) by
    its folder-qualified path (``derive/model.py``, ``sim/simulate.py``, ``codegen/c_sources.py``,
    ``enuvo_gen/cli.py``): a new module is added to the map with the commit that adds it."""
    doc = _architecture_doc()
    the_map = doc.split("```", 2)[1]
    modules = sorted(p for p in [*(ROOT / "derive").glob("*.py"), *OWN_FILES] if p.name != "__init__.py")
    assert len(modules) > 50
    missing = [str(p.relative_to(ROOT)) for p in modules if f"{p.parent.name}/{p.name}" not in the_map]
    assert not missing, f"docs/architecture.md's map does not show {missing}"


#: The export package's function-level imports of enuvo_gen, each for a reason: the derive side (SymPy) is
#: loaded only for a user's parameter file, so export-c of the shipped parameters starts without it.
_EXPORT_LATE_IMPORTS = {("pipeline.py", "load", "enuvo_gen.numbers"),
                        ("pipeline.py", "render_generated", "enuvo_gen.codegen.generate")}


def _export_imports():
    """[(file, enclosing function or None, imported enuvo_gen module, the names it imports)] of every import in
    enuvo_gen/export/ (type-only ones included), relative imports resolved."""
    found = []
    for path in sorted((PACKAGE / "export").glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))

        def visit(node, function):
            for child in ast.iter_child_nodes(node):
                inner = child.name if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)) else function
                if isinstance(child, ast.ImportFrom) and (child.level or (child.module or "").startswith("enuvo_gen")):
                    base = ["enuvo_gen", "export"][:3 - child.level] if child.level else []
                    module = ".".join(base + ([child.module] if child.module else []))
                    found.append((path.name, function, module, tuple(a.name for a in child.names)))
                visit(child, inner)
        visit(tree, None)
    return found


def test_the_export_package_imports_at_module_top_and_has_no_circle():
    """enuvo_gen/export/ imports the project at module top (but the derive-side imports named above), and its
    modules form no circle, type-only imports included (each points down: config, context, the parts, gate,
    modes, pipeline)."""
    imports = _export_imports()
    late = {(f, fn, m) for f, fn, m, _ in imports if fn is not None}
    assert late == _EXPORT_LATE_IMPORTS, late
    own = {p.stem for p in (PACKAGE / "export").glob("*.py")} - {"__init__"}
    graph = {m: set() for m in own}
    for f, _, module, names in imports:
        # from .x import y names module x; from . import x names module x too
        targets = [module] + [f"{module}.{n}" for n in names]
        for t in targets:
            stem = t.removeprefix("enuvo_gen.export.").split(".")[0] if t.startswith("enuvo_gen.export.") else None
            if stem in own and stem != f[:-3]:
                graph[f[:-3]].add(stem)
    # the graph is read (not empty): the pipeline sits on modes, and is the top of the package (its command,
    # export_cmd.py, sits above export/ and certify/)
    assert graph["pipeline"] >= {"modes", "context", "config"}
    assert {m for m, deps in graph.items() if "pipeline" in deps} == set()
    def reachable(m):
        seen, todo = set(), list(graph[m])
        while todo:
            n = todo.pop()
            if n not in seen:
                seen.add(n)
                todo += graph[n]
        return seen
    cycles = sorted(m for m in own if m in reachable(m))      # each module on a circle
    assert not cycles, cycles


def _function_level_project_imports(root):
    """{(file relative to root, imported enuvo_gen module)} of every import of the project inside a function (the
    structure tool's count: a late import hides an arrow of the house, and can close a circle)."""
    found = set()
    files = [p for p in (root / "enuvo_gen").rglob("*.py") if not any(q.is_symlink() for q in [p, *p.parents])]
    for path in sorted(files + sorted((root / "derive").glob("*.py"))):
        rel = path.relative_to(root).as_posix()
        parts = ["enuvo_gen", *rel[:-3].split("/")]     # derive/ is installed as enuvo_gen.derive
        parts = parts[1:] if rel.startswith("enuvo_gen/") else parts
        package = parts if path.name == "__init__.py" else parts[:-1]
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for fn in ast.walk(tree):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(fn):
                if isinstance(node, ast.Import):
                    found |= {(rel, a.name) for a in node.names if a.name.split(".")[0] == "enuvo_gen"}
                elif isinstance(node, ast.ImportFrom):
                    base = package[:len(package) - node.level + 1] if node.level else []
                    module = ".".join(base + ([node.module] if node.module else []))
                    if module.split(".")[0] == "enuvo_gen":
                        found.add((rel, module))
    return found


#: The function-level project imports that remain (issue 30 item 7: each defers SymPy, CasADi or Jinja2, said beside it;
#: this list only shrinks).
FUNCTION_IMPORTS_FILE = ROOT / "tests" / "data" / "function_level_imports.txt"


def _listed_function_imports():
    lines = FUNCTION_IMPORTS_FILE.read_text(encoding="utf-8").splitlines()
    return {tuple(line.split(": ", 1)) for line in lines if line and not line.startswith("#")}


def test_no_new_function_level_import_of_the_project():
    """A new import of enuvo_gen inside a function fails (put it at module top, or move the code where it
    belongs); one that is gone must leave the list too, so that the list only shrinks."""
    found = _function_level_project_imports(ROOT)
    listed = _listed_function_imports()
    assert not found - listed, f"new function-level imports (at module top instead): {sorted(found - listed)}"
    assert not listed - found, f"gone, remove from {FUNCTION_IMPORTS_FILE.name}: {sorted(listed - found)}"


def test_the_function_import_check_sees_one(tmp_path):
    """The check is not blind: a function-level relative import in a package two deep is found, resolved."""
    (tmp_path / "enuvo_gen" / "sim").mkdir(parents=True)
    (tmp_path / "derive").mkdir()
    (tmp_path / "enuvo_gen" / "sim" / "x.py").write_text("import os\n\ndef f():\n    from ..design import lqr\n")
    (tmp_path / "derive" / "y.py").write_text("def g():\n    from .model import Model\n")
    assert _function_level_project_imports(tmp_path) == {("enuvo_gen/sim/x.py", "enuvo_gen.design"),
                                                          ("derive/y.py", "enuvo_gen.derive.model")}


@functools.cache
def _tree(path):
    """The parsed module at ``path`` (once per process: three checks below read every module)."""
    return ast.parse(path.read_text(encoding="utf-8"))


def _project_modules(root):
    """{dotted module name: path} of enuvo_gen/ (links excluded) and derive/ (as enuvo_gen.derive)."""
    mods = {}
    files = [p for p in (root / "enuvo_gen").rglob("*.py") if not any(q.is_symlink() for q in [p, *p.parents])]
    for path in sorted(files + sorted((root / "derive").glob("*.py"))):
        rel = path.relative_to(root).with_suffix("").parts
        parts = ["enuvo_gen", "derive", *rel[1:]] if rel[0] == "derive" else list(rel)
        mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return mods


def _project_import_graph(root):
    """{module: the project modules it imports}, every import counted: at module top, inside functions and under
    TYPE_CHECKING (``from x import y`` names module x.y when that is a module, else x; a name that is no module
    is walked up to the package that holds it)."""
    mods = _project_modules(root)
    graph = {name: set() for name in mods}
    for name, path in mods.items():
        package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
        for node in ast.walk(_tree(path)):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = package[:len(package) - node.level + 1] if node.level else []
                module = ".".join(base + ([node.module] if node.module else []))
                targets = [f"{module}.{a.name}" if f"{module}.{a.name}" in mods else module for a in node.names]
            else:
                continue
            for t in targets:
                while t and t not in mods:
                    t = t.rpartition(".")[0]
                if t and t != name:
                    graph[name].add(t)
    return graph


def _package_of(module):
    """The house's rooms: enuvo_gen.<first part> (a subpackage, or a top-level module)."""
    return ".".join(module.split(".")[:2])


def _package_graph(graph):
    out = {}
    for a, targets in graph.items():
        out.setdefault(_package_of(a), set())
        out[_package_of(a)] |= {_package_of(b) for b in targets if _package_of(b) != _package_of(a)}
    return out


def _circles(graph):
    """The strongly connected components of more than one node (Tarjan, iterative)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph.get(start, ()))))]
        index[start] = low[start] = counter[0]
        counter[0] += 1
        stack.append(start)
        on.add(start)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = set()
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.add(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def test_the_house_has_no_circle_between_packages_from_the_codes_own_imports():
    """Issue 30, item 7: collapsed to its packages (enuvo_gen.<first part>), the import graph has no circle, every
    import counted (module top, inside functions, type-only); no module circle either. sim/ sits below design/
    (it imports no design module: a design is judged by simulating it; the records both read, DiscreteLaw and the
    supervisor's, are sim/'s), and io/ below everything (it imports only errors and the package's version)."""
    graph = _project_import_graph(ROOT)
    packages = _package_graph(graph)
    assert len(packages) > 20 and packages["enuvo_gen.design"] >= {"enuvo_gen.sim", "enuvo_gen.io"}   # read
    assert not _circles(packages), _circles(packages)
    assert not _circles(graph), _circles(graph)
    assert "enuvo_gen.design" not in packages["enuvo_gen.sim"], sorted(
        (a, b) for a, bs in graph.items() if a.startswith("enuvo_gen.sim") for b in bs if b.startswith("enuvo_gen.design"))
    assert packages["enuvo_gen.io"] <= {"enuvo_gen.errors", "enuvo_gen"}, packages["enuvo_gen.io"]


def test_the_circle_check_sees_one(tmp_path):
    """The check is not blind: a type-only import that closes a circle through a function-level one is found."""
    (tmp_path / "enuvo_gen" / "sim").mkdir(parents=True)
    (tmp_path / "enuvo_gen" / "design").mkdir()
    (tmp_path / "derive").mkdir()
    for pkg in ("enuvo_gen", "enuvo_gen/sim", "enuvo_gen/design"):
        (tmp_path / pkg / "__init__.py").write_text("")
    (tmp_path / "enuvo_gen" / "sim" / "run.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from ..design.law import Law\n")
    (tmp_path / "enuvo_gen" / "design" / "law.py").write_text("def f():\n    from ..sim import run\n")
    packages = _package_graph(_project_import_graph(tmp_path))
    assert _circles(packages) == [["enuvo_gen.design", "enuvo_gen.sim"]]


#: What a late import of the project may stand for: a heavy third-party module behind it.
_HEAVY = ("SymPy", "CasADi", "Jinja2")


def test_every_function_level_project_import_says_which_heavy_module_it_defers():
    """The function-level imports of the project that remain (tests/data/function_level_imports.txt) each defer a
    heavy third-party module the project module loads at its top (SymPy, CasADi, Jinja2), and say so beside the
    import (on its line or the comment line just above)."""
    missing = []
    for path in sorted((ROOT / "enuvo_gen").rglob("*.py")):
        if any(q.is_symlink() for q in [path, *path.parents]):
            continue
        found = _function_level_project_imports_of(path)
        lines = path.read_text(encoding="utf-8").splitlines() if found else []
        for lineno in found:
            said = lines[lineno - 1] + (lines[lineno - 2] if lines[lineno - 2].strip().startswith("#") else "")
            if not any(name in said for name in _HEAVY):
                missing.append(f"{path.relative_to(ROOT)}:{lineno}")
    assert not missing, missing


def _function_level_project_imports_of(path):
    """Line numbers of the project imports inside functions of ``path`` (relative ones and enuvo_gen ones)."""
    out = set()

    def visit(node, inside):
        for child in ast.iter_child_nodes(node):
            if inside and isinstance(child, ast.ImportFrom) and (child.level or (child.module or "").startswith("enuvo_gen")):
                out.add(child.lineno)
            elif inside and isinstance(child, ast.Import) and any(a.name.startswith("enuvo_gen") for a in child.names):
                out.add(child.lineno)
            visit(child, inside or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))
    visit(_tree(path), False)
    return sorted(out)
