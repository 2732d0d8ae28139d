"""export-c --integral (beyond the paper; design/integral.py, design/floor_gate.py, docs/export.md): the exported
step against the Python law sample by sample, the real floor's verdict (and that it fails the default law), the
option's reach, and the whole export (slow)."""
import ctypes
import dataclasses
import json
import math
import subprocess

import numpy as np
import pytest

from enuvo_gen.design.floor_gate import (TRAVEL_BOUND_M, floor_conditions, floor_stats, floor_verdict)
from enuvo_gen.hardware import Hardware
from enuvo_gen.design.integral import ANTI_WINDUP_S, INTEGRAL_WEIGHT, integral_law
from enuvo_gen.design.lqg import design_lqg
from enuvo_gen.errors import UsageError
from enuvo_gen.export.config import EXPORT_MARKER, ExportConfig, regenerate_command
from enuvo_gen.export.lqg import LQG_FILES
from enuvo_gen.export.modes import Designed, LqgMode, LqgPlan
from enuvo_gen.export.pipeline import export_c, export_context, generated_sources
from enuvo_gen.params import load_parameters
from enuvo_gen.sim.floor_loop import FloorConditions, FloorLoop, ImuModel, Supply
from enuvo_gen.sim.hardware_loop import HwRun


@pytest.fixture(scope="module")
def designs(runtime_model):
    """(params, hardware, the default lqg design, the same with design/integral.py's law, as integral_design
    builds it but for the region, which the slow export test covers)."""
    params = load_parameters()
    p, hw = params.plant_vector(), params.hardware
    d = design_lqg(runtime_model, p, hw, bound=False)
    law = integral_law(runtime_model, p, hw, d.weights)
    integral = dataclasses.replace(d, law=law, extra={"integral": {"integral_weight": INTEGRAL_WEIGHT,
                                                                   "anti_windup_s": ANTI_WINDUP_S}})
    return params, hw, d, integral


def _integral_c(tmp_path, runtime_model, designs, precision):
    """The --integral law's enuvo_lqg.c/.h as export-c renders them (LqgMode.parts), compiled to a shared object."""
    params, hw, _, integral = designs
    config = ExportConfig(precision=precision, rate=hw.rate, mode="lqg", saturation=hw.current_limit, integral=True)
    plan = LqgPlan(integral, hw, runtime_model, params.plant_vector())
    ctx, files = LqgMode().parts(export_context(config), config, Designed(params, None, None, plan))
    files = {**generated_sources(config, None), **files}
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    lib = tmp_path / f"libint_{precision}.so"
    subprocess.run(["cc", "-std=c99", "-O2", "-shared", "-fPIC", "-o", str(lib), LQG_FILES[0], "-lm"],
                   check=True, cwd=tmp_path)
    real = ctypes.c_double if precision == "double" else ctypes.c_float
    n = len(integral.law.states)

    class State(ctypes.Structure):
        _fields_ = [("magic", ctypes.c_uint32), ("xi", real * n), ("u_last", real)]

    dll = ctypes.CDLL(str(lib))
    for f in (dll.enuvo_lqg_init, dll.enuvo_lqg_step):
        f.restype = ctypes.c_int
    return ctx, files, dll, State, real


@pytest.mark.needs_cc
@pytest.mark.parametrize("precision", ["double", "float"])
def test_the_exported_integral_step_is_the_python_law_sample_by_sample(tmp_path, runtime_model, designs, precision):
    """The C step carries the integral state and its anti-windup: fed the same measurements (a seeded random walk
    large enough that the clamp cuts about a third of the samples), its current and every state entry follow
    design/integral.py's law (DiscreteLaw.step) for 2000 samples, to 1e-12 in double and, float, to 1e-5 of each
    entry (or of 1) against the float-rounded law; and the integral state moves by dt phi_m + k_aw (u - u_cmd) every sample."""
    _, hw, _, integral = designs
    law = integral.law
    if precision == "float":
        def f32(t):
            return tuple(f32(v) for v in t) if isinstance(t, tuple) else float(np.float32(t))
        law = dataclasses.replace(law, u_max=f32(law.u_max),
                                  **{k: f32(getattr(law, k)) for k in ("Ac", "Bu", "By", "Cc", "Dc", "E")})
    ctx, files, dll, State, real = _integral_c(tmp_path, runtime_model, designs, precision)
    assert b"Integral action" in files[LQG_FILES[1]] and ctx.lqg.integral.index == len(law.states) - 1
    rng = np.random.default_rng(27)
    ys = np.cumsum(rng.normal(scale=[0.004, 0.01, 0.05], size=(2000, 3)), axis=0)
    ys = ys.astype(np.float32).astype(float) if precision == "float" else ys
    state, u_out = State(), real()
    assert dll.enuvo_lqg_init(ctypes.byref(state), (real * 3)(*ys[0])) == 0
    xi = np.asarray(law.initial_state(list(ys[0])))
    a = law.arrays()
    z, dt = len(law.states) - 1, law.dt
    k_aw = a["Bu"][z]
    assert k_aw == pytest.approx(dt / (ANTI_WINDUP_S * law.K[-1]), rel=1e-6)
    clamped, err_u, err_xi = 0, 0.0, 0.0
    for y in ys:
        u_cmd = float(a["Cc"] @ xi + a["Dc"] @ y)
        xi_next, u = law.step(xi, y)
        assert dll.enuvo_lqg_step(ctypes.byref(state), (real * 3)(*y), ctypes.byref(u_out)) == 0
        # the integral's own update, from the law's rows: z' = z + dt phi_m + k_aw (u - u_cmd)
        # (float: of the float-rounded rows, to their rounding)
        assert xi_next[z] == pytest.approx(xi[z] + dt * y[1] + k_aw * (u - u_cmd),
                                           abs=1e-9, rel=0.0 if precision == "double" else 1e-5)
        clamped += abs(u_cmd) > law.u_max
        err_u = max(err_u, abs(u_out.value - u))
        err_xi = max(err_xi, float(np.max(np.abs(np.array(state.xi) - xi_next) / np.maximum(1.0, np.abs(xi_next)))))
        xi = np.array(state.xi) if precision == "float" else xi_next    # float: follow the C's own state
    assert 400 < clamped < 1600, clamped
    bound = 1e-12 if precision == "double" else 1e-5
    assert err_u <= bound and err_xi <= bound, (err_u, err_xi)


def test_the_floor_verdict_reads_a_known_run():
    """floor_stats/floor_verdict on a constructed run: a travel of 0.5 cm holds, one of 1.5 cm is not held, a tilt
    that swings 2 deg is not settled, a fall fails; the travel counts from the run's start, not from 0."""
    r_t, t = 0.025, np.arange(0, 120.0, 1e-2)

    def run(travel_m, swing_deg=0.0, fell=False):
        x = np.zeros((len(t), 4))
        x[:, 0] = math.radians(1.3) + math.radians(swing_deg) * np.sin(t)
        x[:, 2] = 0.3 / r_t + np.where(t > 30, travel_m, 0.0) / r_t - x[:, 0]      # s = r_t (theta + phi)
        return HwRun(t=t, x=x, u=np.full(len(t), 0.2), xi=np.empty((0, 1)), fell=fell, duration=t[-1])

    held = floor_stats(run(0.005), r_t)
    assert held["max_travel_m"] == pytest.approx(0.005, abs=1e-12) == held["travel_m"]
    assert floor_verdict(held) == "holds"
    assert floor_verdict(floor_stats(run(1.5 * TRAVEL_BOUND_M), r_t)).startswith("not held")
    assert floor_verdict(floor_stats(run(0.0, swing_deg=2.0), r_t)).startswith("not settled")
    assert floor_verdict(floor_stats(run(0.0, fell=True), r_t)) == "fell"


def test_the_floor_verdict_fails_the_default_law_on_a_slope_and_holds_the_integral_one(runtime_model, designs):
    """On +5 deg (30 s from the gate's 5 deg start, IMU noise) the default law settles ~47 cm uphill: not held;
    the integral law is back within the bound. (The gate's own 10-minute runs: the slow export test.)"""
    params, hw, d, integral = designs
    loop, p = FloorLoop(runtime_model), params.plant_vector()
    r_t = p[list(runtime_model.config["plant_parameter_names"]).index("r_t")]
    c = next(c for c in floor_conditions(hw) if c.name == "slope +5 deg")
    supply = Supply(hw.supply_voltage, hw.resistance, hw.k_e)

    def stats(law):
        return floor_stats(loop.run(law, [math.radians(5.0), 0, 0, 0], 30.0, c.floor(), c.imu(), supply,
                                    quantum=hw.phi_quantum), r_t, window_s=5.0)

    default, held = stats(d.law), stats(integral.law)
    assert floor_verdict(default).startswith("not held") and default["max_travel_m"] > 0.4
    assert floor_verdict(held) == "holds", held


def test_integral_is_an_lqg_current_driver_option(tmp_path):
    with pytest.raises(UsageError, match="--mode lqg only"):
        export_c(tmp_path / "a", mode="lq_est", integral=True)
    with pytest.raises(UsageError, match="current driver only"):
        export_c(tmp_path / "b", driver="voltage", integral=True)
    from enuvo_gen import api
    with pytest.raises(UsageError, match="--mode lqg only"):         # the API passes the option through
        api.export(tmp_path / "c", mode="bs_sf", gains="file", integral=True)
    assert not any((tmp_path / n).exists() for n in "abc")
    plain = ExportConfig(mode="lqg", saturation=1.0)
    assert "--integral" not in regenerate_command(plain)
    assert regenerate_command(dataclasses.replace(plain, integral=True)) == regenerate_command(plain) + " --integral"


@pytest.mark.slow
@pytest.mark.needs_cc
def test_the_integral_export_is_gated_on_the_real_floor(tmp_path):
    """export-c --integral (float): the marker says it, the README's floor table has every condition held within
    1 cm under the three integrations (run in the exported C: export/floor_harness.py), and it reports the Coulomb
    hunting it does not cure; design.toml records q_z."""
    out = export_c(tmp_path / "int", integral=True)
    marker = json.loads((out / EXPORT_MARKER).read_text())
    assert marker["integral"] is True and marker["gate_passed"] and marker["regenerate"].endswith("--integral")
    readme = (out / "README.md").read_text()
    rows = [ln for ln in readme.splitlines() if ln.startswith("| ") and "| holds | yes |" in ln]
    assert len(rows) == len(floor_conditions(Hardware())), readme
    for row in rows:
        assert abs(float(row.split("|")[4])) < 100 * TRAVEL_BOUND_M
    assert "Coulomb friction still hunts" in readme and "| 0.015 |" in readme and "`K_z`" in readme
    assert "the exported float C law against the generated real-floor plant's C" in readme   # floor_harness ran
    assert load_parameters(out / "design.toml").design["integral_weight"] == INTEGRAL_WEIGHT


def test_the_floor_gate_is_kept_by_the_law_the_plant_and_the_code(runtime_model, designs, monkeypatch):
    """The store's key of the floor gate and of the hunting holds the law's matrices, the generated model's manifest
    and the sources of the gate, the findings' measures and the floor loop: a changed one is a new entry."""
    from pathlib import Path

    from enuvo_gen.design import floor_findings, floor_gate
    from enuvo_gen.sim import floor_loop

    keys = {}

    def capture(kind, key, build):
        keys[kind] = key
        raise LookupError("captured")

    monkeypatch.setattr(floor_gate, "cached_json", capture)
    params, hw, d, integral = designs
    for run in (floor_gate.floor_gate, floor_gate.hunting):
        with pytest.raises(LookupError):
            run(runtime_model, params.plant_vector(), integral.law, hw)
    manifest = (Path(runtime_model.directory) / "manifest.json").read_bytes()
    for kind in ("floor_gate", "floor_hunting"):
        for module in (floor_gate, floor_findings, floor_loop):
            assert Path(module.__file__).read_bytes() in keys[kind], (kind, module.__name__)
        assert manifest in keys[kind] and json.dumps(integral.law.Ac).encode() in keys[kind]
    integral_key = keys["floor_gate"]
    with pytest.raises(LookupError):
        floor_gate.floor_gate(runtime_model, params.plant_vector(), d.law, hw)
    assert keys["floor_gate"] != integral_key and keys["floor_gate"] != keys["floor_hunting"]
