"""Section 6's qualitative claims, asserted as what DOES happen on the derived model.

Each test names the paper's claim and the observed outcome. Where they differ, the test asserts
the observed behaviour (a finding, documented in docs/simulation.md), never a tuned gain. Every
simulated verdict asserted here is first required to have converged (sampled data: plant substep
halved; continuous time: tolerances / 100, Radau as the second integrator, sgn width / 10).
"""
import math

import numpy as np
import pytest

from enuvo_gen.conventions import packaged_conventions
from enuvo_gen.sim.cli import simulate_scenario_checked
from enuvo_gen.sim.controllers import controller, joint_rhs
from enuvo_gen.sim.convergence import checked_batch
from enuvo_gen.sim.metrics import metrics, recovered
from enuvo_gen.sim.scenarios import initial_state
from enuvo_gen.sim.simulate import SimOptions, Simulator


def _converged_runs(runtime_model, name, options=SimOptions(), duration=None):
    runs = []
    for run, record in simulate_scenario_checked(runtime_model, name, options, duration)[1]:
        assert record["converged"], (name, run.controller, run.theta0, record)
        runs.append(run)
    return runs


@pytest.fixture(scope="module")
def sampled(runtime_model):
    return {name: [metrics(r) for r in _converged_runs(runtime_model, name)] for name in ("fig3", "fig4", "fig5", "fig6")}


@pytest.fixture(scope="module")
def continuous(runtime_model):
    opts = SimOptions(continuous=True)
    return {name: _converged_runs(runtime_model, name, opts) for name in ("fig3", "fig4")}


def _closed_loop_eigenvalues(runtime_model, spec):
    rhs, jac = joint_rhs(runtime_model, spec.mode)
    w0 = np.concatenate([spec.initial_state(runtime_model, np.zeros(4)), np.zeros(4)])
    J = np.asarray(jac(w0, list(spec.gains), list(spec.nominal), list(spec.nominal)), dtype=float)
    return np.linalg.eigvals(J)


def test_fig3_sampled_bs_sf_falls_paper_claims_convergence(sampled):
    """Paper 6.1: theta -> 0 from 5 and 60 deg. Observed at 1 kHz: both fall within 10 ms —
    the wheel loop q_2 delta ~ 46000 rad/s cannot be sampled at 1 kHz (dt q_2 delta >> 2)."""
    assert [r["fell"] for r in sampled["fig3"]] == [True, True]
    assert all(r["t_end_s"] < 0.01 for r in sampled["fig3"])


def test_fig3_linearisation_has_wheel_mode_of_46000_per_second(runtime_model):
    """At ghat = g(0) the bs_sf loop has an eigenvalue ~ +q_2 delta: phi'' ~ delta u (10) with u containing
    q_2 phi' makes phi'' ~ (q_2 delta) phi' (46 400 rad/s at the paper's q_2 = 200 A s/rad, delta = 232)."""
    spec = controller(runtime_model, "bs_sf")
    delta = float(runtime_model["wheel_gain"](list(spec.nominal)))
    q_2 = spec.gains[runtime_model.gain_names.index("q_2")]
    ev = _closed_loop_eigenvalues(runtime_model, spec)
    assert max(ev.real) == pytest.approx(q_2 * delta, rel=0.01)
    assert q_2 * delta == pytest.approx(46400, rel=0.01)      # the number docs/simulation.md quotes


def test_fig3_continuous_recovers_from_both_angles_with_ghat_far_from_g(continuous, runtime_model):
    """Paper 6.1 (continuous law): theta -> 0 from 5 and 60 deg; estimates near the true values for
    5 deg. Observed (converged: LSODA 1e-6 and 1e-8, Radau): theta does recover from both angles
    (settling 1.86 s and 4.23 s), because the adaptation drives ghat from g(0) = -0.026 to about
    -216 (5 deg) and -950 (60 deg) within the first second — ghat ends four orders of magnitude
    away from g. The peak current of the continuous law is over 10^4 times m g l / a, the current whose motor
    torque holds the body horizontal (9.1 A at the paper's values; the peaks are 1.6e5 and 2.2e5 A). (The
    former fixed-step RK4 reported a divergence from 60 deg at 0.58 s: an integrator artefact, see
    test_sim_convergence.)"""
    small, large = continuous["fig3"]
    assert recovered(small) and recovered(large)
    p = dict(zip(runtime_model.config["plant_parameter_names"], runtime_model.plant_parameters))
    holding_current = p["m"] * p["g"] * p["l"] / p["a"]
    for run in (small, large):
        assert run.s[-1, 2] < -100 * abs(runtime_model.g0(runtime_model.plant_parameters))
        assert metrics(run)["max_abs_u_A"] > 1e4 * holding_current
    assert metrics(small)["settling_time_s"] < metrics(large)["settling_time_s"]


def test_fig4_bs_est_falls_paper_claims_convergence(sampled, continuous):
    """Paper 6.2: converges, poorer from 60 deg. Observed: falls from 5 and 60 deg, sampled and
    continuous (the wheel loop q_1 delta makes phi'' = +46000 phi: eigenvalue +215 rad/s)."""
    assert [r["fell"] for r in sampled["fig4"]] == [True, True]
    assert all(r.fell for r in continuous["fig4"])


def test_fig4_linearisation_unstable_for_either_sign_of_q(runtime_model):
    """With q as printed: +sqrt(delta q_1) = +215 rad/s (phi'' = delta q_1 phi, (10) with the wheel term);
    with q negated: +sqrt(m g l / M_2(0)) = +6.96 rad/s (the body as a pendulum about the locked wheel)."""
    spec = controller(runtime_model, "bs_est")
    names = runtime_model.gain_names
    delta = float(runtime_model["wheel_gain"](list(spec.nominal)))
    wheel = math.sqrt(delta * spec.gains[names.index("q_1")])
    assert max(_closed_loop_eigenvalues(runtime_model, spec).real) == pytest.approx(wheel, rel=0.01)
    p = dict(zip(runtime_model.config["plant_parameter_names"], spec.nominal))
    M2_0 = (p["M"] + p["m"]) * p["r_t"] ** 2 + 2 * p["m"] * p["l"] * p["r_t"] + p["m"] * p["l"] ** 2 \
        + p["J_p"] + p["J_t"] + p["J_m"]                                           # M_2(0) of Section 2
    pendulum = math.sqrt(p["m"] * p["g"] * p["l"] / M2_0)
    g = list(spec.gains)
    for j in packaged_conventions().group_indices("wheel"):
        g[j] = -g[j]
    flipped = spec.__class__(spec.name, spec.mode, tuple(g), spec.nominal)
    assert max(_closed_loop_eigenvalues(runtime_model, flipped).real) == pytest.approx(pendulum, rel=0.01)


def test_fig5_lq_bounded_backstepping_falls(sampled):
    """Paper 6.3 (5 deg): both converge, LQ better. Observed: LQ stays bounded (|theta| < 6 deg)
    but oscillates without settling within 0.5 deg in 10 s; backstepping falls."""
    bs, lq = sampled["fig5"]
    assert bs["controller"] == "bs_est" and bs["fell"]
    assert lq["controller"] == "lq_est" and not lq["fell"]
    assert lq["max_abs_theta_deg"] < 6.0
    assert lq["settling_time_s"] is None and not lq["recovered"]


def test_fig6_reversed_backstepping_falls_lq_bounded(sampled):
    """Paper 6.3 (35 deg): backstepping bounded, LQ unstable. Observed: the reverse — backstepping
    falls in 30 ms, LQ stays bounded (max |theta| ~ 42 deg) over 10 s."""
    bs, lq = sampled["fig6"]
    assert bs["fell"] and bs["t_end_s"] < 0.1
    assert not lq["fell"] and lq["max_abs_theta_deg"] < 60


def test_lq_with_estimators_is_weakly_unstable_at_linear_order(runtime_model):
    """The paper's differentiator (k = 100, gamma = 1) has a 100-s pole, so the rate estimates lag:
    the linearised lq_est loop has a slowly growing oscillation (Re ~ +0.017, ~1.85 rad/s) and a damped fast
    one (~23.9 rad/s = 3.8 Hz). The simulated fig5 run shows both, each in its own signal: theta swings at the
    fast pair's frequency, phi at the slow pair's (README, docs/simulation.md)."""
    spec = controller(runtime_model, "lq_est")
    ev = _closed_loop_eigenvalues(runtime_model, spec)
    top = ev[np.argmax(ev.real)]
    assert 0 < top.real < 0.05 and abs(top.imag) == pytest.approx(1.85, rel=0.02)
    fast = max(abs(e.imag) for e in ev)
    assert fast / (2 * math.pi) == pytest.approx(3.8, rel=0.02)
    run = Simulator(runtime_model).run(spec, initial_state(5.0), 10.0)
    assert not run.fell

    def dominant(v):
        """The frequency [rad/s] of the largest peak of the spectrum of v (0.1 Hz resolution over 10 s)."""
        t = np.linspace(0.0, 10.0, 20001)
        w = np.interp(t, run.t, v)
        power = np.abs(np.fft.rfft((w - w.mean()) * np.hanning(len(w))))
        return 2 * math.pi * np.fft.rfftfreq(len(w), t[1] - t[0])[1 + np.argmax(power[1:])]

    resolution = 2 * math.pi * 0.1
    assert abs(dominant(run.plant("theta")) - fast) < resolution
    assert abs(dominant(run.plant("phi")) - abs(top.imag)) < resolution


def test_beyond_paper_backstepping_without_wheel_term_recovers(runtime_model):
    """[beyond the paper] bs_sf with q = 0 at 1 kHz: theta settles from 5 deg; phi drifts (no wheel loop)."""
    sim = Simulator(runtime_model)
    [(run, record)] = checked_batch(sim, controller(runtime_model, "bs_sf_nowheel"), [initial_state(5.0)], 10.0)
    assert record["converged"], record                     # the same at half the plant substep
    assert recovered(run)
    assert abs(run.x[-1, 2]) > 1.0
