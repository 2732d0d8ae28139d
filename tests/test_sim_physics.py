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


def _upright_inertias(p):
    """M_2, M_0, M_1 of T = (M_2 th'^2 + 2 M_0 th' ph' + M_1 ph'^2)/2 at theta = 0, by hand from the geometry:
    wheel (M r_t^2 + J_t)(th' + ph')^2, body m (r_t (th' + ph') + l th')^2 + J_p th'^2, rotor J_m (th' + i ph')^2."""
    wheel = p["M"] * p["r_t"] ** 2 + p["J_t"]
    M2 = wheel + p["m"] * (p["r_t"] + p["l"]) ** 2 + p["J_p"] + p["J_m"]
    M0 = wheel + p["m"] * p["r_t"] * (p["r_t"] + p["l"]) + p["J_m"] * p["i"]
    M1 = wheel + p["m"] * p["r_t"] ** 2 + p["J_m"] * p["i"] ** 2
    return M2, M0, M1


def test_uncontrolled_fall_follows_linearised_exponential(runtime_model):
    r"""From 0.01 deg with u = 0 the body follows x(t) = expm(A t) x0 of the derived linearisation. Its
    unstable eigenvalue is the hand-derived pendulum on a free wheel: without friction
    :math:`\lambda = \sqrt{m g l M_1 / (M_1 M_2 - M_0^2)}` (10.20 rad/s at the paper's values); with the
    axle friction c the largest root of :math:`(M_1M_2 - M_0^2)\lambda^3 + cM_2\lambda^2 - mglM_1\lambda - mglc`
    (10.11 rad/s: the gear makes the paper's small c matter)."""
    names = runtime_model.config["plant_parameter_names"]
    p = runtime_model.plant_parameters
    q = dict(zip(names, p))
    M2, M0, M1 = _upright_inertias(q)
    hand = math.sqrt(q["m"] * q["g"] * q["l"] * M1 / (M1 * M2 - M0 ** 2))
    frictionless = [0.0 if n == "c" else v for n, v in zip(names, p)]
    assert max(np.linalg.eigvals(runtime_model.linearization(frictionless)[0]).real) == pytest.approx(hand, rel=1e-9)
    A, _ = runtime_model.linearization(p)
    lam = max(np.linalg.eigvals(A).real)
    mgl = q["m"] * q["g"] * q["l"]
    with_friction = max(np.roots([M1 * M2 - M0 ** 2, q["c"] * M2, -mgl * M1, -mgl * q["c"]]).real)
    assert lam == pytest.approx(with_friction, rel=1e-9) and lam < hand
    x0 = np.array([math.radians(0.01), 0.0, 0.0, 0.0])
    ts = np.linspace(0.0, 0.6, 13)
    sol = open_loop(runtime_model, x0, 0.6, p, t_eval=ts)
    lin = np.array([expm(A * t) @ x0 for t in ts])
    np.testing.assert_allclose(sol.y[0], lin[:, 0], rtol=1e-3)
    rate = math.log(sol.y[0, -1] / sol.y[0, -4]) / (ts[-1] - ts[-4])
    assert rate == pytest.approx(lam, rel=1e-2)


def test_energy_is_conserved_without_friction_and_input(runtime_model):
    r"""c = 0, u = 0: :math:`E = \tfrac12\dot q^TM(q)\dot q + mgl\cos\theta` is constant
    (M from the emitted ``mass_matrix``), through a large swing of the body.

    A consistency check: plant_ode and mass_matrix come from the same derivation, so a wrong rotor sign
    in derive/ passes it. :func:`test_power_balance_against_an_independent_energy` is the physics check."""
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


def _energy(q, x, rotor_sign=1.0):
    """Total energy written here from the geometry of the paper's Fig. 2 with NumPy (not from derive/): the
    axle at r_t (theta + phi), the body's centre l above it, the rotor turning at theta' + i phi' absolute."""
    th, thd, ph, phd = x
    xd = q["r_t"] * (thd + phd)
    wheel = 0.5 * q["M"] * xd ** 2 + 0.5 * q["J_t"] * (thd + phd) ** 2
    vx, vy = xd + q["l"] * math.cos(th) * thd, -q["l"] * math.sin(th) * thd
    body = 0.5 * q["m"] * (vx ** 2 + vy ** 2) + 0.5 * q["J_p"] * thd ** 2
    rotor = 0.5 * q["J_m"] * (thd + rotor_sign * q["i"] * phd) ** 2
    return wheel + body + rotor + q["m"] * q["g"] * q["l"] * math.cos(th)


@pytest.mark.parametrize("c, u", [(0.0, 0.0), (1e-2, 0.0), (1e-2, 0.05)])
def test_power_balance_against_an_independent_energy(runtime_model, c, u):
    r"""Physics, independent of derive/: along the emitted plant_ode, the energy written by hand changes by the
    work of the motor torque and the axle friction, :math:`\dot E = (a u - c\dot\phi)\dot\phi`. A wrong sign
    of the friction term, of the input or of the rotor's rate in the derivation breaks it (the same balance
    with the rotor's sign flipped fails: the check can fail)."""
    from scipy.integrate import solve_ivp

    names = runtime_model.config["plant_parameter_names"]
    p = [c if n == "c" else v for n, v in zip(names, runtime_model.plant_parameters)]
    q = dict(zip(names, p))
    f = runtime_model["plant_ode"]

    def rhs(_t, w):
        x = w[:4]
        return np.append(np.asarray(f(x, u, p), dtype=float).ravel(), (q["a"] * u - q["c"] * x[3]) * x[3])

    x0 = [math.radians(30), 0.0, 0.0, 1.0]
    sol = solve_ivp(rhs, (0.0, 2.0), x0 + [0.0], method="DOP853", rtol=1e-11, atol=1e-12,
                    t_eval=np.linspace(0, 2, 21))
    assert sol.success and np.ptp(sol.y[0]) > math.radians(60)       # it really swings
    e0 = _energy(q, x0)
    balance = [_energy(q, w[:4]) - e0 - w[4] for w in sol.y.T]
    assert np.max(np.abs(balance)) < 1e-8 * abs(e0)
    if c or u:
        assert np.max(np.abs(sol.y[4])) > 1e-4 * abs(e0)          # the work is not negligible
    flipped = [_energy(q, w[:4], rotor_sign=-1.0) - _energy(q, x0, rotor_sign=-1.0) - w[4] for w in sol.y.T]
    assert np.max(np.abs(flipped)) > 1e-3 * abs(e0)
