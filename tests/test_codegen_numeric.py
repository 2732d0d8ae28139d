"""The generated C agrees with CasADi and SymPy (three ways), and the controller step keeps its rule."""
import ctypes
import json
import math
from functools import lru_cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from codegen_helpers import (CTypesFunction, bind_controller, casadi_eval,
                             lambdified, library, rel_err)
from enuvo_gen.derive.model import build_model
from enuvo_gen.c_names import STATUS_CODES, c_name, mode_constant
from enuvo_gen.codegen.c_context import FLOOR_FUNCTIONS, MODEL_FUNCTIONS, MOTOR_FUNCTIONS
from enuvo_gen.codegen.generate import DEFAULT_OUT, render_c
from enuvo_gen.codegen.specs import build_specs
from enuvo_gen.params import load_parameters

#: Every test here compiles C (the generated or exported controller) with the host compiler.
pytestmark = pytest.mark.needs_cc

RTOL = {"double": 1e-12, "float": 1e-5}
PRECISIONS = ("double", "float")
STATUS = {name: value for name, value, _ in STATUS_CODES}
#: The conventions as the committed generated/ records them (the golden test keeps it fresh).
CONVENTIONS = json.loads((DEFAULT_OUT / "controller_config.json").read_text())
#: mode -> C enum value, in the order derive decides (derive/controller.py:MODE_ENUM).
MODES = {mode: value for value, mode in enumerate(CONVENTIONS["mode_enum"])}
CONTROLLERS = tuple(f"controller_{mode}" for mode in MODES)
SIZES = CONVENTIONS["sizes"]


@pytest.fixture(scope="session")
def specs(derived_model):
    return {s.name: s for s in build_specs(derived_model)}


@lru_cache(maxsize=1)
def _rendered():
    """The C sources and controller_config.json of a generation at the paper's parameters: what these tests
    compile and read (render_c, not render_all: the derivation report's verification is test_verify's and the
    golden test's, and costs seconds per worker)."""
    from enuvo_gen.codegen.controller_config import controller_config_json

    files = render_c()
    files["controller_config.json"] = controller_config_json(build_model(), load_parameters())
    return files


@pytest.fixture(scope="session")
def rendered_sources():
    return _rendered()


@pytest.fixture(scope="session")
def config_json(rendered_sources):
    return json.loads(rendered_sources["controller_config.json"])


@pytest.fixture(scope="session", params=PRECISIONS)
def precision(request):
    return request.param


@pytest.fixture(scope="session")
def c_library(rendered_sources, precision):
    """The rendered C of one precision, compiled with -Werror (float: also -Wdouble-promotion
    -Wconversion) into a shared library."""
    return library(rendered_sources, precision)


@lru_cache(maxsize=1)
def _nominal_p():
    """The shipped paper.toml's plant vector, read once (every sample of a parameter port scales it)."""
    return np.array(load_parameters().plant_vector())


def _sample(port, rng, config_json):
    """A random value for an input port, by its meaning."""
    n = port.size
    if port.name == "p":
        return _nominal_p() * rng.uniform(0.5, 2.0, n)
    if port.name == "x" and n == 4:
        return np.array([rng.uniform(-1.4, 1.4), rng.uniform(-8, 8), rng.uniform(-50, 50), rng.uniform(-40, 40)])
    if port.name == "y" and n == 4:
        return np.array([rng.uniform(-1.4, 1.4), rng.uniform(-50, 50), rng.uniform(-8, 8), rng.uniform(-40, 40)])
    if port.name == "gains" and n == SIZES["gains"]:
        g = np.array(config_json["modes"]["bs_est"]["gains"]) * rng.uniform(0.5, 2.0, n)
        return g * np.where(rng.uniform(size=n) < 0.2, -1.0, 1.0)
    if port.name == "s" and n == SIZES["controller_state"]:
        return rng.uniform(-1, 1, n) * np.array([1, 5, 0.1, 1, 1.4, 8, 1, 50, 40, 1])
    if port.name == "theta":
        return rng.uniform(-1.4, 1.4, n)
    if port.name == "drive":      # i, R_m [ohm], k_e [V s/rad], V_s [V] of a voltage-mode driver
        return np.array([rng.uniform(1, 100), rng.uniform(0.1, 20), rng.uniform(1e-4, 0.1), rng.uniform(1, 24)])
    return rng.uniform(-3, 3, n)


def _c_name(spec):
    has_p = any(port.name == "p" for port in spec.inputs)
    return c_name("function", spec.name) + ("_p" if has_p else "")


@pytest.mark.parametrize("name", MODEL_FUNCTIONS + MOTOR_FUNCTIONS + CONTROLLERS)
def test_three_way_agreement_c_casadi_sympy(name, specs, c_library, precision, config_json):
    """C (ctypes) vs CasADi vs lambdify at 300 seeded random inputs and parameter sets."""
    spec = specs[name]
    c_fn = CTypesFunction(c_library, _c_name(spec), spec, precision)
    ref = lambdified(spec)
    rng = np.random.default_rng(20240611)
    worst = 0.0
    for _ in range(300):
        values = [_sample(port, rng, config_json) for port in spec.inputs]
        if precision == "float":  # compare arithmetic, not the rounding of the inputs
            values = [v.astype(np.float32).astype(np.float64) for v in values]
        c_out, ca_out, sp_out = c_fn(*values), casadi_eval(spec, *values), ref(*values)
        for c, a, s in zip(c_out, ca_out, sp_out):
            assert np.all(np.isfinite(s))
            worst = max(worst, rel_err(c, s), rel_err(c, a))
            assert rel_err(a, s) <= 1e-12
    assert worst <= RTOL[precision], f"{name} ({precision}): worst relative error {worst:.3g}"


#: The CasADi functions without a C counterpart (the runtime loads them; no C file has them), as the committed
#: generated/ lists them (the golden test keeps it fresh; the test below checks the runtime loads each). Read
#: from there, not derived at import: collecting this module must not run the derivation in every worker.
CASADI_ONLY = tuple(sorted(f.stem for f in (DEFAULT_OUT / "casadi").glob("*.casadi")
                           if f.stem not in MODEL_FUNCTIONS + MOTOR_FUNCTIONS + CONTROLLERS + FLOOR_FUNCTIONS))


def test_every_emitted_casadi_function_is_loaded_by_the_runtime():
    """No dead .casadi file: what generate emits (the committed generated/, which the golden test keeps equal
    to render_all) is what the simulator loads (docs/architecture.md)."""
    from enuvo_gen.sim.loader import FUNCTION_NAMES

    emitted = {f.stem for f in (DEFAULT_OUT / "casadi").glob("*.casadi")}
    assert emitted == set(FUNCTION_NAMES)


def test_the_casadi_only_list_is_every_spec_without_c(specs):
    assert set(CASADI_ONLY) == {n for n in specs if n not in MODEL_FUNCTIONS + MOTOR_FUNCTIONS + CONTROLLERS}


@pytest.mark.parametrize("name", CASADI_ONLY)
def test_casadi_only_functions_agree_with_sympy(name, specs, config_json):
    spec = specs[name]
    rng = np.random.default_rng(7)
    ref = lambdified(spec)
    for _ in range(100):
        values = [_sample(port, rng, config_json) for port in spec.inputs]
        for a, s in zip(casadi_eval(spec, *values), ref(*values)):
            assert rel_err(a, s) <= 1e-12


@lru_cache(maxsize=1)
def _no_cse_library():
    from codegen_helpers import compile_c
    from enuvo_gen.codegen.c_sources import render_c_sources
    from enuvo_gen.codegen.controller_config import controller_config

    model, params = build_model(), load_parameters()
    plain, _ = render_c_sources(build_specs(model), model, params, controller_config(model, params), cse=False)
    assert "const double t0" not in plain["c/enuvo_model.c"].decode()
    return ctypes.CDLL(str(compile_c({k[2:]: v for k, v in plain.items() if k.startswith("c/")},
                                     "double", name="nocse")))


@pytest.mark.parametrize("name", MODEL_FUNCTIONS + CONTROLLERS)
def test_cse_and_no_cse_agree(name, specs, config_json):
    """The same spec printed without CSE compiles and gives the same numbers as with CSE."""
    lib_plain = _no_cse_library()
    lib_cse = library(_rendered(), "double")
    spec = specs[name]
    f_plain = CTypesFunction(lib_plain, _c_name(spec), spec, "double")
    f_cse = CTypesFunction(lib_cse, _c_name(spec), spec, "double")
    rng = np.random.default_rng(3)
    for _ in range(100):
        values = [_sample(port, rng, config_json) for port in spec.inputs]
        for a, b in zip(f_plain(*values), f_cse(*values)):
            assert rel_err(a, b) <= 1e-12


@lru_cache(maxsize=1)
def _plant_ode_double():
    spec = {s.name: s for s in build_specs(build_model())}["plant_ode"]
    return spec, CTypesFunction(library(_rendered(), "double"), "enuvo_plant_ode_p", spec, "double")


@settings(max_examples=200, deadline=None)
@given(theta=st.floats(-1.5, 1.5), theta_d=st.floats(-20, 20), phi_d=st.floats(-100, 100),
       u=st.floats(-5, 5), scale=st.floats(0.3, 3.0))
def test_plant_ode_property_c_matches_sympy(theta, theta_d, phi_d, u, scale):
    """Property: the double C plant rhs matches SymPy over the whole tilt range and scaled plants."""
    spec, c_fn = _plant_ode_double()
    x = np.array([theta, theta_d, 0.3, phi_d])
    p = _nominal_p() * scale
    (c,), (s,) = c_fn(x, u, p), lambdified(spec)(x, u, p)
    assert rel_err(c, s) <= 1e-12


@pytest.mark.parametrize("name", MODEL_FUNCTIONS)
def test_baked_functions_equal_p_version_at_file_parameters(name, specs, c_library, precision, config_json):
    spec = specs[name]
    c_p = CTypesFunction(c_library, _c_name(spec), spec, precision)
    baked = CTypesFunction(c_library, c_name("function", spec.name), spec, precision, skip_inputs=("p",))
    rng = np.random.default_rng(11)
    p = _nominal_p()
    for _ in range(50):
        values = [_sample(port, rng, config_json) for port in spec.inputs if port.name != "p"]
        full = [p if port.name == "p" else values.pop(0) for port in spec.inputs]
        rest = [v for port, v in zip(spec.inputs, full) if port.name != "p"]
        for a, b in zip(baked(*rest), c_p(*full)):
            np.testing.assert_array_equal(a, b)
    n = len(p)
    real = ctypes.c_double if precision == "double" else ctypes.c_float
    baked_values = np.array((real * n).in_dll(c_library, "enuvo_model_parameters")[:])
    np.testing.assert_array_equal(baked_values, p.astype(np.float32) if precision == "float" else p)


# --- the controller: step = law at the current state, then forward Euler ----------------------

def _controller(c_library, precision):
    _, State, Config, real = bind_controller(c_library, precision)
    return State, Config, real


def test_mode_enum_order_matches_header(rendered_sources):
    header = rendered_sources["c/enuvo_controller.h"].decode()
    for mode, value in MODES.items():
        assert f"{mode_constant(mode)} = {value}," in header


@pytest.mark.parametrize("mode", sorted(MODES))
def test_default_config_is_controller_config_json(c_library, precision, config_json, mode):
    _, _, _ = _controller(c_library, precision)
    cfg = c_library.enuvo_controller_default_config(MODES[mode])
    assert cfg.mode == MODES[mode] and cfg.saturate == 0
    expected = np.array(config_json["modes"][mode]["gains"], dtype=np.float64)
    if precision == "float":
        expected = expected.astype(np.float32).astype(np.float64)
    np.testing.assert_array_equal(np.array(cfg.gains[:]), expected)
    assert c_library.enuvo_controller_default_config(7).mode == -1


def _measurements(k, dt):
    t = k * dt
    theta = 0.2 * math.sin(3.0 * t) + 0.01 * math.sin(37.0 * t)
    phi = 4.0 * math.sin(0.7 * t) + 0.5 * t
    return theta, phi, 0.6 * math.cos(3.0 * t), 2.8 * math.cos(0.7 * t) + 0.5


@pytest.mark.parametrize("mode", sorted(MODES))
def test_step_matches_casadi_law_plus_forward_euler(c_library, precision, specs, config_json, mode):
    """400 steps of the C controller against CasADi controller_<mode> and s = s + dt*sdot."""
    State, Config, real = _controller(c_library, precision)
    cfg = c_library.enuvo_controller_default_config(MODES[mode])
    state = State()
    dt = 1e-3
    theta0, phi0, _, _ = _measurements(0, dt)
    assert c_library.enuvo_controller_init(ctypes.byref(state), ctypes.byref(cfg), theta0, phi0) == 0
    init = config_json["initial_state"]
    y0 = {"theta": theta0, "phi": phi0}
    s = np.array([y0[init[n]["measurement"]] if init[n]["kind"] == "measurement" else init[n]["value"]
                  for n in config_json["controller_state_names"]], dtype=np.float64)
    np.testing.assert_allclose(np.array(state.s[:]), s, rtol=RTOL[precision], atol=1e-7)
    gains = np.array(config_json["modes"][mode]["gains"])
    p = np.array(config_json["plant_parameters"])
    spec = specs[f"controller_{mode}"]
    u_c = real()
    worst_u = worst_s = 0.0
    for k in range(400):
        y = np.array(_measurements(k, dt))
        u_ref, sdot = casadi_eval(spec, s, y, gains, p)
        status = c_library.enuvo_controller_step(ctypes.byref(state), ctypes.byref(cfg), *y, dt, ctypes.byref(u_c))
        assert status == 0
        s = s + dt * sdot
        worst_u = max(worst_u, abs(u_c.value - u_ref[0]) / max(abs(u_ref[0]), 1e-3))
        worst_s = max(worst_s, rel_err(np.array(state.s[:]), s))
        assert state.u_last == u_c.value
    tol = 1e-10 if precision == "double" else 2e-3   # float: 400 steps of accumulated rounding
    assert worst_u <= tol and worst_s <= tol, (worst_u, worst_s)


def _raw(state):
    return bytes(memoryview(state))


@pytest.mark.parametrize("case", ["nan_theta", "inf_phi", "nan_rate_sf", "dt_zero", "dt_negative",
                                  "dt_nan", "dt_inf", "not_initialised", "bad_mode",
                                  "bad_saturation", "nonfinite_result"])
def test_step_bad_input_changes_nothing_and_outputs_zero(c_library, precision, case):
    State, Config, real = _controller(c_library, precision)
    mode = "bs_sf" if case == "nan_rate_sf" else "bs_est"
    cfg = c_library.enuvo_controller_default_config(MODES[mode])
    state = State()
    assert c_library.enuvo_controller_init(ctypes.byref(state), ctypes.byref(cfg), 0.05, 0.1) == 0
    u = real(0.0)
    for k in range(5):  # a few good steps first: the state and u_last are non-trivial
        assert c_library.enuvo_controller_step(ctypes.byref(state), ctypes.byref(cfg),
                                         0.05 + 0.01 * k, 0.1, 0.2, 0.3, 1e-3, ctypes.byref(u)) == 0
    assert u.value != 0.0
    args = dict(theta=0.06, phi=0.1, theta_d=0.2, phi_d=0.3, dt=1e-3)
    expected = {"nan_theta": "BAD_MEASUREMENT", "inf_phi": "BAD_MEASUREMENT",
                "nan_rate_sf": "BAD_MEASUREMENT", "dt_zero": "BAD_DT", "dt_negative": "BAD_DT",
                "dt_nan": "BAD_DT", "dt_inf": "BAD_DT", "not_initialised": "NOT_INITIALISED",
                "bad_mode": "BAD_CONFIG", "bad_saturation": "BAD_CONFIG",
                "nonfinite_result": "NONFINITE_RESULT"}[case]
    if case == "nan_theta":
        args["theta"] = math.nan
    elif case == "inf_phi":
        args["phi"] = math.inf
    elif case == "nan_rate_sf":
        args["theta_d"] = math.nan
    elif case.startswith("dt_"):
        args["dt"] = {"dt_zero": 0.0, "dt_negative": -1e-3, "dt_nan": math.nan, "dt_inf": math.inf}[case]
    elif case == "not_initialised":
        state.magic = 0
    elif case == "bad_mode":
        cfg.mode = 9
    elif case == "bad_saturation":
        cfg.saturate, cfg.u_max = 1, math.nan
    elif case == "nonfinite_result":
        cfg.gains[0] = math.inf
    before = _raw(state)
    u.value = 123.0
    status = c_library.enuvo_controller_step(ctypes.byref(state), ctypes.byref(cfg), args["theta"], args["phi"],
                                       args["theta_d"], args["phi_d"], args["dt"], ctypes.byref(u))
    assert status == STATUS[expected]
    assert u.value == 0.0
    assert _raw(state) == before


def test_estimator_modes_ignore_unused_rate_measurements(c_library, precision):
    """bs_est/lq_est read no measured rate: NaN there is not an error and changes nothing."""
    State, Config, real = _controller(c_library, precision)
    results = []
    for rate in (0.0, math.nan):
        cfg = c_library.enuvo_controller_default_config(MODES["bs_est"])
        state, u = State(), real()
        c_library.enuvo_controller_init(ctypes.byref(state), ctypes.byref(cfg), 0.05, 0.1)
        assert c_library.enuvo_controller_step(ctypes.byref(state), ctypes.byref(cfg), 0.05, 0.1, rate, rate,
                                         1e-3, ctypes.byref(u)) == 0
        results.append((u.value, _raw(state)))
    assert results[0] == results[1]


def test_init_rejects_bad_input(c_library, precision):
    State, Config, real = _controller(c_library, precision)
    cfg = c_library.enuvo_controller_default_config(MODES["bs_est"])
    state = State()
    before = _raw(state)
    init = c_library.enuvo_controller_init
    assert init(ctypes.byref(state), ctypes.byref(cfg), math.nan, 0.0) == STATUS["BAD_MEASUREMENT"]
    cfg.mode = 5
    assert init(ctypes.byref(state), ctypes.byref(cfg), 0.0, 0.0) == STATUS["BAD_CONFIG"]
    assert _raw(state) == before
    u = real()
    assert c_library.enuvo_controller_step(ctypes.byref(state), ctypes.byref(cfg), 0.0, 0.0, 0.0, 0.0, 1e-3,
                                     ctypes.byref(u)) == STATUS["NOT_INITIALISED"]
    assert c_library.enuvo_controller_step(None, ctypes.byref(cfg), 0.0, 0.0, 0.0, 0.0, 1e-3,
                                     ctypes.byref(u)) == STATUS["NULL_POINTER"]


def test_saturation_clamps_output_but_not_the_integrators(c_library, precision):
    State, Config, real = _controller(c_library, precision)
    results = {}
    for saturate in (0, 1):
        cfg = c_library.enuvo_controller_default_config(MODES["bs_sf"])
        cfg.saturate, cfg.u_max = saturate, 0.5
        state, u = State(), real()
        c_library.enuvo_controller_init(ctypes.byref(state), ctypes.byref(cfg), 0.3, 0.0)
        assert c_library.enuvo_controller_step(ctypes.byref(state), ctypes.byref(cfg), 0.3, 2.0, 1.0, 5.0,
                                         1e-3, ctypes.byref(u)) == 0
        results[saturate] = (u.value, np.array(state.s[:]))
    assert abs(results[0][0]) > 0.5
    assert results[1][0] == math.copysign(0.5, results[0][0])
    np.testing.assert_array_equal(results[0][1], results[1][1])   # no anti-windup
