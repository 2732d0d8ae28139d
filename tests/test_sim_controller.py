"""The Python controllers against their equations (the reference comes from derive/, SymPy)."""
import math

import numpy as np
import pytest

from enuvo_gen.conventions import packaged_conventions
from enuvo_gen.sim.controllers import (controller, lqr_controller, paper_controller, riccati_gain,
                                       step_function)
from enuvo_gen.sim.errors import SimulationError


C = packaged_conventions()


def _group(gains, group):
    """The gains of ``group`` (controller_config.json's gain_groups) from a gain vector."""
    return [gains[j] for j in C.group_indices(group)]


def _in_x(K):
    """A gain row in LQ state (z) order moved to the plant state (x) order."""
    Kx = np.zeros(len(K))
    Kx[C.z_in_x()] = K
    return Kx


def _reference_u(derived_model, spec, theta_v, omega_used, phi_v, phid_used, x1, phi_int, ghat, Gammahat):
    """(9) with g, Gamma replaced by the estimates + the wheel term of Section 4, from derive/."""
    from enuvo_gen.derive import backstepping as bs
    from enuvo_gen.derive.symbols import phi, phi_d, theta, theta_d

    base = bs.Backstepping()
    u_a = base.u0(g=bs.g_hat, Gamma=bs.Gamma_hat)
    u = (u_a + bs.WheelTerm().u_w).subs({bs.theta_ref: 0, bs.theta_ref_d: 0, bs.theta_ref_dd: 0})
    gains = dict(zip(derived_model.gains, spec.gains))
    plant = dict(zip(derived_model.parameters, spec.nominal))
    values = {**gains, **plant, theta: theta_v, theta_d: omega_used, phi: phi_v, phi_d: phid_used,
              bs.x_1: x1, bs.phi_int: phi_int, bs.g_hat: ghat, bs.Gamma_hat: Gammahat}
    return float(u.subs(values))


@pytest.mark.parametrize("mode", ["bs_sf", "bs_est"])
def test_u_equals_eq9_plus_wheel_term(runtime_model, derived_model, mode):
    """At a random state with ghat = g(theta), Gammahat = Gamma(theta, theta') (the true values)
    the law is (9) + q1 phi + q2' phi' + q3 int phi; with estimates, the rates are theta1hat.

    A consistency check of the emitted law against derive/'s own expressions (code generation, the
    theta1hat substitution and the argument order), not of the physics: a sign error in derive/ passes it.
    The derivation is checked against the paper by tests/test_verify.py and the plant against physics by
    tests/test_sim_physics.py (power balance with an independently written energy)."""
    rng = np.random.default_rng(4)
    spec = paper_controller(runtime_model, mode)
    for _ in range(5):
        th, thd, ph, phd = rng.uniform(-0.8, 0.8), rng.uniform(-2, 2), rng.uniform(-3, 3), rng.uniform(-5, 5)
        g_true, _, Gamma_true = (float(v) for v in runtime_model["reduced"](th, thd, list(spec.nominal)))
        s = np.zeros(10)
        s[0], s[1], s[2], s[3] = rng.uniform(-0.1, 0.1), rng.uniform(-0.5, 0.5), g_true, Gamma_true
        s[4:] = rng.uniform(-1, 1, 6)
        u, _ = spec.evaluate(runtime_model, s, [th, ph, thd, phd])
        omega, phid = (thd, phd) if mode == "bs_sf" else (s[5], s[8])
        ref = _reference_u(derived_model, spec, th, omega, ph, phid, s[0], s[1], g_true, Gamma_true)
        assert u == pytest.approx(ref, rel=1e-12, abs=1e-12)
        if mode == "bs_sf":
            u0 = float(runtime_model["backstepping_u0"](th, thd, s[0], list(spec.gains), list(spec.nominal)))
            p = dict(zip(C.plant_parameter_names, spec.nominal))
            wheel = float(runtime_model["wheel_term"](ph, phd, s[1], _group(spec.gains, "wheel"), p["c"], p["a"]))
            assert u == pytest.approx(u0 + wheel, rel=1e-12)


def test_lq_law_is_plus_K_z(runtime_model):
    spec = paper_controller(runtime_model, "lq_est")
    s = np.zeros(10)
    s[5], s[8] = 0.3, -1.2                     # theta1hat of theta and of phi: the rates used
    u, _ = spec.evaluate(runtime_model, s, [0.1, 0.4, 99.0, 99.0])
    K = _group(spec.gains, "lq")
    assert u == pytest.approx(K[0] * 0.1 + K[1] * 0.4 + K[2] * 0.3 + K[3] * -1.2, rel=1e-13)


def test_gamma3_carries_sign_of_g0(runtime_model):
    spec = paper_controller(runtime_model, "bs_sf")
    g0 = spec.g0(runtime_model)
    assert g0 < 0
    assert spec.gains[runtime_model.gain_names.index("gamma_3")] == -6.0


def test_gamma3_signed_from_parameter_file(runtime_model):
    from enuvo_gen.params import load_parameters

    spec = paper_controller(runtime_model, "bs_est", load_parameters())
    assert spec.gains == runtime_model.gains("bs_est")


def test_initial_state_rule(runtime_model):
    spec = paper_controller(runtime_model, "bs_est")
    s0 = spec.initial_state(runtime_model, [0.2, 0.0, 0.5, 0.0])
    names = runtime_model.controller_state_names
    assert s0[names.index("ghat")] == pytest.approx(runtime_model.config["initial_state"]["ghat"]["value"])
    assert s0[names.index("xhat_theta")] == 0.2 and s0[names.index("xhat_phi")] == 0.5
    assert s0[names.index("Gammahat")] == 0.0


@pytest.mark.parametrize("mode", ["bs_sf", "bs_est", "lq_est"])
def test_step_is_forward_euler_with_zoh(runtime_model, mode):
    """One sampled-data step: u_k = law(s_k, y_k), s_{k+1} = s_k + dt sdot_k, u clamped after."""
    spec = paper_controller(runtime_model, mode)
    rng = np.random.default_rng(7)
    x = np.array([0.1, 0.2, -0.3, 0.4])
    s = spec.initial_state(runtime_model, x) + rng.uniform(-0.01, 0.01, 10)
    dt = 1e-3
    step = step_function(runtime_model, mode, 1)
    w_next, u = step(np.concatenate([s, x]), list(spec.gains), list(spec.nominal), list(spec.nominal), dt, np.inf)
    u_law, sdot = spec.evaluate(runtime_model, s, [x[0], x[2], x[1], x[3]])
    assert float(u) == u_law
    np.testing.assert_array_equal(np.asarray(w_next).ravel()[:10], s + dt * sdot)
    _, u_sat = step(np.concatenate([s, x]), list(spec.gains), list(spec.nominal), list(spec.nominal), dt,
                    abs(u_law) / 2)
    assert float(u_sat) == math.copysign(abs(u_law) / 2, u_law)


def test_riccati_gain_stabilises_and_solves_care(runtime_model):
    """[beyond the paper] K from the Riccati equation: u = +K z places the eigenvalues in the LHP."""
    p = runtime_model.plant_parameters
    K = np.array(riccati_gain(runtime_model, p))
    A, B = runtime_model.linearization(p)
    Kx = _in_x(K)
    assert max(np.linalg.eigvals(A + B @ Kx[None, :]).real) < 0
    assert _group(lqr_controller(runtime_model).gains, "lq") == list(K)


def test_paper_K_stabilises_only_as_plus_Kz(runtime_model):
    p = runtime_model.plant_parameters
    A, B = runtime_model.linearization(p)
    Kx = _in_x(_group(runtime_model.gains("lq_est"), "lq"))
    assert max(np.linalg.eigvals(A + B @ Kx[None, :]).real) < 0
    assert max(np.linalg.eigvals(A - B @ Kx[None, :]).real) > 0


def test_unknown_controller_raises(runtime_model):
    with pytest.raises(SimulationError, match="unknown controller"):
        controller(runtime_model, "pid")
