"""The voltage-mode driver (issue 16, item 4; beyond the paper): the motor's electrical equation, its generated C
and CasADi, the law's window and duty, the [hardware] keys, and a voltage-mode export that builds and balances.

The generated C of the motor functions is also compared three ways (C, CasADi, SymPy) in
tests/test_codegen_numeric.py; here they are checked against a hand computation of the motor equation.
"""
import ctypes
import hashlib
import json
import math
import shutil
import subprocess

import numpy as np
import pytest
import sympy as sp

from enuvo_gen.derive import motor
from enuvo_gen.derive.lagrangian import EulerLagrange
from enuvo_gen.derive.symbols import a, i, phi_d, phi_t, t, to_plain, u
from enuvo_gen.hardware import HARDWARE_KEYS, Hardware
from enuvo_gen.errors import EnuvoError, UsageError
from enuvo_gen.export.config import EXPORT_MARKER
from enuvo_gen.export.pipeline import export_c

from hardware_files import robot_with_hardware

#: Values of a motor, independent of the defaults: (i, R [ohm], k_e [V s/rad], V_s [V]).
DRIVE = (30.0, 3.7, 0.0025, 7.4)


def _hand(u_a, w, drive=DRIVE):
    """The motor equation written out by hand: (V, duty, current back from V, window low, window high)."""
    gear, resistance, k_e, supply = drive
    emf = k_e * gear * w                       # the rotor turns at i phi' relative to the body
    volts = resistance * u_a + emf
    return volts, volts / supply, (volts - emf) / resistance, (-supply - emf) / resistance, (supply - emf) / resistance


def test_the_symbolic_conversion_is_the_motor_equation():
    drive = motor.VoltageDrive()
    subs_of = dict(zip(drive.parameters, DRIVE))
    rng = np.random.default_rng(16)
    for _ in range(20):
        u_a, w = rng.uniform(-2, 2), rng.uniform(-60, 60)
        values = {**subs_of, u: u_a, phi_d: w, motor.V: _hand(u_a, w)[0]}
        got = [float(e.subs(values)) for e in (drive.voltage, drive.duty, drive.current, drive.current_low,
                                               drive.current_high)]
        assert np.allclose(got, _hand(u_a, w), rtol=1e-13, atol=0.0)


def test_the_back_emf_absorbs_the_mechanical_power_when_k_e_is_a_over_i():
    """NOTE the sign: the derived model's generalised force on phi is a u (lagrangian.py), so the motor's mechanical
    power is a u phi'; with k_e = a / i the back-EMF's electrical power k_e i phi' u is the same (energy balance)."""
    drive = motor.VoltageDrive()
    q_phi = to_plain(EulerLagrange().generalized_forces[1].subs(phi_t.diff(t), phi_d))
    mechanical = sp.diff(q_phi, u) * u * phi_d
    electrical = drive.back_emf.subs(motor.k_e, a / i) * u
    assert sp.simplify(mechanical - electrical) == 0
    assert sp.simplify(mechanical + electrical) != 0          # the opposite sign would not balance


def _generated_motor(precision):
    from enuvo_gen.c_names import precision_named
    from enuvo_gen.io.resources import packaged_model_dir

    return packaged_model_dir() / precision_named(precision).folder


@pytest.mark.needs_cc
@pytest.mark.parametrize("precision", ["double", "float"])
def test_the_generated_c_is_the_hand_computation(precision, tmp_path):
    """enuvo_motor.c of generated/ (built -Werror, float also -Wconversion -Wdouble-promotion) against _hand."""
    if shutil.which("cc") is None:
        pytest.skip("needs cc")
    folder = _generated_motor(precision)
    lib = tmp_path / "libmotor.so"
    extra = ["-Wconversion", "-Wdouble-promotion"] if precision == "float" else []
    subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", *extra, "-O2", "-shared", "-fPIC",
                    "-I", str(folder), "-o", str(lib), str(folder / "enuvo_motor.c"), "-lm"], check=True)
    real = ctypes.c_double if precision == "double" else ctypes.c_float
    dll = ctypes.CDLL(str(lib))
    drive = (real * 4)(*DRIVE)
    rtol = 1e-13 if precision == "double" else 3e-6
    rng = np.random.default_rng(4)
    for _ in range(50):
        u_a, w = rng.uniform(-2, 2), rng.uniform(-60, 60)
        hand = _hand(u_a, w)
        low, high, volts, duty, current = real(), real(), real(), real(), real()
        dll.enuvo_motor_window(real(w), drive, ctypes.byref(low), ctypes.byref(high))
        dll.enuvo_motor_voltage(real(u_a), real(w), drive, ctypes.byref(volts), ctypes.byref(duty))
        dll.enuvo_motor_current(real(hand[0]), real(w), drive, ctypes.byref(current))
        got = (volts.value, duty.value, current.value, low.value, high.value)
        scale = max(abs(v) for v in hand)
        assert all(abs(g - h) <= rtol * scale for g, h in zip(got, hand)), (got, hand)


def test_the_laws_window_and_duty_are_the_motor_equation_at_the_estimate():
    """DiscreteLaw.voltage_step (the NumPy reference of the C): u clamped into the supply's window at the filtered
    speed estimate, within +-u_max; V and the duty of that current; the filter fed the clamped current."""
    from enuvo_gen.design.observer import lqg_law
    from enuvo_gen.sim.law import LQWeights
    from enuvo_gen.params import load_parameters
    from enuvo_gen.sim.loader import load_model

    model, p = load_model(), load_parameters().plant_vector()
    hw = Hardware(driver="voltage", resistance=DRIVE[1], k_e=DRIVE[2], supply_voltage=DRIVE[3])
    law = lqg_law(model, p, hw, LQWeights(0.3, 0.0, 1e-4, 1e-4))
    assert law.drive == DRIVE and law.voltage
    current = lqg_law(model, p, Hardware(), LQWeights(0.3, 0.0, 1e-4, 1e-4))
    assert not current.voltage and current.Ac == law.Ac          # the filter and the gains do not change
    a = law.arrays()
    rng = np.random.default_rng(3)
    clamped = 0
    for _ in range(200):
        xi = rng.normal(0, 1, len(law.states)) * 3
        y = rng.normal(0, 1, 3)
        offset = rng.uniform(-20, 20)
        nxt, u_a, volts, duty = law.voltage_step(model, xi, y, offset)
        speed = float(np.dot(law.Cv, xi) + np.dot(law.Dv, y)) + offset
        _, _, _, low, high = _hand(0.0, speed)
        u_cmd = float(a["Cc"] @ xi + a["Dc"] @ y)
        expect = min(max(u_cmd, max(low, -law.u_max)), min(high, law.u_max))
        clamped += expect != u_cmd
        assert u_a == pytest.approx(expect, abs=1e-12)
        assert volts == pytest.approx(_hand(u_a, speed)[0], abs=1e-12)
        assert duty == pytest.approx(max(-1.0, min(1.0, volts / DRIVE[3])), abs=1e-12)
        assert np.allclose(nxt, a["Ac"] @ xi + a["Bu"] * u_a + a["By"] @ y, atol=1e-12)
    assert 0 < clamped < 200


def test_hardware_keys_name_the_driver_and_refuse_bad_values(tmp_path):
    keys = {k.key: k for k in HARDWARE_KEYS}
    assert keys["driver"].choices == ("current", "voltage") and keys["driver"].default == Hardware().driver
    for name in ("resistance", "k_e", "supply_voltage"):
        assert keys[name].voltage_only and keys[name].default == getattr(Hardware(), name)
    assert Hardware().keys_in_effect() == tuple(k.key for k in HARDWARE_KEYS if not k.optional)
    assert set(Hardware(driver="voltage").as_dict()) == set(keys)
    from enuvo_gen.params import load_parameters

    good = load_parameters(robot_with_hardware(tmp_path, driver='"voltage"', supply_voltage="12.0"))
    assert good.hardware.voltage and good.hardware.supply_voltage == 12.0
    for key, value, needle in (("driver", '"pwm"', "hardware.driver: must be one of 'current', 'voltage'"),
                               ("driver", "1", "hardware.driver: must be one of"),
                               ("resistance", "-4.0", "hardware.resistance: must be in [0.01, 1000] ohm"),
                               ("supply_voltage", '"6"', "hardware.supply_voltage: not a number")):
        with pytest.raises(EnuvoError, match=needle.replace("[", r"\[").replace("]", r"\]")):
            load_parameters(robot_with_hardware(tmp_path, f"bad_{key}.toml", **{key: value}))
    with pytest.raises(UsageError, match="hardware.driver: must be one of"):   # the field: export-c says --driver
        Hardware().override(driver="pwm")


@pytest.mark.slow
def test_the_hardware_loop_drives_the_plant_by_the_voltage():
    """A voltage-mode run differs from the current-mode run of the same gains (the back-EMF and the supply act),
    and a supply too low for the robot lets it fall where the current driver holds it."""
    from enuvo_gen.design.observer import lqg_law
    from enuvo_gen.sim.law import LQWeights
    from enuvo_gen.params import load_parameters
    from enuvo_gen.sim.hardware_loop import HardwareLoop, impairments
    from enuvo_gen.sim.loader import load_model

    model, p = load_model(), load_parameters().plant_vector()
    loop = HardwareLoop(model)
    w = LQWeights(0.31622776601683794, 0.0, 1e-4, 1e-4)
    x0 = [math.radians(15.0), 0.0, 0.0, 0.0]
    runs = {}
    for name, hw in (("current", Hardware()), ("voltage", Hardware(driver="voltage")),
                     ("low", Hardware(driver="voltage", supply_voltage=1.0))):
        runs[name] = loop.run(lqg_law(model, p, hw, w), x0, 3.0, impairments(hw, noise=False), p, substeps=2)
    assert not runs["current"].fell and not runs["voltage"].fell and runs["low"].fell
    gap = np.max(np.abs(runs["current"].x[:, 3] - runs["voltage"].x[:, 3]))
    assert 1e-3 < gap < 5.0, gap                 # close (the estimate cancels the back-EMF), not the same
    assert np.max(np.abs(runs["voltage"].u)) <= 1.0


# ------------------------------------------------------------------------------ the exported package

@pytest.fixture(scope="module")
def voltage_export(tmp_path_factory):
    if shutil.which("cc") is None or shutil.which("make") is None:
        pytest.skip("needs cc and make")
    return export_c(tmp_path_factory.mktemp("volt") / "out", driver="voltage")


@pytest.mark.slow
def test_a_voltage_export_builds_balances_and_outputs_the_duty(voltage_export, tmp_path):
    folder = voltage_export
    marker = json.loads((folder / EXPORT_MARKER).read_text())
    assert marker["gate_passed"] and marker["hardware"] == Hardware(driver="voltage").as_dict()
    assert "--driver voltage" in marker["regenerate"]
    readme = (folder / "README.md").read_text()
    assert len([ln for ln in readme.splitlines() if ln.startswith("| ") and "| balanced | yes |" in ln]) == 13
    makefile = (folder / "Makefile").read_text()
    assert {"enuvo_motor.c", "enuvo_motor.h"} <= set(marker["files"])
    assert "enuvo_motor.o" in makefile and "enuvo_motor.h" in makefile and "enuvo_motor.c" in (
        folder / "CMakeLists.txt").read_text()
    header = (folder / "enuvo_lqg.h").read_text()
    for needle in ("state->duty = voltage / V_s clamped to [-1, 1]", "[V] terminal voltage", "[1] PWM duty",
                   "V_s = 6 V", "R_m = 4 ohm"):
        assert needle in header, needle
    assert "enuvo_board_write_duty(app_supervisor.lqg.duty)" in (folder / "integration" / "app.c").read_text()
    build = tmp_path / "b"
    shutil.copytree(folder, build)
    run = subprocess.run(["make", "-s", "run"], cwd=build, check=True, capture_output=True, text=True)
    assert run.stderr.splitlines()[-1].startswith("enuvo_example: balanced (over the last window")
    rows = np.loadtxt(build / "closed_loop.csv", delimiter=",", skiprows=1)
    assert np.max(np.abs(rows[:, 5])) <= 1.0
    from enuvo_gen.params import load_parameters

    again = load_parameters(folder / "design.toml")
    assert again.hardware == Hardware(driver="voltage")          # design.toml records the driver


@pytest.mark.slow
def test_a_voltage_export_runs_on_the_m4f(voltage_export, tmp_path):
    """make run-qemu and make run-integration (the SysTick skeleton writing the duty) balance on mps2-an386."""
    absent = [tool for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "timeout") if not shutil.which(tool)]
    if absent:
        pytest.skip(f"needs {', '.join(absent)}")
    build = tmp_path / "m4"
    shutil.copytree(voltage_export, build)
    strict = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wconversion", "-Wdouble-promotion",
              "-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]
    for src in ("enuvo_lqg.c", "enuvo_motor.c", "enuvo_supervisor.c", "integration/app.c"):
        subprocess.run(["arm-none-eabi-gcc", *strict, "-I.", "-Iintegration", "-c", src, "-o", "x.o"], cwd=build,
                       check=True, capture_output=True)
    for target, name in (("run-qemu", "enuvo_example"), ("run-integration", "enuvo_integration.elf")):
        r = subprocess.run(["make", "-s", target], cwd=build, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        assert r.stderr.splitlines()[-1].startswith(f"{name}: balanced"), r.stderr
    rows = np.loadtxt(build / "integration.csv", delimiter=",", skiprows=1)
    assert (build / "integration.csv").read_text().startswith("t,theta,theta_d,phi,phi_d,duty,status")
    assert np.max(np.abs(rows[:, 5])) <= 1.0 and np.max(np.abs(rows[:, 5])) > 0.01


@pytest.mark.slow
def test_a_supply_too_low_for_the_robot_refuses_with_exit_3_and_one_line(tmp_path, capsys):
    from enuvo_gen.cli import main

    robot = robot_with_hardware(tmp_path, driver='"voltage"', supply_voltage="0.5")
    assert main(["export-c", "--params", str(robot), "--out", str(tmp_path / "out")]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not exported" in err[0], err
    assert "the supply drives at most 0.125 A at standstill (supply_voltage 0.5 V / resistance 4 ohm)" in err[0]
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_the_driver_keys_change_nothing_in_a_current_mode_export(tmp_path):
    """A table that says driver = "current" and gives odd voltage-mode numbers exports exactly what a table
    without those keys does (the parameter file's own hash in the banners aside): current mode reads none of them."""
    plain_dir, odd_dir = tmp_path / "plain", tmp_path / "odd"
    plain_dir.mkdir()
    odd_dir.mkdir()
    plain = robot_with_hardware(plain_dir)
    text = [ln for ln in plain.read_text().splitlines()
            if not ln.startswith(("driver ", "resistance ", "k_e ", "supply_voltage ", "# driver:", "# resistance:",
                                  "# k_e:", "# supply_voltage:"))]
    plain.write_text("\n".join(text) + "\n")
    odd = robot_with_hardware(odd_dir, driver='"current"', resistance="40.0", supply_voltage="0.5")
    outs = [export_c(d / "out", params_path=f) for d, f in ((plain_dir, plain), (odd_dir, odd))]
    names = sorted(p.relative_to(outs[0]).as_posix() for p in outs[0].rglob("*") if p.is_file())
    assert names == sorted(p.relative_to(outs[1]).as_posix() for p in outs[1].rglob("*") if p.is_file())
    shas = [hashlib.sha256(f.read_bytes()).hexdigest().encode() for f in (plain, odd)]
    for name in names:
        a, b = ((out / name).read_bytes().replace(sha, b"SHA") for out, sha in zip(outs, shas))
        assert a == b, name
    assert b"supply_voltage" not in (outs[1] / "design.toml").read_bytes()



@pytest.fixture(scope="module")
def double_voltage_export(tmp_path_factory):
    if shutil.which("cc") is None:
        pytest.skip("needs cc")
    return export_c(tmp_path_factory.mktemp("volt_double") / "out", precision="double", driver="voltage")


def _lqg_state(n_state):
    """The voltage-mode enuvo_lqg_state_t of a double export (enuvo_lqg.h)."""
    real = ctypes.c_double

    class State(ctypes.Structure):
        _fields_ = [("magic", ctypes.c_uint32), ("xi", real * n_state), ("u_last", real), ("speed_offset", real),
                    ("speed_hat", real), ("voltage", real), ("duty", real)]
    return State


def _voltage_plant_period(model, p, drive, supply, dt, substeps=2):
    """x, duty -> x after one period of the plant driven by the duty (clamped to +-1) x supply (sim/supervised.py's
    period function, one CasADi call per period; the supply is the drive's last entry)."""
    from enuvo_gen.sim.supervised import PeriodStep, voltage_period_function

    assert drive[3] == supply
    return PeriodStep(voltage_period_function(model, dt, substeps), p, drive)


@pytest.mark.slow
def test_sil_exported_voltage_lqg_around_the_python_plant_equals_the_python_simulator(double_voltage_export, tmp_path):
    """The exported double voltage-mode step (ctypes: window, duty in the state) closes the loop around the Python
    plant driven by the voltage (the duty one sample late, the motor's current at the true speed in every RK4
    stage) and matches sim/hardware_loop.py sample by sample to 1e-9 rad (noise, biases and delay declared; encoder
    quantiser off, see test_export_lqg's SIL test for why)."""
    import dataclasses

    from enuvo_gen.design.lqg import design_lqg
    from enuvo_gen.params import load_parameters
    from enuvo_gen.sim.hardware_loop import HardwareLoop, impairments
    from enuvo_gen.sim.loader import load_model
    from enuvo_gen.sim.noise import normals

    model, p = load_model(), load_parameters().plant_vector()
    hw = Hardware(driver="voltage")
    law = design_lqg(model, p, hw, bound=False).law
    folder = double_voltage_export
    lib = tmp_path / "liblqg_v.so"
    subprocess.run(["cc", "-std=c99", "-O2", "-shared", "-fPIC", "-o", str(lib), str(folder / "enuvo_lqg.c"),
                    str(folder / "enuvo_motor.c"), "-lm"], check=True, cwd=folder)
    dll = ctypes.CDLL(str(lib))
    imp = dataclasses.replace(impairments(hw), quantum=1e-12)
    x0 = [math.radians(15.0), 0.0, 0.0, 0.0]
    ref = HardwareLoop(model).run(law, x0, 5.0, imp, substeps=2)
    assert not ref.fell
    n = len(ref.t) - 1
    nt, ng = imp.tilt_sigma * normals(imp.seed, 0, n), imp.gyro_sigma * normals(imp.seed, 1, n)
    period = _voltage_plant_period(model, p, law.drive, hw.supply_voltage, law.dt)
    x, state, u_out, line = np.array(x0), _lqg_state(len(law.states))(), ctypes.c_double(), [0.0]
    err, duties = np.zeros(2), []
    for k in range(n):
        err = np.maximum(err, np.abs(x[[0, 2]] - ref.x[k, [0, 2]]))
        y = (ctypes.c_double * 3)(x[0] + imp.tilt_bias + nt[k], 1e-12 * math.floor(x[2] / 1e-12 + 0.5),
                                  x[1] + imp.gyro_bias + ng[k])
        if k == 0:
            assert dll.enuvo_lqg_init(ctypes.byref(state), y) == 0
        assert dll.enuvo_lqg_step(ctypes.byref(state), y, ctypes.byref(u_out)) == 0
        assert abs(u_out.value - ref.u[k]) <= 1e-6 and -1.0 <= state.duty <= 1.0
        duties.append(state.duty)
        line.append(state.duty)
        x = period(x, line.pop(0))
    assert np.all(err <= 1e-9), err
    assert max(abs(d) for d in duties) > 0.5                  # 15 deg needs most of the supply


@pytest.mark.slow
@pytest.mark.parametrize("offset", [True, False])
def test_the_voltage_supervisor_drives_stops_and_holds(double_voltage_export, tmp_path, offset):
    """The exported C supervisor in voltage mode on the derived model driven by the voltage, with the declared
    noise, biases, encoder and delay: still 1 s, 0.3 m/s for 5 s, stop; the bounds of the current-mode drive test
    (tilt <= 7 deg, motor current <= 0.6 A, <= 0.15 m after the stop command, still at the end). Measured: 5.6 deg,
    0.45 A, 12.8 cm. Without the reference model's speed in the back-EMF estimate (offset False: the supervisor's
    lqg sees phi - phi_ref) the robot fails them (35 cm short of the stop)."""
    from enuvo_gen.design.lqg import design_lqg
    from enuvo_gen.params import load_parameters
    from enuvo_gen.sim.hardware_loop import impairments
    from enuvo_gen.sim.loader import load_model
    from enuvo_gen.sim.noise import normals

    model, p = load_model(), load_parameters().plant_vector()
    hw = Hardware(driver="voltage")
    law = design_lqg(model, p, hw, bound=False).law
    work = tmp_path / "w"
    shutil.copytree(double_voltage_export, work)
    source = work / "enuvo_supervisor.c"
    line_of_offset = "sup->lqg.speed_offset = sup->ref[3];"
    assert line_of_offset in source.read_text()
    if not offset:
        source.write_text(source.read_text().replace(line_of_offset, ""))
    lib = tmp_path / "libsup_v.so"
    subprocess.run(["cc", "-std=c99", "-O2", "-shared", "-fPIC", "-o", str(lib), "enuvo_supervisor.c", "enuvo_lqg.c",
                    "enuvo_motor.c", "-lm"], check=True, cwd=work)
    real = ctypes.c_double

    class Config(ctypes.Structure):
        _fields_ = [("fall_tilt", real), ("soft_start", real), ("max_accel", real)]

    class Supervisor(ctypes.Structure):
        _fields_ = [("magic", ctypes.c_uint32), ("lqg", _lqg_state(len(law.states))), ("config", Config),
                    ("speed_cmd", real), ("speed_ref", real), ("ref", real * 4),
                    ("ref_line", real * max(law.delay, 1)), ("steps", ctypes.c_uint32),
                    ("soft_steps", ctypes.c_uint32), ("fallen", ctypes.c_int)]

    dll = ctypes.CDLL(str(lib))
    dll.enuvo_supervisor_set_speed.argtypes = [ctypes.POINTER(Supervisor), real]
    dll.enuvo_supervisor_step.argtypes = [ctypes.POINTER(Supervisor), ctypes.POINTER(real), real, ctypes.POINTER(real)]
    imp = impairments(hw)
    dt, n = law.dt, int(round(15.0 * hw.rate))
    nt, ng = imp.tilt_sigma * normals(imp.seed, 0, n), imp.gyro_sigma * normals(imp.seed, 1, n)
    r_t = p[list(model.config["plant_parameter_names"]).index("r_t")]
    period = _voltage_plant_period(model, p, law.drive, hw.supply_voltage, dt)
    current = model["motor_current"]
    x, sup, u, line = np.zeros(4), Supervisor(), real(), [0.0]
    tilt, duties, speeds, position = [], [], [], []
    for k in range(n):
        y = (real * 3)(x[0] + imp.tilt_bias + nt[k], imp.quantum * math.floor(x[2] / imp.quantum + 0.5),
                       x[1] + imp.gyro_bias + ng[k])
        if k == 0:
            assert dll.enuvo_supervisor_init(ctypes.byref(sup), None, y) == 0
        for when, speed in ((1.0, 0.3 / r_t), (6.0, 0.0)):
            if k == int(round(when * hw.rate)):
                assert dll.enuvo_supervisor_set_speed(ctypes.byref(sup), speed) == 0
        assert dll.enuvo_supervisor_step(ctypes.byref(sup), y, dt, ctypes.byref(u)) == 0
        line.append(sup.lqg.duty)
        duty = line.pop(0)
        tilt.append(abs(x[0]))
        duties.append(duty)
        speeds.append(x[3])
        position.append(r_t * (x[0] + x[2]))
        x = period(x, duty)
    volts = np.clip(duties, -1.0, 1.0) * hw.supply_voltage        # the motor's current of every period, one call
    amps = np.abs(np.asarray(current.map(n)(volts[None, :], np.array(speeds)[None, :], law.drive)).ravel())
    stop = int(round(6.0 * hw.rate))
    figures = (math.degrees(max(tilt)), max(amps), position[-1] - position[stop])
    within = figures[0] <= 7.0 and figures[1] <= 0.6 and abs(figures[2]) <= 0.15
    still = max(position[-2000:]) - min(position[-2000:]) < 0.01
    assert (within and still) == offset, figures


def _fall_run(folder, tmp_path, name, edit=None):
    """The voltage export's integration example pushed past the fall tilt (theta'(0) = 6 rad/s) on qemu: its rows
    (t, theta, theta', phi, phi', duty, status)."""
    work = tmp_path / name
    shutil.copytree(folder, work)
    if edit is not None:
        board = work / "integration" / "board_qemu.c"
        board.write_text(edit(board.read_text()))
    arm = ["-std=c99", "-O2", "-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]
    sources = ["integration/app.c", "integration/board_qemu.c", "enuvo_controller.c", "enuvo_lqg.c", "enuvo_motor.c",
               "enuvo_supervisor.c", "enuvo_model.c", "qemu/startup_mps2.c"]
    subprocess.run(["arm-none-eabi-gcc", *arm, "-DENUVO_INTEGRATION_THETA_D0=6.0", "--specs=rdimon.specs",
                    "-nostartfiles", "-T", "qemu/mps2_an386.ld", "-I.", "-Iintegration", "-o", "i.elf", *sources,
                    "-lm"], cwd=work, check=True, capture_output=True)
    r = subprocess.run(["qemu-system-arm", "-M", "mps2-an386", "-nographic", "-icount", "shift=0,sleep=off",
                        "-semihosting-config", "enable=on,target=native", "-kernel", "i.elf"], cwd=work,
                       capture_output=True, text=True, timeout=300)
    return np.array([[float(v) for v in line.split(",")] for line in r.stdout.splitlines()[1:]])


def _coast_error(rows, p, rate):
    """Largest |phi' logged - phi' of the plant with no current| over the rows after FALLEN (status 7), the plant
    integrated by RK4 at 10 substeps per period in double from the first FALLEN row's state."""
    from enuvo_gen.sim.loader import load_model
    from enuvo_gen.sim.plant import rk4

    ode = load_model()["plant_ode"]
    k = int(np.argmax(rows[:, 6] == 7))
    assert k > 0 and np.all(rows[k:, 6] == 7) and np.all(rows[k:, 5] == 0.0) and len(rows) - k > 20
    x, h, worst = rows[k, 1:5].astype(float), 1.0 / rate / 10, 0.0
    def f(z, u, q):
        return np.asarray(ode(z, u, q), dtype=float).ravel()
    for row in rows[k + 1:]:
        x = rk4(f, x, 0.0, p, h, 10)
        worst = max(worst, abs(x[3] - row[4]))
    return worst, float(np.max(np.abs(rows[k:, 4])))


@pytest.mark.slow
def test_after_fallen_the_voltage_driver_coasts_not_brakes(voltage_export, tmp_path):
    """Issue 27: after FALLEN the integration example disables the bridge (board.h's coast stub), so no current
    flows: the wheel speed logged after FALLEN is the unactuated plant's (the derived plant_ode with u = 0,
    integrated here in double) to float precision. Broken on purpose (the simulated bridge left enabled at duty 0,
    as before: the back-EMF drives a braking current) it is not."""
    absent = [tool for tool in ("arm-none-eabi-gcc", "qemu-system-arm") if not shutil.which(tool)]
    if absent:
        pytest.skip(f"needs {', '.join(absent)}")
    from enuvo_gen.params import load_parameters
    from enuvo_gen.sim.loader import load_model

    params = load_parameters(voltage_export / "design.toml")
    p = [params.plant[k] for k in load_model().config["plant_parameter_names"]]
    coast, speed = _coast_error(_fall_run(voltage_export, tmp_path, "coast"), p, params.hardware.rate)
    brake, _ = _coast_error(_fall_run(voltage_export, tmp_path, "brake",
                                      lambda text: text.replace("board_coasting = 1;", "board_coasting = 0;")),
                            p, params.hardware.rate)
    assert coast < 1e-3 * max(1.0, speed), (coast, speed)
    assert brake > 20 * coast and brake > 1e-2, (brake, coast)
