"""The real-floor plant's generated C and CasADi (beyond the paper, docs/floor.md) against its symbolic form.

The committed generated/c*/enuvo_floor.c is compiled and called through ctypes, the committed
generated/casadi/floor_*.casadi loaded with CasADi, and both compared with lambdify of the derived
expressions (derive/floor.py and derive/floor_imu.py through codegen/specs.py:build_floor_specs) at seeded
random points on slopes, offsets and frictions well beyond the default ones; the golden test
(test_codegen_generate) keeps the committed files equal to a fresh generation. Two checks do not go through
the floor's own derivation: with the new terms zero the floor C equals the paper plant's generated C
(enuvo_model.c, derived separately in derive/lagrangian.py), and at rest the accelerometer reads g upwards.
"""
import ctypes
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from codegen_helpers import CTypesFunction, compile_c, lambdified, rel_err
from enuvo_gen.codegen.c_context import FLOOR_FUNCTIONS
from enuvo_gen.derive.paper import PRINTED_PLANT

pytestmark = pytest.mark.needs_cc

#: The committed generated/ of this checkout.
GENERATED = Path(__file__).resolve().parent.parent / "generated"
RTOL = {"double": 1e-12, "float": 1e-5}
FOLDER = {"double": "c", "float": "c_float"}
#: The paper's plant vector, in PLANT_PARAMETERS' order (p[10] is g).
PAPER_P = np.array(list(PRINTED_PLANT.values()))


@pytest.fixture(scope="module")
def specs():
    from enuvo_gen.codegen.specs import build_floor_specs

    out = {s.name: s for s in build_floor_specs()}
    assert tuple(out) == FLOOR_FUNCTIONS
    return out


def _floor_library(precision, with_model=False):
    """The committed enuvo_floor.c of ``precision`` (``with_model``: and enuvo_model.c) compiled with -Werror."""
    names = ("enuvo_floor.c", "enuvo_floor.h") + (("enuvo_model.c", "enuvo_model.h") if with_model else ())
    sources = {name: (GENERATED / FOLDER[precision] / name).read_bytes() for name in names}
    return ctypes.CDLL(str(compile_c(sources, precision, name="floor_model" if with_model else "floor")))


def _sample(port, rng):
    """A value for an input port by its meaning: states and currents of a balancing robot, the paper's plant
    +-20 %, slopes to +-10 deg, offsets to +-5 deg, Coulomb friction to 5x the default and its smoothing from
    0.01 to 1 rad/s, accelerations of a recovery, a mount point on the body and biases to 2x the datasheet's."""
    if port.name == "x":
        return rng.uniform([-0.6, -5, -50, -60], [0.6, 5, 50, 60])
    if port.name == "u":
        return rng.uniform(-2, 2)
    if port.name == "p":
        return PAPER_P * rng.uniform(0.8, 1.2, PAPER_P.size)
    if port.name == "p_floor":
        return np.array([rng.uniform(-1, 1) * math.radians(10), rng.uniform(-1, 1) * math.radians(5),
                         rng.uniform(0, 5e-3), 10 ** rng.uniform(-2, 0)])
    if port.name == "qdd":
        return rng.uniform(-200, 200, 2)
    if port.name == "imu":
        return rng.uniform([-0.1, -0.03, -1, -1], [0.2, 0.03, 1, 1])
    raise AssertionError(f"no sample rule for the port {port.name}")


@pytest.mark.parametrize("precision", ["double", "float"])
@pytest.mark.parametrize("name", FLOOR_FUNCTIONS)
def test_generated_c_matches_the_symbolic_floor_functions(specs, name, precision):
    spec = specs[name]
    c_fn = CTypesFunction(_floor_library(precision), f"enuvo_{name}", spec, precision)
    ref = lambdified(spec)
    worst, rng = 0.0, np.random.default_rng(2027)
    for _ in range(200):
        values = [_sample(port, rng) for port in spec.inputs]
        if precision == "float":   # compare the arithmetic, not the rounding of the inputs
            values = [np.asarray(v, dtype=np.float32).astype(np.float64) for v in values]
        (c_out,), (s_out,) = c_fn(*values), ref(*values)
        assert np.all(np.isfinite(s_out))
        worst = max(worst, rel_err(c_out, s_out))
    assert worst <= RTOL[precision], f"{name} ({precision}): worst relative error {worst:.3g}"


@pytest.mark.parametrize("name", FLOOR_FUNCTIONS)
def test_generated_casadi_matches_the_symbolic_floor_functions(specs, name):
    import casadi as ca

    spec = specs[name]
    f = ca.Function.load(str(GENERATED / "casadi" / f"{name}.casadi"))
    assert [f.name_in(k) for k in range(f.n_in())] == [port.name for port in spec.inputs]
    ref = lambdified(spec)
    rng = np.random.default_rng(11)
    for _ in range(100):
        values = [_sample(port, rng) for port in spec.inputs]
        (s_out,) = ref(*values)
        c_out = np.asarray(f(*values), dtype=float).ravel()
        assert rel_err(c_out, s_out) <= 1e-12


@pytest.mark.parametrize("precision", ["double", "float"])
def test_floor_c_without_the_new_terms_is_the_paper_plants_c(specs, precision):
    """An independent path: alpha = beta = tau_c = 0 in the floor C gives the paper plant's generated
    enuvo_plant_ode_p (derive/lagrangian.py's derivation, verified against the print), at random states and
    plants; and a slope alone changes it (the comparison sees the floor terms)."""
    lib = _floor_library(precision, with_model=True)
    floor = CTypesFunction(lib, "enuvo_floor_plant_ode", specs["floor_plant_ode"], precision)
    # the paper's C takes (x, u, p) -> xdot: the floor spec's ports without p_floor (CTypesFunction reads only them)
    paper_spec = SimpleNamespace(inputs=specs["floor_plant_ode"].inputs[:3], outputs=specs["floor_plant_ode"].outputs)
    paper = CTypesFunction(lib, "enuvo_plant_ode_p", paper_spec, precision)
    rng, worst = np.random.default_rng(5), 0.0
    for _ in range(100):
        x, u, p = (_sample(port, rng) for port in specs["floor_plant_ode"].inputs[:3])
        (ideal,) = paper(x, u, p)
        (level,) = floor(x, u, p, np.array([0.0, 0.0, 0.0, 0.05]))
        (sloped,) = floor(x, u, p, np.array([math.radians(2), 0.0, 0.0, 0.05]))
        worst = max(worst, rel_err(level, ideal))
        assert rel_err(sloped, ideal) > 1e-4
    assert worst <= RTOL[precision], f"worst relative error {worst:.3g}"


def test_the_coulomb_term_reaches_the_c(specs):
    """Not vacuous: the C's phi'' changes with tau_c at a wheel speed, by the derived amount's sign (friction
    slows the wheel)."""
    c_fn = CTypesFunction(_floor_library("double"), "enuvo_floor_plant_ode", specs["floor_plant_ode"], "double")
    x = np.array([0.0, 0.0, 0.0, 5.0])
    (free,) = c_fn(x, 0.0, PAPER_P, np.array([0.0, 0.0, 0.0, 0.05]))
    (braked,) = c_fn(x, 0.0, PAPER_P, np.array([0.0, 0.0, 1e-3, 0.05]))
    assert braked[3] < free[3] - 0.1


def test_the_accelerometer_c_reads_g_upwards_at_rest(specs):
    """At rest on any slope, tilt and mount point the C accelerometer reads (-g sin theta, g cos theta) plus its
    biases (the specific force of a body at rest), whose atan2 is the tilt."""
    c_fn = CTypesFunction(_floor_library("double"), "enuvo_floor_accelerometer", specs["floor_accelerometer"],
                          "double")
    g = PAPER_P[10]
    for theta, alpha in ((0.3, 0.0), (-0.2, math.radians(5)), (0.05, math.radians(-8))):
        x = np.array([theta, 0.0, 1.7, 0.0])
        (y,) = c_fn(x, np.zeros(2), PAPER_P, np.array([alpha, 0.02, 1e-3, 0.05]), np.array([0.07, 0.01, 0.0, 0.0]))
        assert np.allclose(y, [-g * math.sin(theta), g * math.cos(theta)], rtol=0, atol=1e-12)
        assert math.atan2(-y[0], y[1]) == pytest.approx(theta, abs=1e-12)
        (biased,) = c_fn(x, np.zeros(2), PAPER_P, np.array([alpha, 0.0, 0.0, 0.05]), np.array([0.07, 0.01, 0.3, -0.2]))
        assert np.allclose(biased - y, [0.3, -0.2], atol=1e-12)
