"""enuvo-gen design: discrete LQR + placed differentiator, the full sampled-loop analysis, TOML, regeneration."""
import json
import math
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from enuvo_gen.design.lqr import (DesignLimits, design, design_controller, design_json, design_toml, dlqr,
                              loop_matrix, place_differentiator, spectral_radius, zoh)
from enuvo_gen.design.verdict import converged_runs
from enuvo_gen.errors import UnstableError, UsageError
from enuvo_gen.params import load_parameters
from enuvo_gen.sim.controllers import joint_rhs, paper_controller, step_function

PAPER_TOML = load_parameters().path


@pytest.fixture(scope="module")
def d1k(runtime_model):
    return design(model=runtime_model)


def _spec(runtime_model, d):
    gains = list(design_controller(runtime_model, d.params).gains)
    gains[8:14] = [d.k, d.gamma, *d.K]
    return design_controller(runtime_model, d.params, gains)


def test_zoh_matches_fine_euler_integration(runtime_model):
    A, B = runtime_model.linearization(runtime_model.plant_parameters)
    Ad, Bd = zoh(A, B, 1e-3)
    n = 20000
    h = 1e-3 / n
    Phi, Gam = np.eye(4), np.zeros((4, 1))
    step = np.eye(4) + h * A + (h * A) @ (h * A) / 2
    for _ in range(n):
        Gam = step @ Gam + h * B
        Phi = step @ Phi
    np.testing.assert_allclose(Ad, Phi, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(Bd, Gam, rtol=1e-3, atol=1e-9)


def test_dlqr_gain_is_optimal_against_perturbations(runtime_model):
    """K of the Riccati solution: the closed loop is stable and the cost x0' P x0 is below nearby gains'."""
    A, B = runtime_model.linearization(runtime_model.plant_parameters)
    Ad, Bd = zoh(A, B, 1e-3)
    Q, R = np.diag([100.0, 0.0, 0.03, 0.01]), np.array([[1.0]])
    K, P = dlqr(Ad, Bd, Q, R)
    assert spectral_radius(Ad + Bd @ K) < 1.0

    def cost(Kt, x0, n=20000):
        x, J = x0.copy(), 0.0
        for _ in range(n):
            u = Kt @ x
            J += x @ Q @ x + u @ R @ u
            x = Ad @ x + Bd @ u
        return J
    x0 = np.array([0.05, 0.0, 0.0, 0.0])
    base = cost(K, x0)
    assert base == pytest.approx(x0 @ P @ x0, rel=1e-3)
    for j in range(4):
        bumped = K.copy()
        bumped[0, j] *= 1.05
        assert cost(bumped, x0) > base


def test_differentiator_poles_are_placed():
    k, gamma = place_differentiator(100.0, 0.7)
    roots = np.roots([1.0, k, gamma])
    assert np.allclose(np.abs(roots), 100.0) and np.allclose(-roots.real / 100.0, 0.7)
    k, gamma = place_differentiator(50.0, 1.0)
    assert np.allclose(np.roots([1.0, k, gamma]), [-50.0, -50.0], atol=1e-5)


def test_loop_matrix_equals_the_simulators_step_linearised(runtime_model, d1k):
    """The analytic loop (plant ZOH + controller Euler) = a central-difference Jacobian of the simulator's
    own sampled-data step (RK4 plant), restricted to the kept states."""
    spec = _spec(runtime_model, d1k)
    F, names = loop_matrix(runtime_model, spec, 1000.0)
    step = step_function(runtime_model, spec.mode, 50)
    order = list(runtime_model.controller_state_names)
    w0 = np.concatenate([spec.initial_state(runtime_model, np.zeros(4)), np.zeros(4)])
    conv = runtime_model.conventions
    index = {n: conv.sizes["controller_state"] + j for j, n in enumerate(conv.plant_state_names)}
    index.update({n: order.index(n) for n in order})
    cols = [index[n] for n in names]
    J = np.zeros((len(cols), len(cols)))
    h = 1e-7
    for a, c in enumerate(cols):
        dw = np.zeros(conv.loop_state_size)
        dw[c] = h
        plus = np.array(step(w0 + dw, spec.gains, spec.nominal, spec.nominal, 1e-3, np.inf)[0]).ravel()
        minus = np.array(step(w0 - dw, spec.gains, spec.nominal, spec.nominal, 1e-3, np.inf)[0]).ravel()
        J[:, a] = (plus - minus)[cols] / (2 * h)
    np.testing.assert_allclose(F, J, rtol=1e-5, atol=1e-6)


def test_design_is_stable_and_the_paper_loops_are_not(runtime_model, d1k):
    assert d1k.loop_spectral_radius < 1.0
    assert d1k.loop_states == ["theta", "theta_d", "phi", "phi_d", "xhat_theta", "theta1hat_theta", "xhat_phi",
                               "theta1hat_phi"]
    assert 1 - d1k.omega_e * 1e-3 > 0.5                                    # well inside the Euler disc
    for mode in ("bs_sf", "bs_est", "lq_est"):
        F, _ = loop_matrix(runtime_model, paper_controller(runtime_model, mode), 1000.0)
        assert spectral_radius(F) > 1.0, mode


def test_backstepping_structure_has_a_double_zero_for_any_gains(runtime_model):
    """Why backstepping is not designed: for every gain set with lambda_1 > 0 the continuous linearised loop
    has two eigenvalues at 0 (docs/design.md): the equilibria and the conserved momentum of eq. (2)."""
    rng = np.random.default_rng(3)
    base = paper_controller(runtime_model, "bs_sf")
    _, jac = joint_rhs(runtime_model, "bs_sf")
    for _ in range(5):
        gains = list(base.gains)
        for name, value in zip(("c_1", "c_2", "lambda_1", "gamma_2"), np.exp(rng.uniform(-1, 4, 4))):
            gains[runtime_model.conventions.gain_index(name)] = value
        for j, value in zip(runtime_model.conventions.group_indices("wheel"), rng.normal(0, 3, 3)):
            gains[j] = value
        spec = replace(base, gains=tuple(gains))
        w0 = np.concatenate([spec.initial_state(runtime_model, np.zeros(4)), np.zeros(4)])
        J = np.array(jac(w0, spec.gains, spec.nominal, spec.nominal))
        keep = [j for j in range(J.shape[0]) if np.any(J[j] != 0.0)]
        J = J[np.ix_(keep, keep)]
        # A zero eigenvalue that is not simple: J is singular and its left and right null vectors are
        # orthogonal (for a simple eigenvalue they never are). Its eigenvalues then split to ~sqrt(eps).
        U, S, Vt = np.linalg.svd(J)
        assert S[-1] < 1e-12 * S[0] and S[-2] > 1e-6 * S[0]
        assert abs(U[:, -1] @ Vt[-1]) < 1e-9
        # Where the pair lives: the equilibria (right null vector) move only (phi_int, Gammahat), which the
        # plant does not see, and the conserved quantity (left null vector) is psi = M2(0) theta' + M0(0) phi'
        # + m g l x_1 of eq. (2): a start with psi != 0 drifts along the equilibria, not in the plant.
        names = [(list(runtime_model.controller_state_names) + list(runtime_model.conventions.plant_state_names))[j]
                 for j in keep]
        drift = dict(zip(names, Vt[-1]))
        assert max(abs(drift[n]) for n in ("theta", "theta_d", "phi", "phi_d", "x_1")) < 1e-9
        assert np.hypot(drift["phi_int"], drift["Gammahat"]) == pytest.approx(1.0) and abs(drift["Gammahat"]) > 0.1
        psi = dict(zip(names, U[:, -1] / U[names.index("x_1"), -1]))
        assert max(abs(psi[n]) for n in ("theta", "phi", "phi_int", "Gammahat")) < 1e-9
        assert psi["theta_d"] > 0 and psi["phi_d"] > 0


def test_backstepping_can_balance_while_its_controller_states_drift(runtime_model):
    """docs/design.md, precisely: the double zero does not keep the robot from balancing. With the gains
    the corrected search (design_report --search, both z = 1 eigenvalues removed) found, every other
    eigenvalue of the sampled loop lies inside the unit circle; from a start with psi != 0 (a tilt rate) the
    plant settles, x_1 tends to psi/(m g l) and Gammahat, phi_int drift linearly forever."""
    base = paper_controller(runtime_model, "bs_sf")
    names = runtime_model.gain_names
    gains = list(base.gains)
    found = {"c_1": 2684.3, "c_2": 0.48995, "lambda_1": 0.48131, "gamma_2": 1.0257,
             "q_1": 0.80216, "q_2": 2.9503, "q_3": 0.050796}
    for name, value in found.items():
        gains[names.index(name)] = value
    spec = replace(base, gains=tuple(gains))
    F, states = loop_matrix(runtime_model, spec, 1000.0)
    ev = np.abs(np.linalg.eigvals(F))
    pair = np.argsort(np.abs(np.linalg.eigvals(F) - 1.0))[:2]
    assert np.max(np.delete(ev, pair)) < 0.99999
    w = np.zeros(len(states))
    w[states.index("theta_d")] = 0.01                                     # a small tilt rate: psi != 0
    n = 200_000                                                           # 200 s
    w_end = np.linalg.matrix_power(F, n) @ w
    w_more = np.linalg.matrix_power(F, n // 2) @ w_end                    # 100 s later
    for name in ("theta", "theta_d", "phi_d"):
        assert abs(w_end[states.index(name)]) < 1e-6, name               # the plant has settled
    x_1, later = w_end[states.index("x_1")], w_more[states.index("x_1")]
    assert x_1 > 1e-4 and later == pytest.approx(x_1, rel=1e-6)           # x_1 -> psi/(m g l), not 0
    j = states.index("Gammahat")                                         # Gammahat' = gamma_2 lambda_1 x_1 != 0
    assert (w_more[j] - w_end[j]) / 100.0 == pytest.approx(found["gamma_2"] * found["lambda_1"] * x_1, rel=1e-3)


def test_design_toml_is_a_parameter_file_and_records_its_provenance(tmp_path, d1k):
    path = tmp_path / "design.toml"
    path.write_text(design_toml(d1k))
    p = load_parameters(path)
    assert p.K == pytest.approx(d1k.K) and p.gains["output_feedback"]["k"] == d1k.k
    assert p.plant == load_parameters().plant
    raw = tomllib.loads(path.read_text())["design"]
    info = json.loads(json.dumps(design_json(d1k)))
    assert raw["rate_hz"] == 1000.0 and raw["loop_spectral_radius"] == info["loop_spectral_radius"] < 1
    assert raw["limits"]["u_max_a"] == 1.0 and "solve_discrete_are" in raw["rule"]


def test_cli_design(tmp_path, capsys):
    from enuvo_gen.cli import main
    assert main(["design", "--rate", "500", "--u-max", "2", "--out", str(tmp_path / "d.toml")]) == 0
    assert "spectral radius" in capsys.readouterr().out
    assert load_parameters(tmp_path / "d.toml").design["limits"]["u_max_a"] == 2.0
    assert main(["design", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["mode"] == "lq_est"
    foreign = tmp_path / "mine.toml"
    foreign.write_text("[plant]\n")
    assert main(["design", "--out", str(foreign)]) == 2             # never overwrite a file design did not write
    assert foreign.read_text() == "[plant]\n" and "not written by enuvo-gen" in capsys.readouterr().err
    assert main(["design", "--rate", "2000", "--out", str(tmp_path / "d.toml")]) == 0   # its own file: replaced
    assert load_parameters(tmp_path / "d.toml").design["rate_hz"] == 2000.0
    capsys.readouterr()
    for bad in (["--rate", "0"], ["--rate", "nan"], ["--u-max", "-1"], ["--theta-max", "inf"]):
        assert main(["design", *bad]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "must be" in err


def test_design_refuses_a_rate_it_cannot_stabilise(runtime_model):
    with pytest.raises(UnstableError, match="spectral radius"):
        design(rate=10.0, model=runtime_model)
    with pytest.raises(UsageError):
        DesignLimits(u_max=0.0)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["heavier_body", "2khz"])
def test_regenerated_design_balances(runtime_model, tmp_path, d1k, case):
    """Another plant (m +20 %) or another rate (2 kHz): design again, and the new gains balance from 5 and 10 deg
    (converged in the plant substep) where they differ from the 1 kHz paper-plant design."""
    params, rate = None, 1000.0
    if case == "heavier_body":
        text = open(PAPER_TOML).read().replace("value = 0.5392,", f"value = {0.5392 * 1.2!r},")
        params = tmp_path / "heavy.toml"
        params.write_text(text)
        assert load_parameters(params).plant["m"] == pytest.approx(0.5392 * 1.2)
    else:
        rate = 2000.0
    d = design(params, rate=rate, model=runtime_model)
    assert d.loop_spectral_radius < 1.0
    assert not np.allclose(d.K, d1k.K, rtol=1e-3)
    verdicts = converged_runs(runtime_model, _spec(runtime_model, d), rate, [5.0, 10.0])
    assert all(v.balanced and v.converged for v in verdicts), verdicts


def test_design_is_runtime_side_no_sympy():
    """design uses generated/ through the loader (and scipy): no SymPy, no derive/ (the one-way data flow)."""
    import subprocess
    import sys
    code = ("import sys\nfrom enuvo_gen.design.lqr import design, design_toml\nfrom enuvo_gen.design import verdict as design_check\n"
            "design_toml(design())\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('sympy', 'derive')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.slow
def test_settling_time_has_one_meaning(runtime_model, d1k):
    """design's Verdict, the exported README and simulate state the same settling time: the last entry of |theta|
    into sim.metrics' band, on the same run (issue 18: 2 % of 5 deg gave 2.24 s where simulate said 0.81 s)."""
    from enuvo_gen.design.verdict import DURATION_S, SUBSTEPS
    from enuvo_gen.sim.metrics import SETTLE_BAND, SETTLE_BAND_DEG, settling_time
    from enuvo_gen.sim.simulate import SimOptions, Simulator

    spec = _spec(runtime_model, d1k)
    verdict = converged_runs(runtime_model, spec, 1000.0, [5.0])[0]
    sim = Simulator(runtime_model, SimOptions(rate=1000.0, max_substep=1e-3 / SUBSTEPS * (1 + 1e-9)))
    run = sim.sampled_batch(spec, [[math.radians(5.0), 0.0, 0.0, 0.0]], DURATION_S)[0]
    theta = np.abs(run.plant("theta"))
    assert verdict.settling_time == settling_time(run.t, run.plant("theta"))
    after = run.t >= verdict.settling_time + 1e-3
    assert np.all(theta[after] <= SETTLE_BAND) and np.max(theta[run.t < verdict.settling_time - 1e-3][-5:]) > SETTLE_BAND
    root = Path(__file__).resolve().parent.parent       # the README's evidence rows are written by export/paper.py
    readme = (root / "enuvo_gen" / "export" / "paper.py").read_text() + (root / "templates" / "export" / "README.md.jinja").read_text()
    assert "settling time from 5 deg (theta stays within +-{c.settle_band_deg} deg" in readme
    assert "2 %" not in readme and repr(SETTLE_BAND_DEG) == "0.5"
