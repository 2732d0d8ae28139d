"""Data flows one way: the runtime half never imports SymPy or derive/, derive/ never imports enuvo_gen."""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SIM_MODULES = sorted(f"enuvo_gen.sim.{p.stem}" for p in (ROOT / "enuvo_gen" / "sim").glob("*.py")
                     if p.stem != "__init__")


def _loaded_after(imports):
    code = ("import sys\n" + "".join(f"import {m}\n" for m in imports)
            + "print(','.join(sorted(k for k in sys.modules if k.split('.')[0] in ('sympy', 'derive', 'enuvo_gen'))))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    return set(r.stdout.strip().split(","))


@pytest.mark.parametrize("module", SIM_MODULES)
def test_runtime_module_imports_no_sympy_or_derive(module):
    loaded = _loaded_after([module])
    assert module in loaded
    assert not {m for m in loaded if m.split(".")[0] in ("sympy", "derive")}


def test_derive_never_imports_enuvo_gen():
    modules = [f"derive.{p.stem}" for p in (ROOT / "derive").glob("*.py") if p.stem != "__init__"]
    loaded = _loaded_after(modules)
    assert "derive.model" in loaded
    assert not {m for m in loaded if m.startswith("enuvo_gen")}
