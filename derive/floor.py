r"""The real-floor plant (beyond the paper): slope, offset centre of gravity and Coulomb friction, from an extended Lagrangian.

Beyond the paper (issue 27, docs/floor.md). The coordinates are the paper's (derive/lagrangian.py):
:math:`\theta` is the body axis' angle from the **true vertical** (the direction of gravity, which is what
an IMU's tilt refers to) and :math:`\phi` the wheel angle relative to the body, so the wheel turns by
:math:`\theta+\phi` in space. Three terms are added:

* **Slope** :math:`\alpha` (a disturbance input, positive when the floor rises towards :math:`+x`): the
  wheel rolls without slipping *along the floor*, so the axle travels :math:`s = r_t(\theta+\phi)` along
  the unit tangent :math:`\hat t = (\cos\alpha, \sin\alpha)` and is at :math:`s\hat t` (the rolling radius
  :math:`r_t` above the floor is a constant offset: it moves no energy);
* **Centre-of-gravity offset** :math:`\beta`: the body's centre of gravity is at the paper's distance
  :math:`l` from the axle but at the angle :math:`\beta` from the body axis (towards :math:`+x`), at
  :math:`s\hat t + l(\sin(\theta+\beta), \cos(\theta+\beta))`; the inertias keep their meaning, and on a
  level floor the body balances at :math:`\theta = -\beta`;
* **Coulomb friction** :math:`\tau_c` between body and wheel (motor and gearbox referred to the wheel),
  smoothed with the rate :math:`\omega_c` so the integrator sees a smooth force, beside the paper's
  viscous :math:`c`. With the motor torque it acts on :math:`\phi` only:

.. math::
    T &= \tfrac12 M\dot s^2 + \tfrac12 J_t(\dot\theta+\dot\phi)^2
       + \tfrac12 m\left[\dot s^2 + 2 l\dot s\dot\theta\cos(\theta+\beta+\alpha) + l^2\dot\theta^2\right]
       + \tfrac12 J_p\dot\theta^2 + \tfrac12 J_m(\dot\theta + i\dot\phi)^2 \\
    V &= (m + M)\,g\,s\sin\alpha + m g l\cos(\theta+\beta) \\
    Q &= \big(0,\; a u - c\dot\phi - \tau_c\tanh(\dot\phi/\omega_c)\big)

With :math:`\alpha = \beta = \tau_c = 0` these are the paper's energies and forces term by term
(tests/test_floor_model.py checks the accelerations and the mass matrix).
"""
from dataclasses import dataclass
from functools import cached_property, lru_cache

import sympy as sp

from .floor_parameters import FLOOR_TABLE
from .lagrangian import Energies, EulerLagrange, MotionEquations
from .linearization import PlantODE
from .symbols import (J_p, J_t, M, a, c, g, l, m, phi, phi_d, phi_dd, phi_t, r_t, t, theta, theta_d, theta_dd, theta_t,
                      to_plain, u)

__all__ = ["FLOOR_SYMBOLS", "FLOOR_PARAMETERS", "FLOOR_PLANT_PARAMETERS", "alpha", "beta", "tau_c", "omega_c",
           "FloorEnergies", "FloorEulerLagrange", "FloorMotion", "FloorEquilibrium", "FloorDerivation",
           "floor_derivation"]

# "any" is a real number; "positive" and "nonnegative" are SymPy assumptions of the same name.
_ASSUMPTION = {"any": "real", "positive": "positive", "nonnegative": "nonnegative"}

#: key -> Symbol of every number of :data:`derive.floor_parameters.FLOOR_TABLE`.
FLOOR_SYMBOLS = {e.key: sp.Symbol(e.key, **{_ASSUMPTION[e.range]: True}) for e in FLOOR_TABLE}
#: The real-floor parameter vector ``p_floor``, in the table's order.
FLOOR_PARAMETERS = tuple(FLOOR_SYMBOLS.values())

alpha, beta, tau_c, omega_c = (FLOOR_SYMBOLS[k] for k in ("alpha", "beta", "tau_c", "omega_c"))
#: The parameters the plant's motion depends on (the IMU's are in derive/floor_imu.py).
FLOOR_PLANT_PARAMETERS = (alpha, beta, tau_c, omega_c)


@dataclass(frozen=True)
class FloorEnergies(Energies):
    r"""Kinetic and potential energy on the slope with the offset centre of gravity (module doc).

    .. math::
        p_\mathrm{axle} = s\,(\cos\alpha, \sin\alpha),\quad s = r_t(\theta+\phi),\qquad
        p_\mathrm{body} = p_\mathrm{axle} + l\,(\sin(\theta+\beta), \cos(\theta+\beta))

    (2-vectors in the inertial frame: :math:`x` horizontal, :math:`y` up). ``axle_position`` is the
    travel :math:`s` along the floor, as the paper's :math:`x` is on a level one. The rotor's energy is
    the paper's (its axis is the axle, its rate :math:`\dot\theta + i\dot\phi`).
    """

    @property
    def floor_tangent(self) -> sp.Matrix:
        r""":math:`\hat t = (\cos\alpha, \sin\alpha)`: the direction the axle rolls in."""
        return sp.Matrix([sp.cos(alpha), sp.sin(alpha)])

    @property
    def axle_point(self) -> sp.Matrix:
        r""":math:`s\hat t` [m], a 2-vector of functions of time."""
        return self.axle_position * self.floor_tangent

    @property
    def body_centre(self) -> sp.Matrix:
        r""":math:`s\hat t + l(\sin(\theta+\beta), \cos(\theta+\beta))` [m]: the body's centre of gravity."""
        return self.axle_point + l * sp.Matrix([sp.sin(theta_t + beta), sp.cos(theta_t + beta)])

    @staticmethod
    def _speed_squared(point: sp.Matrix) -> sp.Expr:
        r""":math:`|\dot p|^2`, with :math:`\sin^2+\cos^2 = 1` and the angle-sum identities applied once here
        (Fu's method: a fraction of the time trigsimp of the mass matrix takes on the expanded residuals)."""
        v = point.diff(t)
        return sp.trigsimp(sp.expand((v.T * v)[0, 0]), method="fu")

    @property
    def wheel_kinetic(self) -> sp.Expr:
        r""":math:`\tfrac12 M|\dot p_\mathrm{axle}|^2 + \tfrac12 J_t(\dot\theta+\dot\phi)^2`."""
        return M * self._speed_squared(self.axle_point) / 2 + J_t * (theta_t.diff(t) + phi_t.diff(t)) ** 2 / 2

    @property
    def body_kinetic(self) -> sp.Expr:
        r""":math:`\tfrac12 m|\dot p_\mathrm{body}|^2 + \tfrac12 J_p\dot\theta^2`."""
        return m * self._speed_squared(self.body_centre) / 2 + J_p * theta_t.diff(t) ** 2 / 2

    @property
    def potential(self) -> sp.Expr:
        r""":math:`V = g\,(M\,y_\mathrm{axle} + m\,y_\mathrm{body})`."""
        return g * (M * self.axle_point[1] + m * self.body_centre[1])


@dataclass(frozen=True)
class FloorEulerLagrange(EulerLagrange):
    r"""derive/lagrangian.py's Euler-Lagrange residuals on :class:`FloorEnergies` with the Coulomb term.

    .. math::
        Q_\theta = 0,\qquad Q_\phi = a u - c\dot\phi - \tau_c\tanh(\dot\phi/\omega_c)

    Motor torque and both frictions act between body and wheel, so their virtual work is
    :math:`Q_\phi\,\delta\phi` (as in the paper's model).
    """

    energies: Energies = FloorEnergies()

    @property
    def coulomb_torque(self) -> sp.Expr:
        r""":math:`\tau_c\tanh(\dot\phi/\omega_c)` [N m], in plain symbols: the smoothed Coulomb friction."""
        return tau_c * sp.tanh(phi_d / omega_c)

    @property
    def generalized_forces(self) -> sp.Matrix:
        r""":math:`Q = (0,\; a u - c\dot\phi - \tau_c\tanh(\dot\phi/\omega_c))`."""
        rate = phi_t.diff(t)
        return sp.Matrix([0, a * u - c * rate - tau_c * sp.tanh(rate / omega_c)])


@dataclass(frozen=True)
class _FloorEquations(MotionEquations):
    """derive/lagrangian.py's equations with the mass matrix read straight off the residuals: FloorEnergies
    applied the trigonometric identities to the speeds already, so the trigsimp the paper's model needs would
    only cost time (1.8 s of the 2.5 s here); tests/test_floor_model.py checks the result term by term."""

    euler_lagrange: EulerLagrange = FloorEulerLagrange()

    @cached_property
    def mass_matrix(self) -> sp.Matrix:
        res = self.euler_lagrange.residuals
        return sp.Matrix(2, 2, lambda r, k: sp.expand(res[r].diff((theta_dd, phi_dd)[k])))


@dataclass(frozen=True)
class FloorMotion:
    r""":math:`\mathcal M(\theta)\ddot q = f(q, \dot q, u)` of the real floor and the plant ODE.

    The mass matrix, forcing and Cramer's-rule accelerations are derive/lagrangian.py's
    :class:`~derive.lagrangian.MotionEquations` on :class:`FloorEulerLagrange` (held, not inherited:
    its paper-specific :math:`M_3` and Coriolis split do not hold with the Coulomb term).

    .. math::
        \mathcal M = \begin{bmatrix}
            J_p + J_m + J_t + m l^2 + (m+M) r_t^2 + 2 m l r_t\cos(\theta+\beta+\alpha)
                & J_t + i J_m + (m+M) r_t^2 + m l r_t\cos(\theta+\beta+\alpha)\\
            \cdot & J_t + i^2 J_m + (m+M) r_t^2 \end{bmatrix}
    """

    equations: MotionEquations = _FloorEquations()

    @property
    def mass_matrix(self) -> sp.Matrix:
        """2x2, rows/columns (theta, phi)."""
        return self.equations.mass_matrix

    @property
    def forcing(self) -> sp.Matrix:
        r"""2-vector :math:`f = -b` (gravity on the slope, Coriolis, motor and both frictions)."""
        return self.equations.forcing

    @property
    def accelerations(self) -> sp.Matrix:
        r""":math:`(\ddot\theta, \ddot\phi) = \mathcal M^{-1} f`."""
        return self.equations.accelerations

    @cached_property
    def rhs(self) -> sp.Matrix:
        r""":math:`\dot x = (\dot\theta, \ddot\theta, \dot\phi, \ddot\phi)` with :math:`x = (\theta, \dot\theta, \phi, \dot\phi)`."""
        return PlantODE(self.equations).rhs

    @cached_property
    def energy(self) -> sp.Expr:
        """:math:`T + V` in plain symbols (for the power balance)."""
        energies = self.equations.euler_lagrange.energies
        return to_plain(energies.kinetic + energies.potential)


@dataclass(frozen=True)
class FloorEquilibrium:
    r"""The robot held still on the slope: the rest solution of the Euler-Lagrange residuals.

    At :math:`\dot q = \ddot q = 0` the residuals are :math:`\partial V/\partial q - Q = 0`:

    .. math::
        (m+M) g r_t\sin\alpha - m g l\sin(\theta^*+\beta) = 0,\qquad (m+M) g r_t\sin\alpha - a u^* = 0,

    so :math:`\theta^* = \arcsin\big((m+M) r_t\sin\alpha / (m l)\big) - \beta` (the upright branch) and
    :math:`u^* = (m+M) g r_t\sin\alpha / a`. Solved here from the derived residuals, not typed in;
    tests/test_floor_model.py checks them against the whole robot's torque balance about the contact point.
    """

    motion: FloorMotion = FloorMotion()

    @cached_property
    def _rest_residuals(self) -> sp.Matrix:
        rest = {theta_d: 0, phi_d: 0, theta_dd: 0, phi_dd: 0}
        return self.motion.equations.euler_lagrange.residuals.subs(rest)

    @cached_property
    def theta(self) -> sp.Expr:
        r""":math:`\theta^*` [rad]: the tilt at which the body balances on the slope."""
        sine = sp.Dummy("sine")
        # the theta row depends on theta only through sin(theta + beta) (gravity's moment): solve for that sine
        linear = self._rest_residuals[0].subs(sp.sin(theta + beta), sine)
        if theta in linear.free_symbols or phi in linear.free_symbols:
            raise ArithmeticError("the rest residual is not a function of sin(theta + beta) alone")
        (value,) = sp.solve(linear, sine)
        return sp.asin(sp.factor(value)) - beta

    @cached_property
    def current(self) -> sp.Expr:
        r""":math:`u^*` [A]: the current that holds the robot still on the slope."""
        (value,) = sp.solve(self._rest_residuals[1], u)
        return sp.factor(value)


@dataclass(frozen=True)
class FloorDerivation:
    """The real-floor derivation's steps, each caching what it computes."""

    motion: FloorMotion
    equilibrium: FloorEquilibrium


@lru_cache(maxsize=1)
def floor_derivation() -> FloorDerivation:
    """One real-floor derivation per process (a few seconds, like the ideal one)."""
    motion = FloorMotion()
    return FloorDerivation(motion, FloorEquilibrium(motion))
