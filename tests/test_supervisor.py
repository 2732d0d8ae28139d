"""The supervisor (issue 16): speed command, fall cut-off, soft start, rate check; C vs Python twin (SIL),
and the drive 0.3 m/s - stop - hold on the derived model with the declared impairments."""
import ctypes
import math
import shutil
import subprocess

import numpy as np
import pytest

from enuvo_gen.supervisor import (CURRENT_FRACTION, DT_TOLERANCE, SUPERVISOR_FILES, Supervisor, SupervisorConfig,
                                  design_supervisor, reference_response)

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
void shim_reference(double *out) { out[0] = (double)g.phi_ref; out[1] = (double)g.speed_ref; }
"""


@pytest.fixture(scope="module")
def designed():
    """(model, p, hardware, lqg design, supervisor design) of the shipped parameter file."""
    from enuvo_gen.design.lqg import design_lqg
    from enuvo_gen.params import load_parameters
    from enuvo_gen.sim.loader import load_model

    params = load_parameters()
    model, p, hw = load_model(), params.plant_vector(), params.hardware
    d = design_lqg(model, p, hw)
    return model, p, hw, d, design_supervisor(model, p, d)


@pytest.fixture(scope="module")
def c_supervisor(designed, tmp_path_factory):
    """precision -> a factory of ctypes-loaded supervisors (the exported C) behind the twin's interface."""
    from enuvo_gen.export import ExportConfig, export_context
    from enuvo_gen.export_context import template_namespace
    from enuvo_gen.export_lqg import LQG_FILES, lqg_context
    from enuvo_gen.codegen.jinja_env import render_template
    from enuvo_gen.resources import packaged_model_dir
    from enuvo_gen.supervisor import render_supervisor, supervisor_context

    model, p, hw, d, sd = designed
    libs = {}

    def build(precision):
        folder = tmp_path_factory.mktemp(f"sup_{precision}")
        context = {**template_namespace(export_context(ExportConfig(precision=precision, rate=hw.rate, mode="lqg",
                                                                     saturation=hw.current_limit))),
                   "l": lqg_context(d, precision), "s": supervisor_context(sd, precision)}
        sub = "c" if precision == "double" else "c_float"
        shutil.copy(packaged_model_dir() / sub / "enuvo_controller.h", folder)
        for name, template in ((LQG_FILES[0], "export/lqg.c.jinja"), (LQG_FILES[1], "export/lqg.h.jinja")):
            (folder / name).write_text(render_template(template, context))
        for name, text in render_supervisor(context).items():
            (folder / name).write_text(text)
        (folder / "shim.c").write_text(_SHIM % {"real": precision})
        flags = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wconversion"]
        if precision == "float":
            flags.append("-Wdouble-promotion")
        subprocess.run(["gcc", *flags, "-c", SUPERVISOR_FILES[0], "-o", "sup.o"], cwd=folder, check=True)
        lib = folder / "libsup.so"
        subprocess.run(["gcc", "-std=c99", "-O2", "-shared", "-fPIC", "-o", str(lib), "shim.c", LQG_FILES[0],
                        SUPERVISOR_FILES[0], "-lm"], cwd=folder, check=True)
        return ctypes.CDLL(str(lib))

    def get(precision="double"):
        if precision not in libs:
            libs[precision] = build(precision)
        return CSupervisor(libs[precision])
    return get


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

    def reference(self):
        out = (ctypes.c_double * 2)()
        self.lib.shim_reference(out)
        return out[0], out[1]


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
                          dt_of)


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


@pytest.mark.slow
@pytest.mark.parametrize("bias_sign", [1.0, -1.0])
def test_drive_03_ms_stops_and_holds_within_stated_bounds(designed, bias_sign):
    """0.3 m/s for 5 s, stop, hold (docs/design.md, "Supervisor"): tilt <= 10 deg, current <= the limit (and
    within 20 % of the design's fraction of it), speed tracked to 10 %, stop within 0.1 m, held still, the
    same at a halved plant substep."""
    from enuvo_gen.sim.supervised import DRIVE_LENGTH_S, DRIVE_SPEED_MS, DRIVE_START_S, DRIVE_TOTAL_S, drive_schedule

    model, p, hw, d, sd = designed
    r = sd.wheel_radius
    runs = [_run(designed, Supervisor(sd, d.law), drive_schedule(r), DRIVE_TOTAL_S, bias_sign=bias_sign,
                 substeps=n) for n in (2, 4)]
    for run in runs:
        assert not run.fell and set(run.status) == {"OK"}
        assert np.max(np.abs(np.degrees(run.x[:, 0]))) <= 10.0
        assert np.max(np.abs(run.u)) <= 1.2 * CURRENT_FRACTION * hw.current_limit
        speed = r * (run.x[:, 1] + run.x[:, 3])
        t = run.t
        cruise = (t >= DRIVE_START_S + DRIVE_LENGTH_S - 1.0) & (t < DRIVE_START_S + DRIVE_LENGTH_S)
        assert abs(np.mean(speed[cruise]) - DRIVE_SPEED_MS) <= 0.1 * DRIVE_SPEED_MS
        stop = int(round((DRIVE_START_S + DRIVE_LENGTH_S) * hw.rate))
        position = r * (run.x[:, 0] + run.x[:, 2])
        assert abs(position[-1] - position[stop]) <= 0.1                # stops within 0.1 m of the stop command
        assert position[-1] >= 0.9 * DRIVE_SPEED_MS * DRIVE_LENGTH_S     # the origin is not restored
        last = t >= DRIVE_TOTAL_S - 2.0
        assert np.max(np.abs(speed[last])) <= 0.01 and np.ptp(position[last]) <= 0.01
    assert abs(runs[0].x[-1, 2] - runs[1].x[-1, 2]) * r <= 0.005


def test_max_acceleration_keeps_any_step_command_within_the_fraction(designed):
    """On the linear loop, acceleration pulses of a_max of any length peak at <= the fraction of the limit, and
    some length reaches it (a_max is the largest such acceleration)."""
    from enuvo_gen.sim.linear import zoh

    model, p, hw, d, sd = designed
    A, B = model.linearization(p)
    Ad, Bd = zoh(A, B, d.law.dt)
    g = reference_response(d.law, Ad, Bd, sd.default.max_accel, 6000)
    peaks = [np.max(np.abs(g - np.concatenate([np.zeros(n), g[:-n]]))) for n in (50, 200, 400, 700, 1000, 2000)]
    limit = CURRENT_FRACTION * hw.current_limit
    assert max(peaks) <= limit * (1 + 1e-9)
    assert max(peaks) >= 0.9 * limit
    assert np.max(np.abs(g)) < limit          # a plain ramp needs less than the pulse that ends it


@pytest.mark.parametrize("precision", ["double", "float"])
def test_fall_cutoff_latches_zero_current_until_init(designed, c_supervisor, precision):
    """Pushed past the fall tilt: FALLEN and 0 A from then on, C and Python alike; init restarts."""
    model, p, hw, d, sd = designed
    py = _run(designed, Supervisor(sd, d.law), [], 1.0, x0=(0.0, 6.0, 0.0, 0.0), noise=False)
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


@pytest.mark.parametrize("precision", ["double", "float"])
def test_soft_start_ramps_the_limit(designed, c_supervisor, precision):
    """From 5 deg the lqg asks for more than the ramp allows: |u_k| <= u_max (k+1)/N_s, clamped in the first
    samples, C = Python, and the robot still balances."""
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
    py = _run(designed, WithConfig(Supervisor(sd, d.law)), [], 3.0, x0=x0, noise=False)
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
