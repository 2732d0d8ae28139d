"""The real-floor plant's generated C and CasADi (beyond the paper, docs/floor.md) against its symbolic ODE.

The committed generated/c*/enuvo_floor.c is compiled and called through ctypes, the committed
generated/casadi/floor_plant_ode.casadi loaded with CasADi, and both compared with lambdify of the derived
expression (derive/floor.py through codegen/specs.py:build_floor_specs) at seeded random points on slopes,
offsets and frictions well beyond the default ones; the golden test (test_codegen_generate) keeps the
committed files equal to a fresh generation.
"""
import ctypes
import math
from pathlib import Path

import numpy as np
import pytest

from codegen_helpers import CTypesFunction, compile_c, lambdified, rel_err
from enuvo_gen.codegen.c_context import FLOOR_FUNCTIONS
from enuvo_gen.derive.paper import PRINTED_PLANT

pytestmark = pytest.mark.needs_cc

#: The committed generated/ of this checkout.
GENERATED = Path(__file__).resolve().parent.parent / "generated"
RTOL = {"double": 1e-12, "float": 1e-5}


@pytest.fixture(scope="module")
def spec():
    from enuvo_gen.codegen.specs import build_floor_specs

    (floor_ode,) = build_floor_specs()
    assert FLOOR_FUNCTIONS == (floor_ode.name,)
    return floor_ode


def _generated(rel):
    return GENERATED / rel


def _samples(rng, count=200):
    """(x, u, p, p_floor): states and currents of a balancing robot, the paper's plant +-20 %, slopes to +-10 deg,
    offsets to +-5 deg, Coulomb friction to 5x the default and its smoothing from 0.01 to 1 rad/s."""
    paper = np.array(list(PRINTED_PLANT.values()))
    for _ in range(count):
        x = rng.uniform([-0.6, -5, -50, -60], [0.6, 5, 50, 60])
        u = rng.uniform(-2, 2)
        p = paper * rng.uniform(0.8, 1.2, paper.size)
        p_floor = [rng.uniform(-1, 1) * math.radians(10), rng.uniform(-1, 1) * math.radians(5),
                   rng.uniform(0, 5e-3), 10 ** rng.uniform(-2, 0)]
        yield x, u, p, np.array(p_floor)


@pytest.mark.parametrize("precision", ["double", "float"])
def test_generated_c_matches_the_symbolic_floor_ode(spec, precision):
    folder = "c" if precision == "double" else "c_float"
    sources = {name: _generated(f"{folder}/{name}").read_bytes() for name in ("enuvo_floor.c", "enuvo_floor.h")}
    lib = ctypes.CDLL(str(compile_c(sources, precision, name="floor")))
    c_fn = CTypesFunction(lib, "enuvo_floor_plant_ode", spec, precision)
    ref = lambdified(spec)
    worst, rng = 0.0, np.random.default_rng(2027)
    for values in _samples(rng):
        if precision == "float":   # compare the arithmetic, not the rounding of the inputs
            values = tuple(np.asarray(v, dtype=np.float32).astype(np.float64) for v in values)
        (c_out,), (s_out,) = c_fn(*values), ref(*values)
        assert np.all(np.isfinite(s_out))
        worst = max(worst, rel_err(c_out, s_out))
    assert worst <= RTOL[precision], f"worst relative error {worst:.3g}"


def test_generated_casadi_matches_the_symbolic_floor_ode(spec):
    import casadi as ca

    f = ca.Function.load(str(_generated("casadi/floor_plant_ode.casadi")))
    assert [f.name_in(k) for k in range(f.n_in())] == ["x", "u", "p", "p_floor"]
    ref = lambdified(spec)
    for values in _samples(np.random.default_rng(11), 100):
        (s_out,) = ref(*values)
        c_out = np.asarray(f(*values), dtype=float).ravel()
        assert rel_err(c_out, s_out) <= 1e-12


def test_the_coulomb_term_reaches_the_c(spec):
    """Not vacuous: the C's phi'' changes with tau_c at a wheel speed, by the derived amount's sign (friction
    slows the wheel)."""
    sources = {name: _generated(f"c/{name}").read_bytes() for name in ("enuvo_floor.c", "enuvo_floor.h")}
    lib = ctypes.CDLL(str(compile_c(sources, "double", name="floor")))
    c_fn = CTypesFunction(lib, "enuvo_floor_plant_ode", spec, "double")
    x, p = np.array([0.0, 0.0, 0.0, 5.0]), np.array(list(PRINTED_PLANT.values()))
    (free,) = c_fn(x, 0.0, p, np.array([0.0, 0.0, 0.0, 0.05]))
    (braked,) = c_fn(x, 0.0, p, np.array([0.0, 0.0, 1e-3, 0.05]))
    assert braked[3] < free[3] - 0.1
