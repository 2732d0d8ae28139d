"""export-c --integral --coulomb AMPS (beyond the paper; design/friction.py, docs/export.md "Coulomb friction
compensation"): the exported step against the Python law sample by sample, the law record against the floor loop's
compensation, the option's reach and refusals, and the whole export's gated Coulomb rows (slow)."""
import ctypes
import dataclasses
import json
import math
import subprocess

import casadi as ca
import numpy as np
import pytest

from enuvo_gen.cli import COULOMB_A
from enuvo_gen.design.floor_gate import TRAVEL_BOUND_M, GATED_COULOMB_FACTORS, floor_conditions
from enuvo_gen.design.friction import (COMPENSATED_FACTOR, COULOMB_RANGE_A, SIGN_WIDTH, check_coulomb,
                                       compensation, coulomb_design)
from enuvo_gen.design.integral import ANTI_WINDUP_S, INTEGRAL_WEIGHT, integral_law
from enuvo_gen.design.lqg import design_lqg
from enuvo_gen.errors import UnstableError, UsageError
from enuvo_gen.export.config import EXPORT_MARKER, ExportConfig, regenerate_command
from enuvo_gen.export.lqg import LQG_FILES
from enuvo_gen.export.modes import Designed, LqgMode, LqgPlan
from enuvo_gen.export.pipeline import export_c, export_context, generated_sources
from enuvo_gen.hardware import Hardware
from enuvo_gen.params import load_parameters
from enuvo_gen.sim import floor_loop

DECLARED_A = 0.015


@pytest.fixture(scope="module")
def designs(runtime_model):
    """(params, hardware, the --integral design as integral_design builds it but for the region, the same with
    design/friction.py's compensation of the declared 0.015 A)."""
    params = load_parameters()
    p, hw = params.plant_vector(), params.hardware
    d = design_lqg(runtime_model, p, hw, bound=False)
    integral = dataclasses.replace(d, law=integral_law(runtime_model, p, hw, d.weights),
                                   extra={"integral": {"integral_weight": INTEGRAL_WEIGHT,
                                                       "anti_windup_s": ANTI_WINDUP_S}})
    return params, hw, integral, coulomb_design(integral, DECLARED_A)


def _compiled(tmp_path, runtime_model, params, hw, design, precision):
    """enuvo_lqg.c of ``design`` as export-c renders it (LqgMode.parts), compiled to a shared object, and its C."""
    config = ExportConfig(precision=precision, rate=hw.rate, mode="lqg", saturation=hw.current_limit, integral=True,
                          coulomb=DECLARED_A)
    plan = LqgPlan(design, hw, runtime_model, params.plant_vector())
    _, files = LqgMode().parts(export_context(config), config, Designed(params, None, None, plan))
    files = {**generated_sources(config, None), **files}
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    lib = tmp_path / f"libcoulomb_{precision}.so"
    flags = ["-Wall", "-Wextra", "-Werror", "-Wconversion"] + (["-Wdouble-promotion"] if precision == "float" else [])
    subprocess.run(["cc", "-std=c99", "-O2", *flags, "-shared", "-fPIC", "-o", str(lib), LQG_FILES[0], "-lm"],
                   check=True, cwd=tmp_path)
    real = ctypes.c_double if precision == "double" else ctypes.c_float

    class State(ctypes.Structure):
        _fields_ = [("magic", ctypes.c_uint32), ("xi", real * len(design.law.states)), ("u_last", real)]

    dll = ctypes.CDLL(str(lib))
    for f in (dll.enuvo_lqg_init, dll.enuvo_lqg_step):
        f.restype = ctypes.c_int
    return dll, State, real, files[LQG_FILES[0]].decode()


def _f32(t):
    return tuple(_f32(v) for v in t) if isinstance(t, tuple) else float(np.float32(t))


@pytest.mark.needs_cc
@pytest.mark.parametrize("precision", ["double", "float"])
def test_the_exported_compensated_step_is_the_python_law_sample_by_sample(tmp_path, runtime_model, designs,
                                                                           precision):
    """Fed the same measurements (a seeded walk whose wheel-rate estimate crosses zero, so the smooth sign is met
    on its slope as well as saturated, and the clamp cuts some samples), the C step's current and every state entry
    follow DiscreteLaw.step with ``coulomb`` (u = clamp(u_cmd + f), the update fed u - f) for 3000 samples: 1e-12
    in double; float, 1e-5 of each entry (or of 1) against the float-rounded law, following the C's own state."""
    params, hw, _, comp = designs
    law = comp.law
    if precision == "float":
        law = dataclasses.replace(law, u_max=_f32(law.u_max), coulomb=_f32(law.coulomb), Cv=_f32(law.Cv),
                                  Dv=_f32(law.Dv), **{k: _f32(getattr(law, k)) for k in ("Ac", "Bu", "By", "Cc", "Dc",
                                                                                          "E")})
    dll, State, real, source = _compiled(tmp_path, runtime_model, params, hw, comp, precision)
    assert ("tanhf(" if precision == "float" else "tanh(") in source
    rng = np.random.default_rng(27)
    quiet = rng.normal(scale=[2e-5, 4e-5, 2e-4], size=(1500, 3))       # near rest: the sign's slope
    ys = np.cumsum(np.vstack([quiet, rng.normal(scale=[0.002, 0.004, 0.02], size=(1500, 3))]), axis=0)
    ys = ys.astype(np.float32).astype(float) if precision == "float" else ys
    state, u_out = State(), real()
    assert dll.enuvo_lqg_init(ctypes.byref(state), (real * 3)(*ys[0])) == 0
    xi = np.asarray(law.initial_state(list(ys[0])))
    a = law.arrays()
    slope, clamped, err_u, err_xi = 0, 0, 0.0, 0.0
    for y in ys:
        term = law.friction_term(xi, y)
        slope += abs(law.speed_estimate(xi, y)) < SIGN_WIDTH
        clamped += abs(float(a["Cc"] @ xi + a["Dc"] @ y) + term) > law.u_max
        xi_next, u = law.step(xi, y)
        assert dll.enuvo_lqg_step(ctypes.byref(state), (real * 3)(*y), ctypes.byref(u_out)) == 0
        err_u = max(err_u, abs(u_out.value - u))
        err_xi = max(err_xi, float(np.max(np.abs(np.array(state.xi) - xi_next) / np.maximum(1.0, np.abs(xi_next)))))
        xi = np.array(state.xi) if precision == "float" else xi_next
    assert slope > 100 and 100 < clamped < 2900, (slope, clamped)
    bound = 1e-12 if precision == "double" else 1e-5
    assert err_u <= bound and err_xi <= bound, (err_u, err_xi)


def test_the_law_record_is_the_floor_loops_compensation(designs):
    """DiscreteLaw.step with ``coulomb`` is sim/floor_loop.py's compensated step (``_compensated``, what
    FloorLoop.run simulates; its FrictionCompensation as design/friction.compensation builds it) at seeded points:
    the current and the update's current u - f to 1e-15; c_hat is 2x the declared, and without --coulomb the
    design is the integral one unchanged."""
    _, hw, integral, comp = designs
    law = comp.law
    assert law.coulomb == (COMPENSATED_FACTOR * DECLARED_A, SIGN_WIDTH) and comp.extra["coulomb"]["declared_a"] == DECLARED_A
    assert coulomb_design(integral, 0.0) is integral and not integral.law.coulomb
    fc = compensation(integral.law, hw.sensor_set, COMPENSATED_FACTOR * DECLARED_A)
    assert (law.Cv, law.Dv) == (fc.Cv, fc.Dv)
    a = law.arrays()
    rng = np.random.default_rng(3)
    for _ in range(200):
        xi, y = rng.normal(scale=0.05, size=len(law.states)), rng.normal(scale=0.05, size=3)
        u_cmd = float(a["Cc"] @ xi + a["Dc"] @ y)
        u, seen = floor_loop._compensated(ca.DM(u_cmd), ca.DM(law.u_max), ca.DM(xi), ca.DM(y),
                                          [ca.DM([fc.current, fc.width]), ca.DM(fc.Cv).T, ca.DM(fc.Dv).T])
        xi_next, u_law = law.step(xi, y)
        assert u_law == pytest.approx(float(u), abs=1e-15)
        expected = a["Ac"] @ xi + a["Bu"] * float(seen) + a["By"] @ y
        assert np.max(np.abs(xi_next - expected)) <= 1e-15


def test_coulomb_is_an_integral_option_with_a_range(tmp_path):
    """--coulomb needs --integral (lqg), is a number in [0, 0.1] A (one line naming the option, before any
    design), 0 is off; the regenerate command adds it only when given."""
    for bad in (-0.01, 0.2, math.nan, math.inf):
        with pytest.raises(UsageError, match=r"^--coulomb .*\[0, 0.1\]"):
            check_coulomb(bad)
    assert check_coulomb(0.0) == 0.0 and check_coulomb(0.03) == 0.03
    assert COULOMB_A == COULOMB_RANGE_A        # the CLI's parser holds the same range
    with pytest.raises(UsageError, match="^--coulomb 0.015: .*add --integral"):
        export_c(tmp_path / "a", coulomb=DECLARED_A)
    with pytest.raises(UsageError, match="^--coulomb 0.015: .*add --integral"):
        export_c(tmp_path / "b", mode="lq_est", coulomb=DECLARED_A)
    with pytest.raises(UsageError, match="^--coulomb nan"):
        export_c(tmp_path / "c", integral=True, coulomb=math.nan)
    with pytest.raises(UsageError, match="current driver only"):     # the voltage driver: --integral's refusal
        export_c(tmp_path / "d", driver="voltage", integral=True, coulomb=DECLARED_A)
    assert not any((tmp_path / n).exists() for n in "abcd")
    plain = ExportConfig(mode="lqg", saturation=1.0, integral=True)
    assert "--coulomb" not in regenerate_command(plain)
    assert regenerate_command(dataclasses.replace(plain, coulomb=0.015)) == regenerate_command(plain) + " --coulomb 0.015"


@pytest.mark.slow
def test_the_cli_refuses_a_bad_coulomb_with_one_line_and_exit_2(tmp_path):
    """``enuvo-gen export-c --integral --coulomb -1``: exit 2, one line on stderr naming --coulomb."""
    import sys
    done = subprocess.run([sys.executable, "-m", "enuvo_gen", "export-c", "--out", str(tmp_path / "x"), "--integral",
                           "--coulomb", "-1"], capture_output=True, text=True)
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1 and "--coulomb" in done.stderr
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
@pytest.mark.needs_cc
def test_the_compensated_export_holds_the_coulomb_rows_on_the_real_floor(tmp_path):
    """export-c --integral --coulomb 0.0075 (float; c_hat = 0.015 A): the marker and the regenerate command say it,
    the exported C has the term, every floor condition and the three Coulomb rows (0, 1x, 2x) hold within 1 cm under
    the three integrations, in the exported C. The declared 0.015 A (c_hat = 0.03 A) is refused by the 13
    conditions of the declared hardware (measured: its first minute at J_p +20 %, l +20 %, m -20 % changes verdict
    with the halved substep; docs/export.md)."""
    with pytest.raises(UnstableError, match="J_p"):
        export_c(tmp_path / "refused", integral=True, coulomb=DECLARED_A)
    declared = DECLARED_A / 2
    out = export_c(tmp_path / "c", integral=True, coulomb=declared)
    marker = json.loads((out / EXPORT_MARKER).read_text())
    assert marker["coulomb_a"] == declared and marker["gate_passed"]
    assert marker["regenerate"].endswith("--integral --coulomb 0.0075")
    assert "tanhf(speed / lqg_width)" in (out / LQG_FILES[0]).read_text()
    readme = (out / "README.md").read_text()
    assert "the exported float C law against the generated real-floor plant's C" in readme
    held = [ln for ln in readme.splitlines() if ln.startswith("| ") and "| holds | yes |" in ln]
    assert len(held) == len(floor_conditions(Hardware())), readme
    coulomb = [ln.split("|") for ln in readme.splitlines() if ln.startswith("| 0") and "| holds |" in ln
               and "yes" not in ln]
    assert [float(r[1]) for r in coulomb] == pytest.approx([f * declared for f in GATED_COULOMB_FACTORS]), readme
    for r in coulomb:
        assert all(float(v) <= 100 * TRAVEL_BOUND_M for v in r[3].split("/"))
