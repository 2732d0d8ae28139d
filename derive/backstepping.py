r"""Sections 3 and 4: integral backstepping for the body angle, its adaptive version, the wheel term.

Everything is written in plain Symbols. Time derivatives along the closed loop are taken with
:class:`TimeDerivative`, the chain rule over a table of known rates, so that a Lyapunov claim is
checked by differentiating, not by restating it.
"""
from dataclasses import dataclass, field

from typing import Any

import sympy as sp

from .symbols import a, c, phi, phi_d, theta, theta_d

__all__ = [
    "c_1", "c_2", "lambda_1", "gamma_1", "gamma_2", "gamma_3", "q_1", "q_2", "q_3",
    "x_1", "phi_int", "g_hat", "Gamma_hat", "theta_ref", "theta_ref_d", "theta_ref_dd",
    "theta_ref_ddd", "g_s", "h_s", "g_s_d", "Gamma_s", "Gamma_s_d", "g_hat_d", "Gamma_hat_d",
    "omega", "omega_d", "TimeDerivative", "Backstepping", "AdaptiveBackstepping", "WheelTerm",
    "K_1", "K_2", "K_3", "K_4", "LQ_STATE", "LQ_GAIN", "LQLaw",
]

# Gains (Section 3, 4, 6).
c_1, c_2, lambda_1 = sp.symbols("c_1 c_2 lambda_1", positive=True)
gamma_1, gamma_2, gamma_3 = sp.symbols("gamma_1 gamma_2 gamma_3", real=True, nonzero=True)
q_1, q_2, q_3 = sp.symbols("q_1 q_2 q_3", real=True)
K_1, K_2, K_3, K_4 = sp.symbols("K_1 K_2 K_3 K_4", real=True)
#: The LQ law's state z = (theta, phi, theta', phi') (Section 6.3), in the order of (K_1, .., K_4).
LQ_STATE = (theta, phi, theta_d, phi_d)
LQ_GAIN = (K_1, K_2, K_3, K_4)

# Controller states and signals.
x_1 = sp.Symbol("x_1", real=True)             # integral of e_1
phi_int = sp.Symbol("phi_int", real=True)     # integral of phi (Section 4's q_3 term)
g_hat = sp.Symbol("ghat", real=True)
Gamma_hat = sp.Symbol("Gammahat", real=True)
theta_ref, theta_ref_d, theta_ref_dd, theta_ref_ddd = sp.symbols(
    "theta_ref theta_ref_d theta_ref_dd theta_ref_ddd", real=True)
omega = theta_d                               # (3): omega = theta'
omega_d = sp.Symbol("omega_d", real=True)

# Abstract g, h, Gamma as the design of Section 3 treats them (values, not functions of theta).
g_s = sp.Symbol("g_theta", real=True, nonzero=True)  # g(theta); "g" is gravity
h_s = sp.Symbol("h", real=True)
g_s_d, Gamma_s, Gamma_s_d = sp.symbols("gdot Gamma Gammadot", real=True)
g_hat_d, Gamma_hat_d = sp.symbols("ghatdot Gammahatdot", real=True)


@dataclass(frozen=True)
class TimeDerivative:
    r"""Total time derivative by the chain rule, :math:`\dot F = \sum_v \partial_v F\,\dot v`."""

    rates: dict = field(default_factory=dict)

    def __call__(self, expr: Any) -> sp.Expr:
        expr = sp.sympify(expr)
        return sp.expand(sum((sp.diff(expr, v) * r for v, r in self.rates.items()), sp.Integer(0)))


@dataclass(frozen=True)
class Backstepping:
    r"""Section 3.1, known :math:`g, h`: errors (5), (7), virtual control (6), input (9).

    .. math::
        e_1 &= \theta_\mathrm{ref} - \theta, \qquad x_1 = \textstyle\int e_1, \qquad
        \alpha = c_1e_1 + \dot\theta_\mathrm{ref} + \lambda_1x_1, \qquad e_2 = \alpha - \omega \\
        \xi &= (1 - c_1^2 + \lambda_1)e_1 + (c_1+c_2)e_2 - c_1\lambda_1x_1 + \ddot\theta_\mathrm{ref},
        \qquad u_0 = g(\xi + \Gamma)
    """

    @property
    def e1(self) -> sp.Expr:
        return theta_ref - theta

    @property
    def alpha(self) -> sp.Expr:
        return c_1 * self.e1 + theta_ref_d + lambda_1 * x_1

    @property
    def e2(self) -> sp.Expr:
        return self.alpha - omega

    @property
    def xi(self) -> sp.Expr:
        return ((1 - c_1**2 + lambda_1) * self.e1 + (c_1 + c_2) * self.e2
                - c_1 * lambda_1 * x_1 + theta_ref_dd)

    def u0(self, g: sp.Expr = g_s, Gamma: sp.Expr = Gamma_s) -> sp.Expr:
        """(9) with the true g and Gamma (abstract symbols unless given)."""
        return g * (self.xi + Gamma)

    @property
    def V1(self) -> sp.Expr:
        return lambda_1 / 2 * x_1**2 + self.e1**2 / 2

    @property
    def V2(self) -> sp.Expr:
        return self.V1 + self.e2**2 / 2

    def closed_loop(self, u_0: sp.Expr) -> TimeDerivative:
        r"""Rates along (3)-(4) driven by the input ``u_0``: :math:`\dot\omega = (u_0 - h)/g`."""
        return TimeDerivative({
            theta: omega, omega: (u_0 - h_s) / g_s, x_1: self.e1,
            theta_ref: theta_ref_d, theta_ref_d: theta_ref_dd, theta_ref_dd: theta_ref_ddd,
        })

    @property
    def open_loop(self) -> TimeDerivative:
        """Rates with the acceleration left as the free symbol omega_d."""
        return TimeDerivative({
            theta: omega, omega: omega_d, x_1: self.e1,
            theta_ref: theta_ref_d, theta_ref_d: theta_ref_dd, theta_ref_dd: theta_ref_ddd,
        })


@dataclass(frozen=True)
class AdaptiveBackstepping:
    r"""Section 3.2, unknown :math:`g, h`: :math:`u_a = \hat g(\xi + \hat\Gamma)` and the update laws.

    With :math:`\tilde g = g - \hat g`, :math:`\tilde\Gamma = \Gamma - \hat\Gamma` and
    :math:`V_3 = V_2 + \tilde g^2/(2\gamma_1) + \tilde\Gamma^2/(2\gamma_2)`, the choice
    :math:`\dot{\tilde g} = -(\gamma_1/g)(\xi+\hat\Gamma)e_2`, :math:`\dot{\tilde\Gamma} = -\gamma_2e_2`
    gives :math:`\dot V_3 = -c_1e_1^2 - c_2e_2^2`. For slowly varying :math:`g, \Gamma` this is
    :math:`\dot{\hat g} = \gamma_3 e_2(\xi+\hat\Gamma)` with :math:`\gamma_3 = \gamma_1/g`, so
    :math:`\gamma_3` must have the sign of :math:`g` (negative at the paper's parameters), and
    :math:`\dot{\hat\Gamma} = \gamma_2 e_2`.
    """

    base: Backstepping = Backstepping()

    @property
    def u_a(self) -> sp.Expr:
        return g_hat * (self.base.xi + Gamma_hat)

    @property
    def g_tilde(self) -> sp.Expr:
        return g_s - g_hat

    @property
    def Gamma_tilde(self) -> sp.Expr:
        return Gamma_s - Gamma_hat

    @property
    def V3(self) -> sp.Expr:
        return self.base.V2 + self.g_tilde**2 / (2 * gamma_1) + self.Gamma_tilde**2 / (2 * gamma_2)

    @property
    def g_hat_rate(self) -> sp.Expr:
        r""":math:`\dot{\hat g} = \gamma_3 e_2(\xi + \hat\Gamma)` (the approximate law, Section 3.2)."""
        return gamma_3 * self.base.e2 * (self.base.xi + Gamma_hat)

    @property
    def Gamma_hat_rate(self) -> sp.Expr:
        r""":math:`\dot{\hat\Gamma} = \gamma_2 e_2`."""
        return gamma_2 * self.base.e2

    @property
    def g_tilde_rate_exact(self) -> sp.Expr:
        r"""The exact law that cancels the :math:`\tilde g` cross term: :math:`-(\gamma_1/g)(\xi+\hat\Gamma)e_2`."""
        return -gamma_1 / g_s * (self.base.xi + Gamma_hat) * self.base.e2

    @property
    def Gamma_tilde_rate_exact(self) -> sp.Expr:
        return -gamma_2 * self.base.e2

    def closed_loop(self, g_tilde_rate: sp.Expr, Gamma_tilde_rate: sp.Expr) -> TimeDerivative:
        r"""Rates along (3)-(4) under :math:`u_a`, with :math:`h = g\Gamma` and given error rates."""
        return TimeDerivative({
            theta: omega, omega: (self.u_a - g_s * Gamma_s) / g_s, x_1: self.base.e1,
            theta_ref: theta_ref_d, theta_ref_d: theta_ref_dd, theta_ref_dd: theta_ref_ddd,
            g_s: g_s_d, Gamma_s: Gamma_s_d,
            # g_hat = g - g_tilde and Gamma_hat = Gamma - Gamma_tilde:
            g_hat: g_s_d - g_tilde_rate, Gamma_hat: Gamma_s_d - Gamma_tilde_rate,
        })


@dataclass(frozen=True)
class WheelTerm:
    r"""Section 4: :math:`u = u_a + (c/a)\dot\phi + q_1\phi + q_2\dot\phi + q_3\int\phi`.

    The :math:`(c/a)\dot\phi` part is the input change of Section 2 (:math:`u = u_0 + (c/a)\dot\phi`),
    so :math:`q_2' = q_2 + c/a`.
    """

    @property
    def friction_compensation(self) -> sp.Expr:
        return (c / a) * phi_d

    @property
    def pid(self) -> sp.Expr:
        return q_1 * phi + q_2 * phi_d + q_3 * phi_int

    @property
    def u_w(self) -> sp.Expr:
        return self.friction_compensation + self.pid


@dataclass(frozen=True)
class LQLaw:
    r"""Section 6.3's LQ law :math:`u = K z` with :math:`z = (\theta, \phi, \dot\theta, \dot\phi)`.

    The paper prints :math:`K` but neither the sign convention nor the state order. At the derived
    linearisation only :math:`u = +Kz` with this order places all closed-loop eigenvalues in the
    left half plane (see ``enuvo-gen derive --json``, key ``lq_closed_loop_eigenvalues``).
    """

    @property
    def u(self) -> sp.Expr:
        return sp.Add(*[k * z for k, z in zip(LQ_GAIN, LQ_STATE)])
