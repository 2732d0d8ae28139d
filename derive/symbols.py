"""The paper's symbols, named as printed, and the plain Symbols the frozen model is written in."""
from typing import Any

import sympy as sp

from .parameters import PLANT_TABLE

__all__ = [
    "t", "m", "M", "J_p", "J_t", "J_m", "l", "r_t", "c", "i", "a", "g",
    "PLANT_PARAMETERS", "theta_t", "phi_t",
    "theta", "theta_d", "theta_dd", "phi", "phi_d", "phi_dd", "u", "u_0",
    "STATE", "to_plain",
]

# The time symbol and the coordinates are exactly sympy.physics.mechanics' dynamicsymbols._t and
# dynamicsymbols("theta") (tests/test_derive_lagrange.py checks it), written out so that importing
# the model does not import sympy.physics (a quarter of a second per command).
t = sp.Symbol("t")

# Plant parameters of Section 2, made from the parameter table (derive/parameters.py: units, ranges and
# meanings): a "positive" entry is a positive Symbol, a "nonnegative" one (the friction c) nonnegative.
_PLANT = {e.key: sp.Symbol(e.key, **{e.range: True}) for e in PLANT_TABLE}
m, M, J_p, J_t, J_m, l, r_t = (_PLANT[k] for k in ("m", "M", "J_p", "J_t", "J_m", "l", "r_t"))
c, i, a, g = (_PLANT[k] for k in ("c", "i", "a", "g"))

#: The order of the plant parameter vector ``p`` everywhere (CasADi inputs, C arrays): the table's.
PLANT_PARAMETERS = tuple(_PLANT.values())

# Generalised coordinates as functions of time (for the derivation only).
theta_t = sp.Function("theta")(t)   # body angle from the vertical [rad]
phi_t = sp.Function("phi")(t)       # wheel angle relative to the body [rad]

# Plain symbols at the model boundary (lambdify/cse cannot take Derivative arguments).
theta, theta_d, theta_dd, phi, phi_d, phi_dd = sp.symbols("theta theta_d theta_dd phi phi_d phi_dd", real=True)
u = sp.Symbol("u", real=True)        # motor current [A]
u_0 = sp.Symbol("u_0", real=True)    # input after the friction-cancelling change of Section 2

#: State ordering of the plant ODE and of the linearisation: x = (theta, theta', phi, phi').
STATE = (theta, theta_d, phi, phi_d)


def to_plain(expr: Any) -> Any:
    """Replace theta(t), phi(t) and their first two derivatives by plain Symbols."""
    subs = {
        theta_t.diff(t, 2): theta_dd, phi_t.diff(t, 2): phi_dd,
        theta_t.diff(t): theta_d, phi_t.diff(t): phi_d,
        theta_t: theta, phi_t: phi,
    }
    # Highest derivatives first, so theta(t) inside a Derivative is not replaced early.
    out = expr
    for old in (theta_t.diff(t, 2), phi_t.diff(t, 2), theta_t.diff(t), phi_t.diff(t), theta_t, phi_t):
        out = out.subs(old, subs[old])
    return out
