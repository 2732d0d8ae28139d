"""derive --json against independent numerics: finite-difference energies, numeric Jacobian."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from enuvo_gen.params import load_parameters

#: The shipped paper.toml's plant parameters by name (the numerics below use nothing else of it).
P = load_parameters().plant


@pytest.fixture(scope="module")
def numbers():
    r = subprocess.run([sys.executable, "-m", "enuvo_gen", "derive", "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def kinetic_energy(q, qd, h=1e-6):
    """T from the geometry alone: point positions differentiated numerically along q + s qd."""
    def positions(s):
        th, ph = q + s * qd
        x = P["r_t"] * (th + ph)
        return np.array([x, 0.0]), np.array([x + P["l"] * np.sin(th), P["l"] * np.cos(th)])
    (a0, b0), (a1, b1) = positions(-h), positions(h)
    v_axle, v_com = (a1 - a0) / (2 * h), (b1 - b0) / (2 * h)
    th_d, ph_d = qd
    return (0.5 * P["M"] * v_axle @ v_axle + 0.5 * P["J_t"] * (th_d + ph_d) ** 2
            + 0.5 * P["m"] * v_com @ v_com + 0.5 * P["J_p"] * th_d ** 2
            + 0.5 * P["J_m"] * (th_d + P["i"] * ph_d) ** 2)


def test_mass_matrix_entries_are_the_hessian_of_T(numbers):
    q = np.zeros(2)
    H = np.zeros((2, 2))
    e = np.eye(2)
    for r in range(2):
        for k in range(2):
            # T is quadratic in the rates: the polarisation identity gives the Hessian exactly.
            H[r, k] = (kinetic_energy(q, e[r] + e[k]) - kinetic_energy(q, e[r]) - kinetic_energy(q, e[k]))
    np.testing.assert_allclose(H[0, 0], numbers["M2_0"], rtol=1e-7)
    np.testing.assert_allclose(H[0, 1], numbers["M0_0"], rtol=1e-7)
    np.testing.assert_allclose(H[1, 1], numbers["M1"], rtol=1e-7)


def test_g0_and_delta_from_the_mass_matrix(numbers):
    M0, M1, M2 = numbers["M0_0"], numbers["M1"], numbers["M2_0"]
    assert numbers["g_0"] == pytest.approx((M0 - M1 * M2 / M0) / P["a"], rel=1e-12)
    assert numbers["g_0"] < 0
    Minv = np.linalg.inv([[M2, M0], [M0, M1]])
    assert numbers["delta"] == pytest.approx(Minv[1, 1] * P["a"], rel=1e-10)
    assert numbers["delta"] > 0


def _xdot(x, u):
    """Plant ODE from Lagrange's equations written out numerically (no SymPy)."""
    th, thd, ph, phd = x
    m, l, rt = P["m"], P["l"], P["r_t"]
    M0 = (P["M"] + m) * rt**2 + m * l * rt * np.cos(th) + P["J_t"] + P["i"] * P["J_m"]
    M1 = (P["M"] + m) * rt**2 + P["J_t"] + P["i"] ** 2 * P["J_m"]
    M2 = (P["M"] + m) * rt**2 + 2 * m * l * rt * np.cos(th) + m * l**2 + P["J_p"] + P["J_t"] + P["J_m"]
    M3, M4 = m * l * rt * np.sin(th), m * P["g"] * l * np.sin(th)
    acc = np.linalg.solve([[M2, M0], [M0, M1]], [M3 * thd**2 + M4, P["a"] * u - P["c"] * phd + M3 * thd**2])
    return np.array([thd, acc[0], phd, acc[1]])


def test_linearisation_matches_numeric_jacobian(numbers):
    h = 1e-6
    J = np.column_stack([(_xdot(h * e, 0) - _xdot(-h * e, 0)) / (2 * h) for e in np.eye(4)])
    Bn = (_xdot(np.zeros(4), h) - _xdot(np.zeros(4), -h)) / (2 * h)
    np.testing.assert_allclose(numbers["A_lin"], J, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(numbers["B_lin"], Bn, rtol=1e-6, atol=1e-9)


def test_eigenvalues_and_controllability(numbers):
    eig = sorted(np.linalg.eigvals(np.array(numbers["A_lin"])).real)
    np.testing.assert_allclose(sorted(re for re, _ in numbers["eigenvalues"]), eig, rtol=1e-9, atol=1e-12)
    assert max(eig) > 0          # the upright is unstable
    assert numbers["controllable"] is True


def test_paper_lq_gain_stabilises_with_documented_convention(numbers, paper_params):
    assert max(re for re, _ in numbers["lq_closed_loop_eigenvalues"]) < 0
    A, B = np.array(numbers["A_lin"]), np.array(numbers["B_lin"])[:, None]
    config = json.loads((Path(__file__).resolve().parent.parent / "generated" / "controller_config.json").read_text())
    z_to_x = [config["lq_state_names"].index(n) for n in config["plant_state_names"]]
    K_x = np.array(paper_params.K)[z_to_x][None, :]
    assert max(np.linalg.eigvals(A + B @ K_x).real) < 0   # u = +Kz stabilises (independent of derive)
    assert max(np.linalg.eigvals(A - B @ K_x).real) > 0   # u = -Kz fails


def test_paper_toml_is_the_print_and_orders_agree(derived_model):
    """paper.toml holds the numbers derive/paper.py quotes, and its key order is the model's p."""
    from enuvo_gen.derive.paper import PRINTED_K, PRINTED_PLANT

    params = load_parameters()
    assert [r.key for r in load_parameters().table.plant] == [s.name for s in derived_model.parameters]
    assert {s.name: v for s, v in PRINTED_PLANT.items()} == params.plant
    assert tuple(PRINTED_K) == params.K


def test_json_keys_are_the_documented_ones(numbers):
    """Every key derive --json prints is in NUMBER_KEYS and in the README's key table."""
    from enuvo_gen.numbers import NUMBER_KEYS
    assert tuple(numbers) == NUMBER_KEYS
    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    table = readme.split("### `derive --json` keys", 1)[1].split("###", 1)[0]
    for key in NUMBER_KEYS:
        assert f"`{key}`" in table, f"{key} is not documented in the README"
