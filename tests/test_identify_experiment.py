"""The experiment's predicted accuracy (enuvo_gen/identify/experiment.py) against the spread of greybox estimates.

The experiment is tests/test_identify_greybox.py's: issue 32's robot under its discrete LQR (the wheel rate from
the encoder's difference, low-passed), a 0.05 A rms multisine dither, tilt noise 0.2 deg, a 1000-count encoder,
20 s at 1 kHz. The law is written here as a DiscreteLaw (the same equations as that file's CasADi loop). The
prediction uses seed 0's dither phases (each seed draws its own; the information depends on them little).

Agreement: a sample standard deviation s from N = 20 seeds (about their mean: the prediction is of the spread,
the estimator's bias is reported apart) has (N - 1) s^2 / sigma^2 ~ chi^2(N - 1), so s / sigma lies in
[0.600, 1.425] with 99 % probability; 99 % per parameter keeps the chance that a right prediction fails one of
the four below 4 % (Bonferroni).
"""
import math

import numpy as np
import pytest
from scipy import stats
from scipy.linalg import expm, solve_discrete_are

from enuvo_gen.cli import main
from enuvo_gen.identify import experiment, greybox
from enuvo_gen.identify.errors import IdentificationError
from enuvo_gen.sim.law import DiscreteLaw, LQWeights
from test_identify_greybox import BIAS, KEYS, MODEL, ODE, RATE, TRUTH, _estimate, closed_loop

pytestmark = pytest.mark.needs_cc

FREE = ["J_p", "c", "a"]
NAMES = FREE + ["b_theta"]
SEEDS = 20
#: The spread (sd about the mean over seeds 0-19; relative, b_theta in rad) of the greybox estimates of the
#: experiment, measured by test_the_prediction_agrees_with_the_spread_over_seeds (1 min alone, 2.5 min on a shared machine).
MEASURED_SPREAD = {"J_p": 5.396e-2, "c": 1.786e-2, "a": 7.215e-3, "b_theta": 2.794e-5}


def _band(n, level=0.99):
    """The interval of s / sigma for a sample standard deviation of ``n`` normal samples (module doc)."""
    low, high = stats.chi2.ppf([(1 - level) / 2, (1 + level) / 2], n - 1)
    return math.sqrt(low / (n - 1)), math.sqrt(high / (n - 1))


def _law():
    """test_identify_greybox.closed_loop's law as a DiscreteLaw: xi = (previous wheel angle, filtered rate), the
    rate r' = 0.8 r + 0.2 (phi - phi_prev) / dt, u = K (theta, theta', phi, r')."""
    p = [TRUTH[k] for k in KEYS]
    A, B = MODEL.linearization(p)
    M = expm(np.block([[A, B], [np.zeros((1, 5))]]) / RATE)
    Ad, Bd = M[:4, :4], M[:4, 4:]
    P = solve_discrete_are(Ad, Bd, np.diag([100.0, 1.0, 1.0, 0.1]), np.array([[10.0]]))
    K = -np.linalg.solve(10.0 + Bd.T @ P @ Bd, Bd.T @ P @ Ad).ravel()
    f = 0.2 * RATE
    return DiscreteLaw(rate=RATE, u_max=10.0, delay=0, sensor_set="tilt+gyro+encoder",
                       measurements=("theta", "phi", "theta_d"), states=("phi_prev", "phi_rate"),
                       Ac=((0.0, 0.0), (-f, 0.8)), Bu=(0.0, 0.0), By=((0.0, 1.0, 0.0), (0.0, f, 0.0)),
                       Cc=(-f * K[3], 0.8 * K[3]), Dc=(K[0], K[2] + f * K[3], K[1]),
                       E=((0.0, 1.0, 0.0), (0.0, 0.0, 0.0)), K=tuple(K), L=(),
                       weights=LQWeights(100.0, 1.0, 1.0, 0.1), noise=())


def _dither(rms=0.05, seed=0):
    rng = np.random.default_rng(seed)
    rng.uniform()      # closed_loop's encoder offset comes first
    freqs = (0.3, 0.7, 1.3, 2.9, 5.3, 11.0)
    return experiment.Multisine(rms, freqs, tuple(rng.uniform(0, 2 * np.pi, len(freqs)).tolist()))


def _plan(duration=20.0, tilt_noise=math.radians(0.2), **options):
    return experiment.plan_experiment(ODE, TRUTH, KEYS, FREE, _law(), _dither(options.pop("rms", 0.05)), duration,
                                      rate=RATE, tilt_noise=tilt_noise, phi_quantum=2 * math.pi / 1000,
                                      current_limit=1.0, **options)


def _ratios(plan, spread, duration=20.0):
    """The measured spread over the plan's sd scaled to ``duration`` (the information is linear in the segments,
    test_the_information_grows_linearly_with_the_segments)."""
    scale = math.sqrt(plan.duration / duration)
    return {name: spread[name] / (scale * plan.sd[j]) for j, name in enumerate(plan.names)}


def test_the_law_here_is_the_greybox_tests_loop():
    """The DiscreteLaw run noise free is closed_loop's run without noise (a fine encoder, the same dither, from the
    same 1 deg tilt): the same currents and tilt (closed_loop: ten RK4 substeps, here two)."""
    log = closed_loop(2.0, tilt_noise=0.0, gyro_noise=0.0, cpr=10_000_000)
    X, U = experiment.simulate_experiment(ODE, [TRUTH[k] for k in KEYS], _law(), _dither(), 2.0, RATE,
                                          initial=(math.radians(1.0), 0.0, 0.0, 0.0))
    u_log = log.columns["u_cmd_A"]
    assert np.max(np.abs(U - u_log)) < 1e-4 * np.max(np.abs(u_log))
    assert np.max(np.abs(X[0] + BIAS - log.columns["tilt_rad"])) < 1e-6


@pytest.mark.slow
def test_the_information_grows_linearly_with_the_segments():
    """The dither repeats every 10 s: 10 s and 20 s give the same information per segment, sd / sqrt(2)."""
    short, long = _plan(10.0), _plan(20.0)
    assert long.segments == 2 * short.segments == 40
    per_short, per_long = short.information / short.segments, long.information / long.segments
    assert np.allclose(np.diag(per_long), np.diag(per_short), rtol=0.01)
    assert np.allclose(short.sd / long.sd, math.sqrt(2), rtol=0.01)
    # the duration for a target half width: the plan's own duration for its own half width
    assert np.allclose(long.duration_for(long.half_width[0])[0], 20.0, atol=0.5)
    assert long.peak_current < 0.1 and long.peak_tilt < math.radians(0.5)


def test_a_dither_above_the_current_limit_is_refused():
    with pytest.raises(IdentificationError, match=r"^experiment plan: the dither of 2 A rms drives a peak current "
                                                  r"of .* A, above the current limit 1 A$"):
        _plan(2.0, rms=2.0)


@pytest.mark.slow
def test_the_prediction_is_inside_the_measured_spread_and_a_white_noise_one_is_not():
    """Against the recorded spread (MEASURED_SPREAD, measured again by the slow test below; the 10 s plan scaled to
    20 s): the prediction is inside the chi-square band, the one with the encoder's error taken as white noise of
    the declared variance (quantisation=False) is not."""
    low, high = _band(SEEDS)
    right = _ratios(_plan(10.0), MEASURED_SPREAD)
    assert all(low < v < high for v in right.values()), right
    white = _ratios(_plan(10.0, quantisation=False), MEASURED_SPREAD)
    assert not all(low < v < high for v in white.values()), white


@pytest.mark.parametrize("broken", ["tilt noise 3x", "no Schur elimination"])
def test_a_prediction_broken_on_purpose_leaves_the_measured_spread(monkeypatch, broken):
    """A tilt noise declared 3x, or the segments' states not eliminated (taken as known: no Schur complement),
    moves the prediction out of the band of the recorded spread."""
    if broken == "tilt noise 3x":
        plan = _plan(10.0, tilt_noise=3 * math.radians(0.2))
    else:
        monkeypatch.setattr(greybox._SegmentFit, "projected",
                            staticmethod(lambda A, B: (np.zeros((A.shape[0], 0)), B)))
        plan = _plan(10.0)
    low, high = _band(SEEDS)
    ratios = _ratios(plan, MEASURED_SPREAD)
    assert not all(low < v < high for v in ratios.values()), ratios


@pytest.mark.slow
def test_the_prediction_agrees_with_the_spread_over_seeds():
    """SEEDS greybox estimates of the simulated experiment: the sample sd of each estimate within the chi-square
    band of the predicted sd (module doc)."""
    errors = []
    for seed in range(SEEDS):
        e = _estimate(closed_loop(20.0, seed=seed))
        errors.append([e.get(n).value / TRUTH[n] - 1 for n in FREE] + [e.get("b_theta").value - BIAS])
    spread = dict(zip(NAMES, np.std(np.array(errors), axis=0, ddof=1).tolist()))
    ratios = _ratios(_plan(), spread)
    low, high = _band(SEEDS)
    assert all(low < v < high for v in ratios.values()), (ratios, spread)
    for name in NAMES:   # the recorded spread the fast test compares with is this one
        assert spread[name] == pytest.approx(MEASURED_SPREAD[name], rel=1e-3), name


@pytest.mark.slow
def test_identify_plan_prints_the_table_of_the_files_robot(capsys):
    """identify --plan on the paper's file: its lqg law, the table with a row per parameter and the duration."""
    assert main(["identify", "--plan", "--duration", "10", "--target", "0.05"]) == 0
    out = capsys.readouterr().out
    assert "predicted for 10 s (20 segments of 0.5 s); noise-free run: peak tilt" in out
    for name in NAMES:
        assert f"\n{name} " in out, name
    assert "duration for 5 %" in out


@pytest.mark.parametrize("argv, message", [
    (["--plan", "log.csv"], "--plan predicts before a run; give no LOG, --fix, --out or --simulate-bench with it"),
    (["--plan", "--dither", "6"], "argument --dither: must be a number in (0, 5] A, not '6'"),
    (["--plan", "--duration", "1"], "argument --duration: must be a number in [2, 600] s, not '1'"),
    (["--plan", "--target", "2"], "argument --target: must be a number in (0, 1], not '2'"),
])
def test_identify_plan_bad_options_are_one_line_with_exit_2(capsys, argv, message):
    assert main(["identify", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
