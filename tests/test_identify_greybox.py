"""The closed-loop grey-box estimator (enuvo_gen/identify/greybox.py), a first version, on simulated balancing logs.

The plant is issue 32's robot (J_p x1.5, c x10, a x0.7) balanced by a discrete LQR designed for it (a stand-in for
the cautious controller of issue 32), measured by a tilt with a 0.5 deg bias, a gyro, a 1000-count encoder, a
multisine dither of 0.05 A on the current; simulated here by RK4 with ten substeps per period (CasADi mapaccum,
the controller inside the step) of an implementation of the physics written here from the geometry (Lagrange's
equations of the kinetic energy by hand, as tests/test_sim_physics.py's), not generated/'s plant_ode, which the
estimator fits (a test checks that the two are the same equations). Not yet in the truth: Coulomb friction, a
delay, the driver's current error.
"""
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm, solve_discrete_are

from enuvo_gen.identify import greybox
from enuvo_gen.identify.errors import IdentificationError
from enuvo_gen.identify.log import EXPERIMENT_ORDER, Log
from enuvo_gen.params import load_parameters
from enuvo_gen.sim.loader import load_model

pytestmark = pytest.mark.needs_cc

RATE = 1000.0
MODEL = load_model()
ODE = MODEL["plant_ode"]
PAPER = load_parameters()
KEYS = [row.key for row in PAPER.table.plant]
TRUTH = {**PAPER.plant, "J_p": 1.5 * PAPER.plant["J_p"], "c": 10 * PAPER.plant["c"], "a": 0.7 * PAPER.plant["a"]}
BIAS = math.radians(0.5)


def independent_ode(x, u, p):
    r""":math:`\dot x` of the robot from its geometry: with the axle at :math:`r_t(\theta + \phi)`, the body's centre
    :math:`l` above it at the tilt :math:`\theta`, the rotor turning :math:`\theta + i\phi`, the kinetic energy is
    :math:`\tfrac12\dot q^T M(\theta)\dot q`, :math:`V = m g l\cos\theta`, and Lagrange's equations are
    :math:`M\ddot q = Q - \dot M\dot q + \tfrac12\dot q^T M_\theta\dot q\,e_\theta + m g l\sin\theta\,e_\theta`
    with :math:`Q = (0, a u - c\dot\phi)` (the motor and the friction act between body and wheel)."""
    m, M, J_p, J_t, J_m, l, r, c, i, a, g = (p[k] for k in range(11))
    th, thd, phd = x[0], x[1], x[3]
    cs, sn = ca.cos(th), ca.sin(th)
    M11 = M * r**2 + J_t + m * (r**2 + 2 * r * l * cs + l**2) + J_p + J_m
    M12 = M * r**2 + J_t + m * (r**2 + r * l * cs) + i * J_m
    M22 = M * r**2 + J_t + m * r**2 + i**2 * J_m
    dM11, dM12 = -2 * m * r * l * sn, -m * r * l * sn
    qd = ca.vertcat(thd, phd)
    Md = ca.vertcat(ca.horzcat(dM11, dM12), ca.horzcat(dM12, 0)) * thd
    rhs = (ca.vertcat(0, a * u - c * phd) - Md @ qd
           + ca.vertcat(0.5 * (dM11 * thd**2 + 2 * dM12 * thd * phd) + m * g * l * sn, 0))
    qdd = ca.solve(ca.vertcat(ca.horzcat(M11, M12), ca.horzcat(M12, M22)), rhs)
    return ca.vertcat(thd, qdd[0], phd, qdd[1])


def test_the_independent_plant_is_the_derived_model():
    rng = np.random.default_rng(0)
    p = [TRUTH[k] for k in KEYS]
    for _ in range(10):
        x, u = rng.normal(size=4), float(rng.normal())
        derived = np.array(ODE(x, u, p)).ravel()
        ours = np.array(ca.evalf(independent_ode(ca.DM(x), u, ca.DM(p)))).ravel()
        assert np.allclose(ours, derived, rtol=1e-12, atol=1e-12 * np.max(np.abs(derived)))


def closed_loop(seconds, seed=0, tilt_noise=math.radians(0.2), gyro_noise=math.radians(0.2), cpr=1000, substeps=10):
    """A balancing log (routine balance_experiment) of TRUTH under a discrete LQR with the measured state."""
    rng = np.random.default_rng(seed)
    p = [TRUTH[k] for k in KEYS]
    A, B = MODEL.linearization(p)
    dt = 1 / RATE
    M = expm(np.block([[A, B], [np.zeros((1, 5))]]) * dt)
    Ad, Bd = M[:4, :4], M[:4, 4:]
    P = solve_discrete_are(Ad, Bd, np.diag([100.0, 1.0, 1.0, 0.1]), np.array([[10.0]]))
    K = -np.linalg.solve(10.0 + Bd.T @ P @ Bd, Bd.T @ P @ Ad).ravel()
    q, off = 2 * math.pi / cpr, rng.uniform()
    z = ca.SX.sym("z", 6)      # the plant's state, the previous encoder angle, the filtered wheel rate
    w = ca.SX.sym("w", 3)      # tilt noise, gyro noise, dither
    x = z[:4]
    tilt, gyro = x[0] + BIAS + w[0], x[1] + w[1]
    counts = ca.floor(x[2] / q + off)
    rate = z[5] + 0.2 * ((counts * q - z[4]) / dt - z[5])
    u = K[0] * (tilt - BIAS) + K[1] * gyro + K[2] * counts * q + K[3] * rate + w[2]
    h, y = dt / substeps, x
    for _ in range(substeps):
        k1 = independent_ode(y, u, p)
        k2 = independent_ode(y + h / 2 * k1, u, p)
        k3 = independent_ode(y + h / 2 * k2, u, p)
        k4 = independent_ode(y + h * k3, u, p)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    step = ca.Function("loop", [z, w], [ca.vertcat(y, counts * q, rate), ca.vertcat(tilt, gyro, counts, u)])
    n = round(seconds * RATE)
    t = np.arange(n) / RATE
    freqs = np.array([0.3, 0.7, 1.3, 2.9, 5.3, 11.0])
    phases = rng.uniform(0, 2 * np.pi, freqs.size)
    dither = 0.05 * np.sum(np.sin(2 * np.pi * freqs[:, None] * t + phases[:, None]), axis=0) / math.sqrt(freqs.size / 2)
    W = np.vstack([rng.normal(0, tilt_noise, n), rng.normal(0, gyro_noise, n), dither])
    _, outs = step.mapaccum(n)(ca.DM([math.radians(1.0), 0, 0, 0, math.floor(off) * q, 0]), W)
    outs = np.array(outs)
    columns = {"t_s": t, "tilt_rad": outs[0], "gyro_radps": outs[1], "encoder_counts": outs[2].astype(np.int64),
               "u_cmd_A": outs[3], "status": np.zeros(n, dtype=np.int64),
               "experiment": np.full(n, EXPERIMENT_ORDER.index("balance_experiment"), dtype=np.int64)}
    return Log(Path("balance.csv"), RATE, cpr, columns, np.arange(n, dtype=np.int64) + 5, 4)


@pytest.fixture(scope="module")
def exact_log():
    """Noise free, a fine encoder: the estimate must be the truth."""
    return closed_loop(8.0, tilt_noise=0.0, gyro_noise=0.0, cpr=10_000_000)


def _estimate(log, **options):
    return greybox.estimate_greybox(log, ODE, PAPER.plant, KEYS, ["J_p", "c", "a"], tilt_noise=math.radians(0.2),
                                    **options)


@pytest.mark.slow
def test_a_noise_free_log_gives_the_truth_from_the_papers_values(exact_log):
    e = _estimate(exact_log)
    for name in ("J_p", "c", "a"):
        assert e.get(name).value == pytest.approx(TRUTH[name], rel=1e-5), name
    assert e.get("b_theta").value == pytest.approx(BIAS, rel=1e-5)
    assert e.segments == 16 and e.nrmse["tilt_rad"] < 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("broken", ["bias dropped", "sensitivity sign flipped"])
def test_a_greybox_estimator_broken_on_purpose_misses_the_truth(exact_log, monkeypatch, broken):
    if broken == "bias dropped":
        e = _estimate(exact_log, bias=False)
    else:
        right = greybox.segment_model

        def wrong(*args, **kwargs):
            simulate, sensitivity = right(*args, **kwargs)
            x0, s, p0, u = (ca.MX.sym(n, *sensitivity.size_in(j)) for j, n in enumerate(("x0", "s", "p0", "u")))
            y, J = sensitivity(x0, s, p0, u)
            flip = ca.DM.ones(1, J.shape[1])
            flip[4] = -1   # d y / d J_p's relative change with the wrong sign
            return simulate, ca.Function("sensitivity", [x0, s, p0, u], [y, J * ca.repmat(flip, J.shape[0], 1)])
        monkeypatch.setattr(greybox, "segment_model", wrong)
        e = _estimate(exact_log)
    assert abs(e.get("J_p").value / TRUTH["J_p"] - 1) > 1e-3


@pytest.mark.slow
def test_the_common_scaling_is_refused_as_not_identifiable():
    """Inertias, masses, the friction and the torque gain scaled together move the robot alike (module doc):
    with all of them free the estimate is refused, naming the combination."""
    log = closed_loop(2.5, cpr=10_000_000)
    with pytest.raises(IdentificationError, match=r"balance.csv: the closed-loop grey-box estimate: .* are not "
                                                  r"separable in this log"):
        greybox.estimate_greybox(log, ODE, TRUTH, KEYS, ["m", "M", "J_p", "J_t", "J_m", "c", "a"],
                                 tilt_noise=math.radians(0.2), segment_s=0.5, compile_c=False)
    # the same log with one absolute number left fixed (m, M, J_t, J_m) is not refused
    e = greybox.estimate_greybox(log, ODE, TRUTH, KEYS, ["J_p", "c", "a"], tilt_noise=math.radians(0.2),
                                 segment_s=0.5, compile_c=False, max_iterations=1)
    assert e.singular_values[-1] > 1e-3 * e.singular_values[0]


def test_a_log_without_balancing_rows_is_one_line():
    log = closed_loop(0.1)
    idle = Log(log.path, RATE, 1000, {**log.columns, "experiment": np.zeros(len(log), dtype=np.int64)}, log.lines, 4)
    with pytest.raises(IdentificationError, match=r"balance.csv: column experiment: no rows of balance or "
                                                  r"balance_experiment"):
        _estimate(idle)
