"""export-c: the exported folder builds cleanly, runs, and computes what the CasADi sampled-data reference does."""
import ctypes
import json
import math
import shutil
import subprocess

from pathlib import Path

import numpy as np
import pytest

from codegen_helpers import bind_controller
from shared_exports import (IDEAL_2KHZ, designed_ideal_2khz_export, designed_ideal_export, paper_gains_export,
                            robot_folder)
from enuvo_gen.c_names import STATUS_CODES, mode_constant
from enuvo_gen.conventions import packaged_conventions
from enuvo_gen.errors import EnuvoError, UsageError
from enuvo_gen.design.verdict import DURATION_S, SUBSTEPS
from enuvo_gen.export.config import EXPORT_MARKER, FLOAT_BOUND_RAD, THETA0_DEG, step_timing
from enuvo_gen.export.pipeline import export_c
from enuvo_gen.sim.controllers import paper_controller
from enuvo_gen.sim.loader import load_model
from enuvo_gen.sim.plant import FALL_ANGLE, measurement
from enuvo_gen.sim.scenarios import SCENARIOS, initial_state
from enuvo_gen.sim.simulate import SimOptions, Simulator
from enuvo_gen.sim.supervised import PeriodStep, period_function

#: Every test here compiles C (the generated or exported controller) with the host compiler.
pytestmark = pytest.mark.needs_cc

REPO_ROOT = Path(__file__).resolve().parent.parent
GENERATED = REPO_ROOT / "generated"
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wconversion"]
DOUBLE_BOUND_RAD = 1e-9
CONVENTIONS = packaged_conventions()
MODES = CONVENTIONS.mode_enum
STATUS = {suffix: value for suffix, value, _ in STATUS_CODES}
MODE_ENUM = {mode: CONVENTIONS.mode_value(mode) for mode in MODES}


def _need(*tools):
    missing = [t for t in tools if shutil.which(t) is None]
    if missing:
        pytest.skip(f"not installed: {', '.join(missing)} (scripts/setup.sh installs them)")


def _run(cmd, cwd, **kw):
    done = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, **kw)
    assert done.returncode == 0, f"{' '.join(map(str, cmd))} failed:\n{done.stdout}\n{done.stderr}"
    return done


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    """(precision, mode) -> exported folder with the paper's gains (built lazily, once per run: shared with
    test_main_verdict.py, so copy before writing)."""
    def get(precision, mode="lq_est"):
        """The paper's gains (``--gains file``): the backstepping modes fall, so the gate is overridden."""
        return paper_gains_export(tmp_path_factory, precision, mode)
    return get


@pytest.fixture(scope="module")
def designed(tmp_path_factory):
    """precision -> the designed lq_est export at 1 kHz (``--mode lq_est``; the default is lqg), built once per run
    (shared with test_main_verdict.py), for the robot with ideal sensors (under the declared noise the hardware
    gate refuses it: test_export_gate.py)."""
    def get(precision="float"):
        return designed_ideal_export(tmp_path_factory, precision)
    return get


def _read_csv(text):
    lines = text.strip().splitlines()
    assert lines[0] == "t,theta,theta_d,phi,phi_d,u,status"
    return np.array([[float(v) for v in line.split(",")] for line in lines[1:]])


def _make_example(folder, build, cc="gcc", cflags="-std=c99 -O2"):
    shutil.copytree(folder, build)
    _run(["make", "-s", f"CC={cc}", f"CFLAGS={cflags}"], cwd=build)
    assert (build / "libenuvo_controller.a").is_file()
    return build / "enuvo_example"


# ---------------------------------------------------------------- CasADi sampled-data reference

def _reference(mode, n=int(DURATION_S * 1000), rate=1000.0, substeps=SUBSTEPS, theta0_deg=THETA0_DEG):
    """Rows (t, theta, theta', phi, phi', u) of the same rule as main.c, from generated/casadi.

    u_k, sdot_k = controller(s_k, y_k); plant over [t_k, t_k+dt] by ``substeps`` RK4 steps with u_k held;
    s_{k+1} = s_k + dt sdot_k. Rows stop before the first sample with |theta| >= 90 deg or non-finite.
    """
    import casadi as ca
    cfg = json.loads((GENERATED / "controller_config.json").read_text())
    ctrl = ca.Function.load(str(GENERATED / "casadi" / f"controller_{mode}.casadi"))
    gains, p = ca.DM(cfg["modes"][mode]["gains"]), ca.DM(cfg["plant_parameters"])
    dt = 1.0 / rate
    n_x, n_s = CONVENTIONS.sizes["plant_state"], CONVENTIONS.sizes["controller_state"]
    x, s = ca.SX.sym("x", n_x), ca.SX.sym("s", n_s)
    u, sdot = ctrl(s, ca.vertcat(*measurement(x)), gains, p)
    xn = period_function(load_model(), dt, substeps)(x, u, p)      # generated/casadi's plant_ode, RK4
    step = ca.Function("step", [ca.vertcat(x, s)], [ca.vertcat(xn, s + dt * sdot), u])
    x0 = [math.radians(theta0_deg), 0.0, 0.0, 0.0]
    init = cfg["initial_state"]
    y0 = {"theta": x0[0], "phi": x0[2]}
    s0 = [y0[init[k]["measurement"]] if init[k]["kind"] == "measurement" else init[k]["value"]
          for k in cfg["controller_state_names"]]
    w, us = step.mapaccum(n)(ca.DM(x0 + s0))
    w = np.hstack([np.array(x0 + s0)[:, None], np.array(w)[:, :-1]]).T
    rows = np.column_stack([np.arange(n) * dt, w[:, :n_x], np.array(us).ravel()])
    ok = np.isfinite(rows).all(axis=1) & (np.abs(rows[:, 1]) < FALL_ANGLE)
    return rows if ok.all() else rows[: int(np.argmin(ok))]


# ---------------------------------------------------------------- the folder

def _assert_generated_but_regenerated_by_export_c(exported, generated):
    """The exported C is generated/'s byte for byte, except the banner's regenerate line (issue 18:
    an export is regenerated with export-c, generated/ with generate)."""
    out, gen = exported.read_text().split("\n"), generated.read_text().split("\n")
    differ = [(a, b) for a, b in zip(out, gen) if a != b]
    assert len(out) == len(gen) and len(differ) == 1, differ
    assert differ[0][0].startswith(" * Regenerate with: enuvo-gen export-c --out DIR")
    assert differ[0][1] == " * Regenerate with: enuvo-gen generate [--params FILE] [--out DIR] [--templates DIR]"


@pytest.mark.slow
def test_export_writes_the_documented_files(exports):
    folder = exports("double")
    names = sorted(p.name for p in folder.iterdir())
    assert names == sorted(["CMakeLists.txt", "Makefile", "README.md", "main.c", EXPORT_MARKER, "enuvo_controller.c",
                            "enuvo_controller.h", "enuvo_model.c", "enuvo_model.h", "enuvo_verdict.h", "qemu"])
    assert sorted(p.name for p in (folder / "qemu").iterdir()) == ["mps2_an386.ld", "startup_mps2.c"]
    for name in ("enuvo_controller.c", "enuvo_controller.h", "enuvo_model.c", "enuvo_model.h"):
        _assert_generated_but_regenerated_by_export_c(folder / name, GENERATED / "c" / name)
    _assert_generated_but_regenerated_by_export_c(exports("float") / "enuvo_controller.c",
                                                  GENERATED / "c_float" / "enuvo_controller.c")
    readme = (folder / "README.md").read_text()
    for needle in ("## API", "## Units and sign conventions", "## Sample-time assumptions", "## Bad input",
                   "## Memory and stack", "enuvo-gen export-c --out DIR --precision double"):
        assert needle in readme


@pytest.mark.slow
def test_export_is_deterministic(tmp_path_factory, tmp_path):
    """The same options twice give byte-identical folders: the run's shared export of these options (built by
    whichever test or worker asked first) and one written here, in this process, from the same parameter file
    (design.toml names its path) and the design store that export filled: this compares the rendering and the
    writing of the same design results, not two cold designs."""
    a = designed_ideal_2khz_export(tmp_path_factory)
    b = export_c(tmp_path / "b", params_path=str(robot_folder(a) / "ideal_robot.toml"), **IDEAL_2KHZ)
    files = sorted(f.relative_to(a) for f in a.rglob("*") if f.is_file())
    assert files == sorted(f.relative_to(b) for f in b.rglob("*") if f.is_file())
    for f in files:
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    assert "config.u_max = 2.5f;" in (a / "main.c").read_text()
    assert "#define EXAMPLE_N_STEPS 20000L" in (a / "main.c").read_text()


def test_export_refuses_a_foreign_nonempty_folder(tmp_path):
    out = tmp_path / "project"
    out.mkdir()
    (out / "keep.c").write_text("int keep;\n")
    with pytest.raises(EnuvoError, match="not an enuvo-gen export"):
        export_c(out)
    assert sorted(p.name for p in out.iterdir()) == ["keep.c"]
    (tmp_path / "file").write_text("x")
    with pytest.raises(EnuvoError, match="not a folder"):
        export_c(tmp_path / "file")


@pytest.mark.slow
def test_export_replaces_a_previous_export(exports, default_export, tmp_path):
    """A previous export of other options is replaced by the default export (lqg, float; both export paths check and
    replace the folder with the same atomic.py calls). The run's default export is asked for first, so that this one
    is a design-store hit instead of a second cold design racing it on another worker."""
    out = tmp_path / "pkg"          # a previous export: the run's own of these options, byte for byte
    shutil.copytree(exports("double", "bs_est"), out)
    (out / "stale.o").write_text("old build output")
    with pytest.raises(EnuvoError, match=r"holds stale\.o, which enuvo-gen did not write.*make clean"):
        export_c(out)               # never deletes a file it did not write
    (out / "stale.o").unlink()
    export_c(out)
    assert json.loads((out / EXPORT_MARKER).read_text())["precision"] == "float"
    assert [p.name for p in tmp_path.iterdir()] == ["pkg"]  # no temporary folder left behind


# The library names the field (issue 30, item 4: library code does not speak the command line); export-c names its
# option for it (cli.FIELD_OPTIONS).
@pytest.mark.parametrize("kwargs, match", [
    ({"rate": 0.0}, "export.rate"), ({"rate": float("nan")}, "export.rate"), ({"rate": 3.33}, "whole number"),
    ({"saturation": -1.0}, "export.saturation"), ({"saturation": float("inf")}, "export.saturation"),
    ({"mode": "pid"}, "mode"), ({"precision": "half"}, "precision"),
])
def test_export_rejects_bad_options(tmp_path, kwargs, match):
    with pytest.raises(UsageError, match=match):
        export_c(tmp_path / "x", **kwargs)
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_export_with_params_renders_that_file(tmp_path):
    """--params goes through render_all; the shipped parameter file gives exactly generated/'s sources."""
    out = export_c(tmp_path / "p", params_path=str(REPO_ROOT / "enuvo_gen" / "data" / "paper.toml"),
                   precision="double", gains="file", allow_unstable=True)
    _assert_generated_but_regenerated_by_export_c(out / "enuvo_controller.c", GENERATED / "c" / "enuvo_controller.c")
    assert "--params paper.toml" in (out / "enuvo_controller.c").read_text().split("\n")[2]
    assert "--params paper.toml" in (out / "README.md").read_text()


@pytest.mark.slow
def test_cli_export(tmp_path):
    from enuvo_gen.cli import main
    assert main(["export-c", "--out", str(tmp_path / "cli"), "--precision", "double", "--mode", "bs_sf",
                 "--gains", "file", "--allow-unstable"]) == 0
    assert mode_constant("bs_sf") in (tmp_path / "cli" / "main.c").read_text()


# ---------------------------------------------------------------- builds

@pytest.mark.slow
@pytest.mark.parametrize("precision", ["double", "float"])
def test_make_builds_and_runs(designed, tmp_path, precision):
    _need("make", "gcc")
    exe = _make_example(designed(precision), tmp_path / "b")
    rows = _read_csv(_run([str(exe)], cwd=tmp_path).stdout)
    assert rows.shape == (int(DURATION_S * 1000), 7)
    assert np.isfinite(rows).all()
    assert (rows[:, 6] == 0).all()
    assert rows[0, 1] == pytest.approx(math.radians(THETA0_DEG), rel=1e-7)


def test_cmake_builds_and_runs(designed, tmp_path):
    _need("cmake", "gcc")
    src = designed("float")
    _run(["cmake", "-S", str(src), "-B", str(tmp_path / "build"), "-DCMAKE_C_COMPILER=gcc"], cwd=tmp_path)
    _run(["cmake", "--build", str(tmp_path / "build")], cwd=tmp_path)
    assert (tmp_path / "build" / "libenuvo_controller.a").is_file()
    rows = _read_csv(_run([str(tmp_path / "build" / "enuvo_example")], cwd=tmp_path).stdout)
    assert rows.shape[0] == int(DURATION_S * 1000) and np.isfinite(rows).all()


@pytest.mark.slow
@pytest.mark.parametrize("cc", ["gcc", "clang"])
@pytest.mark.parametrize("precision", ["double", "float"])
def test_warning_clean(exports, tmp_path, cc, precision):
    _need(cc)
    folder = exports(precision, "bs_est")
    extra = ["-Wdouble-promotion"] if precision == "float" else []
    for opt in ("-O2", "-Os"):
        for src in ("enuvo_controller.c", "enuvo_model.c", "main.c"):
            _run([cc, *STRICT, *extra, opt, "-c", str(folder / src), "-o", str(tmp_path / "x.o")], cwd=tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("mode", MODES)
def test_sanitizers_clean_in_closed_loop(exports, tmp_path, mode):
    """ASan/UBSan on the example; bs_* fall over (see report) so they also run the bad-input paths."""
    _need("make", "gcc")
    exe = _make_example(exports("double", mode), tmp_path / "b",
                        cflags="-std=c99 -O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all")
    done = subprocess.run([str(exe)], cwd=tmp_path, capture_output=True, text=True)
    assert "runtime error" not in done.stderr and "AddressSanitizer" not in done.stderr, done.stderr
    assert done.returncode in (0, 2, 3), done.stderr
    rows = _read_csv(done.stdout)
    assert np.isfinite(rows).all()


def test_cppcheck_clean(exports):
    _need("cppcheck")
    for precision in ("double", "float"):
        folder = exports(precision, "bs_sf")
        done = subprocess.run(["cppcheck", "--error-exitcode=1", "--enable=warning,portability,performance",
                               "--std=c99", "--quiet", "."], cwd=folder, capture_output=True, text=True)
        assert done.returncode == 0, done.stderr


# ---------------------------------------------------------------- software in the loop

def _example_rows(exports, tmp_path, precision, mode):
    exe = _make_example(exports(precision, mode), tmp_path / f"b_{precision}_{mode}")
    done = subprocess.run([str(exe)], cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode in (0, 2, 3), done.stderr
    return _read_csv(done.stdout), done.returncode


@pytest.mark.parametrize("mode", MODES)
def test_example_csv_matches_casadi_reference_double(exports, tmp_path, mode):
    _need("make", "gcc")
    rows, rc = _example_rows(exports, tmp_path, "double", mode)
    ref = _reference(mode)
    assert rows.shape[0] == ref.shape[0]  # same length: both stop at the same fall, or run the full 10 s
    assert rc == (3 if ref.shape[0] == int(DURATION_S * 1000) else 2)  # the paper's gains never settle
    np.testing.assert_allclose(rows[:, 0], ref[:, 0], rtol=0, atol=1e-12)
    for col in (1, 3):  # theta, phi [rad]
        assert np.max(np.abs(rows[:, col] - ref[:, col])) <= DOUBLE_BOUND_RAD


def test_example_csv_float_within_documented_bound(exports, tmp_path):
    _need("make", "gcc")
    rows, rc = _example_rows(exports, tmp_path, "float", "lq_est")
    ref = _reference("lq_est")
    assert rc == 3 and rows.shape[0] == ref.shape[0]  # bounded, but the paper's lq_est does not settle
    err = np.max(np.abs(rows[:, 1] - ref[:, 1]))
    assert err <= FLOAT_BOUND_RAD
    assert err > 0.0  # it really is single precision


def _load_controller(exports, tmp_path, precision, mode="bs_sf"):
    folder = exports(precision, mode)
    lib = tmp_path / f"libctrl_{precision}_{mode}.so"
    _run(["gcc", "-std=c99", "-O2", "-shared", "-fPIC", str(folder / "enuvo_controller.c"), "-o", str(lib),
          "-lm"], cwd=tmp_path)
    return bind_controller(lib, precision)


# The paper's runs (fig3-fig6): every distinct (controller, theta(0) [deg]) pair of the scenarios.
SIL_RUNS = sorted({(c, th) for sc in SCENARIOS.values() for c in sc.controllers for th in sc.theta0_deg})


@pytest.fixture(scope="module")
def simulator():
    """The Python sampled-data simulator at the export's default rate (1 kHz), and its plant over one period."""
    model = load_model()
    sim = Simulator(model, SimOptions(rate=1000.0))
    opts = sim.options
    # The simulator has no public per-period plant function: the same pieces its step uses (RK4, its substeps).
    period = PeriodStep(period_function(model, opts.dt, opts.substeps), model.plant_parameters)
    return model, sim, period


def _sil_run(dll, State, real, cfg, period, x0, n, dt):
    """The exported step from Python, every period, around the Python plant; theta, phi until the fall.

    Rows (theta, phi) of x_0..x_n, cut after the first sample with |theta| >= 90 deg or a non-finite state
    (the simulator's rule); statuses of every step taken.
    """
    st = State()
    assert dll.enuvo_controller_init(ctypes.byref(st), ctypes.byref(cfg), x0[0], x0[2]) == 0
    uk = real()
    xk = np.array(x0, dtype=float)
    rows, statuses = [], []
    for k in range(n + 1):
        rows.append((xk[0], xk[2]))
        if k == n or not (np.isfinite(xk).all() and abs(xk[0]) < FALL_ANGLE):
            break
        theta, phi, theta_d, phi_d = measurement(xk)
        statuses.append(dll.enuvo_controller_step(ctypes.byref(st), ctypes.byref(cfg), theta, phi, theta_d, phi_d,
                                                  dt, ctypes.byref(uk)))
        xk = np.array(period(xk, uk.value)).ravel()
    return np.array(rows), statuses


@pytest.mark.parametrize("mode, theta0_deg", SIL_RUNS)
@pytest.mark.parametrize("precision", ["double", "float"])
def test_sil_ctypes_controller_around_python_plant(exports, tmp_path, simulator, precision, mode, theta0_deg):
    """The exported step, called from Python every period around the Python plant, = the Python sampled-data
    simulator (enuvo_gen.sim) at 1 kHz: to 1e-9 rad in double, FLOAT_BOUND_RAD in float, sample by sample up
    to the fall; both fall at the same step (the backstepping modes fall within ms, docs/simulation.md)."""
    _need("gcc")
    model, sim, period = simulator
    dll, State, Config, real = _load_controller(exports, tmp_path, precision, mode)
    x0 = np.array(initial_state(theta0_deg))
    ref = sim.run(paper_controller(model, mode), x0, DURATION_S)
    n = int(round(DURATION_S * sim.options.rate))
    cfg = dll.enuvo_controller_default_config(MODE_ENUM[mode])
    rows, statuses = _sil_run(dll, State, real, cfg, period, x0, n, sim.options.dt)
    assert all(s == STATUS["OK"] for s in statuses)
    fell = abs(rows[-1, 0]) >= FALL_ANGLE or not np.isfinite(rows[-1]).all()
    assert (fell, rows.shape[0]) == (ref.fell, ref.t.size)  # the same fall at the same step, or both run 10 s
    assert ref.fell == mode.startswith("bs_")  # the documented finding: backstepping falls, LQ does not
    bound = DOUBLE_BOUND_RAD if precision == "double" else FLOAT_BOUND_RAD
    err = np.max(np.abs(rows - ref.x[:, [0, 2]]))
    assert err <= bound
    if precision == "float":
        assert err > 0.0  # it really is single precision


def test_sil_comparison_detects_a_changed_gain(exports, tmp_path, simulator):
    """The SIL comparison can fail: a relative change of 1e-6 in one LQ gain breaks the 1e-9 rad bound."""
    _need("gcc")
    model, sim, period = simulator
    dll, State, Config, real = _load_controller(exports, tmp_path, "double", "lq_est")
    x0 = np.array(initial_state(THETA0_DEG))
    ref = sim.run(paper_controller(model, "lq_est"), x0, 1.0)
    cfg = dll.enuvo_controller_default_config(MODE_ENUM["lq_est"])
    cfg.gains[10] *= 1.0 + 1e-6
    rows, _ = _sil_run(dll, State, real, cfg, period, x0, ref.t.size - 1, sim.options.dt)
    assert np.max(np.abs(rows - ref.x[:, [0, 2]])) > DOUBLE_BOUND_RAD


# ---------------------------------------------------------------- bad input

@pytest.mark.parametrize("precision", ["double", "float"])
def test_bad_input_gives_zero_current_and_a_status(exports, tmp_path, precision):
    _need("gcc")
    dll, State, Config, real = _load_controller(exports, tmp_path, precision, "bs_sf")
    cfg = dll.enuvo_controller_default_config(MODE_ENUM["bs_sf"])
    u = real(123.0)
    nan, inf = float("nan"), float("inf")

    def step(st, theta=0.01, phi=0.0, theta_d=0.0, phi_d=0.0, dt=1e-3, config=cfg):
        u.value = 123.0
        status = dll.enuvo_controller_step(ctypes.byref(st), ctypes.byref(config), theta, phi, theta_d, phi_d, dt,
                                           ctypes.byref(u))
        assert math.isfinite(u.value)
        return status, u.value

    never = State()  # zeroed, never initialised
    assert step(never) == (STATUS["NOT_INITIALISED"], 0.0)
    st = State()
    assert dll.enuvo_controller_init(ctypes.byref(st), ctypes.byref(cfg), 0.01, 0.0) == 0
    assert dll.enuvo_controller_init(ctypes.byref(State()), ctypes.byref(cfg), nan, 0.0) == \
        STATUS["BAD_MEASUREMENT"]
    status, u_good = step(st)
    assert status == STATUS["OK"] and u_good != 0.0
    before = bytes(st)
    for kwargs, expected in [
        ({"theta": nan}, "BAD_MEASUREMENT"), ({"phi": inf}, "BAD_MEASUREMENT"),
        ({"theta_d": -inf}, "BAD_MEASUREMENT"), ({"phi_d": nan}, "BAD_MEASUREMENT"),
        ({"dt": 0.0}, "BAD_DT"), ({"dt": -1e-3}, "BAD_DT"), ({"dt": nan}, "BAD_DT"), ({"dt": inf}, "BAD_DT"),
    ]:
        assert step(st, **kwargs) == (STATUS[expected], 0.0), kwargs
        assert bytes(st) == before, kwargs  # state untouched
    assert st.u_last == pytest.approx(u_good)  # last good current kept for a caller that holds it
    bad_cfg = dll.enuvo_controller_default_config(MODE_ENUM["bs_sf"])
    bad_cfg.saturate, bad_cfg.u_max = 1, nan
    assert step(st, config=bad_cfg) == (STATUS["BAD_CONFIG"], 0.0)
    status, u_huge = step(st, theta=1e30, phi=1e30, theta_d=1e30, phi_d=1e30)  # overflow inside the law
    assert status in (STATUS["OK"], STATUS["NONFINITE_RESULT"])
    assert status == STATUS["OK"] or u_huge == 0.0


@pytest.mark.slow
def test_saturation_clamps_the_example_current(tmp_path):
    _need("make", "gcc")
    folder = export_c(tmp_path / "sat", precision="double", mode="lq_est", saturation=0.5, gains="file",
                      allow_unstable=True)
    exe = _make_example(folder, tmp_path / "b")
    rows = _read_csv(subprocess.run([str(exe)], cwd=tmp_path, capture_output=True, text=True).stdout)
    assert np.max(np.abs(rows[:, 5])) <= 0.5
    assert np.max(np.abs(rows[:, 5])) == 0.5  # the limit is reached from 5 deg, so the clamp acted


# ---------------------------------------------------------------- on a target (emulated Cortex-M4F)

ARM_FLAGS = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]


@pytest.mark.slow
def test_cortex_m4f_build_runs_under_qemu_and_matches_host_float(designed, tmp_path):
    """make run-qemu on the default (designed) export: the float example balances on mps2-an386 (semihosting,
    exit 0) and stays within FLOAT_BOUND_RAD of the host float build."""
    _need("make", "gcc", "arm-none-eabi-gcc", "qemu-system-arm", "timeout")
    folder = designed("float")
    build = tmp_path / "m4"
    shutil.copytree(folder, build)
    for src in ("enuvo_controller.c", "enuvo_model.c", "main.c", "qemu/startup_mps2.c"):
        _run(["arm-none-eabi-gcc", *STRICT, "-Wdouble-promotion", "-O2", *ARM_FLAGS, "-c", src, "-o", "x.o"],
             cwd=build)
    _run(["make", "-s", "run-qemu"], cwd=build, timeout=400)
    target = _read_csv((build / "closed_loop_qemu.csv").read_text())
    exe = _make_example(folder, tmp_path / "host")
    host = _read_csv(_run([str(exe)], cwd=tmp_path).stdout)
    assert target.shape == host.shape == (int(DURATION_S * 1000), 7)
    assert np.isfinite(target).all() and (target[:, 6] == 0).all()
    assert np.max(np.abs(target[:, 1] - host[:, 1])) <= FLOAT_BOUND_RAD
    assert abs(target[-1, 1]) < math.radians(0.1)  # balanced at the end


def test_readme_reports_cortex_m4f_sizes_and_stack(exports):
    _need("arm-none-eabi-gcc", "arm-none-eabi-size")
    readme = (exports("float", "lq_est") / "README.md").read_text()
    line = next(l for l in readme.splitlines() if l.startswith("| Cortex-M4F |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert int(cells[2]) > 0 and cells[3].isdigit() and "static" in cells[5], line


def test_step_timing_covers_every_export_and_the_readme_names_its_source(exports):
    """The bench result the README quotes has one row per exportable (precision, mode), and no other: a mode
    added without re-running bench/bench_export.py fails here."""
    timing = step_timing()
    from enuvo_gen.design.observer import LAW_MODE

    assert set(timing) == {(p, m) for p in ("double", "float") for m in (*CONVENTIONS.mode_enum, LAW_MODE)}
    assert all(ns > 0 and insns > 0 for ns, insns in timing.values())
    readme = (exports("double", "bs_sf") / "README.md").read_text()
    section = readme.split("## Timing per step")[1].split("\n## ")[0]
    assert "bench/bench_export.py" in section and "soft-float" in section


def test_readme_cortex_m4f_instruction_count_is_current(exports, tmp_path):
    """The M4F figure of the bench result (float lq_est) agrees within 2 % with a fresh count by the bench's harness."""
    _need("arm-none-eabi-gcc", "qemu-system-arm", "timeout")
    import importlib.util
    spec = importlib.util.spec_from_file_location("bench_export", REPO_ROOT / "bench" / "bench_export.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    folder = tmp_path / "m4"
    shutil.copytree(exports("float", "lq_est"), folder)
    (folder / "bench.c").write_text(bench.HARNESS)
    measured = bench.m4_instructions(folder, "float", "lq_est")  # raises if the SysTick self-check fails
    assert measured["non_ok"] == 0
    assert measured["net"] == pytest.approx(step_timing()[("float", "lq_est")][1], rel=0.02)
    assert measured["dwt"] == 0  # qemu 7.2 has no DWT cycle counter (README says so); icount is the route


@pytest.mark.parametrize("precision", ["double", "float"])
def test_controller_has_no_heap_and_no_recursion(exports, tmp_path, precision):
    """The controller object imports only libm; its call graph (gcc -fcallgraph-info at -O0) has no cycle."""
    _need("gcc", "nm")
    src = exports(precision, "bs_est") / "enuvo_controller.c"
    obj = tmp_path / "c.o"
    _run(["gcc", "-std=c99", "-O0", "-fcallgraph-info", "-c", str(src), "-o", str(obj)], cwd=tmp_path)
    undefined = set(_run(["nm", "-u", str(obj)], cwd=tmp_path).stdout.split()) - {"U"}
    libm = {"sqrt", "sin", "cos", "tan", "atan2", "exp", "log", "pow", "fabs", "copysign"}
    libm |= {f + "f" for f in libm}
    assert undefined <= libm, undefined - libm
    edges = {}
    for line in (tmp_path / "c.ci").read_text().splitlines():
        if line.startswith("edge:"):
            source = line.split('sourcename: "')[1].split('"')[0]
            target = line.split('targetname: "')[1].split('"')[0]
            edges.setdefault(source, set()).add(target)
    assert edges, "no call edges parsed"

    def reaches(start, goal, seen):
        for nxt in edges.get(start, ()):
            if nxt == goal or (nxt not in seen and reaches(nxt, goal, seen | {nxt})):
                return True
        return False
    assert not [f for f in edges if reaches(f, f, {f})]


# ---------------------------------------------------------------- the default export: designed, proved, balanced

def test_designed_lq_est_export_balances_with_make_run_and_states_the_evidence(designed, tmp_path):
    """`export-c --mode lq_est --out DIR`: designed lq_est, make run exits 0 with the robot balanced."""
    _need("make", "gcc")
    folder = designed("float")
    marker = json.loads((folder / EXPORT_MARKER).read_text())
    assert (marker["mode"], marker["gains"], marker["gate_passed"]) == ("lq_est", "design", True)
    build = tmp_path / "b"
    shutil.copytree(folder, build)
    _run(["make", "-s", "run"], cwd=build)
    rows = _read_csv((build / "closed_loop.csv").read_text())
    assert np.max(np.abs(rows[-1000:, 1])) <= math.radians(0.1)
    readme = (folder / "README.md").read_text()
    for needle in ("Proved before written", "region of attraction at 1000.0 Hz", "peak current from 5 deg",
                   "clamped at ±1 A", "±20 % in m, l and J_p (all 8 combinations), from 5 deg | 8 of 8 balance",
                   "| `K_1` |", "reads theta and phi only"):
        assert needle in readme, needle
    from enuvo_gen.params import load_parameters
    assert load_parameters(folder / "design.toml").design["mode"] == "lq_est"


@pytest.mark.slow
def test_export_passes_the_loaded_parameters_on(tmp_path, monkeypatch):
    """The file is read once per export-c (and per generate); the design travels as Parameters built in memory,
    which are what loading the exported design.toml gives (it was written from them, never read back)."""
    import enuvo_gen.design.lqr as lqr
    import enuvo_gen.export.gate as gate
    import enuvo_gen.export.modes as modes
    import enuvo_gen.export.pipeline as pipeline
    import enuvo_gen.numbers as numbers
    import enuvo_gen.params as params_module
    from enuvo_gen.codegen.generate import generate_all
    from enuvo_gen.params import load_parameters

    built = []
    original = lqr.designed_parameters
    monkeypatch.setattr(modes, "designed_parameters", lambda d, text: built.append(original(d, text)) or built[-1])
    reads = []
    real = params_module.load_parameters
    counting = lambda *a, **k: reads.append(a[:1]) or real(*a, **k)   # noqa: E731
    for module in (params_module, numbers, pipeline, gate, lqr):
        monkeypatch.setattr(module, "load_parameters", counting, raising=False)
    pipeline.render_generated.cache_clear()
    # the paper's differentiator drifts under the declared noise (gate); double as test_export_gate.py's export
    folder = export_c(tmp_path / "e", params_path=params_module.default_parameter_file(), mode="lq_est",
                      precision="double", allow_unstable=True)
    assert len(reads) == 1
    again = load_parameters(folder / "design.toml")
    (mine,) = built
    assert (again.plant, again.gains, again.K, again.hardware, again.sha256) == \
        (mine.plant, mine.gains, mine.K, mine.hardware, mine.sha256)
    reads.clear()
    generate_all(tmp_path / "g")
    assert len(reads) == 1


@pytest.mark.slow
@pytest.mark.parametrize("mode", MODES)
def test_gate_refuses_the_paper_gains(tmp_path, mode):
    """The paper's gains do not balance at 1 kHz (bs_* fall, lq_est never settles): exit 3, nothing written."""
    with pytest.raises(EnuvoError) as info:
        export_c(tmp_path / "x", mode=mode, gains="file")
    assert info.value.exit_code == 3
    text = str(info.value)
    assert "\n" not in text and f"mode {mode} at 1000 Hz" in text and "enuvo-gen design" in text
    assert ("falls at t = " in text) == (mode != "lq_est") and " deg " in text
    assert ("does not settle" in text) == (mode == "lq_est")
    assert not (tmp_path / "x").exists() and list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_gate_exit_code_and_allow_unstable_from_the_cli(tmp_path, capsys):
    from enuvo_gen.cli import main
    assert main(["export-c", "--out", str(tmp_path / "a"), "--mode", "bs_est", "--gains", "file"]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "mode bs_est at 1000 Hz" in err and "deg falls at t = 0.0" in err
    assert main(["export-c", "--out", str(tmp_path / "a"), "--mode", "bs_est", "--gains", "file",
                 "--allow-unstable"]) == 0
    out, err = capsys.readouterr()
    assert out.startswith("wrote ") and err.count("\n") == 1
    assert "warning: --allow-unstable" in err and "deg falls at t = 0.0" in err and "not proved to balance" in err
    readme = (tmp_path / "a" / "README.md").read_text()
    assert "WARNING: this controller does not balance the robot" in readme and "--allow-unstable" in readme
    assert main(["export-c", "--out", str(tmp_path / "b"), "--mode", "bs_sf"]) == 2  # design designs lq_est only


@pytest.mark.parametrize("precision, theta0_deg", [("double", 5.0), ("double", 10.0), ("double", 30.0),
                                                   ("float", 5.0), ("float", 10.0)])
def test_sil_designed_controller_around_python_plant(designed, tmp_path, simulator, precision, theta0_deg):
    """The designed export's step from Python around the Python plant = the Python sampled-data simulator
    of the designed gains: 1e-9 rad in double, FLOAT_BOUND_RAD in float, sample by sample over 10 s."""
    _need("gcc")
    from enuvo_gen.design.lqr import design, design_controller
    model, sim, period = simulator
    folder = designed(precision)
    lib = tmp_path / "libd.so"
    _run(["gcc", "-std=c99", "-O2", "-shared", "-fPIC", str(folder / "enuvo_controller.c"), "-o", str(lib), "-lm"],
         cwd=tmp_path)
    dll, State, Config, real = bind_controller(lib, precision)
    cfg = dll.enuvo_controller_default_config(MODE_ENUM["lq_est"])
    d = design(model=model)
    gains = list(design_controller(model, d.params).gains)
    for name, value in zip(CONVENTIONS.gain_groups["differentiator"] + CONVENTIONS.gain_groups["lq"],
                           [d.k, d.gamma, *d.K]):
        gains[CONVENTIONS.gain_index(name)] = value
    spec = design_controller(model, d.params, gains)
    np.testing.assert_allclose(list(cfg.gains), spec.gains, rtol=1e-7 if precision == "float" else 1e-15)
    x0 = np.array(initial_state(theta0_deg))
    ref = sim.run(spec, x0, DURATION_S)
    assert not ref.fell
    rows, statuses = _sil_run(dll, State, real, cfg, period, x0, ref.t.size - 1, sim.options.dt)
    assert set(statuses) == {0} and rows.shape[0] == ref.t.size
    err = np.max(np.abs(rows - ref.x[:, [0, 2]]), axis=0)
    if precision == "double":
        assert max(err) <= DOUBLE_BOUND_RAD, err
    else:
        # theta within the bound from every start; phi (wheel angle, up to 7 rad from 30 deg) carries float
        # rounding amplified by the estimator's gamma (e = xhat - phi cancels): 1e-4 rad from 5 deg, and
        # 1e-4 of its own size from larger starts (measured 1.4e-6 / 1.5e-4 rad at 5 / 10 deg;
        # 7.8e-4 rad at 30 deg, where phi reaches 7.1 rad).
        phi_scale = max(1.0, np.max(np.abs(ref.x[:, 2]))) if theta0_deg > 5.0 else 1.0
        assert err[0] <= FLOAT_BOUND_RAD and err[1] <= FLOAT_BOUND_RAD * phi_scale, err


@pytest.mark.slow
def test_export_at_2khz_is_designed_for_that_rate_and_passes_its_gate(tmp_path_factory):
    out = designed_ideal_2khz_export(tmp_path_factory)       # --rate 2000 (shared with the determinism test)
    from enuvo_gen.params import load_parameters
    d2 = load_parameters(out / "design.toml")
    assert d2.design["rate_hz"] == 2000.0 and d2.design["loop_spectral_radius"] < 1.0
    assert "#define EXAMPLE_N_STEPS 20000L" in (out / "main.c").read_text()
    assert json.loads((out / EXPORT_MARKER).read_text())["gate_passed"] is True


@pytest.mark.slow
def test_default_export_at_a_rate_the_design_cannot_stabilise_names_the_route_that_works(tmp_path, capsys):
    """100 Hz: the default design is unstable (spectral radius > 1); export-c refuses with exit 3, writes
    nothing, and the commands it names (a slower design, exported with --gains file) balance the nominal plant
    for 10 s; the hardware gate then refuses that design too (under the declared noise its differentiator
    drifts; even with ideal sensors declared, m, l, J_p at -20 % drift 4.9 deg after 10 minutes at 100 Hz)."""
    from enuvo_gen.cli import main

    assert main(["export-c", "--out", str(tmp_path / "pk"), "--rate", "100", "--mode", "lq_est"]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "spectral radius" in err and "--u-max A" in err and "--gains file" in err
    assert not (tmp_path / "pk").exists()
    assert main(["design", "--rate", "100", "--u-max", "0.5", "--out", str(tmp_path / "design.toml")]) == 0
    route = ["export-c", "--out", str(tmp_path / "pk"), "--rate", "100", "--params", str(tmp_path / "design.toml"),
             "--gains", "file", "--mode", "lq_est"]
    capsys.readouterr()
    assert main(route) == 3
    err = capsys.readouterr().err
    assert "on the nominal plant" not in err and "of the declared hardware" in err and not (tmp_path / "pk").exists()
    assert main(route + ["--allow-unstable"]) == 0
    marker = json.loads((tmp_path / "pk" / EXPORT_MARKER).read_text())
    assert marker["gate_passed"] is False and "| declared hardware (noise" in (tmp_path / "pk" / "README.md").read_text()
