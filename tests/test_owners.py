"""Issue 30, item 4: one name and one owner for each quantity (docs/architecture.md, "One place per decision").

The control rate's and the current limit's defaults and ranges are rows of ``[hardware]`` (``enuvo_gen/hardware.py``);
the substeps and the run length of the verdicts, the gate and the C example are ``design/verdict.py``'s; the
10-minute gate's length is ``design/lqg.py``'s; the fall angle is ``sim/plant.py``'s. Everything else imports
them. The scan fails when a second module-level definition of an owned name comes back, or when a module types
one of the owned values in again (a ``1000.0`` Hz default, a ``1.0`` A default, the fall angle as ``pi / 2``).
"""
import ast
import math
from pathlib import Path

import pytest

from enuvo_gen import hardware
from enuvo_gen.design import lqg, verdict
from enuvo_gen.sim import plant

PACKAGE = Path(__file__).resolve().parent.parent / "enuvo_gen"
FILES = sorted(p for p in PACKAGE.rglob("*.py") if p.relative_to(PACKAGE).parts[0] not in
               ("derive", "generated", "templates"))

#: owned name -> its one owner (a path relative to enuvo_gen/).
OWNERS = {
    "DEFAULT_RATE": "hardware.py", "RATE_RANGE": "hardware.py", "RATE_MAX_HZ": "hardware.py",
    "DEFAULT_CURRENT_LIMIT": "hardware.py", "CURRENT_LIMIT_RANGE": "hardware.py",
    "SUBSTEPS": "design/verdict.py", "DURATION_S": "design/verdict.py",
    "GATE_DURATION_S": "design/lqg.py",
    "FALL_ANGLE": "sim/plant.py", "FALL_DEG": None,
}
#: (module, name) pairs that use an owned name for a quantity of their own; each says which.
DISTINCT = {
    ("design/friction.py", "DURATION_S"): "the friction measurement's 300 s run (issue 27), not the verdicts' 10 s",
}
#: modules whose equal-valued literal is a quantity of its own; each says which.
DISTINCT_VALUES = {
    "identify/simulate.py": "the simulated identification bench's log rate (a bench setting, not the control rate)",
}


def _module_assignments(path):
    for node in ast.parse(path.read_text()).body:
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        for t in targets:
            if isinstance(t, ast.Name):
                yield t.id, node.lineno


def _where(path):
    return path.relative_to(PACKAGE).as_posix()


def test_owned_names_are_defined_once():
    found = {}
    for path in FILES:
        for name, line in _module_assignments(path):
            if name in OWNERS and (_where(path), name) not in DISTINCT:
                found.setdefault(name, []).append(f"{_where(path)}:{line}")
    wrong = {name: places for name, places in found.items()
             if OWNERS[name] is None or places != [f"{OWNERS[name]}:{places[0].split(':')[1]}"]}
    assert not wrong, f"owned names defined outside their owner (import them from it instead): {wrong}"


def test_distinct_uses_still_exist():
    for (where, name) in DISTINCT:
        assert name in dict(_module_assignments(PACKAGE / where)), f"{where} no longer defines {name}: drop it here"


def _is_pi(node):
    return (isinstance(node, ast.Attribute) and node.attr == "pi") or (isinstance(node, ast.Name) and node.id == "pi")


def _number(node, value):
    return isinstance(node, ast.Constant) and type(node.value) in (int, float) and node.value == value


def _retyped(path):
    """(line, what) of the owned values typed in again: pi / 2, a 1000 Hz rate, a 1 A current limit, 10 substeps."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div) and _is_pi(node.left) and _number(node.right, 2):
            yield node.lineno, "the fall angle as pi / 2 (sim/plant.FALL_ANGLE)"
        defaults = []
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            args = node.args.args[len(node.args.args) - len(node.args.defaults):] + node.args.kwonlyargs
            defaults = list(zip(args, node.args.defaults + [d for d in node.args.kw_defaults if d is not None]))
            defaults = [(a.arg, d) for a, d in defaults]
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.value is not None:
            defaults = [(node.target.id, node.value)]
        elif isinstance(node, ast.Call):
            defaults = [(k.arg, k.value) for k in node.keywords if k.arg in ("default", "rate", "u_max", "u_limit")]
        for name, value in defaults:
            if name in ("rate", "default") and _number(value, 1000.0):
                yield value.lineno, f"a {name} of 1000 (hardware.DEFAULT_RATE)"
            if name in ("u_max", "u_limit", "current_limit", "saturation") and _number(value, 1.0):
                yield value.lineno, f"a {name} of 1 A (hardware.DEFAULT_CURRENT_LIMIT)"


@pytest.mark.parametrize("path", FILES, ids=_where)
def test_owned_values_are_not_retyped(path):
    if _where(path) in ("hardware.py", "sim/plant.py") or _where(path) in DISTINCT_VALUES:
        return
    assert not list(_retyped(path)), f"{_where(path)} types an owned value in again: {list(_retyped(path))}"


def test_the_owners_values():
    """The values the exports were built with (a change here changes every export: state it in the commit)."""
    assert (hardware.DEFAULT_RATE, hardware.DEFAULT_CURRENT_LIMIT) == (1000.0, 1.0)
    assert hardware.RATE_RANGE == (10.0, hardware.RATE_MAX_HZ)
    assert (verdict.SUBSTEPS, verdict.DURATION_S, lqg.GATE_DURATION_S) == (10, 10.0, 600.0)
    assert plant.FALL_ANGLE == math.pi / 2
