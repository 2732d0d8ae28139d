r"""The plant ODE :math:`\dot x = f(x, u)` with :math:`x = (\theta, \dot\theta, \phi, \dot\phi)` and its linearisation at the upright."""
from dataclasses import dataclass
from functools import cached_property

import sympy as sp

from .lagrangian import MotionEquations
from .symbols import STATE, phi_d, theta_d, u

__all__ = ["PlantODE", "Linearization"]


@dataclass(frozen=True)
class PlantODE:
    r""":math:`\dot x = (\dot\theta,\ \ddot\theta,\ \dot\phi,\ \ddot\phi)` from the full 2x2 mass matrix."""

    motion: MotionEquations = MotionEquations()

    @cached_property
    def rhs(self):
        acc = self.motion.accelerations
        return sp.Matrix([theta_d, acc[0], phi_d, acc[1]])


@dataclass(frozen=True)
class Linearization:
    r""":math:`\dot x \approx A_\mathrm{lin} x + B_\mathrm{lin} u` at :math:`x = 0, u = 0` (4x4 and 4x1)."""

    ode: PlantODE = PlantODE()

    @cached_property
    def A_lin(self):
        at0 = {s: 0 for s in STATE} | {u: 0}
        return sp.simplify(self.ode.rhs.jacobian(sp.Matrix(STATE)).subs(at0))

    @cached_property
    def B_lin(self):
        at0 = {s: 0 for s in STATE} | {u: 0}
        return sp.simplify(self.ode.rhs.jacobian(sp.Matrix([u])).subs(at0))
