"""The real-floor gate in C (export/floor_harness.py, templates/export/floor_gate.c.jinja; docs/floor.md, "The floor
gate in C"): the exported law's C against the generated enuvo_floor.c reproduces sim/floor_loop.py's run, and the
gate's store key names the built program."""
import dataclasses
import math

import numpy as np
import pytest

from enuvo_gen.design import floor_gate
from enuvo_gen.design.integral import ANTI_WINDUP_S, INTEGRAL_WEIGHT, integral_law
from enuvo_gen.design.lqg import design_lqg
from enuvo_gen.export.config import ExportConfig
from enuvo_gen.export.floor_harness import NOISE_CHANNELS, CFloorLoop, c_noise
from enuvo_gen.export.lqg import LQG_FILES
from enuvo_gen.export.modes import Designed, LqgMode, LqgPlan
from enuvo_gen.export.pipeline import export_context, generated_sources
from enuvo_gen.params import load_parameters
from enuvo_gen.sim import noise
from enuvo_gen.sim.floor_loop import FloorConditions, FloorLoop, ImuModel, Supply, wheel_travel

pytestmark = pytest.mark.needs_cc


@pytest.fixture(scope="module")
def integral(runtime_model):
    """(params, hardware, the --integral law's design as integral_design builds it but for the region)."""
    params = load_parameters()
    p, hw = params.plant_vector(), params.hardware
    d = design_lqg(runtime_model, p, hw, bound=False)
    law = integral_law(runtime_model, p, hw, d.weights)
    return params, hw, dataclasses.replace(d, law=law, extra={"integral": {"integral_weight": INTEGRAL_WEIGHT,
                                                                           "anti_windup_s": ANTI_WINDUP_S}})


def _c_loop(folder, runtime_model, integral, precision):
    """The harness built against the --integral law's C as export-c renders it (LqgMode.parts) in ``folder``."""
    params, hw, d = integral
    config = ExportConfig(precision=precision, rate=hw.rate, mode="lqg", saturation=hw.current_limit, integral=True)
    plan = LqgPlan(d, hw, runtime_model, params.plant_vector())
    ctx, files = LqgMode().parts(export_context(config), config, Designed(params, None, None, plan))
    for name, data in {**generated_sources(config, None), **files}.items():
        (folder / name).write_bytes(data)
    return CFloorLoop(folder, ctx, LQG_FILES[0], runtime_model.config["plant_parameter_names"], hw.rate)


#: (floor, IMU, method, substeps, supply voltage [V]) tried: a slope without noise on a 3 V supply (its window cuts
#: the recovery's current: the run differs from the ideal source's by 1.8 rad); the other slope with the offset,
#: both biases and the datasheet noise; Coulomb friction at its stiff smoothing under Dormand-Prince 5 with the noise.
CASES = [
    (FloorConditions(slope=math.radians(5.0), coulomb_torque=0.0), ImuModel(noise=False), "rk4", 1, 3.0),
    (FloorConditions(slope=math.radians(-5.0), cog_offset=math.radians(-3.0), coulomb_torque=0.0),
     ImuModel(noise=True, accel_bias=(-0.49, 0.0), gyro_bias=-0.01745), "rk4", 2, 6.0),
    pytest.param((FloorConditions(coulomb_smoothing=0.001), ImuModel(noise=True), "dp5", 8, 6.0),
                 marks=pytest.mark.slow),
]


@pytest.mark.parametrize("case", CASES, ids=["slope", "slope-offset-biases-noise", "coulomb-dp5"])
def test_the_c_floor_loop_is_the_python_floor_loop_with_an_exact_encoder(tmp_path, runtime_model, integral, case):
    """10 s from 5 deg on the supply's window, the same noise (the harness's splitmix64, given to the Python loop): every
    state, the current, the fused tilt and the travel of the C run (double law, double plant) equal
    sim/floor_loop.py's to 1e-9 (absolute, states in rad and rad/s up to ~20, travel in m).

    Why 1e-9: both evaluate the same derived plant in double, printed twice (CasADi's SX from the .casadi file, and
    the SymPy C printer's CSE in enuvo_floor.c), so each evaluation differs by a few ulps (~1e-16 relative); with an
    exact encoder the closed loop is contracting, so rounding does not grow (measured: 2e-11 at most over 60 s in
    each case). With the quantised encoder it does: a difference of one ulp flips a count some time, and from
    there the runs differ by the loop's response to one count (1.3 mm in 60 s measured) -- that is the encoder, not
    the harness, so the gate's own quantised runs are compared by their verdicts (the slow export test)."""
    params, hw, _ = integral
    floor, imu, method, substeps, volts = case
    c_loop = _c_loop(tmp_path, runtime_model, integral, "double")
    law, p = integral[2].law, params.plant_vector()
    supply = Supply(volts, hw.resistance, hw.k_e)
    x0, duration = (math.radians(5.0), 0.0, 0.0, 0.0), 10.0
    c_run = c_loop.run(law, x0, duration, floor, imu, supply, p_plant=p, method=method, substeps=substeps)
    py_run = FloorLoop(runtime_model).run(law, x0, duration, floor, imu, supply, p_plant=p, method=method,
                                          substeps=substeps, noise=c_noise(imu, int(round(duration * hw.rate))))
    assert not c_run.fell and not py_run.fell and c_run.x.shape == py_run.x.shape == (10001, 4)
    assert np.max(np.abs(c_run.x)) > 1.0       # it moved: the recovery from 5 deg
    np.testing.assert_allclose(c_run.x, py_run.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(c_run.u, py_run.u, rtol=0, atol=1e-9)
    np.testing.assert_allclose(c_run.extra["fused_tilt"], py_run.extra["fused_tilt"], rtol=0, atol=1e-9)
    r_t = p[list(runtime_model.config["plant_parameter_names"]).index("r_t")]
    np.testing.assert_allclose(wheel_travel(c_run, r_t), wheel_travel(py_run, r_t), rtol=0, atol=1e-10)


def test_the_float_law_in_c_stays_with_the_double_law(tmp_path, runtime_model, integral):
    """The float export's law (float C) on the same floor as the double Python law, exact encoder, the noise on, a
    slope and an offset: the travel agrees to 0.1 mm over 20 s and the current to 1 mA -- float rounding of the law
    (1e-7 relative), not a different loop (a bias or a missing term moves either by far more: 0.1 mm is 1/100 of the
    gate's bound)."""
    params, hw, _ = integral
    floor, imu = CASES[1][:2]
    c_loop = _c_loop(tmp_path, runtime_model, integral, "float")
    law, p = integral[2].law, params.plant_vector()
    supply = Supply(hw.supply_voltage, hw.resistance, hw.k_e)
    x0 = (math.radians(5.0), 0.0, 0.0, 0.0)
    c_run = c_loop.run(law, x0, 20.0, floor, imu, supply, p_plant=p, substeps=2)
    py_run = FloorLoop(runtime_model).run(law, x0, 20.0, floor, imu, supply, p_plant=p, substeps=2,
                                          noise=c_noise(imu, 20000))
    r_t = p[list(runtime_model.config["plant_parameter_names"]).index("r_t")]
    assert np.max(np.abs(wheel_travel(c_run, r_t) - wheel_travel(py_run, r_t))) < 1e-4
    assert np.max(np.abs(c_run.u - py_run.u)) < 1e-3


def test_the_harness_noise_is_splitmix64_on_three_channels():
    """c_noise is sim/noise.py's counter-based normals at 3 channels per sample (the C's counters 2 (3k + j)),
    scaled by the IMU's per-sample sigmas; the 2-channel default of the lqg example is unchanged."""
    imu = ImuModel()
    n = c_noise(imu, 1000)
    assert n.shape == (1000, 3) and NOISE_CHANNELS == 3
    np.testing.assert_array_equal(n[:, 2], noise.normals(imu.seed, 2, 1000, channels=3) * imu.sigmas()[2])
    assert not np.array_equal(noise.normals(imu.seed, 1, 10, channels=3), noise.normals(imu.seed, 1, 10))
    assert abs(np.std(n[:, 0]) / imu.sigmas()[0] - 1.0) < 0.1


def test_the_c_gate_is_kept_by_its_program(tmp_path, runtime_model, integral, monkeypatch):
    """The store key of the gate run in C holds the built harness's bytes (a changed harness or law C is a new
    entry) and differs from the Python runner's key."""
    keys = {}

    def capture(kind, key, build):
        keys[kind] = key
        raise LookupError("captured")

    monkeypatch.setattr(floor_gate, "cached_json", capture)
    params, hw, d = integral
    c_loop = _c_loop(tmp_path, runtime_model, integral, "float")
    for loop in (c_loop, None):
        with pytest.raises(LookupError):
            floor_gate.floor_gate(runtime_model, params.plant_vector(), d.law, hw, loop)
        keys[loop is None] = keys.pop("floor_gate")
    assert c_loop.identity in keys[False] and c_loop.identity not in keys[True] and keys[False] != keys[True]
