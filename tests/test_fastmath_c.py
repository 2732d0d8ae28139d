"""The generated controller's bad-input checks hold under -Ofast / -ffast-math (bit-pattern finite tests).

The controller is compiled with the flags under test; a small driver compiled at -O0 (so its NaN and inf
arguments are real) calls init and step with NaN theta0, NaN/inf dt, NaN/inf measurements, NaN/negative u_max
and huge measurements, and prints each status and current. A good step must agree with the -O2 build.
"""
import shutil
import subprocess
from pathlib import Path

import pytest

from enuvo_gen.c_names import STATUS_CODES, mode_constant
from enuvo_gen.conventions import packaged_conventions

#: Every test here compiles C (the generated or exported controller) with the host compiler.
pytestmark = pytest.mark.needs_cc

REPO_ROOT = Path(__file__).resolve().parent.parent   # the checkout (tests run from it)

DRIVER = r"""
#include <stdint.h>
#include <stdio.h>
#include <string.h>
#include "enuvo_controller.h"

typedef REAL real;

static real from_bits(const char *what)
{
    /* NaN and inf made from bit patterns: no floating-point operation the compiler could fold */
    real v;
    if (sizeof(real) == 4) {
        uint32_t b = strcmp(what, "nan") == 0 ? 0x7fc00000u : strcmp(what, "inf") == 0 ? 0x7f800000u : 0xff800000u;
        memcpy(&v, &b, sizeof v);
    } else {
        uint64_t b = strcmp(what, "nan") == 0 ? 0x7ff8000000000000ull :
                     strcmp(what, "inf") == 0 ? 0x7ff0000000000000ull : 0xfff0000000000000ull;
        memcpy(&v, &b, sizeof v);
    }
    return v;
}

static void step(const char *name, enuvo_controller_state_t *st, const enuvo_controller_config_t *cfg,
                 real theta, real phi, real theta_d, real phi_d, real dt)
{
    enuvo_controller_state_t before = *st;
    real u = (real)123;
    int status = (int)enuvo_controller_step(st, cfg, theta, phi, theta_d, phi_d, dt, &u);
    int kept = memcmp(&before, st, sizeof before) == 0;
    printf("%s %d %.9g %d\n", name, status, (double)u, kept);
}

int main(void)
{
    real nan = from_bits("nan"), inf = from_bits("inf"), ninf = from_bits("-inf");
    enuvo_controller_config_t cfg = enuvo_controller_default_config(MODE);
    enuvo_controller_config_t bad;
    enuvo_controller_state_t st, other;
    int i;
    printf("init_nan_theta0 %d\n", (int)enuvo_controller_init(&other, &cfg, nan, (real)0));
    printf("init_inf_phi0 %d\n", (int)enuvo_controller_init(&other, &cfg, (real)0, inf));
    printf("init_ok %d\n", (int)enuvo_controller_init(&st, &cfg, (real)0.01, (real)0));
    step("good", &st, &cfg, (real)0.01, (real)0, (real)0, (real)0, (real)1e-3);
    step("nan_theta", &st, &cfg, nan, (real)0, (real)0, (real)0, (real)1e-3);
    step("inf_phi", &st, &cfg, (real)0.01, inf, (real)0, (real)0, (real)1e-3);
    step("nan_dt", &st, &cfg, (real)0.01, (real)0, (real)0, (real)0, nan);
    step("inf_dt", &st, &cfg, (real)0.01, (real)0, (real)0, (real)0, inf);
    step("ninf_dt", &st, &cfg, (real)0.01, (real)0, (real)0, (real)0, ninf);
    step("zero_dt", &st, &cfg, (real)0.01, (real)0, (real)0, (real)0, (real)0);
    bad = cfg; bad.saturate = 1; bad.u_max = nan;
    step("nan_u_max_saturating", &st, &bad, (real)0.01, (real)0, (real)0, (real)0, (real)1e-3);
    bad = cfg; bad.saturate = 0; bad.u_max = nan;
    step("nan_u_max_not_saturating", &st, &bad, (real)0.01, (real)0, (real)0, (real)0, (real)1e-3);
    bad = cfg; bad.saturate = 1; bad.u_max = inf;
    step("inf_u_max", &st, &bad, (real)0.01, (real)0, (real)0, (real)0, (real)1e-3);
    bad = cfg; bad.saturate = 0; bad.u_max = (real)-1;
    step("negative_u_max", &st, &bad, (real)0.01, (real)0, (real)0, (real)0, (real)1e-3);
    bad = cfg;
    for (i = 0; i < ENUVO_CONTROLLER_N_GAINS; ++i) {
        bad.gains[i] = nan;
    }
    step("nan_gains", &st, &bad, (real)0.01, (real)0, (real)0, (real)0, (real)1e-3);
    step("huge", &st, &cfg, (real)1e30, (real)1e30, (real)1e30, (real)1e30, (real)1e-3);
    step("good_again", &st, &cfg, (real)0.02, (real)0.001, (real)0, (real)0, (real)1e-3);
    return 0;
}
"""

_STATUS = {suffix: value for suffix, value, _ in STATUS_CODES}
#: probe -> expected status (enuvo_gen.c_names.STATUS_CODES); every non-OK status must give u = 0 and leave the
#: state unchanged.
EXPECTED = {name: _STATUS[suffix] for suffix, names in {
    "OK": ("init_ok", "good", "good_again"),
    "BAD_MEASUREMENT": ("init_nan_theta0", "init_inf_phi0", "nan_theta", "inf_phi"),
    "BAD_DT": ("nan_dt", "inf_dt", "ninf_dt", "zero_dt"),
    "BAD_CONFIG": ("nan_u_max_saturating", "nan_u_max_not_saturating", "inf_u_max", "negative_u_max"),
    "NONFINITE_RESULT": ("nan_gains",),
}.items() for name in names}
MODES = {mode: mode_constant(mode) for mode in packaged_conventions().mode_enum}


def _run(tmp_path, cc, precision, mode, flags):
    folder = REPO_ROOT / "generated" / ("c_float" if precision == "float" else "c")
    tag = f"{cc}_{precision}_{mode}_{'_'.join(f.strip('-') for f in flags)}"
    work = tmp_path / tag
    work.mkdir()
    (work / "driver.c").write_text(DRIVER)
    real = "float" if precision == "float" else "double"
    subprocess.run([cc, "-std=c99", *flags, "-c", str(folder / "enuvo_controller.c"), "-o", str(work / "ctl.o")],
                   check=True, capture_output=True, text=True)
    subprocess.run([cc, "-std=c99", "-O0", f"-DREAL={real}", f"-DMODE={MODES[mode]}", f"-I{folder}", "-c",
                    str(work / "driver.c"), "-o", str(work / "driver.o")], check=True, capture_output=True, text=True)
    subprocess.run([cc, *flags, str(work / "driver.o"), str(work / "ctl.o"), "-lm", "-o", str(work / "driver")],
                   check=True, capture_output=True, text=True)
    out = subprocess.run([str(work / "driver")], check=True, capture_output=True, text=True).stdout
    rows = {}
    for line in out.splitlines():
        name, *rest = line.split()
        rows[name] = tuple(int(v) if v.lstrip("-").isdigit() else float(v) for v in rest)
    return rows


@pytest.mark.parametrize("cc", ["gcc", "clang"])
@pytest.mark.parametrize("precision", ["float", "double"])
@pytest.mark.parametrize("mode", ["bs_sf", "lq_est"])
def test_bad_input_checks_hold_under_fast_math(tmp_path, cc, precision, mode):
    if shutil.which(cc) is None:
        pytest.skip(f"{cc} not found")
    fast = _run(tmp_path, cc, precision, mode, ["-Ofast"])
    plain = _run(tmp_path, cc, precision, mode, ["-O2"])
    for name, status in EXPECTED.items():
        row = fast[name]
        assert row[0] == status, (name, row)
        if len(row) > 1 and status != 0:
            assert row[1] == 0.0 and row[2] == 1, (name, row)   # zero current, state unchanged
        assert plain[name][0] == status, (name, plain[name])
    assert fast["huge"][0] in (0, 6) and (fast["huge"][0] == 0 or fast["huge"][1] == 0.0)
    for name in ("good", "good_again"):
        u_fast, u_plain = fast[name][1], plain[name][1]
        assert u_fast != 0.0 and abs(u_fast - u_plain) <= 1e-4 * abs(u_plain), (name, u_fast, u_plain)


LQG_DRIVER = r"""
#include <stdint.h>
#include <stdio.h>
#include <string.h>
#include "enuvo_lqg.h"
#include "enuvo_supervisor.h"

static float from_bits(uint32_t b)
{
    float v;                      /* NaN and inf from bit patterns: nothing the compiler could fold */
    memcpy(&v, &b, sizeof v);
    return v;
}

int main(void)
{
    float nan = from_bits(0x7fc00000u), inf = from_bits(0x7f800000u);
    float y[3] = { 0.01f, 0.0f, 0.0f }, bad[3];
    float u = 123.0f;
    int status;
    enuvo_lqg_state_t st;
    enuvo_supervisor_t sup;
    enuvo_supervisor_config_t cfg = enuvo_supervisor_default_config();
    int j;

    bad[0] = nan; bad[1] = 0.0f; bad[2] = 0.0f;
    printf("lqg_init_nan %d\n", (int)enuvo_lqg_init(&st, bad));
    printf("lqg_init %d\n", (int)enuvo_lqg_init(&st, y));
    for (j = 0; j < 3; ++j) {
        memcpy(bad, y, sizeof bad);
        bad[j] = j == 1 ? inf : nan;
        u = 123.0f;
        status = (int)enuvo_lqg_step(&st, bad, &u);   /* called before u is printed */
        printf("lqg_step_bad%d %d %.9g\n", j, status, (double)u);
    }
    status = (int)enuvo_lqg_step(&st, y, &u);
    printf("lqg_step %d %.6g\n", status, (double)u);
    cfg.fall_tilt = nan;
    printf("sup_init_nan_cfg %d\n", (int)enuvo_supervisor_init(&sup, &cfg, y));
    cfg = enuvo_supervisor_default_config();
    printf("sup_init %d\n", (int)enuvo_supervisor_init(&sup, &cfg, y));
    printf("sup_speed_nan %d\n", (int)enuvo_supervisor_set_speed(&sup, nan));
    u = 123.0f;
    status = (int)enuvo_supervisor_step(&sup, y, nan, &u);
    printf("sup_dt_nan %d %.9g\n", status, (double)u);
    bad[0] = nan; bad[1] = 0.0f; bad[2] = 0.0f;
    u = 123.0f;
    status = (int)enuvo_supervisor_step(&sup, bad, ENUVO_SUPERVISOR_DT, &u);
    printf("sup_tilt_nan %d %.9g\n", status, (double)u);
    status = (int)enuvo_supervisor_step(&sup, y, ENUVO_SUPERVISOR_DT, &u);
    printf("sup_step %d %.6g\n", status, (double)u);
    return 0;
}
"""


def _lqg_run(folder, cc, flags):
    """Build the exported law and supervisor with ``flags`` (the driver at -O0) and run the bad-input cases."""
    objects = []
    for source in ("enuvo_lqg.c", "enuvo_supervisor.c"):
        obj = f"{source[:-2]}_{'_'.join(f.strip('-') for f in flags)}.o"
        subprocess.run([cc, "-std=c99", *flags, "-c", source, "-o", obj], cwd=folder, check=True)
        objects.append(obj)
    (folder / "fast_driver.c").write_text(LQG_DRIVER)
    exe = folder / "fast_driver"
    subprocess.run([cc, "-std=c99", "-O0", "-o", str(exe), "fast_driver.c", *objects, "-lm"], cwd=folder, check=True)
    out = subprocess.run([str(exe)], cwd=folder, capture_output=True, text=True, check=True).stdout
    return dict(line.split(" ", 1) for line in out.splitlines())


@pytest.mark.parametrize("cc", [c for c in ("gcc", "clang") if shutil.which(c)] or ["gcc"])
def test_exported_lqg_law_and_supervisor_refuse_nan_under_fast_math(default_export, tmp_path, cc):
    """The default export's law and supervisor (float) under -Ofast: a NaN or inf measurement, dt, speed or
    configuration gives its status and 0 A, as at -O2 (an isfinite() check would be folded away: -Ofast then
    returned OK and a full-scale current for a NaN tilt)."""
    if not shutil.which(cc):
        pytest.skip(f"{cc} not on PATH")
    folder = tmp_path / "export"
    shutil.copytree(default_export, folder)
    status = {name.lower(): value for name, value, _ in STATUS_CODES}
    reference = _lqg_run(folder, cc, ["-O2"])
    fast = _lqg_run(folder, cc, ["-Ofast"])
    bad_meas, bad_config = str(status["bad_measurement"]), str(status["bad_config"])
    assert reference["lqg_init_nan"] == fast["lqg_init_nan"] == bad_meas
    for j in range(3):
        assert reference[f"lqg_step_bad{j}"] == fast[f"lqg_step_bad{j}"] == f"{bad_meas} 0", j
    assert reference["sup_init_nan_cfg"] == fast["sup_init_nan_cfg"] == bad_config
    assert reference["sup_speed_nan"] == fast["sup_speed_nan"] == bad_config
    assert reference["sup_dt_nan"] == fast["sup_dt_nan"] == f"{status['bad_dt']} 0"
    assert reference["sup_tilt_nan"] == fast["sup_tilt_nan"] == f"{bad_meas} 0"
    for case in ("lqg_step", "sup_step"):        # a good step still works, to float rounding
        assert fast[case].split()[0] == reference[case].split()[0] == "0"
        assert abs(float(fast[case].split()[1]) - float(reference[case].split()[1])) < 1e-4
