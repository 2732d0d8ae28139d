"""One validated specification per generated function: ordered named inputs, named outputs.

Both emitters (CasADi and C) read these specs, so a function has the same name, argument order and
meaning everywhere. Each input is a named vector of SymPy Symbols; each output a named matrix of
expressions, stored column-major when flattened.
"""
import keyword
import re
from dataclasses import dataclass

import sympy as sp

__all__ = ["Port", "FunctionSpec", "SpecError", "build_specs"]

_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if "
    "inline int long register restrict return short signed sizeof static struct switch typedef "
    "union unsigned void volatile while".split())


class SpecError(ValueError):
    """A function spec that cannot be emitted (bad name, unbound symbol, duplicate input)."""


def _check_identifier(name, what):
    if not _IDENTIFIER.match(name) or name in _C_KEYWORDS or keyword.iskeyword(name):
        raise SpecError(f"{what} {name!r} is not a usable C/Python identifier")


@dataclass(frozen=True)
class Port:
    """A named input (tuple of Symbols) or output (ImmutableMatrix of expressions)."""

    name: str
    value: object
    doc: str = ""

    @property
    def shape(self):
        if isinstance(self.value, tuple):
            return (len(self.value), 1)
        return tuple(self.value.shape)

    @property
    def size(self):
        r, c = self.shape
        return r * c

    def flat(self):
        """Entries column-major (CasADi's and Fortran's order)."""
        if isinstance(self.value, tuple):
            return list(self.value)
        return [self.value[r, c] for c in range(self.value.shape[1]) for r in range(self.value.shape[0])]


@dataclass(frozen=True)
class FunctionSpec:
    """A function to emit; the constructor checks it can be emitted."""

    name: str
    inputs: tuple
    outputs: tuple
    doc: str
    equations: str = ""   # the paper's equation numbers this function implements

    def __post_init__(self):
        _check_identifier(self.name, "function name")
        bound = set()
        for port in self.inputs:
            _check_identifier(port.name, f"input of {self.name}")
            for s in port.flat():
                if not isinstance(s, sp.Symbol):
                    raise SpecError(f"{self.name}.{port.name}: inputs must be Symbols, got {s}")
                if s in bound:
                    raise SpecError(f"{self.name}: symbol {s} appears in two inputs")
                bound.add(s)
        names = [p.name for p in self.inputs + self.outputs]
        if len(set(names)) != len(names):
            raise SpecError(f"{self.name}: duplicate port names {names}")
        for port in self.outputs:
            _check_identifier(port.name, f"output of {self.name}")
            for e in port.flat():
                free = sp.sympify(e).free_symbols - bound
                if free:
                    raise SpecError(f"{self.name}.{port.name} depends on {sorted(map(str, free))}, "
                                    f"which no input provides")

    def symbol_table(self):
        """Map each input Symbol to (input index, position in that input)."""
        return {s: (k, j) for k, port in enumerate(self.inputs) for j, s in enumerate(port.flat())}


def _matrix(rows):
    return sp.ImmutableMatrix(rows)


def build_specs(model):
    """The functions enuvo-gen emits, in a fixed order (their order in every generated file)."""
    from derive.backstepping import (Gamma_hat, K_1, K_2, K_3, K_4, WheelTerm, gamma_2, gamma_3,
                                     phi_int, q_1, q_2, q_3, x_1)
    from derive.differentiator import Differentiator, eps_hat, gamma, k, theta1_hat, x_hat, x_meas
    from derive.symbols import a, c, phi, phi_d, theta, theta_d

    p = Port("p", model.parameters, "plant parameters " + ", ".join(s.name for s in model.parameters))
    x = Port("x", model.state, "state theta [rad], theta' [rad/s], phi [rad], phi' [rad/s]")
    u = Port("u", (model.input,), "motor current [A]")
    s = Port("s", model.controller_state, "controller state " + ", ".join(v.name for v in model.controller_state))
    y = Port("y", model.measurement, "measurement theta, phi [rad], theta', phi' [rad/s] (rates used in bs_sf only)")
    gains = Port("gains", model.gains, "controller gains " + ", ".join(v.name for v in model.gains))
    e2, xi = sp.symbols("e_2 xi", real=True)
    # The update laws of Section 3.2 written in e2 and xi (their arguments in the controller).
    g_hat_rate = gamma_3 * e2 * (xi + Gamma_hat)
    Gamma_hat_rate = gamma_2 * e2

    specs = [
        FunctionSpec("plant_ode", (x, u, p), (Port("xdot", _matrix(model.xdot)),),
                     "Nonlinear plant x' = f(x, u, p) from the full 2x2 mass matrix", "(1), (2)"),
        FunctionSpec("mass_matrix", (x, p), (Port("Mq", model.mass_matrix),),
                     "Mass matrix [[M2, M0], [M0, M1]] (rows theta, phi)", "(1), (2)"),
        FunctionSpec("reduced", (Port("theta", (theta,)), Port("theta_d", (theta_d,)), p),
                     (Port("g", _matrix([model.g])), Port("h", _matrix([model.h])),
                      Port("Gamma", _matrix([model.Gamma]))),
                     "Reduced form g(theta) theta'' = u0 - h(theta, theta')", "Section 2"),
        FunctionSpec("wheel_gain", (p,), (Port("delta", _matrix([model.delta])),),
                     "Wheel gain delta of phi'' ~ delta u0 at the upright", "(10)"),
        FunctionSpec("linearization", (p,), (Port("A", model.A_lin), Port("B", model.B_lin)),
                     "x' ~ A x + B u at the upright (x = theta, theta', phi, phi')", "Section 2"),
        FunctionSpec("backstepping_u0",
                     (Port("theta", (theta,)), Port("theta_d", (theta_d,)), Port("x_1", (x_1,)),
                      gains, p),
                     (Port("u0", _matrix([_known_model_u0(model)])),),
                     "Backstepping input (9) with the true g, Gamma (theta_ref = 0)", "(9)"),
        FunctionSpec("adaptive_update",
                     (Port("e_2", (e2,)), Port("xi", (xi,)), Port("Gammahat", (Gamma_hat,)),
                      Port("gamma_2", (gamma_2,)), Port("gamma_3", (gamma_3,))),
                     (Port("ghat_dot", _matrix([g_hat_rate])), Port("Gammahat_dot", _matrix([Gamma_hat_rate]))),
                     "Approximate update laws of Section 3.2", "Section 3.2"),
        FunctionSpec("wheel_term",
                     (Port("phi", (phi,)), Port("phi_d", (phi_d,)), Port("phi_int", (phi_int,)),
                      Port("q", (q_1, q_2, q_3)), Port("c", (c,)), Port("a", (a,))),
                     (Port("u_w", _matrix([WheelTerm().u_w])),),
                     "Wheel term (c/a) phi' + q1 phi + q2 phi' + q3 int(phi)", "Section 4"),
        FunctionSpec("differentiator_rhs",
                     (Port("xhat", (x_hat,)), Port("theta1hat", (theta1_hat,)), Port("epsilonhat", (eps_hat,)),
                      Port("x", (x_meas,)), Port("k", (k,)), Port("gamma", (gamma,))),
                     (Port("rates", _matrix(Differentiator().rhs)),),
                     "Non-model-based differentiator (14)-(15)", "(14), (15)"),
        FunctionSpec("lq_law", (Port("z", (theta, phi, theta_d, phi_d)), Port("K", (K_1, K_2, K_3, K_4))),
                     (Port("u", _matrix([K_1 * theta + K_2 * phi + K_3 * theta_d + K_4 * phi_d])),),
                     "LQ law u = K z, z = (theta, phi, theta', phi')", "Section 6.3"),
    ]
    for mode in sorted(model.controller_u):
        specs.append(FunctionSpec(
            f"controller_{mode}", (s, y, gains, p),
            (Port("u", _matrix([model.controller_u[mode]]), "motor current [A]"),
             Port("sdot", model.controller_rate[mode], "controller state rate, order of s")),
            f"Controller {mode}: current u and controller-state rate s' (forward Euler: s+ = s + dt s')",
            _CONTROLLER_EQUATIONS[mode]))
    return tuple(specs)


# The paper's equations each controller mode implements (comments of the generated C).
_CONTROLLER_EQUATIONS = {
    "bs_sf": "(6)-(9), Section 3.2 update laws, Section 4 wheel term",
    "bs_est": "(6)-(9), Section 3.2 update laws, Section 4 wheel term, differentiator (14)-(15)",
    "lq_est": "Section 6.3 LQ law, differentiator (14)-(15)",
}


def _known_model_u0(model):
    """(9) with g and Gamma of the derived model: u0 = g(theta) (xi + Gamma(theta, theta'))."""
    from derive.backstepping import Backstepping, theta_ref, theta_ref_d, theta_ref_dd
    base = Backstepping()
    xi = base.xi.subs({theta_ref: 0, theta_ref_d: 0, theta_ref_dd: 0})
    return model.g * (xi + model.Gamma)
