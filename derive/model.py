"""The frozen boundary object: every derived expression in plain Symbols, built once."""
from dataclasses import dataclass
from functools import lru_cache

import sympy as sp

from .controller import CONTROLLER_STATE, GAINS, MEASUREMENT, MODES, ControllerLaw
from .lagrangian import MotionEquations
from .linearization import Linearization, PlantODE
from .reduced import ReducedForm, WheelGain
from .symbols import PLANT_PARAMETERS, STATE, u

__all__ = ["Model", "Derivation", "derivation", "build_model", "parameter_names"]


def parameter_names():
    """Names of the plant parameters in vector order (also the parameter-file keys)."""
    return tuple(s.name for s in PLANT_PARAMETERS)


@dataclass(frozen=True)
class Model:
    """Derived e-nuvo-wheel model; matrices are immutable SymPy matrices."""

    parameters: tuple
    state: tuple
    input: sp.Symbol
    M0: sp.Expr
    M1: sp.Expr
    M2: sp.Expr
    M3: sp.Expr
    M4: sp.Expr
    mass_matrix: sp.ImmutableMatrix
    forcing: sp.ImmutableMatrix
    xdot: sp.ImmutableMatrix
    A: sp.Expr
    B: sp.Expr
    C: sp.Expr
    g: sp.Expr
    h: sp.Expr
    Gamma: sp.Expr
    delta: sp.Expr
    A_lin: sp.ImmutableMatrix
    B_lin: sp.ImmutableMatrix
    controller_state: tuple
    measurement: tuple
    gains: tuple
    controller_u: dict       # mode -> expression
    controller_rate: dict    # mode -> ImmutableMatrix (10x1)


@dataclass(frozen=True)
class Derivation:
    """The derivation's steps, each caching what it computes; shared by the model and the checks."""

    motion: MotionEquations
    reduced: ReducedForm
    wheel: WheelGain
    ode: PlantODE
    lin: Linearization


@lru_cache(maxsize=1)
def derivation():
    """One set of derivation steps per process, so verify and codegen do not derive twice."""
    motion = MotionEquations()
    reduced = ReducedForm(motion)
    ode = PlantODE(motion)
    return Derivation(motion, reduced, WheelGain(reduced), ode, Linearization(ode))


@lru_cache(maxsize=1)
def build_model():
    """Derive everything once (a few seconds) and freeze it."""
    steps = derivation()
    motion, reduced, ode, lin = steps.motion, steps.reduced, steps.ode, steps.lin
    laws = {mode: ControllerLaw(mode) for mode in MODES}
    return Model(
        parameters=PLANT_PARAMETERS, state=STATE, input=u,
        M0=motion.M0, M1=motion.M1, M2=motion.M2, M3=motion.M3, M4=motion.M4,
        mass_matrix=sp.ImmutableMatrix(motion.mass_matrix),
        forcing=sp.ImmutableMatrix(motion.forcing),
        xdot=sp.ImmutableMatrix(ode.rhs),
        A=reduced.A, B=reduced.B, C=reduced.C, g=reduced.g, h=reduced.h, Gamma=reduced.Gamma,
        delta=steps.wheel.delta,
        A_lin=sp.ImmutableMatrix(lin.A_lin), B_lin=sp.ImmutableMatrix(lin.B_lin),
        controller_state=CONTROLLER_STATE, measurement=MEASUREMENT, gains=GAINS,
        controller_u={mode: law.u for mode, law in laws.items()},
        controller_rate={mode: sp.ImmutableMatrix(law.state_rate) for mode, law in laws.items()},
    )
