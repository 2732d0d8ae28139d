"""The bench estimators (enuvo_gen/identify/bench.py) on logs of a plant simulated here, independently of them.

The plant is issue 32's robot that the default export cannot hold (J_p x1.5, viscous friction x10, Coulomb
friction 0.02 A-equivalent, torque gain x0.7), simulated by fixed-step RK4 with ten substeps per period (CasADi
mapaccum; a test checks that twenty substeps agree) with a smooth Coulomb friction tau_c tanh(rate/omega_c);
the logs carry an encoder of 1000 counts per revolution of phi (a random offset per seed), a driver whose current
differs from the command by 3 mA rms, and a current sensor with 5 mA rms of noise. Each estimator's 95 % interval
must hold the true value in at least 18 of 20 noise seeds, and an estimator broken on purpose (a wrong sign, a
dropped friction term) must not.
"""
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from enuvo_gen.identify import bench
from enuvo_gen.identify.errors import IdentificationError, LogError
from enuvo_gen.identify.log import EXPERIMENT_ORDER, Log, read_log, write_log

RATE = 1000.0
CPR = 1000
QUANTUM = 2 * math.pi / CPR
OMEGA_C = 0.01   # rad/s: the smooth Coulomb friction's rate scale, far below the estimators' min_rate
SEEDS = range(20)

# issue 32's robot (derive/parameters.py's paper values changed as the issue says)
m, l, g, J_p, J_t, J_m, i = 0.5392, 0.1073, 9.81, 1.5 * 2.16e-3, 8.632e-5, 1.30e-7, 30.0
a_true = 0.7 * 0.0627
c_true = 10 * 1.0e-4
tau_c_true = 0.02 * a_true
J_w = J_t + i**2 * J_m
J_piv = J_p + m * l**2 + (i - 1) ** 2 * J_m


def _rk4_run(acceleration, x0, inputs, substeps):
    """States at every period start of x'' = acceleration(x, x', input), the input held over each period."""
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")

    def f(y):
        return ca.vertcat(y[1], acceleration(y[0], y[1], u))
    h = 1.0 / RATE / substeps
    y = x
    for _ in range(substeps):
        k1 = f(y)
        k2 = f(y + h / 2 * k1)
        k3 = f(y + h / 2 * k2)
        k4 = f(y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    steps = np.array(ca.Function("step", [x, u], [y]).mapaccum(inputs.size)(ca.DM(x0), inputs[None, :]))
    return np.hstack([np.reshape(x0, (2, 1)), steps[:, :-1]])


def _wheel_acceleration(J, a, c, tau_c):
    return lambda angle, rate, u: (a * u - c * rate - tau_c * ca.tanh(rate / OMEGA_C)) / J


def _pendulum_acceleration(angle, rate, u):
    return (-m * g * l * ca.sin(angle) - c_true * rate - tau_c_true * ca.tanh(rate / OMEGA_C)) / J_piv


def _current_program():
    """The wheel routine's current [A]: square waves of several amplitudes and half periods, then a chirp."""
    parts = []
    for amplitude, half in [(0.1, 0.3), (0.2, 0.5), (0.3, 0.3), (0.45, 0.5), (0.6, 0.3), (0.6, 0.8), (0.3, 0.8)]:
        n = round(half * RATE)
        parts += [np.full(n, amplitude), np.full(n, -amplitude)] * 3
    t = np.arange(round(8 * RATE)) / RATE
    frequency = 0.3 + (3.0 - 0.3) * t / t[-1]
    parts.append(0.4 * np.sin(2 * np.pi * np.cumsum(frequency) / RATE))
    return np.concatenate(parts)


@pytest.fixture(scope="module")
def wheel_run():
    command = _current_program()
    actual = command + np.random.default_rng(7).normal(0, 0.003, command.size)   # the driver's own error
    states = _rk4_run(_wheel_acceleration(J_w, a_true, c_true, tau_c_true), [0.0, 0.0], actual, 10)
    return command, actual, states[0]


@pytest.fixture(scope="module")
def pendulum_run():
    """Released from 8 degrees at rest, 15 s (the swing has nearly died then)."""
    n = round(15 * RATE)
    return _rk4_run(_pendulum_acceleration, [math.radians(8), 0.0], np.zeros(n), 10)[0]


def _log(columns, experiment):
    n = columns["t_s"].size
    columns = dict(columns, status=np.zeros(n, dtype=np.int64),
                   experiment=np.full(n, EXPERIMENT_ORDER.index(experiment), dtype=np.int64))
    return Log(Path(f"{experiment}.csv"), RATE, CPR, columns, np.arange(n, dtype=np.int64) + 5, 4)


def _counts(angle, seed):
    return np.floor(angle / QUANTUM + np.random.default_rng(1000 + seed).uniform()).astype(np.int64)


def _wheel_log(run, seed):
    command, actual, phi = run
    measured = actual + np.random.default_rng(seed).normal(0, 0.005, actual.size)
    return _log({"t_s": np.arange(phi.size) / RATE, "encoder_counts": _counts(phi, seed), "u_cmd_A": command,
                 "u_meas_A": measured}, "wheel_steps")


def _pendulum_log(psi, seed):
    # the clamp holds theta + phi, so phi = phi_0 - psi; phi_0 = 0.3 rad: an encoder that is not zeroed
    return _log({"t_s": np.arange(psi.size) / RATE, "encoder_counts": _counts(0.3 - psi, seed)}, "pendulum_wheel_held")


WHEEL_TRUTH = {"a/J_w": a_true / J_w, "c/J_w": c_true / J_w, "tau_c/J_w": tau_c_true / J_w,
               "J_w": J_w, "c": c_true, "tau_c": tau_c_true}
PENDULUM_TRUTH = {"kappa": m * g * l / J_piv, "period": 2 * math.pi * math.sqrt(J_piv / (m * g * l)),
                  "delta": c_true / J_piv, "gamma": tau_c_true / J_piv}


def _wheel_coverage(run, **options):
    estimates = [bench.estimate_wheel(_wheel_log(run, seed), a=a_true, **options) for seed in SEEDS]
    return {name: sum(e.get(name).contains(truth) for e in estimates)
            for name, truth in WHEEL_TRUTH.items() if all(name in {x.name for x in e.ratios + e.absolute}
                                                          for e in estimates)}, estimates


def _pendulum_coverage(psi, **options):
    estimates = [bench.estimate_pendulum(_pendulum_log(psi, seed), **options) for seed in SEEDS]
    return {name: sum(getattr(e, name).contains(truth) for e in estimates)
            for name, truth in PENDULUM_TRUTH.items()}, estimates


def test_the_simulated_plants_converge_in_the_substeps(wheel_run, pendulum_run):
    """The logs' truth: twenty RK4 substeps per period agree with ten far below one encoder count."""
    command, actual, phi = wheel_run
    finer = _rk4_run(_wheel_acceleration(J_w, a_true, c_true, tau_c_true), [0.0, 0.0], actual, 20)[0]
    assert np.max(np.abs(finer - phi)) < 1e-4 * QUANTUM
    finer = _rk4_run(_pendulum_acceleration, [math.radians(8), 0.0], np.zeros(pendulum_run.size), 20)[0]
    assert np.max(np.abs(finer - pendulum_run)) < 1e-4 * QUANTUM
    assert np.ptp(phi) > 100 * QUANTUM and np.max(np.abs(np.diff(phi))) * RATE > 20   # the wheel really spins


def test_the_wheel_intervals_hold_the_truth_in_18_of_20_seeds(wheel_run):
    hits, estimates = _wheel_coverage(wheel_run)
    assert set(hits) == set(WHEEL_TRUTH)
    assert all(n >= 18 for n in hits.values()), hits
    # the accuracy docs/identify.md reports: the worst error over the seeds, per parameter
    for name, truth in WHEEL_TRUTH.items():
        worst = max(abs(e.get(name).value / truth - 1) for e in estimates)
        assert worst < {"tau_c/J_w": 0.06, "tau_c": 0.06}.get(name, 0.005), (name, worst)


def test_the_wheel_says_what_it_cannot_identify_and_gives_ratios_without_a(wheel_run):
    log = _wheel_log(wheel_run, 0)
    estimate = bench.estimate_wheel(log)
    assert estimate.absolute == () and [e.name for e in estimate.ratios] == ["a/J_w", "c/J_w", "tau_c/J_w"]
    assert "J_t + i^2 J_m" in estimate.not_identified and "fix a" in estimate.not_identified
    with_a = bench.estimate_wheel(log, a=a_true)
    for ratio in ("a/J_w", "c/J_w", "tau_c/J_w"):
        assert with_a.get(ratio).value == estimate.get(ratio).value
    # a datasheet's 5 % on a widens J_w's interval accordingly
    wide = bench.estimate_wheel(log, a=a_true, a_relative_sd=0.05).get("J_w")
    assert wide.sd == pytest.approx(math.hypot(with_a.get("J_w").sd, 0.05 * with_a.get("J_w").value), rel=1e-9)


def test_a_robot_scaled_as_a_whole_gives_the_same_log_so_only_ratios_are_identifiable(wheel_run):
    """(k a, k J_w, k c, k tau_c) moves the wheel exactly as (a, J_w, c, tau_c): the estimator gives the same
    ratios, and a fixed a then gives J_w / k: the reason one absolute number must come from elsewhere."""
    command, actual, phi = wheel_run
    k = 1.7
    scaled = _rk4_run(_wheel_acceleration(k * J_w, k * a_true, k * c_true, k * tau_c_true), [0.0, 0.0], actual, 10)[0]
    assert np.max(np.abs(scaled - phi)) < 1e-9
    one = bench.estimate_wheel(_wheel_log(wheel_run, 3), a=a_true)
    other = bench.estimate_wheel(_wheel_log((command, actual, scaled), 3), a=a_true)
    assert other.get("a/J_w").value == pytest.approx(one.get("a/J_w").value, rel=1e-6)


@pytest.mark.parametrize("broken", ["viscous sign flipped", "coulomb dropped"])
def test_a_wheel_estimator_broken_on_purpose_misses_the_truth(wheel_run, monkeypatch, broken):
    if broken == "viscous sign flipped":
        right = bench.wheel_regressors

        def wrong(*args):
            X, y = right(*args)
            return X * np.array([1.0, -1.0, 1.0]), y
        monkeypatch.setattr(bench, "wheel_regressors", wrong)
        hits, _ = _wheel_coverage(wheel_run)
        assert hits["c/J_w"] == 0 and hits["c"] == 0
    else:
        hits, _ = _wheel_coverage(wheel_run, coulomb=False)
        assert hits["a/J_w"] < 18 and hits["c/J_w"] < 18, hits


def test_the_pendulum_intervals_hold_the_truth_in_18_of_20_seeds(pendulum_run):
    hits, estimates = _pendulum_coverage(pendulum_run)
    assert all(n >= 18 for n in hits.values()), hits
    for name, bound in {"kappa": 0.01, "period": 0.005, "delta": 0.5, "gamma": 0.2}.items():
        worst = max(abs(getattr(e, name).value / PENDULUM_TRUTH[name] - 1) for e in estimates)
        assert worst < bound, (name, worst)


@pytest.mark.parametrize("broken", ["damping sign flipped", "coulomb dropped"])
def test_a_pendulum_estimator_broken_on_purpose_misses_the_truth(pendulum_run, monkeypatch, broken):
    if broken == "damping sign flipped":
        right = bench.pendulum_regressors

        def wrong(windows, angle, switch, before):
            # the damping's integration by parts with the wrong sign: -delta int w' psi
            X, y = right(windows, angle, switch, before)
            return X * np.array([1.0, 1.0, -1.0, 1.0]), y
        monkeypatch.setattr(bench, "pendulum_regressors", wrong)
        hits, _ = _pendulum_coverage(pendulum_run)
        assert hits["delta"] == 0, hits
    else:
        hits, _ = _pendulum_coverage(pendulum_run, coulomb=False)
        assert hits["delta"] < 18, hits


def test_the_pivot_inertia_from_the_two_benches_holds_the_truth(wheel_run, pendulum_run):
    combined = bench.pivot_inertia(bench.estimate_pendulum(_pendulum_log(pendulum_run, 0)),
                                   bench.estimate_wheel(_wheel_log(wheel_run, 0), a=a_true))
    assert combined.contains(J_piv) and combined.relative_half_width < 0.6


def test_a_wheel_log_written_and_read_back_gives_the_same_estimate(wheel_run, tmp_path):
    direct = _wheel_log(wheel_run, 5)
    path = write_log(tmp_path / "wheel.csv", {k: v for k, v in direct.columns.items() if k != "experiment"},
                     rate_hz=RATE, experiment="wheel_steps", counts_per_rev=CPR)
    read = bench.estimate_wheel(read_log(path), a=a_true)
    assert read.get("J_w").value == pytest.approx(bench.estimate_wheel(direct, a=a_true).get("J_w").value, rel=1e-8)


@pytest.mark.slow
def test_the_estimators_fit_the_derived_bench_equations():
    """wheel_acceleration and pendulum_acceleration are derive/bench.py's equations divided by their inertia."""
    sp = pytest.importorskip("sympy")
    from enuvo_gen.derive import bench as derived
    from enuvo_gen.derive import symbols as s

    values = {s.a: a_true, s.c: c_true, derived.tau_c: tau_c_true, s.J_t: J_t, s.J_m: J_m, s.i: i, s.m: m, s.l: l,
              s.g: g, s.J_p: J_p}
    rng = np.random.default_rng(0)
    u, rate, angle = rng.normal(size=3)
    wheel = float(derived.WheelBench().acceleration.subs(values).subs({s.u: u, derived.psi_d: rate}))
    ratios = (a_true / J_w, c_true / J_w, tau_c_true / J_w)
    assert float(bench.wheel_acceleration(*ratios, u, rate)) == pytest.approx(wheel, rel=1e-12)
    held = derived.Pendulum("wheel_held")
    swing = float(held.acceleration.subs(values).subs({s.u: 0, derived.psi_d: rate, derived.psi: angle}))
    coefficients = [float(e.subs(values)) for e in (held.kappa, held.damping, held.coulomb)]
    assert coefficients == pytest.approx([PENDULUM_TRUTH["kappa"], PENDULUM_TRUTH["delta"], PENDULUM_TRUTH["gamma"]])
    assert float(bench.pendulum_acceleration(*coefficients, angle, rate)) == pytest.approx(swing, rel=1e-12)
    assert isinstance(sp.Symbol, type)


def test_a_log_without_the_routine_too_quiet_or_too_short_is_one_line(wheel_run):
    log = _wheel_log(wheel_run, 0)
    with pytest.raises(IdentificationError, match=r"wheel_steps.csv: column experiment: no rows of pendulum_wheel_held"):
        bench.estimate_pendulum(log)
    quiet = _log(dict(log.columns, u_meas_A=np.full(len(log), 0.1), u_cmd_A=np.full(len(log), 0.1)), "wheel_steps")
    with pytest.raises(LogError, match=r"column u_meas_A: varies by 0 A only; .*too quiet"):
        bench.estimate_wheel(quiet)
    short = log.select(np.arange(len(log)) < 3000)
    with pytest.raises(LogError, match=r"column t_s: 3000 rows span 2.999 s; the wheel bench estimate needs at least 5 s"):
        bench.estimate_wheel(short)
    no_current = _log({k: v for k, v in log.columns.items() if k not in ("u_meas_A", "u_cmd_A", "status", "experiment")},
                      "wheel_steps")
    with pytest.raises(LogError, match=r":4: column u_meas_A or u_cmd_A: missing"):
        bench.estimate_wheel(no_current)
