"""The hardware-aware design (beyond the paper): [hardware], the noise, the one verdict, the Kalman + LQ law,
the region at the limit and the hardware loop simulator."""
import math
import subprocess
import sys

import numpy as np
import pytest

from enuvo_gen.hardware import HARDWARE_KEYS, Hardware
from enuvo_gen.design.verdict import (SETTLE_PHI_D, SETTLE_PHI_DRIFT, SETTLE_THETA_DEG, WindowStats, settle_window,
                                      settled)
from enuvo_gen.cli import _error_text
from enuvo_gen.errors import FieldError, ParameterError, UsageError
from enuvo_gen.params import load_parameters
from enuvo_gen.params_cmd import parameter_template
from enuvo_gen.sim.noise import normals


@pytest.fixture(scope="module")
def model():
    from enuvo_gen.sim.loader import load_model
    return load_model()


@pytest.fixture(scope="module")
def p():
    return load_parameters().plant_vector()


# ---------------------------------------------------------------------------------------------- [hardware]

def test_paper_file_declares_the_stated_hardware_and_the_template_round_trips(tmp_path):
    hw = load_parameters().hardware
    assert hw == Hardware()
    assert hw.gyro and hw.tilt_noise > 0 and hw.gyro_noise > 0 and 100 <= hw.encoder_counts <= 10_000
    assert hw.delay >= 1 and hw.current_limit == 1.0
    path = tmp_path / "t.toml"
    path.write_text(parameter_template())
    assert load_parameters(path).hardware == hw
    text = parameter_template()
    for spec in HARDWARE_KEYS:
        assert f"\n{spec.key} " in text.split("[hardware]")[1], spec.key


def test_the_hardware_record_is_the_key_table():
    """Hardware's fields are HARDWARE_KEYS in order, each default the table's and of the kind's type."""
    import dataclasses

    assert [f.name for f in dataclasses.fields(Hardware)] == [k.key for k in HARDWARE_KEYS]
    kinds = {"number": float, "integer": int, "boolean": bool, "choice": str}
    hw = Hardware(rate=2000, encoder_counts=4096.0, k_e=1)    # a file may write 2000 for 2000.0
    for k in HARDWARE_KEYS:
        assert getattr(Hardware(), k.key) == k.default and type(getattr(hw, k.key)) is kinds[k.kind], k.key


def _with(tmp_path, key, text):
    lines = parameter_template().splitlines()
    out = [(f"{key} = {text}" if ln.startswith(f"{key} ") else ln) for ln in lines]
    if text is None:
        out = [ln for ln in lines if not ln.startswith(f"{key} ")]
    path = tmp_path / "h.toml"
    path.write_text("\n".join(out) + "\n")
    return path


@pytest.mark.parametrize("key, text, problem", [
    ("rate", "0.0", "must be in [10, 2000]"), ("current_limit", "-1.0", "must be in"),
    ("encoder_counts", "1000.5", "whole number"), ("delay", "11", "must be in [0, 10]"),
    ("gyro", "1", "true or false"), ("tilt_noise", '"0.2"', "not a number"),
    ("gyro_bias", "{ value = 1.0, unit = \"rad/s\" }", "unit"), ("delay", None, "missing key"),
])
def test_bad_hardware_values_name_the_key(tmp_path, key, text, problem):
    with pytest.raises(ParameterError, match=r"hardware\." + key + ".*" + problem.replace("[", r"\[")):
        load_parameters(_with(tmp_path, key, text))


def test_unknown_hardware_key_and_the_cli_exit_code(tmp_path):
    path = tmp_path / "u.toml"
    path.write_text(parameter_template() + "gyro_nois = 0.1\n")
    with pytest.raises(ParameterError, match=r"hardware\.gyro_nois: unknown key \(did you mean 'gyro_noise'"):
        load_parameters(path)
    done = subprocess.run([sys.executable, "-m", "enuvo_gen", "params", "--params", str(path)],
                          capture_output=True, text=True)
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and "hardware.gyro_nois" in done.stderr


def test_overrides_name_the_field():
    """Issue 30, item 4: library code names the field (it named ``--current-limit``, an option no command has);
    the command line names its own option for it (cli.FIELD_OPTIONS: export-c --saturation, design --u-max)."""
    assert Hardware().override(rate=500.0, current_limit=None).rate == 500.0
    with pytest.raises(UsageError, match=r"^hardware\.current_limit: must be in"):
        Hardware().override(current_limit=1e6)
    with pytest.raises(FieldError) as caught:
        Hardware().override(current_limit=1e6)
    assert caught.value.field == "hardware.current_limit"
    assert _error_text("design", caught.value).startswith("--u-max: must be in [0.001, 100] A")
    assert _error_text("export-c", caught.value).startswith("--saturation: must be in [0.001, 100] A")


# ---------------------------------------------------------------------------------------------- noise

def _splitmix64(seed, counter):
    mask = (1 << 64) - 1
    z = (seed + (counter + 1) * 0x9E3779B97F4A7C15) & mask
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & mask
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & mask
    return z ^ (z >> 31)


def test_noise_is_the_documented_splitmix64_box_muller():
    """An independent integer implementation of the documented generator gives the same normals."""
    for channel in (0, 1):
        got = normals(12345, channel, 50, start=7)
        for j, v in enumerate(got):
            c = 2 * ((7 + j) * 2 + channel)
            u1 = ((_splitmix64(12345, c) >> 11) + 1) * 2.0**-53
            u2 = (_splitmix64(12345, c + 1) >> 11) * 2.0**-53
            assert v == pytest.approx(math.sqrt(-2 * math.log(u1)) * math.cos(2 * math.pi * u2), rel=1e-14)
    big = normals(1, 0, 200_000)
    assert abs(big.mean()) < 0.01 and abs(big.std() - 1.0) < 0.01
    assert not np.allclose(normals(1, 0, 10), normals(1, 1, 10))


# ---------------------------------------------------------------------------------------------- the verdict

def _stats(**kw):
    base = dict(fell=False, t_end=600.0, duration=600.0, max_theta=math.radians(0.3), max_phi_d=0.5,
                phi_start=1.0, phi_end=1.0 + 0.5 * SETTLE_PHI_DRIFT * settle_window(600.0))
    base.update(kw)
    return WindowStats(**base)


def test_settled_balanced_inside_every_band():
    assert settled(_stats()) == "balanced"
    assert settle_window(10.0) == 1.0 and settle_window(600.0) == 60.0


@pytest.mark.parametrize("kw, word", [
    ({"max_theta": math.radians(1.01 * SETTLE_THETA_DEG)}, "|theta|"),
    ({"max_theta": math.radians(1.5)}, "|theta|"),
    ({"max_phi_d": 1.01 * SETTLE_PHI_D}, "|phi'|"),
    ({"max_phi_d": 3.0}, "|phi'|"),
    ({"phi_end": 1.0 + 1.01 * SETTLE_PHI_DRIFT * 60.0}, "phi drifts"),
    ({"phi_end": 1.0 - 0.1 * 60.0}, "phi drifts"),
])
def test_each_band_of_settled_fails_on_its_own(kw, word):
    """Break one bound at a time (just outside it, and at a plausible bad value): only that bound names it."""
    verdict = settled(_stats(**kw))
    assert verdict.startswith("drifting") and word in verdict, verdict


def test_the_bands_are_the_documented_numbers():
    assert (SETTLE_THETA_DEG, SETTLE_PHI_D, SETTLE_PHI_DRIFT) == (1.0, 2.0, 0.05)


def test_a_fall_or_a_short_run_is_a_fall():
    assert settled(_stats(fell=True)) == "fell"
    assert settled(_stats(t_end=300.0)) == "fell"


# ---------------------------------------------------------------------------------------------- the law

@pytest.mark.parametrize("gyro, delay", [(True, 1), (False, 1), (True, 0), (False, 2)])
def test_linear_loop_is_stable_for_both_sensor_sets_and_delays(model, p, gyro, delay):
    from enuvo_gen.design.observer import lqg_law
    from enuvo_gen.sim.law import LQWeights
    from enuvo_gen.sim.linear import zoh

    hw = Hardware(gyro=gyro, delay=delay)
    law = lqg_law(model, p, hw, LQWeights(0.3, 0.0, 1e-4, 1e-4))
    assert len(law.measurements) == (3 if gyro else 2) and len(law.states) == 4 + gyro + delay
    F = law.loop_matrix(*zoh(*model.linearization(p), hw.dt))
    assert np.max(np.abs(np.linalg.eigvals(F))) < 1.0


def test_hardware_loop_equals_the_numpy_law_and_never_exceeds_the_limit(model, p):
    """The CasADi loop (compiled) applies DiscreteLaw.step exactly: recompute y from the plant trajectory and
    the same noise, step the law in NumPy, compare u; the clamp holds and the filter sees the clamped u."""
    from enuvo_gen.design.observer import lqg_law
    from enuvo_gen.sim.law import LQWeights
    from enuvo_gen.sim.hardware_loop import HardwareLoop, impairments

    hw = Hardware()
    law = lqg_law(model, p, hw, LQWeights(0.3, 0.0, 1e-4, 1e-4))
    imp = impairments(hw)
    run = HardwareLoop(model).run(law, [math.radians(15.0), 0.0, 0.0, 0.0], 3.0, imp)
    assert not run.fell and np.max(np.abs(run.u)) == pytest.approx(hw.current_limit)
    n = len(run.t) - 1
    nt, ng = imp.tilt_sigma * normals(imp.seed, 0, n), imp.gyro_sigma * normals(imp.seed, 1, n)
    q = imp.quantum
    xi = None
    for k in range(n):
        x = run.x[k]
        y = [x[0] + imp.tilt_bias + nt[k], q * math.floor(x[2] / q + 0.5), x[1] + imp.gyro_bias + ng[k]]
        if xi is None:
            xi = law.initial_state(y)
        np.testing.assert_allclose(xi, run.xi[k], rtol=1e-9, atol=1e-12)
        xi, u = law.step(xi, y)
        assert abs(u - run.u[k]) <= 1e-9 * max(1.0, abs(u)), k
    assert np.all(np.abs(run.u) <= hw.current_limit)


def test_the_delay_is_in_the_plant_loop(model, p):
    """The simulated plant receives the current the law computed one sample earlier (declared delay 1)."""
    from enuvo_gen.design.observer import lqg_law
    from enuvo_gen.sim.law import LQWeights
    from enuvo_gen.sim.hardware_loop import HardwareLoop, Impairments

    law = lqg_law(model, p, Hardware(), LQWeights(0.3, 0.0, 1e-4, 1e-4))
    run = HardwareLoop(model).run(law, [math.radians(5.0), 0.0, 0.0, 0.0], 0.01, Impairments(quantum=1e-9))
    # the first period runs with zero current: theta moves as the free plant does
    from enuvo_gen.sim.supervised import period_function
    free = np.asarray(period_function(model, law.dt, 2)(run.x[0], 0.0, list(p))).ravel()
    np.testing.assert_allclose(run.x[1], free, rtol=1e-12, atol=1e-15)
    assert run.u[0] != 0.0


@pytest.mark.slow
@pytest.mark.parametrize("u_max, bound_deg", [(1.0, 19.8), (2.0, 36.9)])
def test_region_at_the_limit_is_within_5_percent_of_the_bound(model, p, u_max, bound_deg):
    """Goal of the issue: ROA at the limit >= 95 % of the optimal-control bound (19.8 deg at 1 A, 36.9 deg at
    2 A; the lead's design/bound.py gives the bound when it is present)."""
    from enuvo_gen.design.lqg import design_lqg

    d = design_lqg(model, p, Hardware(current_limit=u_max))
    bound = d.bound_deg if d.bound_deg is not None else bound_deg
    assert d.roa_converged and d.roa_deg >= 0.95 * bound, (d.roa_deg, bound)
    assert d.roa_deg <= bound + 0.5             # a linear law cannot beat the optimal control


@pytest.mark.slow
def test_python_verdicts_of_every_gate_condition_hold_for_10_minutes(model, p):
    from enuvo_gen.design.lqg import design_lqg, gate_conditions, python_verdicts
    from enuvo_gen.sim.hardware_loop import HardwareLoop

    hw = Hardware()
    d = design_lqg(model, p, hw, bound=False)
    results = python_verdicts(HardwareLoop(model), d.law, hw, p, gate_conditions())
    assert len(results) == 13 and all(r.condition.duration == 600.0 for r in results)
    bad = [(r.condition.name, r.verdict, r.converged) for r in results if r.verdict != "balanced" or not r.converged]
    assert not bad, bad
    assert max(r.peak_current for r in results) <= hw.current_limit


@pytest.mark.slow
def test_design_mode_lqg_prints_the_region_the_bound_and_every_condition(capsys):
    from enuvo_gen.cli import main
    from enuvo_gen.design.lqg import gate_conditions

    assert main(["design", "--mode", "lqg"]) == 0
    out = capsys.readouterr().out
    head = out.splitlines()[0]
    assert "lqg at 1000 Hz" in head and "region at the limit" in head and "% of the bound" in head
    ratio = float(head.split("% of the bound")[0].split("(")[-1])
    assert 95.0 <= ratio <= 100.5, head
    rows = [ln for ln in out.splitlines() if ln.startswith("| ") and ln.endswith(" |") and "verdict" not in ln]
    assert [r.split(" | ")[0][2:] for r in rows] == [c.name for c in gate_conditions()]
    assert all(" | balanced | yes | " in r for r in rows)


@pytest.mark.slow
def test_design_mode_lqg_refuses_what_the_export_refuses(tmp_path, capsys):
    """One verdict: a robot whose 10-minute conditions fail is refused by design (exit 3) as by export-c (the
    default float export of test_export_lqg.py's noisy robot, the same file: the design store serves its rows)."""
    from enuvo_gen.cli import main

    lines = [("tilt_noise = 10.0" if ln.startswith("tilt_noise ") else ln) for ln in parameter_template().splitlines()]
    robot = tmp_path / "robot.toml"
    robot.write_text("\n".join(lines) + "\n")
    assert main(["design", "--mode", "lqg", "--params", str(robot)]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "condition 'push theta'(0) = -1 rad/s' fell" in err, err
    assert main(["export-c", "--params", str(robot), "--out", str(tmp_path / "x")]) == 3
    err = capsys.readouterr().err
    assert "condition 'push theta'(0) = -1 rad/s: fell'" in err, err


@pytest.mark.slow
def test_rates_hardware_prints_the_lowest_rate_and_every_rate_tried(capsys):
    """Read what `rates --hardware` prints: the answer line, then one row per rate tried, and the answer is the
    lowest rate whose row holds while the rate just below it (the one it names) fails."""
    from enuvo_gen.cli import main

    assert main(["rates", "--hardware"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("Lowest control rate for the declared hardware (0.2 deg tilt noise, a gyro")
    found = float(out[0].split("): ")[1].split(" Hz")[0])
    fails = float(out[0].split("fails at ")[1].split(" Hz")[0])
    rows = {float(ln.split(" | ")[0][2:]): ln.split(" | ")[1] for ln in out[3:]}
    assert rows[found] == "yes" and rows[fails] == "no" and fails < found <= 1.1 * fails
    assert rows[1000.0] == "yes" and all(v == "no" for r, v in rows.items() if r < fails)


@pytest.mark.slow
@pytest.mark.parametrize("rate", [100.0, 10.0])
def test_where_design_says_yes_export_c_exports(tmp_path, rate):
    """design --mode lqg and export-c (double C) give the same answer at a rate that holds and one that fails."""
    from enuvo_gen.cli import main

    design = main(["design", "--mode", "lqg", "--rate", repr(rate)])
    export = main(["export-c", "--rate", repr(rate), "--precision", "double", "--out", str(tmp_path / "x")])
    assert (design, export) == ((0, 0) if rate == 100.0 else (3, 3))     # 10 Hz: not converged, refused
