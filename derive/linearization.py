r"""The plant ODE :math:`\dot x = f(x, u)` with :math:`x = (\theta, \dot\theta, \phi, \dot\phi)` and its linearisation at the upright."""
from dataclasses import dataclass
from functools import cached_property

from typing import Sequence

import sympy as sp

from .lagrangian import MotionEquations
from .symbols import STATE, phi_d, theta_d, u

__all__ = ["PlantODE", "Linearization"]


@dataclass(frozen=True)
class PlantODE:
    r""":math:`\dot x = (\dot\theta,\ \ddot\theta,\ \dot\phi,\ \ddot\phi)` from the full 2x2 mass matrix."""

    motion: MotionEquations = MotionEquations()

    @cached_property
    def rhs(self) -> sp.Matrix:
        acc = self.motion.accelerations
        return sp.Matrix([theta_d, acc[0], phi_d, acc[1]])


@dataclass(frozen=True)
class Linearization:
    r""":math:`\dot x \approx A_\mathrm{lin} x + B_\mathrm{lin} u` at :math:`x = 0, u = 0` (4x4 and 4x1).

    With :math:`\ddot q = \mathcal M(\theta)^{-1} f(x, u)` and :math:`f(0, 0) = 0`, the derivative of
    :math:`\mathcal M^{-1}` multiplies :math:`f = 0` at the upright, so

    .. math::
        \frac{\partial \ddot q}{\partial (x, u)}\Big|_0 = \mathcal M(0)^{-1}
        \frac{\partial f}{\partial (x, u)}\Big|_0 ,

    which is exact and far smaller to simplify than the Jacobian of :math:`\mathcal M^{-1}f`.
    (Tests compare it with a numeric Jacobian of the nonlinear ODE.)
    """

    ode: PlantODE = PlantODE()

    def _acceleration_jacobian(self, variables: Sequence[sp.Symbol]) -> sp.Matrix:
        at0 = {s: 0 for s in STATE} | {u: 0}
        motion = self.ode.motion
        f_jac = motion.forcing.jacobian(sp.Matrix(variables)).subs(at0)
        mass = motion.mass_matrix.subs(at0)
        # M(0)^-1 = adj / det; factor of adj f_jac / det is the same canonical form, a fifth faster.
        det = mass.det()
        return (mass.adjugate() * f_jac).applyfunc(lambda e: sp.factor(e / det))

    def _state_space(self, variables: Sequence[sp.Symbol]) -> sp.Matrix:
        acc = self._acceleration_jacobian(variables)
        rows = []
        for k in range(4):
            if k % 2 == 0:   # theta' and phi' rows: the derivative of the position is the rate
                rows.append([1 if v == STATE[k + 1] else 0 for v in variables])
            else:
                rows.append(list(acc.row(k // 2)))
        return sp.Matrix(rows)

    @cached_property
    def A_lin(self) -> sp.Matrix:
        return self._state_space(STATE)

    @cached_property
    def B_lin(self) -> sp.Matrix:
        return self._state_space((u,))
