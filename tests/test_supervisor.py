"""The supervisor (issue 16): speed command, fall cut-off, soft start, rate check; C vs Python twin (SIL),
and the drive 0.3 m/s - stop - hold on the derived model with the declared impairments."""
import ctypes
import math
import shutil
import subprocess

import numpy as np
import pytest

from enuvo_gen.design.supervisor import CURRENT_FRACTION, design_supervisor
from enuvo_gen.sim.supervisor import DT_TOLERANCE, SupervisorConfig
from enuvo_gen.export.supervisor import SUPERVISOR_FILES
from enuvo_gen.sim.supervisor import Supervisor

pytestmark = pytest.mark.needs_cc

_SHIM = r"""
#include <stddef.h>
#include "enuvo_supervisor.h"
typedef %(real)s real_t;
static enuvo_supervisor_t g;
int shim_init(const double *y0, int n, int use_config, double fall, double soft, double accel)
{
    real_t y[8];
    enuvo_supervisor_config_t c;
    int j;
    for (j = 0; j < n; ++j) { y[j] = (real_t)y0[j]; }
    c.fall_tilt = (real_t)fall; c.soft_start = (real_t)soft; c.max_accel = (real_t)accel;
    return (int)enuvo_supervisor_init(&g, use_config ? &c : NULL, y);
}
int shim_set_speed(double v) { return (int)enuvo_supervisor_set_speed(&g, (real_t)v); }
int shim_step(const double *y0, int n, double dt, double *u)
{
    real_t y[8];
    real_t out = (real_t)99;
    int j;
    int s;
    for (j = 0; j < n; ++j) { y[j] = (real_t)y0[j]; }
    s = (int)enuvo_supervisor_step(&g, y, (real_t)dt, &out);
    *u = (double)out;
    return s;
}
int shim_shift(double s) { return (int)enuvo_supervisor_shift_phi(&g, (real_t)s); }
void shim_reference(double *out)
{
    out[0] = (double)g.ref[2]; out[1] = (double)g.speed_ref; out[2] = (double)(g.ref[1] + g.ref[3]);
}
"""
#: The voltage-mode shim's extra: the duty the supervisor leaves for the H-bridge.
_SHIM_DUTY = r"""
double shim_duty(void) { return (double)g.lqg.duty; }
"""


@pytest.fixture(scope="module")
def designed():
    """(model, p, hardware, lqg design, supervisor design) of the shipped parameter file."""
    from enuvo_gen.design.lqg import design_lqg
    from enuvo_gen.params import load_parameters
    from enuvo_gen.sim.loader import load_model

    params = load_parameters()
    model, p, hw = load_model(), params.plant_vector(), params.hardware
    d = design_lqg(model, p, hw, bound=False)        # the supervisor reads the law and the region, not the bound
    return model, p, hw, d, design_supervisor(model, p, d)


def _voltage_design(designed, **keys):
    import dataclasses

    from enuvo_gen.design.lqg import design_lqg

    model, p, hw, _, _ = designed
    hw = dataclasses.replace(hw, driver="voltage", **keys)
    d = design_lqg(model, p, hw, bound=False)
    return model, p, hw, d, design_supervisor(model, p, d)


@pytest.fixture(scope="module")
def designed_voltage(designed):
    """The same with the voltage-mode driver at its default motor and supply (docs/design.md)."""
    return _voltage_design(designed)


#: A supply low enough that its window binds the total current during the drive (232 samples near the top
#: speed, measured) while the robot still drives and stops: 1.75 V at 4 ohm.
LOW_SUPPLY_V = 1.75


@pytest.fixture(scope="module")
def designed_low_supply(designed):
    return _voltage_design(designed, supply_voltage=LOW_SUPPLY_V)


def _c_factory(designed, tmp_path_factory):
    """precision -> a ctypes-loaded supervisor (the exported C of ``designed``) behind the twin's interface."""
    from dataclasses import replace

    from enuvo_gen.export.config import ExportConfig
    from enuvo_gen.export.context import render_export
    from enuvo_gen.export.lqg import LQG_FILES, MOTOR_FILES, lqg_part
    from enuvo_gen.export.pipeline import export_context
    from enuvo_gen.export.supervisor import render_supervisor, supervisor_part
    from enuvo_gen.io.resources import packaged_model_dir

    model, p, hw, d, sd = designed
    voltage = d.law.voltage
    libs = {}

    def build(precision):
        folder = tmp_path_factory.mktemp(f"sup_{precision}_{'voltage' if voltage else 'current'}")
        config = ExportConfig(precision=precision, rate=hw.rate, mode="lqg", saturation=hw.current_limit)
        ctx = replace(export_context(config), lqg=lqg_part(d, hw, model, p, config),
                      supervisor=supervisor_part(sd, precision))
        sub = "c" if precision == "double" else "c_float"
        motor = list(MOTOR_FILES) if voltage else []
        for name in ["enuvo_controller.h"] + motor:
            shutil.copy(packaged_model_dir() / sub / name, folder)
        for name, template in ((LQG_FILES[0], "export/lqg.c.jinja"), (LQG_FILES[1], "export/lqg.h.jinja")):
            (folder / name).write_text(render_export(template, ctx))
        for name, text in render_supervisor(ctx).items():
            (folder / name).write_text(text)
        (folder / "shim.c").write_text(_SHIM % {"real": precision} + (_SHIM_DUTY if voltage else ""))
        flags = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wconversion"]
        if precision == "float":
            flags.append("-Wdouble-promotion")
        subprocess.run(["gcc", *flags, "-c", SUPERVISOR_FILES[0], "-o", "sup.o"], cwd=folder, check=True)
        lib = folder / "libsup.so"
        subprocess.run(["gcc", "-std=c99", "-O2", "-shared", "-fPIC", "-o", str(lib), "shim.c", LQG_FILES[0],
                        SUPERVISOR_FILES[0], *[m for m in motor if m.endswith(".c")], "-lm"], cwd=folder, check=True)
        return ctypes.CDLL(str(lib))

    def get(precision="double"):
        if precision not in libs:
            libs[precision] = build(precision)
        return CSupervisor(libs[precision])
    return get


@pytest.fixture(scope="module")
def c_supervisor(designed, tmp_path_factory):
    """precision -> a factory of ctypes-loaded supervisors (the exported C) behind the twin's interface."""
    return _c_factory(designed, tmp_path_factory)


@pytest.fixture(scope="module")
def c_voltage_supervisor(designed_voltage, tmp_path_factory):
    """The same for the voltage-mode export."""
    return _c_factory(designed_voltage, tmp_path_factory)


@pytest.fixture(scope="module")
def c_low_supply_supervisor(designed_low_supply, tmp_path_factory):
    return _c_factory(designed_low_supply, tmp_path_factory)


_NAMES = {0: "OK", 1: "NULL_POINTER", 2: "NOT_INITIALISED", 3: "BAD_DT", 4: "BAD_MEASUREMENT", 5: "BAD_CONFIG",
          6: "NONFINITE_RESULT", 7: "FALLEN"}


class CSupervisor:
    """The exported C supervisor with the Python twin's interface."""

    def __init__(self, lib):
        self.lib = lib
        self.lib.shim_step.argtypes = [ctypes.POINTER(ctypes.c_double), ctypes.c_int, ctypes.c_double,
                                       ctypes.POINTER(ctypes.c_double)]
        self.lib.shim_init.argtypes = [ctypes.POINTER(ctypes.c_double), ctypes.c_int, ctypes.c_int] + \
            [ctypes.c_double] * 3
        self.lib.shim_set_speed.argtypes = [ctypes.c_double]

    @staticmethod
    def _arr(y):
        return (ctypes.c_double * len(y))(*[float(v) for v in y])

    def init(self, y0, config=None):
        c = config or SupervisorConfig(0.1, 0.0, 1.0)
        return _NAMES[self.lib.shim_init(self._arr(y0), len(y0), config is not None, c.fall_tilt, c.soft_start,
                                         c.max_accel)]

    def set_speed(self, v):
        return _NAMES[self.lib.shim_set_speed(v)]

    def step(self, y, dt):
        u = ctypes.c_double()
        s = self.lib.shim_step(self._arr(y), len(y), dt, ctypes.byref(u))
        return _NAMES[s], u.value

    def shift_phi(self, shift):
        self.lib.shim_shift.argtypes = [ctypes.c_double]
        return _NAMES[self.lib.shim_shift(shift)]

    def reference(self):
        out = (ctypes.c_double * 3)()
        self.lib.shim_reference(out)
        return out[0], out[1], out[2]

    def duty(self):
        self.lib.shim_duty.restype = ctypes.c_double
        return self.lib.shim_duty()


def _run(designed, controller, schedule, duration, x0=(0.0, 0.0, 0.0, 0.0), noise=True, bias_sign=1.0,
         substeps=2, dt_of=None, quantised=True):
    import dataclasses

    from enuvo_gen.sim.hardware_loop import impairments
    from enuvo_gen.sim.supervised import run_supervised

    model, p, hw, d, sd = designed
    imp = impairments(hw, bias_sign=bias_sign, noise=noise)
    if not quantised:
        imp = dataclasses.replace(imp, quantum=0.0)
    return run_supervised(model, controller, hw.rate, hw.delay, hw.gyro, p, imp, schedule, duration, x0, substeps,
                          dt_of, drive=d.law.drive if d.law.voltage else None)


@pytest.mark.slow
def test_sil_drive_stop_hold_c_equals_python(designed, c_supervisor):
    """The drive with the declared noise and biases: the C (double) and the twin agree sample by sample in closed
    loop (encoder quantisation off: a 1e-15 rad difference may move a count by a sample, and the runs then part,
    both right); with the encoder on, the C fed the twin's own measurements returns the twin's currents."""
    from enuvo_gen.sim.supervised import DRIVE_TOTAL_S, drive_schedule

    model, p, hw, d, sd = designed
    schedule = drive_schedule(sd.wheel_radius)
    py = _run(designed, Supervisor(sd, d.law), schedule, DRIVE_TOTAL_S, quantised=False)
    c = _run(designed, c_supervisor("double"), schedule, DRIVE_TOTAL_S, quantised=False)
    assert py.status == c.status and set(py.status) == {"OK"}
    assert np.max(np.abs(py.x[:, [0, 2]] - c.x[:, [0, 2]])) <= 1e-9
    assert np.max(np.abs(py.u - c.u)) <= 1e-9
    assert np.max(np.abs(py.speed_ref - c.speed_ref)) <= 1e-9
    run = _run(designed, Supervisor(sd, d.law), schedule, DRIVE_TOTAL_S)
    sup = c_supervisor("double")
    assert sup.init(run.y[0]) == "OK"
    u = []
    for k, y in enumerate(run.y):
        if k == 0 or run.command[k] != run.command[k - 1]:
            sup.set_speed(run.command[k])
        status, uk = sup.step(y, d.law.dt)
        assert status == "OK"
        u.append(uk)
    assert np.max(np.abs(np.array(u) - run.u)) <= 1e-9


#: The drive's stated bounds (docs/design.md, "How the design picks the tracking gains"; measured there).
MAX_TILT_DEG = 7.0
MAX_OVERSHOOT = 0.15            # the wheel's speed over the command, anywhere in the run (the peak is at the stop)
MAX_OVERSHOOT_HELD = 0.05       # ... while the command is held at 0.3 m/s
MAX_STOP_M = 0.15               # distance after the stop command
STOP_VS_LINEAR_M = 0.02         # ... against the linear reference model's own stop


def _drive_figures(run, r, rate, voltage=False):
    """(max tilt [deg], peak current [A] (voltage: the motor's), overshoot, overshoot while held, stop distance [m], cruise speed [m/s],
    last 2 s: max speed [m/s] and position range [m]) of a drive run (the plant's true state)."""
    from enuvo_gen.sim.supervised import DRIVE_LENGTH_S, DRIVE_SPEED_MS, DRIVE_START_S, DRIVE_TOTAL_S

    t = run.t
    speed = r * (run.x[:, 1] + run.x[:, 3])
    position = r * (run.x[:, 0] + run.x[:, 2])
    stop_t = DRIVE_START_S + DRIVE_LENGTH_S
    stop = int(round(stop_t * rate))
    held = (t >= DRIVE_START_S) & (t < stop_t)
    cruise = (t >= stop_t - 1.0) & (t < stop_t)
    last = t >= DRIVE_TOTAL_S - 2.0
    return (float(np.max(np.abs(np.degrees(run.x[:, 0])))), float(np.max(np.abs(run.motor if voltage else run.u))),
            float(np.max(speed)) / DRIVE_SPEED_MS - 1.0, float(np.max(speed[held])) / DRIVE_SPEED_MS - 1.0,
            float(position[-1] - position[stop]), float(np.mean(speed[cruise])), float(np.max(np.abs(speed[last]))),
            float(np.ptp(position[last])))


def _check_drive(designed, bias_sign):
    """0.3 m/s for 5 s, stop, hold on the twin with the declared impairments (voltage mode: driven by the duty):
    every stated bound at plant substeps 2 and 4, and no figure moved by more than 1 % of its bound."""
    from enuvo_gen.sim.supervised import DRIVE_LENGTH_S, DRIVE_SPEED_MS, DRIVE_TOTAL_S, drive_schedule

    model, p, hw, d, sd = designed
    r = sd.wheel_radius
    runs = [_run(designed, Supervisor(sd, d.law, model), drive_schedule(r), DRIVE_TOTAL_S, bias_sign=bias_sign,
                 substeps=n) for n in (2, 4)]
    figures = []
    for run in runs:
        assert not run.fell and set(run.status) == {"OK"}
        tilt, peak, overshoot, held, stop, cruise, still, spread = _drive_figures(run, r, hw.rate, d.law.voltage)
        assert tilt <= MAX_TILT_DEG
        assert peak <= 1.2 * CURRENT_FRACTION * hw.current_limit        # within the limit, near the design's share
        assert overshoot <= MAX_OVERSHOOT and held <= MAX_OVERSHOOT_HELD
        assert 0.0 < stop <= MAX_STOP_M and abs(stop - sd.stop_distance) <= STOP_VS_LINEAR_M
        assert abs(cruise - DRIVE_SPEED_MS) <= 0.05 * DRIVE_SPEED_MS
        assert run.x[-1, 2] * r >= 0.9 * DRIVE_SPEED_MS * DRIVE_LENGTH_S     # the origin is not restored
        assert still <= 0.01 and spread <= 0.01                              # held still
        figures.append(np.array([tilt, peak, overshoot, held, stop]))
    # converged: the halved substep moves no figure by more than 1 % of its bound
    bounds = np.array([MAX_TILT_DEG, hw.current_limit, MAX_OVERSHOOT, MAX_OVERSHOOT_HELD, MAX_STOP_M])
    assert np.all(np.abs(figures[0] - figures[1]) <= 0.01 * bounds)


@pytest.mark.slow
@pytest.mark.parametrize("bias_sign", [1.0, -1.0])
def test_drive_03_ms_stops_and_holds_within_stated_bounds(designed, bias_sign):
    """0.3 m/s for 5 s, stop, hold, with the declared impairments: tilt, current, overshoot, stop distance within
    the stated bounds, speed tracked, held still; every figure the same at a halved plant substep."""
    _check_drive(designed, bias_sign)


@pytest.mark.slow
def test_voltage_drive_stops_and_holds_within_stated_bounds(designed_voltage):
    """The same drive and bounds with the voltage-mode driver: the twin's law clamps the total current into the
    supply's window at its speed estimate (the reference model's phi'_ref added), the plant is driven by the held
    duty x V_s with the back-EMF at the true speed; the peak is the motor's own current."""
    _check_drive(designed_voltage, 1.0)


@pytest.mark.slow
@pytest.mark.parametrize("supply", ["default", "low"])
def test_sil_voltage_drive_c_equals_python(request, supply):
    """Voltage mode, closed loop with the declared noise and biases (encoder quantisation off, as in the
    current-mode SIL): the C (double) and the twin agree sample by sample in the plant's path, the current
    commanded, the motor's current (the duty x V_s driving the plant) and the reference; at the default supply
    and at LOW_SUPPLY_V, where the supply's window clamps the total current."""
    from enuvo_gen.sim.supervised import DRIVE_TOTAL_S, drive_schedule

    designed = request.getfixturevalue("designed_voltage" if supply == "default" else "designed_low_supply")
    factory = request.getfixturevalue("c_voltage_supervisor" if supply == "default" else "c_low_supply_supervisor")
    model, p, hw, d, sd = designed
    schedule = drive_schedule(sd.wheel_radius)
    py = _run(designed, Supervisor(sd, d.law, model), schedule, DRIVE_TOTAL_S, quantised=False)
    c = _run(designed, factory("double"), schedule, DRIVE_TOTAL_S, quantised=False)
    if supply == "low":                                   # the window binds the total (not only the soft start)
        drive = d.law.drive
        high = (drive[3] - drive[2] * drive[0] * py.x[:, 3]) / drive[1]
        assert np.sum(py.u >= high - 0.02) > 50
    assert py.status == c.status and set(py.status) == {"OK"}
    assert np.max(np.abs(py.x[:, [0, 2]] - c.x[:, [0, 2]])) <= 1e-9
    assert np.max(np.abs(py.u - c.u)) <= 1e-9
    assert np.max(np.abs(py.motor - c.motor)) <= 1e-9
    assert np.max(np.abs(py.speed_ref - c.speed_ref)) <= 1e-9
    assert np.max(np.abs(py.motor)) > 0.2                 # the drive needs a real current


def test_the_voltage_twin_needs_the_model(designed_voltage):
    model, p, hw, d, sd = designed_voltage
    with pytest.raises(ValueError, match="motor functions"):
        Supervisor(sd, d.law)


@pytest.mark.slow
@pytest.mark.parametrize("driver", ["current", "voltage"])
def test_float_c_drive_meets_the_stated_bounds(request, driver):
    """The exported float C (what a Cortex-M4F runs; built -Werror -Wconversion -Wdouble-promotion) in closed
    loop on the drive, with the declared impairments: the same stated bounds, and within a few encoder counts of
    the twin's path; in both driver modes."""
    from enuvo_gen.sim.supervised import DRIVE_TOTAL_S, drive_schedule

    designed = request.getfixturevalue("designed" if driver == "current" else "designed_voltage")
    factory = request.getfixturevalue("c_supervisor" if driver == "current" else "c_voltage_supervisor")
    model, p, hw, d, sd = designed
    r = sd.wheel_radius
    c = _run(designed, factory("float"), drive_schedule(r), DRIVE_TOTAL_S)
    py = _run(designed, Supervisor(sd, d.law, model), drive_schedule(r), DRIVE_TOTAL_S)
    assert not c.fell and set(c.status) == {"OK"}
    tilt, peak, overshoot, held, stop, cruise, still, spread = _drive_figures(c, r, hw.rate, d.law.voltage)
    assert tilt <= MAX_TILT_DEG and peak <= 1.2 * CURRENT_FRACTION * hw.current_limit
    assert overshoot <= MAX_OVERSHOOT and held <= MAX_OVERSHOOT_HELD
    assert 0.0 < stop <= MAX_STOP_M and abs(stop - sd.stop_distance) <= STOP_VS_LINEAR_M
    assert still <= 0.01 and spread <= 0.01
    assert np.max(np.abs(c.x[:, 2] - py.x[:, 2])) <= 5 * hw.phi_quantum


def test_max_acceleration_keeps_any_step_command_within_the_fraction(designed):
    """On the linear reference model, acceleration pulses of a_max of any length need at most the fraction of the
    limit beyond the friction current of the speed reached, and some length needs it (a_max is the largest such
    acceleration)."""
    model, p, hw, d, sd = designed
    ref, a = sd.reference, sd.default.max_accel
    n = 6000
    _, g, _ = ref.ramp_response(a, n)
    g = g - ref.current_per_speed * a * d.law.dt * np.arange(n)
    peaks = [np.max(np.abs(g - np.concatenate([np.zeros(m), g[:-m]]))) for m in (50, 200, 400, 700, 1000, 2000)]
    limit = CURRENT_FRACTION * hw.current_limit
    assert max(peaks) <= limit * (1 + 1e-9)
    assert max(peaks) >= 0.9 * limit
    assert np.max(np.abs(g)) < limit          # a plain ramp needs less than the pulse that ends it


def test_reference_model_tracks_a_speed_step_without_overshoot(designed):
    """The linear reference model (module doc): rate-limited steps of any size are followed by the wheel speed
    psi' without passing the command while it rises, and psi' lags the ramp by the design's lag."""
    model, p, hw, d, sd = designed
    ref, dt = sd.reference, d.law.dt
    n = 8000
    h, _, _ = ref.ramp_response(1.0, n)
    for m in (1, 30, 300, 1000, 3000):        # a step of size m dt (rad/s) at a unit rate: h(t) - h(t - m dt)
        step = (h - np.concatenate([np.zeros(m), h[:-m]])) / (m * dt)
        assert np.max(step) <= 1.0 + 1e-9, m
        assert abs(step[-1] - 1.0) <= 1e-3, m
    assert abs((n * dt - h[-1]) - ref.lag) <= 1e-3      # the lag the design reports (its response is longer)
    assert ref.K[2] == 0.0                              # no position term: the stop is not pulled back


@pytest.mark.parametrize("phi0", [0.0, 0.3])
def test_zero_command_leaves_the_regulator_loop_unchanged(designed, phi0):
    """At zero command the reference stays at rest: the supervisor's currents are the lqg's own (bit for bit with
    the encoder's zero at 0; to rounding of phi - phi0 with another zero) on the measurements of a noisy 5 deg
    start (no soft start)."""
    model, p, hw, d, sd = designed
    run = _run(designed, Supervisor(sd, d.law), [], 2.0, x0=(math.radians(5.0), 0.0, 0.0, 0.0))

    def shifted(y):
        return [v + (phi0 if j == sd.phi_index else 0.0) for j, v in enumerate(y)]

    sup = Supervisor(sd, d.law)
    assert sup.init(shifted(run.y[0]), SupervisorConfig(sd.default.fall_tilt, 0.0, sd.default.max_accel)) == "OK"
    xi = d.law.initial_state(list(run.y[0]))
    for y in run.y:
        status, u = sup.step(shifted(y), d.law.dt)
        xi, u_lqg = d.law.step(xi, list(y))
        assert status == "OK"
        assert u == u_lqg if phi0 == 0.0 else abs(u - u_lqg) <= 1e-9


@pytest.fixture(scope="module")
def drivers(designed, c_supervisor, designed_voltage, c_voltage_supervisor):
    """driver -> (designed, C factory) of the current- or voltage-mode export (set up before the tests' calls)."""
    return {"current": (designed, c_supervisor), "voltage": (designed_voltage, c_voltage_supervisor)}


@pytest.mark.parametrize("driver", ["current", "voltage"])
@pytest.mark.parametrize("precision", ["double", "float"])
def test_fall_cutoff_latches_zero_current_until_init(drivers, driver, precision):
    """Pushed past the fall tilt: FALLEN and 0 A from then on, C and Python alike; init restarts (both drivers;
    in voltage mode the duty given to the driver is 0 after FALLEN)."""
    designed, c_supervisor = drivers[driver]
    model, p, hw, d, sd = designed
    py = _run(designed, Supervisor(sd, d.law, model), [], 1.0, x0=(0.0, 6.0, 0.0, 0.0), noise=False)
    c_sup = c_supervisor(precision)
    c = _run(designed, c_sup, [], 1.0, x0=(0.0, 6.0, 0.0, 0.0), noise=False)
    for run in (py, c):
        k = run.status.index("FALLEN")
        assert set(run.status[:k]) == {"OK"} and set(run.status[k:]) == {"FALLEN"}
        assert np.all(run.u[k:] == 0.0) and len(run.status) - k > 100
        assert abs(run.x[k, 0]) > sd.default.fall_tilt - 0.01
    assert py.status == c.status
    bound = 1e-9 if precision == "double" else 1e-3
    assert np.max(np.abs(py.u - c.u)) <= bound
    y = [0.0, 0.0, 0.0]
    for sup in (c_sup, ):
        assert sup.step(y, d.law.dt)[0] == "FALLEN"
        assert sup.init(y) == "OK" and sup.step(y, d.law.dt)[0] == "OK"


@pytest.mark.parametrize("driver", ["current", "voltage"])
@pytest.mark.parametrize("precision", ["double", "float"])
def test_soft_start_ramps_the_limit(drivers, driver, precision):
    """From 5 deg the lqg asks for more than the ramp allows: |u_k| <= u_max (k+1)/N_s, clamped in the first
    samples, C = Python, and the robot still balances (both drivers: in voltage mode the duty is the clamped
    current's)."""
    designed, c_supervisor = drivers[driver]
    model, p, hw, d, sd = designed
    cfg = SupervisorConfig(sd.default.fall_tilt, 0.2, sd.default.max_accel)
    n_soft = sd.soft_steps(0.2)

    class WithConfig:
        def __init__(self, sup):
            self.sup = sup

        def init(self, y0, config=None):
            return self.sup.init(y0, cfg)

        def __getattr__(self, name):
            return getattr(self.sup, name)

    x0 = (math.radians(5.0), 0.0, 0.0, 0.0)
    py = _run(designed, WithConfig(Supervisor(sd, d.law, model)), [], 3.0, x0=x0, noise=False)
    c = _run(designed, WithConfig(c_supervisor(precision)), [], 3.0, x0=x0, noise=False)
    ramp = hw.current_limit * (np.arange(n_soft) + 1) / n_soft
    for run in (py, c):
        assert np.all(np.abs(run.u[:n_soft]) <= ramp * (1 + 1e-6))
        assert np.sum(np.abs(np.abs(run.u[:n_soft]) - ramp) < 1e-6) >= 5     # the ramp clamped
        assert abs(run.x[-1, 0]) < math.radians(1.0) and set(run.status) == {"OK"}
    if precision == "double":
        assert np.max(np.abs(py.u - c.u)) <= 1e-9 and np.max(np.abs(py.x - c.x)) <= 1e-9
    else:   # float rounding moves an encoder count by a sample now and then: the runs part by ~1e-4 rad, both right
        assert np.max(np.abs(py.u - c.u)) <= 2e-3 and np.max(np.abs(py.x[:, 0] - c.x[:, 0])) <= 1e-3


@pytest.mark.parametrize("precision", ["double", "float"])
def test_rate_check_bad_dt(designed, c_supervisor, precision):
    """dt off by more than the tolerance (or a 100 Hz timer, or NaN): BAD_DT, 0 A, state kept; inside: OK."""
    model, p, hw, d, sd = designed
    T = d.law.dt
    y = [0.01, 0.0, 0.0]
    for sup in (Supervisor(sd, d.law), c_supervisor(precision)):
        assert sup.init(y) == "OK"
        for dt in (10 * T, T * (1 + 1.2 * DT_TOLERANCE), T * (1 - 1.2 * DT_TOLERANCE), math.nan, -T, 0.0):
            assert sup.step(y, dt) == ("BAD_DT", 0.0), dt
        ref = sup.reference()
        status, u = sup.step(y, T * (1 + 0.8 * DT_TOLERANCE))
        assert status == "OK" and u != 0.0 and sup.reference() == ref     # speed 0: the reference stays


@pytest.mark.parametrize("precision", ["double", "float"])
def test_bad_config_and_speed(designed, c_supervisor, precision):
    model, p, hw, d, sd = designed
    y = [0.0, 0.0, 0.0]
    for sup in (Supervisor(sd, d.law), c_supervisor(precision)):
        for bad in (SupervisorConfig(0.0, 0.1, 1.0), SupervisorConfig(0.3, -1.0, 1.0),
                    SupervisorConfig(0.3, 0.1, 0.0), SupervisorConfig(math.nan, 0.1, 1.0)):
            assert sup.init(y, bad) == "BAD_CONFIG"
        assert sup.init([math.nan, 0.0, 0.0]) == "BAD_MEASUREMENT"
        assert sup.init(y) == "OK"
        assert sup.set_speed(math.inf) == "BAD_CONFIG"
        assert sup.set_speed(1.0) == "OK"


@pytest.mark.parametrize("driver", ["current", "voltage"])
@pytest.mark.parametrize("precision", ["double", "float"])
@pytest.mark.parametrize("tilt", [math.inf, -math.inf, math.nan])
def test_a_tilt_that_is_not_finite_is_a_bad_measurement_not_a_fall(drivers, driver, precision, tilt):
    """The status table: BAD_MEASUREMENT for a measurement that is NaN or infinite, 0 A, nothing latched (an
    infinite tilt gave FALLEN, latched until init); C and twin alike, and the next good sample is OK."""
    designed, c_supervisor = drivers[driver]
    model, p, hw, d, sd = designed
    y = [0.0] * len(d.law.measurements)
    bad = list(y)
    bad[sd.theta_index] = tilt
    for sup in (Supervisor(sd, d.law, model), c_supervisor(precision)):
        assert sup.init(y) == "OK"
        assert sup.step(bad, d.law.dt) == ("BAD_MEASUREMENT", 0.0)
        assert sup.step(y, d.law.dt)[0] == "OK"       # not latched


@pytest.mark.parametrize("precision", ["double", "float"])
def test_shift_phi_refuses_a_shift_that_would_overflow(designed, c_supervisor, precision):
    """shift_phi(FLT_MAX) was OK and left the reference overflowing (every later step failed): now BAD_CONFIG with
    the reference unchanged, C and twin, for shifts that take |phi_ref| past 2^24 rad away from 0; a re-zero
    towards 0, and any shift within the limit, is still OK, and the steps after a refusal are OK."""
    from enuvo_gen.sim.supervisor import PHI_REF_LIMIT_RAD

    model, p, hw, d, sd = designed
    flt_max = float(np.finfo(np.float32).max)
    def phi_ref(sup):
        return sup.reference()[0] if isinstance(sup, CSupervisor) else float(sup.r[2])

    for sup in (Supervisor(sd, d.law), c_supervisor(precision)):
        assert sup.init([0.0, 0.0, 0.0]) == "OK"
        for shift in (flt_max, -flt_max, 1e300 if precision == "double" else flt_max, 2 * PHI_REF_LIMIT_RAD):
            assert sup.shift_phi(shift) == "BAD_CONFIG", shift
            assert phi_ref(sup) == 0.0                                  # nothing changed
        assert sup.shift_phi(PHI_REF_LIMIT_RAD) == "OK"                  # the edge itself
        assert sup.shift_phi(-PHI_REF_LIMIT_RAD) == "OK"                 # back to 0
        for _ in range(3):
            assert sup.step([0.0, 0.0, 0.0], d.law.dt)[0] == "OK"
    c = c_supervisor(precision)
    assert c.init([0.0, 3 * PHI_REF_LIMIT_RAD, 0.0]) == "OK"             # init holds a large phi as it is
    assert c.shift_phi(PHI_REF_LIMIT_RAD) == "OK"                        # and a re-zero towards 0 is allowed
    assert c.shift_phi(-2 * PHI_REF_LIMIT_RAD) == "BAD_CONFIG"            # one away from 0, past the limit, is not


@pytest.mark.slow
def test_shift_phi_rezeroes_without_changing_the_currents(designed, c_supervisor):
    """Replaying a drive's measurements, with 100 wheel turns subtracted from phi from mid-drive on and shift_phi
    told so: the twin and the C (double) return the currents of the unshifted replay, to rounding."""
    from enuvo_gen.sim.supervised import drive_schedule

    model, p, hw, d, sd = designed
    run = _run(designed, Supervisor(sd, d.law), drive_schedule(sd.wheel_radius), 8.0)
    shift, at = 200.0 * math.pi, 3000
    for sup in (Supervisor(sd, d.law), c_supervisor("double")):
        assert sup.shift_phi(math.nan) in ("BAD_CONFIG", "NOT_INITIALISED")
        assert sup.init(run.y[0]) == "OK" and sup.shift_phi(math.inf) == "BAD_CONFIG"
        u = []
        for k, y in enumerate(run.y):
            if k == 0 or run.command[k] != run.command[k - 1]:
                sup.set_speed(run.command[k])
            if k == at:
                assert sup.shift_phi(shift) == "OK"
            y = list(y)
            if k >= at:
                y[sd.phi_index] -= shift
            status, uk = sup.step(y, d.law.dt)
            assert status == "OK"
            u.append(uk)
        assert np.max(np.abs(np.array(u) - run.u)) <= 1e-9


@pytest.mark.parametrize("phi0, shifted, bound", [(100.0, False, 0.001), (70000.0, False, None), (70000.0, True, 0.001)])
def test_float_reference_speed_needs_a_small_phi(designed, c_supervisor, phi0, shifted, bound):
    """In float the reference position advances by v dt rounded to the float step of phi: from phi = 70000 rad
    the reference runs ~29 % fast at 0.3 m/s (the header's numbers); shift_phi right after init, or a small phi,
    keeps it within 0.1 % of the twin's (double) over 3 s at 0.3 m/s."""
    model, p, hw, d, sd = designed
    v, n = 0.3 / sd.wheel_radius, 3000

    def advance(sup, start):
        assert sup.init([0.0, start, 0.0]) == "OK"
        if shifted:
            assert sup.shift_phi(start) == "OK"
        sup.set_speed(v)
        first = sup.reference()[0]
        for _ in range(n):
            status, _ = sup.step([0.0, sup.reference()[0] + (start if shifted else 0.0), 0.0], d.law.dt)
            assert status == "OK"
        return sup.reference()[0] - first

    want = advance(Supervisor(sd, d.law), 0.0)
    got = advance(c_supervisor("float"), phi0)
    error = got / want - 1.0
    if bound is None:
        assert error >= 0.2          # the documented loss: 1.55 float steps per period round to 2
    else:
        assert abs(error) <= bound


def test_the_reference_search_is_served_from_the_design_store_unchanged(designed):
    """design_reference keeps its search in the design store: what it serves (a miss or a hit) is the search's
    own result, every field of the reference model, a_max, G and the stop."""
    import dataclasses
    import json

    from enuvo_gen.design.supervisor import _search_reference, design_reference

    model, p, _, d, sd = designed
    speed = 0.3 / sd.wheel_radius
    fresh = _search_reference(*model.linearization(p), d.law, speed)
    for _ in range(2):   # the first may be the miss that stores it, the second is a hit
        ref, a_max, G, stop = design_reference(model, p, d.law, speed)
        assert json.loads(json.dumps(dataclasses.asdict(ref))) == json.loads(json.dumps(fresh["reference"]))
        assert all(isinstance(getattr(ref, f.name), (tuple, int, float)) for f in dataclasses.fields(ref))
        assert (a_max, G, stop) == (fresh["a_max"], fresh["G"], fresh["stop"])
