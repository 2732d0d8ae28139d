"""The peer of a cold ``enuvo-gen generate``: PyDy derives the same wheel-pendulum and builds its Cython ODE.

The same plant as derive/lagrangian.py (wheel rolling without slipping, body angle theta, wheel angle phi
relative to the body, rotor at theta' + i phi', torque a u - c phi' on phi), derived with
sympy.physics.mechanics' LagrangesMethod, then PyDy's ``generate_ode_function(generator="cython")``
writes, compiles and imports the C extension of the right-hand side in a temporary folder (what a PyDy user
runs before simulating). Run as a whole process (bench/bench_generate.py times it); it prints one number,
x' at a test point, as proof the extension was built and runs.

Needs: pip install pydy cython setuptools (bench only; not a dependency of enuvo-gen).
"""
import sys
import tempfile

import numpy as np
import sympy as sp
from pydy.codegen.ode_function_generators import generate_ode_function
from sympy.physics.mechanics import LagrangesMethod, dynamicsymbols


def equations() -> tuple:
    m, M, J_p, J_t, J_m, l, r_t, c, i, a, g = sp.symbols("m M J_p J_t J_m l r_t c i a g", positive=True)
    u = dynamicsymbols("u")
    theta, phi = dynamicsymbols("theta phi")
    theta_d, phi_d = theta.diff(), phi.diff()
    x_d = r_t * (theta_d + phi_d)
    T = (M * x_d**2 / 2 + J_t * (theta_d + phi_d) ** 2 / 2
         + m * ((x_d + l * sp.cos(theta) * theta_d) ** 2 + (l * sp.sin(theta) * theta_d) ** 2) / 2
         + J_p * theta_d**2 / 2 + J_m * (theta_d + i * phi_d) ** 2 / 2)
    V = m * g * l * sp.cos(theta)
    lm = LagrangesMethod(T - V, [theta, phi], hol_coneqs=None)
    lm.form_lagranges_equations()
    return lm, (m, M, J_p, J_t, J_m, l, r_t, c, i, a, g), u


def main() -> int:
    lm, constants, u = equations()
    theta, phi = lm.q
    a, c = constants[9], constants[7]
    # Generalised forces: Q = (0, a u - c phi') (LagrangesMethod takes them as the forcing's extra term).
    forcing = lm.forcing_full + sp.Matrix([0, 0, 0, a * u - c * phi.diff()])
    # The speeds as their own functions of time (PyDy prints no Derivative).
    speeds = sp.Matrix(dynamicsymbols("w_theta w_phi"))
    as_speeds = dict(zip(lm.q.diff(), speeds))
    mass, forcing = lm.mass_matrix_full.xreplace(as_speeds), forcing.xreplace(as_speeds)
    with tempfile.TemporaryDirectory() as tmp:
        rhs = generate_ode_function(forcing, lm.q, speeds, constants, mass_matrix=mass,
                                    specifieds=[u], generator="cython", tmp_dir=tmp)
        p = np.array([0.5392, 0.0476, 0.0043, 5e-6, 1e-7, 0.0477, 0.0225, 1e-4, 30.0, 0.05, 9.81])
        x = np.array([0.1, 0.0, 0.0, 0.0])
        print(rhs(x, 0.0, np.array([0.1]), p))
    return 0


if __name__ == "__main__":
    sys.exit(main())
