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
    for override in config["overrides"]:
        for module in override["module"]:
            rel = module.removesuffix(".*").replace(".", "/")
            assert (ROOT / rel).is_dir() or (ROOT / f"{rel}.py").is_file(), module
