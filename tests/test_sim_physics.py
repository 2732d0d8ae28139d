"""The simulator against hand-checkable physics and against scipy's adaptive integrator."""
import math

import numpy as np
import pytest
from scipy.linalg import expm

from enuvo_gen.sim.plant import open_loop, rk4


@pytest.mark.slow
def test_fixed_step_rk4_matches_solve_ivp(runtime_model):
    """The plant integration of the sampled-data simulator (RK4, 1 ms, u held) vs DOP853 at 1e-10."""
    p = runtime_model.plant_parameters
    f = runtime_model["plant_ode"]
    x = np.array([math.radians(20), 0.3, 0.1, -2.0])
    u = 0.05
    for _ in range(1000):
        x = np.asarray(rk4(f, x, u, list(p), 1e-3, 1), dtype=float).ravel()
    ref = open_loop(runtime_model, [math.radians(20), 0.3, 0.1, -2.0], 1.0, p, u=u)
    assert ref.success
    np.testing.assert_allclose(x, ref.y[:, -1], rtol=0, atol=1e-6)


def test_uncontrolled_fall_follows_linearised_exponential(runtime_model):
    """From 0.01 deg with u = 0 the body follows x(t) = expm(A t) x0 of the derived linearisation,
    whose unstable eigenvalue is sqrt of the pendulum-on-free-wheel rate (about 10.1 rad/s)."""
    p = runtime_model.plant_parameters
    A, _ = runtime_model.linearization(p)
    lam = max(np.linalg.eigvals(A).real)
    assert 9.5 < lam < 10.5
    x0 = np.array([math.radians(0.01), 0.0, 0.0, 0.0])
    ts = np.linspace(0.0, 0.6, 13)
    sol = open_loop(runtime_model, x0, 0.6, p, t_eval=ts)
    lin = np.array([expm(A * t) @ x0 for t in ts])
    np.testing.assert_allclose(sol.y[0], lin[:, 0], rtol=1e-3)
    rate = math.log(sol.y[0, -1] / sol.y[0, -4]) / (ts[-1] - ts[-4])
    assert rate == pytest.approx(lam, rel=1e-2)


def test_energy_is_conserved_without_friction_and_input(runtime_model):
    r"""c = 0, u = 0: :math:`E = \tfrac12\dot q^TM(q)\dot q + mgl\cos\theta` is constant
    (M from the emitted ``mass_matrix``), through a large swing of the body."""
    p = list(runtime_model.plant_parameters)
    names = runtime_model.config["plant_parameter_names"]
    p[names.index("c")] = 0.0
    m, l, g = (p[names.index(k)] for k in ("m", "l", "g"))
    sol = open_loop(runtime_model, [math.radians(30), 0.0, 0.0, 1.0], 2.0, p, t_eval=np.linspace(0, 2, 41))
    energy = []
    for x in sol.y.T:
        Mq = np.asarray(runtime_model["mass_matrix"](x, p), dtype=float)
        qd = np.array([x[1], x[3]])
        energy.append(0.5 * qd @ Mq @ qd + m * g * l * math.cos(x[0]))
    assert np.ptp(sol.y[0]) > math.radians(90)          # it really swings
    assert np.ptp(energy) < 1e-8 * abs(energy[0])


def test_friction_dissipates_energy(runtime_model):
    """The same check fails with the paper's friction: the energy test can fail."""
    p = list(runtime_model.plant_parameters)
    names = runtime_model.config["plant_parameter_names"]
    p[names.index("c")] = 1e-2
    m, l, g = (p[names.index(k)] for k in ("m", "l", "g"))
    sol = open_loop(runtime_model, [0.0, 0.0, 0.0, 5.0], 1.0, p, t_eval=[0.0, 1.0])
    e = [0.5 * np.array([x[1], x[3]]) @ np.asarray(runtime_model["mass_matrix"](x, p)) @ np.array([x[1], x[3]])
         + m * g * l * math.cos(x[0]) for x in sol.y.T]
    assert e[1] < e[0] - 1e-3
