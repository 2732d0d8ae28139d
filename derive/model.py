"""The frozen boundary object: every derived expression and convention in plain Symbols, built once.

:class:`Model` is the only door from ``derive/`` to the rest of enuvo-gen (code generation, the
report, the numbers of ``derive --json``): consumers read its fields and never reach into the
derivation steps. :class:`Derivation` (the steps themselves) is for the verification in
:mod:`derive.verify`, which checks the steps, not the model.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Mapping

import sympy as sp

from . import backstepping as bs
from . import floor as fl
from . import floor_imu as fl_imu
from .controller import (CONTROLLER_STATE, GAIN_GROUPS, GAINS, GAINS_SIGNED_BY_G, INITIAL_STATE, LQ_STATE,
                         MEASUREMENT, MODE_ENUM, MODE_TABLE, MODES, ControllerLaw, InitialRule, Mode)
from .lagrangian import Energies, MotionEquations
from .linearization import Linearization, PlantODE
from .motor import VoltageDrive
from .parameters import parameter_table
from .reduced import ReducedForm, WheelGain
from .symbols import PLANT_PARAMETERS, STATE, phi_dd, theta_dd, to_plain, u

__all__ = ["Model", "Derivation", "derivation", "build_model", "FloorModel", "build_floor_model"]


@dataclass(frozen=True, eq=False)
class Model:
    r"""Derived e-nuvo-wheel model; matrices are immutable SymPy matrices, all in plain Symbols.

    Compared and hashed by identity (``eq=False``): a model is built once per process (or loaded
    from the symbolic cache), so consumers may memoise per model object with ``functools``.

    Orders (the conventions every generated artefact follows):

    * ``parameters`` — plant parameter vector ``p`` (11), :data:`derive.symbols.PLANT_PARAMETERS`;
    * ``state`` — plant state :math:`x = (\theta, \dot\theta, \phi, \dot\phi)`;
    * ``lq_state`` — the LQ law's :math:`z = (\theta, \phi, \dot\theta, \dot\phi)` (Section 6.3);
    * ``controller_state`` (10), ``measurement`` (4), ``gains`` (14, grouped by ``gain_groups``);
    * ``modes`` — the controller modes in the paper's order; ``mode_enum`` — their order as C enum
      values 0, 1, 2 and as generated functions; ``mode_table`` — the :class:`~derive.controller.Mode`
      records (paper order), :meth:`mode` one by name.
    """

    parameters: tuple[sp.Symbol, ...]
    state: tuple[sp.Symbol, ...]
    input: sp.Symbol
    # Section 2: energies (plain symbols), Euler-Lagrange equations (1)-(2), coefficients M0..M4.
    kinetic_wheel: sp.Expr
    kinetic_body: sp.Expr
    kinetic_rotor: sp.Expr
    potential: sp.Expr
    M0: sp.Expr
    M1: sp.Expr
    M2: sp.Expr
    M3: sp.Expr
    M4: sp.Expr
    mass_matrix: sp.ImmutableMatrix
    forcing: sp.ImmutableMatrix
    xdot: sp.ImmutableMatrix
    # Section 2 reduced form and Section 4 wheel gain (10).
    A: sp.Expr
    B: sp.Expr
    C: sp.Expr
    g: sp.Expr
    h: sp.Expr
    Gamma: sp.Expr
    delta: sp.Expr
    A_lin: sp.ImmutableMatrix
    B_lin: sp.ImmutableMatrix
    # Sections 3-6: the laws (theta_ref = 0) and the controller conventions.
    u0_known: sp.Expr            # (9) with the true g and Gamma of the model
    u_wheel: sp.Expr             # Section 4 wheel term (c/a) phi' + q1 phi + q2 phi' + q3 int(phi)
    ghat_rate: sp.Expr           # Section 3.2 approximate update law, measured rate
    Gammahat_rate: sp.Expr       # Section 3.2 update law of Gammahat, measured rate
    u_lq: sp.Expr                # Section 6.3 LQ law u = K z
    lq_state: tuple[sp.Symbol, ...]
    controller_state: tuple[sp.Symbol, ...]
    measurement: tuple[sp.Symbol, ...]
    gains: tuple[sp.Symbol, ...]
    gain_groups: Mapping[str, tuple[sp.Symbol, ...]]
    gains_signed_by_g: tuple[sp.Symbol, ...]   # gains the controller uses with the sign of g(0)
    initial_state: Mapping[sp.Symbol, InitialRule]  # s(0): constant, g(0) or a first measurement
    mode_table: tuple[Mode, ...]
    modes: tuple[str, ...]
    mode_enum: tuple[str, ...]
    controller_u: Mapping[str, sp.Expr]                # mode -> u
    controller_rate: Mapping[str, sp.ImmutableMatrix]  # mode -> s' (10x1)
    # Beyond the paper: the motor's electrical equation of a voltage-mode driver (derive/motor.py).
    voltage_drive: VoltageDrive

    @staticmethod
    def parameter_table() -> dict:
        """derive's parameter table (:mod:`derive.parameters`) as plain data in this model's gain order: what
        ``controller_config.json``'s ``parameter_table`` holds. Needs no derivation (``Model.parameter_table()``
        reads a file before the model is built)."""
        file_gains = [s.name for s in GAINS if s not in GAIN_GROUPS["lq"]]
        return parameter_table(file_gains, [mode.gain_set for mode in MODE_TABLE])

    def symbol(self, name: str) -> sp.Symbol:
        """The model's Symbol called ``name`` (a parameter, state, controller state or gain)."""
        for group in (self.parameters, self.state, self.controller_state, self.measurement, self.gains):
            for s in group:
                if s.name == name:
                    return s
        raise KeyError(f"the model has no symbol {name!r}")

    def mode(self, name: str) -> Mode:
        """The :class:`~derive.controller.Mode` record called ``name``."""
        for mode in self.mode_table:
            if mode.name == name:
                return mode
        raise KeyError(f"the model has no controller mode {name!r}")

    def g_at_upright(self, values: Mapping[sp.Symbol, float]) -> float:
        r""":math:`g(0)` at the plant parameter ``values`` (its sign decides :attr:`gains_signed_by_g`)."""
        theta, theta_d = self.state[0], self.state[1]
        return float(self.g.subs({theta: 0, theta_d: 0}).subs(values))


@dataclass(frozen=True)
class Derivation:
    """The derivation's steps, each caching what it computes; shared by the model and the checks."""

    motion: MotionEquations
    reduced: ReducedForm
    wheel: WheelGain
    ode: PlantODE
    lin: Linearization


@lru_cache(maxsize=1)
def derivation() -> Derivation:
    """One set of derivation steps per process, so verify and codegen do not derive twice."""
    motion = MotionEquations()
    reduced = ReducedForm(motion)
    ode = PlantODE(motion)
    return Derivation(motion, reduced, WheelGain(reduced), ode, Linearization(ode))


def _reference_free(expr: sp.Expr) -> sp.Expr:
    return expr.subs({bs.theta_ref: 0, bs.theta_ref_d: 0, bs.theta_ref_dd: 0})


@lru_cache(maxsize=1)
def build_model() -> Model:
    """Derive everything once (a few seconds) and freeze it."""
    steps = derivation()
    motion, reduced, ode, lin = steps.motion, steps.reduced, steps.ode, steps.lin
    energies = Energies()
    laws = {mode.name: ControllerLaw(mode) for mode in MODE_TABLE}
    adaptive = bs.AdaptiveBackstepping()
    return Model(
        parameters=PLANT_PARAMETERS, state=STATE, input=u,
        kinetic_wheel=to_plain(energies.wheel_kinetic), kinetic_body=to_plain(energies.body_kinetic),
        kinetic_rotor=to_plain(energies.rotor_kinetic), potential=to_plain(energies.potential),
        M0=motion.M0, M1=motion.M1, M2=motion.M2, M3=motion.M3, M4=motion.M4,
        mass_matrix=sp.ImmutableMatrix(motion.mass_matrix),
        forcing=sp.ImmutableMatrix(motion.forcing),
        xdot=sp.ImmutableMatrix(ode.rhs),
        A=reduced.A, B=reduced.B, C=reduced.C, g=reduced.g, h=reduced.h, Gamma=reduced.Gamma,
        delta=steps.wheel.delta,
        A_lin=sp.ImmutableMatrix(lin.A_lin), B_lin=sp.ImmutableMatrix(lin.B_lin),
        u0_known=reduced.g * (_reference_free(bs.Backstepping().xi) + reduced.Gamma),
        u_wheel=bs.WheelTerm().u_w,
        ghat_rate=_reference_free(adaptive.g_hat_rate), Gammahat_rate=_reference_free(adaptive.Gamma_hat_rate),
        u_lq=bs.LQLaw().u, lq_state=LQ_STATE,
        controller_state=CONTROLLER_STATE, measurement=MEASUREMENT, gains=GAINS,
        gain_groups=GAIN_GROUPS, gains_signed_by_g=GAINS_SIGNED_BY_G, initial_state=INITIAL_STATE,
        mode_table=MODE_TABLE, modes=MODES, mode_enum=MODE_ENUM,
        controller_u={mode: law.u for mode, law in laws.items()},
        controller_rate={mode: sp.ImmutableMatrix(law.state_rate) for mode, law in laws.items()},
        voltage_drive=VoltageDrive(),
    )


@dataclass(frozen=True, eq=False)
class FloorModel:
    r"""Beyond the paper: the real-floor plant of :mod:`derive.floor` (docs/floor.md), in plain Symbols.

    A model of its own beside :class:`Model` (which it leaves as it is): ``parameters`` is the paper's ``p``,
    ``floor_parameters`` the slope, offset and Coulomb terms :math:`(\alpha, \beta, \tau_c, \omega_c)`,
    ``xdot`` the ODE :math:`\dot x = f(x, u, p, p_\mathrm{floor})` with the paper's state order;
    ``accelerometer`` the IMU's reading :math:`y_a` (derive/floor_imu.py) in the accelerations
    ``accelerations`` :math:`(\ddot\theta, \ddot\phi)` and the mount point and biases ``imu_parameters``
    :math:`(h_a, e_a, b_{ax}, b_{ay})`.
    """

    parameters: tuple[sp.Symbol, ...]
    floor_parameters: tuple[sp.Symbol, ...]
    state: tuple[sp.Symbol, ...]
    input: sp.Symbol
    xdot: sp.ImmutableMatrix
    accelerations: tuple[sp.Symbol, ...]
    imu_parameters: tuple[sp.Symbol, ...]
    accelerometer: sp.ImmutableMatrix


@lru_cache(maxsize=1)
def build_floor_model() -> FloorModel:
    """Derive the real-floor plant once (about 3 s; only ``generate`` asks for it, not ``export-c``)."""
    motion = fl.floor_derivation().motion
    return FloorModel(parameters=PLANT_PARAMETERS, floor_parameters=fl.FLOOR_PLANT_PARAMETERS, state=STATE, input=u,
                      xdot=sp.ImmutableMatrix(motion.rhs), accelerations=(theta_dd, phi_dd),
                      imu_parameters=(fl_imu.h_a, fl_imu.e_a, fl_imu.b_ax, fl_imu.b_ay),
                      accelerometer=sp.ImmutableMatrix(fl_imu.Imu().accelerometer))
