r"""Section 2's reduction to :math:`g(\theta)\ddot\theta = u_0 - h(\theta,\dot\theta)` and Section 4's wheel gain.

Solve (2) for :math:`\ddot\phi`, put it into (1), and change the input to
:math:`u = u_0 + (c/a)\dot\phi` (this cancels the friction term :math:`c\dot\phi`):

.. math::
    \underbrace{\Big(M_0 - \frac{M_1M_2}{M_0}\Big)}_{A(\theta)}\ddot\theta
    + \underbrace{M_3\Big(\frac{M_1}{M_0} - 1\Big)}_{B(\theta)}\dot\theta^2
    + \underbrace{\frac{M_1M_4}{M_0}}_{C(\theta)} = a u_0,
    \qquad g = \frac{A}{a},\quad h = \frac{B\dot\theta^2 + C}{a},\quad \Gamma = \frac hg .
"""
from dataclasses import dataclass
from functools import cached_property

import sympy as sp

from .lagrangian import MotionEquations
from .symbols import a, c, phi_d, phi_dd, theta, theta_d, theta_dd, u, u_0

__all__ = ["ReducedForm", "WheelGain"]


@dataclass(frozen=True)
class ReducedForm:
    """A, B, C, g, h and Gamma of Section 2 (all scalars in theta, theta_d and the parameters)."""

    motion: MotionEquations = MotionEquations()

    @property
    def input_substitution(self) -> sp.Expr:
        r"""The input change :math:`u = u_0 + (c/a)\dot\phi` (cancels the friction in (1))."""
        return u_0 + (c / a) * phi_d

    @cached_property
    def phi_dd_from_eq2(self) -> sp.Expr:
        r"""(2) solved for the wheel acceleration: :math:`\ddot\phi = (-M_2\ddot\theta + M_3\dot\theta^2 + M_4)/M_0`."""
        me = self.motion
        return (-me.M2 * theta_dd + me.M3 * theta_d**2 + me.M4) / me.M0

    @cached_property
    def eq1_with_phi_dd_eliminated(self) -> sp.Expr:
        """Left minus right side of (1) with (2) substituted for phi_dd (still with u and c*phi_d)."""
        me = self.motion
        eq1 = me.M0 * theta_dd - me.M3 * theta_d**2 + me.M1 * phi_dd + c * phi_d - a * u
        return eq1.subs(phi_dd, self.phi_dd_from_eq2)

    @property
    def A(self) -> sp.Expr:
        me = self.motion
        return me.M0 - me.M1 * me.M2 / me.M0

    @property
    def B(self) -> sp.Expr:
        me = self.motion
        return me.M3 * (me.M1 / me.M0 - 1)

    @property
    def C(self) -> sp.Expr:
        me = self.motion
        return me.M1 * me.M4 / me.M0

    @property
    def g(self) -> sp.Expr:
        r""":math:`g(\theta) = A(\theta)/a` [A s^2/rad]: negative near the upright at the paper's values."""
        return self.A / a

    @property
    def h(self) -> sp.Expr:
        r""":math:`h(\theta,\dot\theta) = (B\dot\theta^2 + C)/a` [A]: it depends on :math:`\dot\theta` too."""
        return (self.B * theta_d**2 + self.C) / a

    @property
    def Gamma(self) -> sp.Expr:
        r""":math:`\Gamma = h/g = (B\dot\theta^2 + C)/A` [rad/s^2]."""
        return (self.B * theta_d**2 + self.C) / self.A

    @property
    def residual(self) -> sp.Expr:
        r""":math:`g\ddot\theta - (u_0 - h)`, zero along a motion of (1)-(2) under the input change."""
        return self.g * theta_dd - (u_0 - self.h)


@dataclass(frozen=True)
class WheelGain:
    r"""Section 4: the wheel dynamics and the gain :math:`\delta` of (10).

    From (2), :math:`M_0\ddot\phi = -M_2\ddot\theta + M_3\dot\theta^2 + M_4`; with
    :math:`\ddot\theta = (u_0-h)/g` from the reduced form,

    .. math::
        M_0\ddot\phi = -\frac{M_2}{g}(u_0 - h) + M_3\dot\theta^2 + M_4 ,

    and at the upright (:math:`\theta=\dot\theta=0`, where :math:`h=M_3=M_4=0`)
    :math:`\ddot\phi \approx \delta u_0` with

    .. math::
        \delta = \frac{\partial\ddot\phi}{\partial u_0}\Big|_0
               = -\frac{a M_2(0)}{M_0(0)^2 - M_1 M_2(0)} = \frac{a M_2(0)}{M_1M_2(0) - M_0(0)^2} .

    The denominator is the determinant of the mass matrix, positive for any physical parameter set,
    so :math:`\delta > 0`.
    """

    reduced: ReducedForm = ReducedForm()

    @cached_property
    def phi_dd(self) -> sp.Expr:
        """Wheel acceleration as a function of (theta, theta_d, u_0)."""
        me = self.reduced.motion
        theta_dd_reduced = (u_0 - self.reduced.h) / self.reduced.g
        return (-me.M2 * theta_dd_reduced + me.M3 * theta_d**2 + me.M4) / me.M0

    @cached_property
    def delta(self) -> sp.Expr:
        """The closed form above, once the derivative of :attr:`phi_dd` is shown to equal it exactly.

        (The same expression simplify makes of the derivative; the exact check over one denominator
        is seven times faster than simplify.)
        """
        at_upright = {theta: 0, theta_d: 0}
        derived = sp.diff(self.phi_dd, u_0).subs(at_upright)
        me = self.reduced.motion
        M0, M1, M2 = me.M0.subs(theta, 0), me.M1, me.M2.subs(theta, 0)
        closed = a * M2 / (M1 * M2 - M0**2)
        numerator, _ = sp.fraction(sp.together(derived - closed))
        if sp.expand(numerator) != 0:
            raise ArithmeticError("d phi''/du0 at the upright is not a M2(0) / (M1 M2(0) - M0(0)^2)")
        return closed
