"""One validated specification per generated function: ordered named inputs, named outputs.

Both emitters (CasADi and C) read these specs, so a function has the same name, argument order and
meaning everywhere. Each input is a named vector of SymPy Symbols; each output a named matrix of
expressions, stored column-major when flattened.
"""
from __future__ import annotations

import keyword
import re
from dataclasses import dataclass
from typing import Any, Sequence

import sympy as sp

from enuvo_gen.derive.model import FloorModel, Model, build_floor_model

from ..errors import SpecError

__all__ = ["Port", "FunctionSpec", "SpecError", "build_specs", "build_floor_specs"]

_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if "
    "inline int long register restrict return short signed sizeof static struct switch typedef "
    "union unsigned void volatile while".split())


def _check_identifier(name: str, what: str) -> None:
    if not _IDENTIFIER.match(name) or name in _C_KEYWORDS or keyword.iskeyword(name):
        raise SpecError(f"{what} {name!r} is not a usable C/Python identifier")


@dataclass(frozen=True)
class Port:
    """A named input (tuple of Symbols) or output (ImmutableMatrix of expressions)."""

    name: str
    value: Any          # tuple of Symbols (input) or an ImmutableMatrix (output)
    doc: str = ""

    @property
    def shape(self) -> tuple[int, int]:
        if isinstance(self.value, tuple):
            return (len(self.value), 1)
        return tuple(self.value.shape)

    @property
    def size(self) -> int:
        r, c = self.shape
        return r * c

    def flat(self) -> list[Any]:
        """Entries column-major (CasADi's and Fortran's order)."""
        if isinstance(self.value, tuple):
            return list(self.value)
        return [self.value[r, c] for c in range(self.value.shape[1]) for r in range(self.value.shape[0])]


@dataclass(frozen=True)
class FunctionSpec:
    """A function to emit; the constructor checks it can be emitted."""

    name: str
    inputs: tuple[Port, ...]
    outputs: tuple[Port, ...]
    doc: str
    equations: str = ""   # the paper's equation numbers this function implements

    def __post_init__(self) -> None:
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


def _matrix(rows: Sequence[Any]) -> sp.ImmutableMatrix:
    return sp.ImmutableMatrix(rows)


def _scalar(model: Model, name: str) -> Port:
    """A by-value scalar input named after (and holding) the model's symbol ``name``."""
    return Port(name, (model.symbol(name),))


def build_specs(model: Model) -> tuple[FunctionSpec, ...]:
    """The functions enuvo-gen emits, in a fixed order (their order in every generated file).

    Everything comes from the :class:`~derive.model.Model`: its expressions and its orders. The
    pieces of the controller laws (update laws, differentiator, LQ law) are not emitted alone:
    the ``controller_<mode>`` functions are the interface (docs/architecture.md).
    """
    p = Port("p", model.parameters, "plant parameters " + ", ".join(s.name for s in model.parameters))
    x = Port("x", model.state, "state theta [rad], theta' [rad/s], phi [rad], phi' [rad/s]")
    u = Port("u", (model.input,), "motor current [A]")
    s = Port("s", model.controller_state, "controller state " + ", ".join(v.name for v in model.controller_state))
    y = Port("y", model.measurement, "measurement theta, phi [rad], theta', phi' [rad/s] (rates used in bs_sf only)")
    gains = Port("gains", model.gains, "controller gains " + ", ".join(v.name for v in model.gains))
    theta, theta_d = _scalar(model, "theta"), _scalar(model, "theta_d")

    specs = [
        FunctionSpec("plant_ode", (x, u, p), (Port("xdot", _matrix(model.xdot)),),
                     "Nonlinear plant x' = f(x, u, p) from the full 2x2 mass matrix", "(1), (2)"),
        FunctionSpec("mass_matrix", (x, p), (Port("Mq", model.mass_matrix),),
                     "Mass matrix [[M2, M0], [M0, M1]] (rows theta, phi)", "(1), (2)"),
        FunctionSpec("reduced", (theta, theta_d, p),
                     (Port("g", _matrix([model.g])), Port("h", _matrix([model.h])),
                      Port("Gamma", _matrix([model.Gamma]))),
                     "Reduced form g(theta) theta'' = u0 - h(theta, theta')", "Section 2"),
        FunctionSpec("wheel_gain", (p,), (Port("delta", _matrix([model.delta])),),
                     "Wheel gain delta of phi'' ~ delta u0 at the upright", "(10)"),
        FunctionSpec("linearization", (p,), (Port("A", model.A_lin), Port("B", model.B_lin)),
                     "x' ~ A x + B u at the upright (x = theta, theta', phi, phi')", "Section 2"),
        FunctionSpec("backstepping_u0", (theta, theta_d, _scalar(model, "x_1"), gains, p),
                     (Port("u0", _matrix([model.u0_known])),),
                     "Backstepping input (9) with the true g, Gamma (theta_ref = 0)", "(9)"),
        FunctionSpec("wheel_term",
                     (_scalar(model, "phi"), _scalar(model, "phi_d"), _scalar(model, "phi_int"),
                      Port("q", model.gain_groups["wheel"]), _scalar(model, "c"), _scalar(model, "a")),
                     (Port("u_w", _matrix([model.u_wheel])),),
                     "Wheel term (c/a) phi' + q1 phi + q2 phi' + q3 int(phi)", "Section 4"),
    ]
    drive = model.voltage_drive
    d = Port("drive", drive.parameters, "voltage-mode driver i [1], R_m [ohm], k_e [V s/rad], V_s [V]")
    phi_d = _scalar(model, "phi_d")
    specs += [
        FunctionSpec("motor_window", (phi_d, d),
                     (Port("u_low", _matrix([drive.current_low]), "current at -V_s [A]"),
                      Port("u_high", _matrix([drive.current_high]), "current at +V_s [A]")),
                     "Voltage-mode driver (beyond the paper): the current window (-+V_s - k_e i phi')/R_m", "beyond the paper: derive/motor.py"),
        FunctionSpec("motor_voltage", (Port("u", (model.input,), "motor current [A]"), phi_d, d),
                     (Port("V", _matrix([drive.voltage]), "terminal voltage [V]"),
                      Port("duty", _matrix([drive.duty]), "PWM duty V/V_s [1]")),
                     "Voltage-mode driver (beyond the paper): V = R_m u + k_e i phi', duty = V/V_s", "beyond the paper: derive/motor.py"),
        FunctionSpec("motor_current", (Port("V", (drive.voltage_symbol,), "terminal voltage [V]"), phi_d, d),
                     (Port("u_motor", _matrix([drive.current]), "motor current [A]"),),
                     "Voltage-mode driver (beyond the paper): the current u = (V - k_e i phi')/R_m", "beyond the paper: derive/motor.py"),
    ]
    for mode in model.mode_enum:
        specs.append(FunctionSpec(
            f"controller_{mode}", (s, y, gains, p),
            (Port("u", _matrix([model.controller_u[mode]]), "motor current [A]"),
             Port("sdot", model.controller_rate[mode], "controller state rate, order of s")),
            f"Controller {mode}: current u and controller-state rate s' (forward Euler: s+ = s + dt s')",
            model.mode(mode).equations))
    return tuple(specs)


def build_floor_specs(floor: FloorModel | None = None) -> tuple[FunctionSpec, ...]:
    """Beyond the paper: the real-floor plant's functions (derive/floor.py, docs/floor.md), apart from
    :func:`build_specs` so that the paper's generated files and their order stay as they are (``floor``:
    the derived :class:`~derive.model.FloorModel`, by default derived here, about 3 s)."""
    floor = build_floor_model() if floor is None else floor
    p = Port("p", floor.parameters, "plant parameters " + ", ".join(s.name for s in floor.parameters))
    p_floor = Port("p_floor", floor.floor_parameters,
                   "floor alpha [rad] (slope), beta [rad] (centre-of-gravity offset), tau_c [N m] (Coulomb "
                   "friction), omega_c [rad/s] (its smoothing)")
    x = Port("x", floor.state, "state theta [rad], theta' [rad/s], phi [rad], phi' [rad/s]")
    u = Port("u", (floor.input,), "motor current [A]")
    qdd = Port("qdd", floor.accelerations, "accelerations theta'' [rad/s^2], phi'' [rad/s^2] (the plant's, from "
               "floor_plant_ode)")
    imu = Port("imu", floor.imu_parameters, "accelerometer mount h_a [m] (along the body axis), e_a [m] (across "
               "it), biases b_ax, b_ay [m/s^2]")
    return (FunctionSpec("floor_plant_ode", (x, u, p, p_floor), (Port("xdot", _matrix(floor.xdot)),),
                         "Real-floor plant (beyond the paper): x' = f(x, u, p, p_floor) on a slope, with an offset "
                         "centre of gravity and smoothed Coulomb friction", "beyond the paper: derive/floor.py"),
            FunctionSpec("floor_accelerometer", (x, qdd, p, p_floor, imu),
                         (Port("y_a", _matrix(floor.accelerometer)),),
                         "Accelerometer on the body (beyond the paper): the specific force at the mount point in "
                         "body axes (x across, y along the body axis) plus the biases [m/s^2]",
                         "beyond the paper: derive/floor_imu.py"))
