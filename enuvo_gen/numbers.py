"""Numbers of the derived model at a parameter file (the `derive --json` payload)."""
import math

import numpy as np
import sympy as sp

__all__ = ["load_checked", "model_numbers", "NUMBER_KEYS"]

#: Documented keys of `enuvo-gen derive --json` (README, "derive --json").
NUMBER_KEYS = ("M0_0", "M1", "M2_0", "A_0", "B_0", "C_theta_0", "g_0", "delta", "A_lin", "B_lin",
               "eigenvalues", "controllable", "lq_closed_loop_eigenvalues", "parameters")


def load_checked(params_path):
    """Validated parameters plus the derived model; also checks the mass matrix (ParameterError)."""
    from derive.model import build_model
    from derive.symbols import theta

    from .params import check_mass_matrix, load_parameters

    params = load_parameters(params_path)
    model = build_model()
    mass = sp.lambdify([theta, list(model.parameters)], model.mass_matrix, modules="numpy")
    check_mass_matrix(params, lambda th, p: mass(th, list(p)))
    return model, params


def _complex_list(values):
    return [[float(np.real(v)), float(np.imag(v))] for v in sorted(values, key=lambda z: (z.real, z.imag))]


def model_numbers(model, params):
    from derive.symbols import theta, theta_d

    values = dict(zip(model.parameters, params.plant_vector()))
    at0 = {theta: 0, theta_d: 0}

    def num(expr):
        return float(sp.sympify(expr).subs(at0).subs(values))

    A_lin = np.array(model.A_lin.subs(values), dtype=float)
    B_lin = np.array(model.B_lin.subs(values), dtype=float)
    ctrb = np.hstack([np.linalg.matrix_power(A_lin, k) @ B_lin for k in range(4)])
    K = np.array(params.K)
    K_x = K[[0, 2, 1, 3]]  # z = (theta, phi, theta', phi') -> x = (theta, theta', phi, phi')
    C_slope = float(sp.diff(model.C, theta).subs(at0).subs(values))
    out = {
        "M0_0": num(model.M0), "M1": num(model.M1), "M2_0": num(model.M2),
        "A_0": num(model.A), "B_0": num(model.B), "C_theta_0": C_slope,
        "g_0": num(model.g), "delta": num(model.delta),
        "A_lin": A_lin.tolist(), "B_lin": B_lin[:, 0].tolist(),
        "eigenvalues": _complex_list(np.linalg.eigvals(A_lin)),
        "controllable": bool(np.linalg.matrix_rank(ctrb, tol=1e-9 * np.abs(ctrb).max()) == 4),
        "lq_closed_loop_eigenvalues": _complex_list(np.linalg.eigvals(A_lin + B_lin @ K_x[None, :])),
        "parameters": dict(zip((s.name for s in model.parameters), params.plant_vector())),
    }
    for key in ("M0_0", "g_0", "delta"):
        if not math.isfinite(out[key]):
            raise ArithmeticError(f"{key} is not finite at these parameters")
    return out
