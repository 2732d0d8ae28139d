"""export-c of the hardware-aware mode lqg (the default): the files, make run, the 10-minute gate (every path), SIL."""
import ctypes
import json
import math
import re
import shutil
import subprocess

import numpy as np
import pytest

from enuvo_gen.hardware import Hardware
from enuvo_gen.errors import EnuvoError
from enuvo_gen.export.config import EXPORT_MARKER
from enuvo_gen.export.pipeline import export_c
from enuvo_gen.params_cmd import parameter_template

pytestmark = pytest.mark.needs_cc


def _need(*tools):
    missing = [t for t in tools if shutil.which(t) is None]
    if missing:
        pytest.skip(f"needs {', '.join(missing)}")


@pytest.fixture(scope="module")
def lqg_export(tmp_path_factory, default_export):
    """precision -> `export-c --out DIR [--precision P]` (lqg, the declared hardware), built once; float is the
    run's shared default export (tests/conftest.py; the same command), so copy before writing."""
    root = tmp_path_factory.mktemp("lqg")
    cache = {"float": default_export}

    def get(precision="float"):
        if precision not in cache:
            cache[precision] = export_c(root / precision, precision=precision)
        return cache[precision]
    return get


def test_default_export_is_lqg_proved_on_the_declared_hardware(lqg_export, tmp_path):
    _need("make", "cc")
    folder = lqg_export("float")
    marker = json.loads((folder / EXPORT_MARKER).read_text())
    assert (marker["mode"], marker["gate_passed"], marker["saturation_a"]) == ("lqg", True, 1.0)
    assert marker["hardware"] == Hardware().as_dict()
    for name in ("enuvo_lqg.c", "enuvo_lqg.h", "enuvo_controller.h", "main.c", "README.md", "design.toml"):
        assert (folder / name).is_file(), name
    from enuvo_gen.params import load_parameters
    again = load_parameters(folder / "design.toml")          # a parameter file: the same robot and hardware
    assert again.hardware == Hardware() and again.plant == load_parameters().plant
    assert again.design["mode"] == "lqg" and again.design["roa_at_limit_deg"] > 18.8
    readme = (folder / "README.md").read_text()
    table = [ln for ln in readme.splitlines() if ln.startswith("| ") and "| balanced | yes |" in ln]
    assert len(table) == 13, readme
    for needle in ("declared hardware (noise, encoder, bias +, delay, clamp)", "bias -", "J_p +20%, l +20%, m +20%",
                   "push theta'(0) = -1 rad/s", "impulse theta' += 1 rad/s at t = 300 s", "10 minutes",
                   "Region of attraction at ±1.0 A"):
        assert needle in readme, needle
    build = tmp_path / "b"
    shutil.copytree(folder, build)
    run = subprocess.run(["make", "-s", "run"], cwd=build, check=True, capture_output=True, text=True)
    assert run.stderr.splitlines()[-1].startswith("enuvo_example: balanced (over the last window")   # issue 16
    rows = np.loadtxt(build / "closed_loop.csv", delimiter=",", skiprows=1)
    assert np.max(np.abs(rows[:, 5])) <= 1.0                    # never more than the limit
    assert np.max(np.abs(rows[-1000:, 1])) <= math.radians(1.0)


def test_readme_gives_every_gain_its_unit_and_meaning(lqg_export):
    """Issue 16: the gains table names what each gain multiplies and its unit; one row per entry of the law's K,
    with the value the C holds."""
    folder = lqg_export("double")
    readme = (folder / "README.md").read_text()
    rows = [ln.split(" | ") for ln in readme.splitlines() if ln.startswith("| `K_")]
    record = json.loads((folder / "enuvo_export.json").read_text())
    assert record["mode"] == "lqg" and record["gate_duration_s"] == 600.0   # what the gate proved, not make run's 10 s
    k_text = re.search(r"K = \(([^)]*)\)", readme).group(1).split(", ")
    assert [r[1] for r in rows] == k_text and len(rows) == 4 + record["hardware"]["delay"]
    assert [r[2] for r in rows[:4]] == ["A/rad", "A s/rad", "A/rad", "A s/rad"]
    assert all(r[3].strip(" |") for r in rows)


def test_the_example_reads_the_conditions_and_fails_where_it_should(lqg_export, tmp_path):
    """The example's own verdict (exit status) and its stats line: a 10-minute base run balances; a start
    beyond the bound falls (exit 2); a bad argument is exit 64."""
    _need("cc")
    folder = lqg_export("double")
    exe = tmp_path / "ex"
    subprocess.run(["cc", "-std=c99", "-O2", "-o", str(exe), *(str(folder / f) for f in
                    ("main.c", "enuvo_lqg.c", "enuvo_model.c")), "-lm"], check=True)
    from enuvo_gen.design.lqg import gate_conditions
    from enuvo_gen.design.verdict import settled
    from enuvo_gen.export.gate import condition_args, parse_stats
    base = gate_conditions()[0]
    r = subprocess.run([str(exe), *condition_args(base, 1)], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout == "" and settled(parse_stats(r.stderr, 600.0)) == "balanced"
    assert r.stderr.splitlines()[-1].startswith("enuvo_example: balanced")
    r = subprocess.run([str(exe), "30", "1", "10", "0", "0", "0", "1", "1", "1", "1", "-1", "0", "0"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and settled(parse_stats(r.stderr, 10.0)) == "fell"
    assert re.fullmatch(r"enuvo_example: fell at t = \d+\.\d{3} s", r.stderr.splitlines()[-1])
    r = subprocess.run([str(exe), "95"], capture_output=True, text=True)
    assert r.returncode == 64 and "argument 1" in r.stderr


def _bad_hardware(tmp_path, **changes):
    text = parameter_template()
    for key, value in changes.items():
        lines = [(f"{key} = {value}" if ln.startswith(f"{key} ") else ln) for ln in text.splitlines()]
        text = "\n".join(lines) + "\n"
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


@pytest.mark.slow
def test_gate_refuses_hardware_it_cannot_balance_and_allow_unstable_exports_with_a_warning(tmp_path, capsys):
    """Tilt noise of 10 deg: a 10-minute condition fails (the push of -1 rad/s falls); exit 3, one line naming
    the condition and its verdict, nothing written; --allow-unstable writes it and says so on stderr and in the
    README."""
    _need("cc")
    from enuvo_gen.cli import main
    robot = _bad_hardware(tmp_path, tilt_noise="10.0")
    assert main(["export-c", "--params", str(robot), "--out", str(tmp_path / "x")]) == 3
    err = capsys.readouterr().err
    from enuvo_gen.design.lqg import gate_conditions
    named = [c.name for c in gate_conditions() if f"condition '{c.name}: " in err]
    assert err.count("\n") == 1 and len(named) == 1 and ("fell'" in err or "drifting" in err), err
    assert f"change [hardware] in {robot}" in err          # the file to edit, named (issue 31 item 4)
    assert not (tmp_path / "x").exists()
    assert main(["export-c", "--params", str(robot), "--out", str(tmp_path / "x"), "--allow-unstable"]) == 0
    err = capsys.readouterr().err
    assert "warning: exported although the gate failed" in err and "--allow-unstable" in err
    readme = (tmp_path / "x" / "README.md").read_text()
    assert "WARNING: this controller does not balance the robot" in readme
    assert json.loads((tmp_path / "x" / EXPORT_MARKER).read_text())["gate_passed"] is False


@pytest.mark.slow
def test_compiler_less_gate_runs_the_python_simulator_and_refuses_too(tmp_path, monkeypatch):
    """No cc on PATH: the same conditions on the Python simulator; it passes the default and refuses the
    noisy robot (exit 3), so the path cannot silently accept."""
    from enuvo_gen.design import lqg
    from enuvo_gen.export.gate import python_gate

    calls = []
    real_which = shutil.which

    def fake_which(name, *args, **kwargs):
        return None if name in ("cc", "gcc") else real_which(name, *args, **kwargs)

    def spy(model, d, p, conditions=None):
        calls.append(d.hardware)
        short = [lqg.Condition(c.name, c.x0, c.bias_sign, c.noise, c.factors, c.impulse, 120.0)
                 for c in (lqg.gate_conditions()[0], lqg.gate_conditions()[11])]     # base, push -1 rad/s
        return python_gate(model, d, p, short)

    monkeypatch.setattr(shutil, "which", fake_which)
    monkeypatch.setattr("enuvo_gen.export.modes.python_gate", spy)       # where lqg's gate calls it
    out = export_c(tmp_path / "ok", precision="double")
    assert calls and "Python simulator" in (out / "README.md").read_text()
    with pytest.raises(EnuvoError) as info:
        export_c(tmp_path / "bad", params_path=str(_bad_hardware(tmp_path, tilt_noise="10.0")))
    assert info.value.exit_code == 3 and not (tmp_path / "bad").exists()


# ------------------------------------------------------------------------------------------------- SIL

def _bind(folder, tmp_path, precision, n_state, n_meas):
    lib = tmp_path / f"liblqg_{precision}.so"
    subprocess.run(["cc", "-std=c99", "-O2", "-shared", "-fPIC", "-o", str(lib), str(folder / "enuvo_lqg.c"), "-lm"],
                   check=True, cwd=folder)
    real = ctypes.c_double if precision == "double" else ctypes.c_float

    class State(ctypes.Structure):
        _fields_ = [("magic", ctypes.c_uint32), ("xi", real * n_state), ("u_last", real)]

    dll = ctypes.CDLL(str(lib))
    for f in (dll.enuvo_lqg_init, dll.enuvo_lqg_step):
        f.restype = ctypes.c_int
    return dll, State, real


@pytest.mark.parametrize("precision, theta0_deg, encoder, duration", [
    ("double", 5.0, "declared", 5.0), ("double", 15.0, "declared", 5.0), ("double", 5.0, "off", 10.0),
    ("double", 15.0, "off", 10.0), ("float", 5.0, "off", 10.0), ("float", 15.0, "off", 10.0)])
def test_sil_exported_lqg_around_the_python_plant_equals_the_python_simulator(lqg_export, tmp_path, precision,
                                                                             theta0_deg, encoder, duration):
    """The exported step (ctypes) closes the loop around the Python plant with the declared noise, bias, delay
    and clamp and matches sim/hardware_loop.py sample by sample: 1e-9 rad in double, 1e-4 rad in float (theta
    and phi). With the encoder's quantiser the loop has no incremental phi feedback (the quantiser's
    derivative is 0): a 1e-16 difference grows at about 2.3 /s (measured: 4.6e-9 rad after 10 s, both runs
    correct), so with the declared encoder the runs are compared over 5 s, without it over 10 s. Float: the
    reference uses the float-rounded matrices the C holds."""
    import dataclasses

    from enuvo_gen.design.lqg import design_lqg
    from enuvo_gen.params import load_parameters
    from enuvo_gen.sim.hardware_loop import HardwareLoop, impairments
    from enuvo_gen.sim.loader import load_model
    from enuvo_gen.sim.noise import normals
    from enuvo_gen.sim.supervised import PeriodStep, period_function

    model = load_model()
    p = load_parameters().plant_vector()
    hw = Hardware()
    law = design_lqg(model, p, hw, bound=False).law
    if precision == "float":
        def f32(t):
            return tuple(f32(v) for v in t) if isinstance(t, tuple) else float(np.float32(t))
        law = dataclasses.replace(law, u_max=f32(law.u_max),
                                  **{k: f32(getattr(law, k)) for k in ("Ac", "Bu", "By", "Cc", "Dc", "E")})
    imp = impairments(hw)
    if encoder == "off":
        imp = dataclasses.replace(imp, quantum=1e-12)
    x0 = [math.radians(theta0_deg), 0.0, 0.0, 0.0]
    ref = HardwareLoop(model).run(law, x0, duration, imp, substeps=2)
    assert not ref.fell
    dll, State, real = _bind(lqg_export(precision), tmp_path, precision, len(law.states), 3)
    n = len(ref.t) - 1
    nt, ng = imp.tilt_sigma * normals(imp.seed, 0, n), imp.gyro_sigma * normals(imp.seed, 1, n)
    q = imp.quantum
    period = PeriodStep(period_function(model, law.dt, 2), p)       # the plant: 2 RK4 steps per period
    x = np.array(x0)
    state = State()
    u_out = real()
    line = [0.0]
    err = np.zeros(2)
    for k in range(n):
        err = np.maximum(err, np.abs(x[[0, 2]] - ref.x[k, [0, 2]]))
        y = (real * 3)(x[0] + imp.tilt_bias + nt[k], q * math.floor(x[2] / q + 0.5), x[1] + imp.gyro_bias + ng[k])
        if k == 0:
            assert dll.enuvo_lqg_init(ctypes.byref(state), y) == 0
        assert dll.enuvo_lqg_step(ctypes.byref(state), y, ctypes.byref(u_out)) == 0
        assert abs(u_out.value) <= hw.current_limit * (1 + 1e-7)
        line.append(u_out.value)
        applied = line.pop(0)
        x = period(x, applied)
    bound = 1e-9 if precision == "double" else 1e-4
    assert np.all(err <= bound), err
    assert np.all(err > 0.0) or precision == "double"        # float really differs: the test can see it


def test_bad_input_to_the_exported_step_gives_a_status_and_zero_current(lqg_export, tmp_path):
    from enuvo_gen.c_names import STATUS_CODES
    status = {name: value for name, value, _ in STATUS_CODES}
    dll, State, real = _bind(lqg_export("double"), tmp_path, "double", 6, 3)
    state, u = State(), ctypes.c_double(7.0)
    good = (ctypes.c_double * 3)(0.01, 0.0, 0.0)
    assert dll.enuvo_lqg_step(ctypes.byref(state), good, ctypes.byref(u)) == status["NOT_INITIALISED"]
    assert u.value == 0.0
    assert dll.enuvo_lqg_init(ctypes.byref(state), good) == status["OK"]
    bad = (ctypes.c_double * 3)(float("nan"), 0.0, 0.0)
    before = list(state.xi)
    u.value = 7.0
    assert dll.enuvo_lqg_step(ctypes.byref(state), bad, ctypes.byref(u)) == status["BAD_MEASUREMENT"]
    assert u.value == 0.0 and list(state.xi) == before
    assert dll.enuvo_lqg_step(None, good, ctypes.byref(u)) == status["NULL_POINTER"]


@pytest.mark.slow
def test_ten_minutes_of_declared_noise_fail_the_former_default_and_hold_the_new_one(lqg_export, tmp_path):
    """The 10-minute noise case on the derived model (generated plant C): the former default export (designed
    lq_est with the paper's differentiator) under the declared hardware (0.2 deg tilt noise with the gate's seed,
    1000-count encoder, 0.5 deg bias, one sample of delay, the 1 A driver) is not balanced after 10 minutes;
    the new default (lqg) holds the same condition (its gate's first row)."""
    from enuvo_gen.design.lqg import gate_conditions
    from enuvo_gen.design_report import lq_est_under_hardware

    old = export_c(tmp_path / "old", precision="double", mode="lq_est", allow_unstable=True)
    row = lq_est_under_hardware(old, Hardware(), gate_conditions()[:1], tmp_path)[0]
    assert row.verdict != "balanced", row
    readme = (lqg_export("double") / "README.md").read_text()
    assert "| declared hardware (noise, encoder, bias +, delay, clamp) | balanced | yes |" in readme


@pytest.mark.needs_cc
def test_gate_rows_are_kept_by_the_program_not_by_its_comments(default_export, tmp_path, monkeypatch):
    """The gate keeps each condition's row by the built program: the same sources with another banner (another
    folder, --allow-unstable) run no condition again, a changed program runs every one, and a new condition
    list runs only its new conditions; what is served is what was run."""
    import dataclasses
    import shutil

    from enuvo_gen.export import gate as gates
    from enuvo_gen.design.lqg import gate_conditions
    from enuvo_gen.params import load_parameters

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))   # an empty store of this test's own
    hw = load_parameters().hardware
    sources = gates.gate_sources(hw, "enuvo_model.c")
    short = [dataclasses.replace(c, duration=0.5) for c in gate_conditions()[:3]]
    ran = []
    real = gates._c_runs

    def spy(exe, folder, rate, conditions):
        ran.append([c.name for c in conditions])
        return real(exe, folder, rate, conditions)
    monkeypatch.setattr(gates, "_c_runs", spy)

    def folder(name, edit=None):
        f = tmp_path / name
        shutil.copytree(default_export, f)
        if edit:
            main = f / "main.c"
            main.write_text(edit(main.read_text()))
        return f

    first = gates.c_gate(folder("a"), sources, hw.rate, short[:2])
    banner = gates.c_gate(folder("b", lambda t: "/* another banner */\n" + t), sources, hw.rate, short[:2])
    assert banner == first and ran == [[c.name for c in short[:2]], []]
    grown = gates.c_gate(folder("c"), sources, hw.rate, short)
    assert grown[:2] == first and ran[-1] == [short[2].name]
    marked = folder("d", lambda t: t.replace("int main(", "volatile int enuvo_test_marker = 1;\nint main(", 1))
    changed = gates.c_gate(marked, sources, hw.rate, short[:2])
    assert ran[-1] == [c.name for c in short[:2]] and [r.name for r in changed] == [r.name for r in first]
