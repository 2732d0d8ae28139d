"""`enuvo-gen rates`: the lowest recovering control rate, and the linearised sampled-data LQ loop."""
import json

import numpy as np
import pytest

from scipy.integrate import quad_vec
from scipy.linalg import expm

from enuvo_gen.cli import main
from enuvo_gen.conventions import packaged_conventions
from enuvo_gen.design import rates as rates_command
from enuvo_gen.sim.cli import format_rates
from enuvo_gen.sim.controllers import controller, joint_rhs
from enuvo_gen.sim.metrics import recovered
from enuvo_gen.sim.linear import loop_matrix
from enuvo_gen.sim.rates import lowest_rate, spectral_radius
from enuvo_gen.sim.scenarios import initial_state
from enuvo_gen.sim.simulate import SimOptions, Simulator


@pytest.mark.slow
def test_lowest_rate_is_a_boundary_between_recovering_and_falling(runtime_model):
    """[beyond the paper] bs_sf_nowheel from 5 deg: the found rate recovers, 1 % below it does not,
    both verdicts converged at half the substep."""
    sim = Simulator(runtime_model)
    spec = controller(runtime_model, "bs_sf_nowheel")
    r = lowest_rate(sim, spec, 5.0, bracket=(60.0, 400.0))
    assert r["status"] == "found" and r["converged"] and r["below_verdict_converged"]
    assert r["rate_hz"] / r["below_hz"] <= 1.01
    up = Simulator(runtime_model, SimOptions(rate=r["rate_hz"])).run(spec, initial_state(5.0), 10.0)
    down = Simulator(runtime_model, SimOptions(rate=r["below_hz"])).run(spec, initial_state(5.0), 10.0)
    assert recovered(up) and not recovered(down)


def test_no_recovery_at_the_top_of_the_bracket_is_reported_as_none(runtime_model):
    """The paper's bs_est falls at every rate up to 100 kHz from 5 deg (converged)."""
    r = lowest_rate(Simulator(runtime_model), controller(runtime_model, "bs_est"), 5.0)
    assert r["status"] == "none" and r["rate_hz"] is None and r["at_top"]["fell"]


def test_zoh_block_is_the_exact_discretisation(runtime_model):
    spec = controller(runtime_model, "lq_est")
    Phi, kept = loop_matrix(runtime_model, spec, 500.0)
    assert kept[4:] == ["xhat_theta", "theta1hat_theta", "xhat_phi", "theta1hat_phi"]   # epsilonhat dropped
    A, B = runtime_model.linearization(spec.nominal)
    K = np.array([spec.gains[j] for j in packaged_conventions().group_indices("lq")])                        # u = K (theta, phi, theta1hat_theta, theta1hat_phi)
    dt = 1 / 500.0
    Ad = expm(A * dt)
    Bd = quad_vec(lambda t: expm(A * t) @ B, 0.0, dt, epsabs=1e-14)[0]   # integral of e^{At} B over the hold
    np.testing.assert_allclose(Phi[:4, :4], Ad + Bd @ np.array([[K[0], 0, K[1], 0]]), atol=1e-10)
    np.testing.assert_allclose(Phi[:4, 5], Bd[:, 0] * K[2], atol=1e-10)


@pytest.mark.parametrize("name", ["lq_est", "lq_est_riccati"])
def test_spectral_radius_approaches_the_continuous_growth_rate(runtime_model, name):
    """At high rates rho - 1 -> dt * max Re(lambda) of the continuous-time closed-loop Jacobian
    (from joint_rhs, a separate computation): both LQ loops with the paper's differentiator
    (k = 100, gamma = 1) are weakly unstable at linear order, at every rate."""
    spec = controller(runtime_model, name)
    rhs, jac = joint_rhs(runtime_model, spec.mode)
    w0 = np.concatenate([spec.initial_state(runtime_model, np.zeros(4)), np.zeros(4)])
    lam = max(np.linalg.eigvals(np.asarray(jac(w0, list(spec.gains), list(spec.nominal),
                                                 list(spec.nominal)), dtype=float)).real)
    assert lam > 0
    for rate in (1e4, 1e5):
        rho = spectral_radius(runtime_model, spec, rate)
        assert (rho - 1) * rate == pytest.approx(lam, rel=0.02)


@pytest.mark.slow
def test_cli_rates_json_and_table(capsys):
    assert main(["rates", "--max-rate", "200", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["controllers"]) == {"bs_sf", "bs_est", "lq_est", "lq_est_riccati", "bs_sf_nowheel",
                                       "bs_est_nowheel"}
    assert out["controllers"]["bs_sf_nowheel"]["angles"]["5"]["status"] == "found"
    assert "spectral_radius" in out["controllers"]["lq_est"]
    assert "spectral_radius" not in out["controllers"]["bs_sf"]
    table = format_rates(out)                     # the table the command prints from the same result
    assert "none up to 200 Hz" in table and "bs_sf_nowheel" in table


def test_cli_rates_bad_max_rate_exit_2(capsys):
    assert main(["rates", "--max-rate", "10"]) == 2
    assert "--max-rate" in capsys.readouterr().err


def test_cli_rates_prints_recovery_not_the_one_verdict_and_reads_every_cell(capsys, monkeypatch):
    """What plain `rates` prints (not the JSON): its heading names what it judges (recovery on the ideal
    plant, not design/export-c's "balanced"), and each cell, spectral radius and note comes from the result."""

    result = {"bracket_hz": [50.0, 200.0], "resolution": 1.01, "horizon_s": 10.0, "angles_deg": [5.0, 60.0],
              "controllers": {
                  "ctl_a": {"label": "a", "spectral_radius": {"1000": 0.99, "123.4": 1.25},
                            "angles": {"5": {"status": "found", "rate_hz": 123.4, "bracket_hz": [50.0, 200.0],
                                             "recovers_above": [[246.8, False]]},
                                       "60": {"status": "none", "rate_hz": None, "bracket_hz": [50.0, 200.0]}}},
                  "ctl_b": {"label": "b",
                            "angles": {"5": {"status": "below", "rate_hz": 50.0, "bracket_hz": [50.0, 200.0]},
                                       "60": {"status": "unconverged", "rate_hz": None, "bracket_hz": [50.0, 200.0],
                                              "at_top": {"fell": False, "t_end_s": 10.0}}}}}}
    monkeypatch.setattr(rates_command, "rates", lambda *a, **k: result)     # where run_rates reads it
    assert main(["rates", "--max-rate", "200"]) == 0
    out = capsys.readouterr().out
    heading = out.splitlines()[0]
    assert "RECOVERS on the ideal plant" in heading and "|theta| <= 0.5 deg from at least 2 s" in heading
    assert "not the verdict 'balanced'" in heading and "50-200 Hz to 1 %" in heading
    lines = out.splitlines()
    assert "ctl_a | 123.4 Hz | none up to 200 Hz | 0.9900000 at 1000 Hz, 1.2500000 at 123.4 Hz" in lines
    assert "ctl_b | <= 50 Hz | unconverged at 200 Hz | -" in lines
    assert "  ctl_a from 5 deg: does NOT recover at 246.8 Hz above the found rate (recovery is not monotone in " \
           "the rate)" in lines
    assert any(ln.startswith("  ctl_b from 60 deg: at 200 Hz does not recover, but") for ln in lines)
    assert "settle" not in out.lower().replace("settling", "")
