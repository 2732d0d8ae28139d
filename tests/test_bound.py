"""The optimal-control bound on the recoverable tilt (enuvo_gen/design/bound.py), checked independently.

The bound is a claim about every controller at the current limit, so it is checked from both sides with a
controller and an integrator that are not the bound's own: a gentle full-state LQR clamped at the limit (the
design issue's observation) recovers from just below the bound, and falls from just above it.
"""
import math

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm, solve_discrete_are

from enuvo_gen.design.bound import BoundError, recoverable_tilt_bound, static_tilt_limit
from enuvo_gen.sim.loader import load_model


@pytest.fixture(scope="module")
def model():
    return load_model()


@pytest.fixture(scope="module")
def bound_1a(model):
    return recoverable_tilt_bound(model, model.plant_parameters, 1.0)


def test_static_limit_is_where_full_current_cancels_the_tilt_acceleration(model):
    p = list(model.plant_parameters)
    th = static_tilt_limit(model, p, 1.0)
    f = model["plant_ode"]
    assert abs(float(f([th, 0, 0, 0], 1.0, p)[1])) < 1e-9
    assert float(f([th - 0.01, 0, 0, 0], 1.0, p)[1]) < 0 < float(f([th + 0.01, 0, 0, 0], 1.0, p)[1])
    assert static_tilt_limit(model, p, 2.0) > th


@pytest.mark.slow
def test_bound_is_converged_and_below_the_static_limit(bound_1a):
    assert bound_1a.converged
    assert abs(bound_1a.theta_max_deg - bound_1a.refined_deg) < 1e-3
    assert 0.0 < bound_1a.theta_max_deg < bound_1a.static_deg


def _saturated_lq_recovers(model, theta0_deg: float, u_max: float, rate: float = 1000.0) -> bool:
    """A gentle full-state discrete LQR (Q = diag(1, 0, 1e-4, 1e-3) on x, R = 100) clamped to |u| <= u_max,
    6 s from rest at theta0, plant integrated by an RK4 written out here (two steps per period, in CasADi
    symbols so that the 6000 periods are one ``mapaccum`` call): no fall, and |theta| < 2 deg at the end?"""
    A, B = model.linearization(model.plant_parameters)
    dt = 1.0 / rate
    M = np.zeros((5, 5))
    M[:4, :4], M[:4, 4:] = A, B
    E = expm(M * dt)
    Ad, Bd = E[:4, :4], E[:4, 4:]
    Q, R = np.diag([1.0, 0.0, 1e-4, 1e-3]), np.array([[100.0]])
    P = solve_discrete_are(Ad, Bd, Q, R)
    K = -np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
    f, p = model["plant_ode"], list(model.plant_parameters)
    x0 = ca.SX.sym("x", 4)
    u = ca.fmin(ca.fmax(ca.mtimes(ca.DM(K), x0), -u_max), u_max)
    h = dt / 2
    x = x0
    for _sub in range(2):
        k1 = f(x, u, p)
        k2 = f(x + h / 2 * k1, u, p)
        k3 = f(x + h / 2 * k2, u, p)
        k4 = f(x + h * k3, u, p)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    period = ca.Function("period", [x0], [x])
    theta = np.array(period.mapaccum(int(6.0 * rate))([math.radians(theta0_deg), 0.0, 0.0, 0.0]))[0]
    # a fall at any period is a fall (the states after it are not read); non-finite counts as fallen
    if not np.all(np.abs(theta) < math.pi / 2):
        return False
    return abs(theta[-1]) < math.radians(2.0)


@pytest.mark.slow
def test_a_clamped_controller_recovers_just_below_the_bound_and_none_above(model, bound_1a):
    """Two-sided: a bound 0.3 deg too low is beaten by this controller, one 0.4 deg too high is not reached."""
    assert _saturated_lq_recovers(model, bound_1a.theta_max_deg - 0.4, 1.0)
    assert not _saturated_lq_recovers(model, bound_1a.theta_max_deg + 0.3, 1.0)


def test_bound_refuses_a_limit_that_is_not_a_positive_number(model):
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(BoundError, match="u_max"):
            recoverable_tilt_bound(model, model.plant_parameters, bad)
