r"""Section 5: the non-model-based differentiator (14)-(16) and its error system (17).

.. math::
    \dot{\hat x} &= -k(\hat x - x) + \hat\theta_1 - \hat\epsilon\,\mathrm{sgn}(\hat x - x) \\
    \dot{\hat\theta}_1 &= -\gamma(\hat x - x), \qquad \dot{\hat\epsilon} = |\hat x - x|

:math:`\hat\theta_1` is the estimate of :math:`\dot x`.
"""
from dataclasses import dataclass

import sympy as sp

__all__ = ["k", "gamma", "x_meas", "x_hat", "theta1_hat", "eps_hat", "theta_10", "epsilon",
           "epsilon_0", "Differentiator"]

k, gamma = sp.symbols("k gamma", positive=True)
x_meas, x_hat, theta1_hat, eps_hat, theta_10, epsilon = sp.symbols("x xhat theta1hat epsilonhat theta_10 epsilon",
                                                                    real=True)
epsilon_0 = sp.Symbol("epsilon_0", positive=True)


@dataclass(frozen=True)
class Differentiator:
    """Right-hand sides of the observer and update laws, and the error system."""

    @property
    def error(self) -> sp.Expr:
        return x_hat - x_meas

    @property
    def x_hat_rate(self) -> sp.Expr:
        e = self.error
        return -k * e + theta1_hat - eps_hat * sp.sign(e)

    @property
    def theta1_hat_rate(self) -> sp.Expr:
        return -gamma * self.error

    @property
    def eps_hat_rate(self) -> sp.Expr:
        return sp.Abs(self.error)

    @property
    def rhs(self) -> sp.Matrix:
        return sp.Matrix([self.x_hat_rate, self.theta1_hat_rate, self.eps_hat_rate])

    def error_rate(self) -> sp.Expr:
        r""":math:`\dot e = \dot{\hat x} - \dot x` with :math:`\dot x = \theta_{10} + \epsilon` (11)-(12)."""
        return self.x_hat_rate - (theta_10 + epsilon)

    def lyapunov(self) -> sp.Expr:
        r""":math:`W = e^2/2 + \tilde\theta_1^2/(2\gamma) + (\hat\epsilon - \epsilon_0)^2/2`."""
        e = self.error
        return e**2 / 2 + (theta1_hat - theta_10)**2 / (2 * gamma) + (eps_hat - epsilon_0)**2 / 2
