"""Unit tests of the SymPy->CasADi translator, the C printer, the context builders and the Jinja env."""
import ctypes
import os
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest
import sympy as sp

from codegen_helpers import CTypesFunction, compile_c
from enuvo_gen.codegen.c_context import (STATUS_CODES, as_mapping, banner, c_function, c_name,
                                         controller_context)
from enuvo_gen.codegen.c_printer import (DOUBLE, FLOAT, SIGN_HELPER, CPrintError, EnuvoCPrinter,
                                         c_literal, print_body)
from enuvo_gen.codegen.casadi_translate import UntranslatableError, to_casadi
from enuvo_gen.codegen.jinja_env import environment, render_template, template_sha256
from enuvo_gen.codegen.specs import FunctionSpec, Port
from enuvo_gen.errors import TemplateError

x, y, z = sp.symbols("x y z", real=True)


# --- SymPy -> CasADi translator -------------------------------------------------------------

def test_translator_matches_sympy_on_every_supported_node():
    expr = (sp.sin(x) * sp.cos(y) + sp.tan(x / 3) + sp.exp(-y**2) + sp.log(2 + x**2) + sp.sqrt(3 + y)
            + sp.Abs(x - y) * sp.sign(y) + sp.atan(x) + x**-2 + sp.Rational(3, 7) * sp.pi + sp.Min(x, y)
            + sp.Max(x, 1) + x**3 + y ** sp.Rational(3, 2))
    X, Y = ca.SX.sym("x"), ca.SX.sym("y")
    f = ca.Function("f", [X, Y], [to_casadi(expr, {x: X, y: Y})])
    ref = sp.lambdify((x, y), expr, modules=[{"sign": np.sign}, "numpy"])
    for xv, yv in [(0.3, 1.7), (-1.2, 0.4), (2.0, 2.5)]:
        assert float(f(xv, yv)) == pytest.approx(ref(xv, yv), rel=1e-14)


@pytest.mark.parametrize("expr", [sp.gamma(x), sp.Piecewise((x, x > 0), (y, True)), sp.besselj(0, x)])
def test_translator_raises_on_unknown_node(expr):
    with pytest.raises(UntranslatableError, match="no CasADi translation"):
        to_casadi(expr, {x: ca.SX.sym("x"), y: ca.SX.sym("y")})


def test_translator_raises_on_symbol_without_input():
    with pytest.raises(UntranslatableError, match="symbol z has no CasADi input"):
        to_casadi(x + z, {x: ca.SX.sym("x")})


# --- C printer ------------------------------------------------------------------------------

def _print(expr, precision=DOUBLE):
    return EnuvoCPrinter({x: "a[0]", y: "a[1]", z: "b"}, precision).doprint(expr)


def test_printer_maps_symbols_to_accessors_and_raises_on_unknown_symbol():
    assert _print(x + 2 * y) == "a[0] + 2.0*a[1]"
    with pytest.raises(CPrintError, match="neither an input nor a temporary"):
        _print(x + sp.Symbol("w"))


@pytest.mark.parametrize("expr", [sp.gamma(x), sp.Piecewise((x, x > 0), (y, True)), sp.floor(x),
                                  sp.Eq(x, y), sp.I * x, sp.zoo, sp.oo])
def test_printer_raises_on_anything_it_cannot_print(expr):
    with pytest.raises(CPrintError):
        _print(expr)


def test_float_printing_suffixes_every_literal_and_libm_call():
    code = _print(sp.sin(x) + sp.cos(y) * sp.Rational(1, 3) + sp.Abs(z) + sp.Float(0.1) * x + sp.sqrt(y)
                  + x ** sp.Rational(5, 2) + 1 / y, FLOAT)
    for name in ("sinf(", "cosf(", "fabsf(", "sqrtf(", "powf("):
        assert name in code
    literals = __import__("re").findall(r"\d+\.\d*(?:e[+-]?\d+)?f?", code)
    assert literals and all(lit.endswith("f") for lit in literals), code
    assert "sin(" not in code.replace("sinf(", "")


def test_integer_powers_are_products_and_parenthesised_in_denominators():
    assert _print(x**2) == "(a[0]*a[0])"
    assert _print(y / x**2) == "a[1]/(a[0]*a[0])"
    assert _print(x**-3) == "(1.0/(a[0]*a[0]*a[0]))"


def test_sign_prints_the_helper():
    assert _print(sp.sign(x - y)) == f"{SIGN_HELPER}(a[0] - a[1])"


def test_c_literal_round_trips_and_rejects_non_finite():
    for v in (0.5392, 1.3e-7, -0.026487183623228015, 30.0, 1e10):
        assert float(c_literal(v, DOUBLE)) == v
        assert np.float32(c_literal(v, FLOAT)[:-1]) == np.float32(v)
    with pytest.raises(CPrintError, match="non-finite"):
        c_literal(float("nan"), DOUBLE)


def _spec_with_hostile_names():
    """Symbols named like C keywords and the imaginary unit: they must never reach C."""
    sym_if, sym_I, sym_t0 = sp.Symbol("if"), sp.Symbol("I"), sp.Symbol("t0")
    out = sp.ImmutableMatrix([sym_if * sp.sin(sym_I) + sym_t0 ** 2, sp.sin(sym_I) * sp.cos(sym_if) + sym_t0,
                              sp.sign(sym_if - sym_I)])
    return FunctionSpec("hostile", (Port("v", (sym_if, sym_I, sym_t0)),), (Port("w", out),), "test")


@pytest.mark.needs_cc
@pytest.mark.parametrize("precision", [DOUBLE, FLOAT], ids=lambda p: p.name)
def test_user_symbol_names_never_reach_c_and_it_compiles_and_runs(precision, tmp_path):
    spec = _spec_with_hostile_names()
    fn, uses_sign = c_function(spec, precision, (), "unused")
    assert uses_sign and not fn.has_baked
    code_lines = [e for _, e in fn.temporaries + fn.assignments]
    for line in code_lines:
        for word in ("if", "I"):
            assert word not in __import__("re").findall(r"[A-Za-z_]\w*", line)
    ctx = {"fn": fn, "real": precision.c_type, "zero": c_literal(0, precision), "one": c_literal(1, precision)}
    source = """#include <math.h>
static inline {{ real }} enuvo_sign({{ real }} v) { return v > {{ zero }} ? {{ one }} : (v < {{ zero }} ? -{{ one }} : {{ zero }}); }
void {{ fn.name }}({{ fn.params }});
void {{ fn.name }}({{ fn.params }})
{
{% for name, expr in fn.temporaries %}
    const {{ real }} {{ name }} = {{ expr }};
{% endfor %}
{% for lhs, expr in fn.assignments %}
    {{ lhs }} = {{ expr }};
{% endfor %}
}
"""
    import jinja2
    text = jinja2.Environment(trim_blocks=True, lstrip_blocks=True).from_string(source).render(ctx)
    lib = ctypes.CDLL(str(compile_c({"hostile.c": text.encode()}, precision.name, name="hostile")))
    c = CTypesFunction(lib, fn.name, spec, precision.name)
    v = np.array([0.7, -0.4, 1.3])
    ref = sp.lambdify([spec.inputs[0].value], list(spec.outputs[0].flat()), modules=[{"sign": np.sign}, "numpy"])
    np.testing.assert_allclose(c(v)[0], np.array(ref(v), dtype=float), rtol=1e-6 if precision is FLOAT else 1e-14)


def test_print_body_cse_once_over_all_outputs():
    spec = FunctionSpec("two", (Port("v", (x, y)),),
                        (Port("a", sp.ImmutableMatrix([sp.sin(x + y) ** 2])), Port("b", sp.ImmutableMatrix([sp.sin(x + y) + 1]))),
                        "test")
    with_cse = print_body(spec, DOUBLE)
    without = print_body(spec, DOUBLE, cse=False)
    assert len(with_cse.temporaries) == 1 and with_cse.temporaries[0][1] == "sin(v[0] + v[1])"
    assert [lv for lv, _ in with_cse.assignments] == ["a[0]", "b[0]"]
    assert without.temporaries == () and with_cse.operation_count < without.operation_count


def test_temporary_named_input_port_is_rejected():
    spec = FunctionSpec("bad", (Port("t1", (x,)),), (Port("w", sp.ImmutableMatrix([x])),), "test")
    with pytest.raises(CPrintError, match="collides with a C temporary"):
        print_body(spec, DOUBLE)


_DETERMINISM = """
import hashlib
from enuvo_gen.derive.model import build_model
from enuvo_gen.codegen.specs import build_specs
from enuvo_gen.codegen.c_printer import print_body, DOUBLE
h = hashlib.sha256()
for spec in build_specs(build_model()):
    h.update(repr(print_body(spec, DOUBLE)).encode())
print(h.hexdigest())
"""


@pytest.mark.slow
def test_cse_printing_is_deterministic_under_different_hash_seeds():
    digests = set()
    for seed in ("1", "2", "987"):
        env = dict(os.environ, PYTHONHASHSEED=seed)
        out = subprocess.run([sys.executable, "-c", _DETERMINISM], env=env, capture_output=True, text=True, check=True)
        digests.add(out.stdout.strip())
    assert len(digests) == 1


# --- names, banner, contexts ----------------------------------------------------------------

def test_c_name_is_the_one_naming_rule():
    assert c_name("function", "plant_ode") == "enuvo_plant_ode"
    assert c_name("type", "controller", "state") == "enuvo_controller_state_t"
    assert c_name("constant", "mode", "bs_sf") == "ENUVO_MODE_BS_SF"
    assert c_name("index", "param", "m") != c_name("index", "param", "M")
    assert c_name("guard", "model") == "ENUVO_MODEL_H"
    with pytest.raises(CPrintError, match="cannot be part of a C name"):
        c_name("function", "bad name")
    with pytest.raises(ValueError, match="unknown kind"):
        c_name("variable", "x")


def test_banner_is_deterministic_and_sorted():
    a = banner("f.c", "1.0", "ab" * 32, {"z.jinja": "1" * 64, "a.jinja": "2" * 64}, "float")
    b = banner("f.c", "1.0", "ab" * 32, {"a.jinja": "2" * 64, "z.jinja": "1" * 64}, "float")
    assert a == b and a.index("a.jinja") < a.index("z.jinja")
    assert a.startswith("/*\n") and a.endswith(" */\n") and "DO NOT EDIT" in a


def test_c_function_context_marks_unused_inputs_and_baked_variant():
    p = (sp.Symbol("k1"), sp.Symbol("k2"))
    spec = FunctionSpec("f", (Port("v", (x, y)), Port("q", (z,)), Port("p", p)),
                        (Port("w", sp.ImmutableMatrix([x * p[0], y])),), "doc", "(42)")
    fn, _ = c_function(spec, DOUBLE, p, "consts")
    assert fn.unused_inputs == ("q",)
    assert fn.name == "enuvo_f_p" and fn.baked_name == "enuvo_f" and fn.has_baked
    assert fn.params == "const double v[2], double q, const double p[2], double w[2]"
    assert fn.baked_params == "const double v[2], double q, double w[2]"
    assert fn.baked_call_args == "v, q, consts, w"
    assert fn.equations == "(42)"


def test_controller_context_from_model_and_config():
    from enuvo_gen.derive.model import build_model
    from enuvo_gen.codegen.controller_config import controller_config
    from enuvo_gen.codegen.specs import build_specs
    from enuvo_gen.params import load_parameters

    model, params = build_model(), load_parameters()
    cfg = controller_config(model, params)
    ctx = controller_context(build_specs(model), model, params, cfg, FLOAT, {})
    modes = {m.mode: m for m in ctx.modes}
    assert modes["bs_sf"].uses_measured_rates and not modes["bs_est"].uses_measured_rates
    assert modes["bs_est"].finite_check == "enuvo_is_finite(y[0]) && enuvo_is_finite(y[1])"
    assert "enuvo_is_finite(y[2])" in modes["bs_sf"].finite_check
    assert ctx.init_params.endswith("float theta0, float phi0")
    values = {v.index_name: v.expr for v in ctx.initial_values}
    assert values["ENUVO_STATE_xhat_theta"] == "theta0" and values["ENUVO_STATE_ghat"] == c_literal(cfg["initial_state"]["ghat"]["value"], FLOAT)
    assert [c.value for c in ctx.status_codes] == [v for _, v, _ in STATUS_CODES]
    assert set(as_mapping(ctx)) == set(ctx.__dataclass_fields__)
    assert values["ENUVO_STATE_x_1"] == c_literal(0.0, FLOAT)
    for rule, message in (("omega(0)", "unknown initial rule"),
                          ({"kind": "measurement", "measurement": "omega"}, "'omega' is not a measurement")):
        bad = dict(cfg, initial_state=dict(cfg["initial_state"], x_1=rule))
        with pytest.raises(CPrintError, match=message):
            controller_context(build_specs(model), model, params, bad, FLOAT, {})


# --- Jinja environment ----------------------------------------------------------------------

def test_environment_is_strict_cached_and_keeps_trailing_newline(tmp_path):
    env = environment()
    assert env is environment() and env.keep_trailing_newline and env.trim_blocks and env.lstrip_blocks
    (tmp_path / "t.txt.jinja").write_text("{{ a }}\n")
    assert render_template("t.txt.jinja", {"a": 1}, str(tmp_path)) == "1\n"
    with pytest.raises(TemplateError, match="'a' is undefined"):
        render_template("t.txt.jinja", {}, str(tmp_path))


def test_override_folder_wins_by_name_and_changes_the_hash(tmp_path):
    shipped = template_sha256("model.h.jinja")
    (tmp_path / "model.h.jinja").write_text("x\n")
    assert template_sha256("model.h.jinja", str(tmp_path)) != shipped
    assert template_sha256("model.c.jinja", str(tmp_path)) == template_sha256("model.c.jinja")


def test_missing_template_and_missing_folder_raise_template_error(tmp_path):
    with pytest.raises(TemplateError, match="nothing.jinja not found"):
        render_template("nothing.jinja", {})
    with pytest.raises(TemplateError, match="does not exist"):
        environment(str(tmp_path / "nope"))


# --- errors at the command line --------------------------------------------------------------

@pytest.mark.parametrize("error,code", [
    ("SpecError", 1), ("CPrintError", 1), ("UntranslatableError", 1), ("UsageError", 2), ("ParameterError", 2),
])
def test_every_domain_error_is_one_line_at_the_command_line(error, code, monkeypatch, capsys):
    """Raised inside a command, each error becomes `enuvo-gen CMD: error: ...` and its exit code."""
    import types

    import enuvo_gen.cli as cli
    import enuvo_gen.errors as errors

    exc_type = getattr(errors, error)
    assert issubclass(exc_type, errors.EnuvoError)

    def failing(args):
        raise exc_type("something named is wrong")

    fake = types.ModuleType("fake_command")
    fake.run = failing
    monkeypatch.setitem(sys.modules, "fake_command", fake)
    monkeypatch.setitem(cli.COMMANDS, "derive", "fake_command:run")
    assert cli.main(["derive"]) == code
    err = capsys.readouterr().err
    assert err == "enuvo-gen derive: error: something named is wrong\n"


def test_mode_records_reach_the_config_and_the_runtime_reader():
    """derive's Mode records are written into controller_config.json and read back typed, and what the
    config derives from each law agrees with the record (state feedback reads the measured rates)."""
    from enuvo_gen.derive.controller import MODE_ENUM, MODE_TABLE
    from enuvo_gen.derive.model import build_model
    from enuvo_gen.codegen.controller_config import controller_config
    from enuvo_gen.conventions import Conventions
    from enuvo_gen.params import load_parameters

    conventions = Conventions.from_config(controller_config(build_model(), load_parameters()))
    assert conventions.modes == tuple(m.name for m in MODE_TABLE)
    for mode in MODE_TABLE:
        entry = conventions.mode(mode.name)
        assert (entry.law, entry.uses_estimates, entry.gain_set, entry.label, entry.equations) == \
            (mode.law, mode.uses_estimates, mode.gain_set, mode.label, mode.equations)
        assert entry.enum_value == MODE_ENUM.index(mode.name) == mode.enum_value
        rates_read = {"theta_d", "phi_d"} & set(entry.measurements_read)
        assert bool(rates_read) == entry.reads_measured_rates
    s0 = conventions.initial_controller_state(-0.5, {"theta": 0.1, "phi": 0.2, "theta_d": 7.0, "phi_d": 8.0})
    names = conventions.controller_state_names
    assert s0[names.index("ghat")] == -0.5 and s0[names.index("xhat_phi")] == 0.2
    assert s0[names.index("xhat_theta")] == 0.1 and s0[names.index("Gammahat")] == 0.0


def test_step_calls_each_law_in_its_own_port_order():
    """controller.c's call of a law is laid out from the spec's ports (c_context._law_call_args), not retyped in
    the template: reversed ports give reversed arguments, an unknown port is refused."""
    from enuvo_gen.codegen.c_context import _law_call_args

    s, y = sp.Symbol("s0"), sp.Symbol("y0")
    spec = FunctionSpec("law", (Port("y", (y,)), Port("s", (s,))),
                        (Port("sdot", sp.ImmutableMatrix([s])), Port("u", sp.ImmutableMatrix([y]))), "test")
    assert _law_call_args(spec, "P") == "y, state->s, sdot, u"
    odd = FunctionSpec("law", (Port("w", (s,)),), (Port("u", sp.ImmutableMatrix([s])),), "test")
    with pytest.raises(CPrintError, match="no argument for port"):
        _law_call_args(odd, "P")
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / "templates" / "controller.c.jinja").read_text()
    assert "{{ m.function.body_name }}({{ m.call_args }})" in text and "state->s, y, config->gains" not in text
