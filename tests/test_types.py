"""mypy is clean on the typed half (the modules [tool.mypy] in pyproject.toml lists), if mypy is installed."""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_mypy_is_clean_on_the_derive_codegen_report_half():
    pytest.importorskip("mypy")
    r = subprocess.run([sys.executable, "-m", "mypy"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Success" in r.stdout


def test_mypy_config_lists_modules_that_exist():
    import tomllib

    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["mypy"]
    for path in config["files"]:
        assert (ROOT / path).exists(), path
    for override in config.get("overrides", []):
        for module in override["module"]:
            rel = module.removesuffix(".*").replace(".", "/")
            assert (ROOT / rel).is_dir() or (ROOT / f"{rel}.py").is_file(), module


def _public_functions_without_hints(path):
    """(line, name) of every public function or method of the module (not nested in a function) that lacks
    a return annotation or an annotation on a parameter (self/cls aside)."""
    import ast

    tree = ast.parse(path.read_text(encoding="utf-8"))
    missing = []

    def visit(body, in_class):
        for node in body:
            if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
                visit(node.body, True)
            elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                public = not node.name.startswith("_") or node.name in ("__init__", "__call__", "__post_init__")
                if not public:
                    continue
                args = node.args.posonlyargs + node.args.args + node.args.kwonlyargs
                if in_class and args and args[0].arg in ("self", "cls"):
                    args = args[1:]
                if node.returns is None or any(a.annotation is None for a in args):
                    missing.append((node.lineno, node.name))
    visit(tree.body, False)
    return missing


def test_every_public_function_of_enuvo_gen_has_type_hints():
    found = {str(p.relative_to(ROOT)): _public_functions_without_hints(p)
             for p in sorted((ROOT / "enuvo_gen").rglob("*.py")) if "generated" not in p.parts}
    assert {k: v for k, v in found.items() if v} == {}
