r"""Section 2 from first principles: energies, Lagrangian and Euler-Lagrange equations (1), (2).

Geometry (Fig. 2): the wheel (the paper's "cart", mass :math:`M`, inertia :math:`J_t`, radius
:math:`r_t`) rolls without slipping; :math:`\theta` is the body angle from the vertical and
:math:`\phi` the wheel angle *relative to the body*, so the wheel turns by :math:`\theta+\phi` and
the axle moves by :math:`x = r_t(\theta+\phi)`. The body (mass :math:`m`, inertia :math:`J_p` about
its centre of gravity at distance :math:`l` above the axle) has its centre of gravity at
:math:`(x + l\sin\theta,\; l\cos\theta)`. The motor stator is fixed to the body and its rotor
(inertia :math:`J_m`) turns :math:`i` times faster than the wheel relative to the body, so its
absolute rate is :math:`\dot\theta + i\dot\phi`.

The input current :math:`u` produces the torque :math:`a u` between body and wheel, referred to
the wheel (so :math:`a` includes the gear), and the axle friction :math:`c\dot\phi` opposes the
relative rate. Both act between body and wheel, so their virtual work is
:math:`(a u - c\dot\phi)\,\delta\phi`: the generalised forces are :math:`Q_\theta = 0`,
:math:`Q_\phi = a u - c\dot\phi`.
"""
from dataclasses import dataclass
from functools import cached_property

import sympy as sp

from .symbols import (J_m, J_p, J_t, M, a, c, g, i, l, m, phi, phi_d, phi_dd, phi_t, r_t, t,
                      theta, theta_d, theta_dd, theta_t, to_plain, u)

__all__ = ["Energies", "EulerLagrange", "MotionEquations"]


@dataclass(frozen=True)
class Energies:
    r"""Kinetic and potential energy of the three bodies, as functions of time.

    .. math::
        T_\mathrm{wheel} &= \tfrac12 M \dot x^2 + \tfrac12 J_t(\dot\theta+\dot\phi)^2,
        \qquad x = r_t(\theta+\phi) \\
        T_\mathrm{body} &= \tfrac12 m\left[(\dot x + l\cos\theta\,\dot\theta)^2
                           + (l\sin\theta\,\dot\theta)^2\right] + \tfrac12 J_p\dot\theta^2 \\
        T_\mathrm{rotor} &= \tfrac12 J_m(\dot\theta + i\dot\phi)^2 \\
        V &= m g l\cos\theta
    """

    @property
    def axle_position(self) -> sp.Expr:
        return r_t * (theta_t + phi_t)

    @property
    def wheel_kinetic(self) -> sp.Expr:
        x_d = self.axle_position.diff(t)
        return M * x_d**2 / 2 + J_t * (theta_t.diff(t) + phi_t.diff(t)) ** 2 / 2

    @property
    def body_kinetic(self) -> sp.Expr:
        x_d = self.axle_position.diff(t)
        th_d = theta_t.diff(t)
        vx = x_d + l * sp.cos(theta_t) * th_d
        vy = -l * sp.sin(theta_t) * th_d
        return m * (vx**2 + vy**2) / 2 + J_p * th_d**2 / 2

    @property
    def rotor_kinetic(self) -> sp.Expr:
        return J_m * (theta_t.diff(t) + i * phi_t.diff(t)) ** 2 / 2

    @property
    def kinetic(self) -> sp.Expr:
        return self.wheel_kinetic + self.body_kinetic + self.rotor_kinetic

    @property
    def potential(self) -> sp.Expr:
        return m * g * l * sp.cos(theta_t)

    @property
    def lagrangian(self) -> sp.Expr:
        """:math:`L = T - V`."""
        return self.kinetic - self.potential


@dataclass(frozen=True)
class EulerLagrange:
    r"""The Euler-Lagrange equations :math:`\frac{d}{dt}\partial_{\dot q}L - \partial_q L = Q`.

    ``residuals`` is the 2-vector (order :math:`\theta, \phi`) of
    :math:`\frac{d}{dt}\partial_{\dot q}L - \partial_q L - Q`, in plain symbols; each entry is zero
    along a motion.
    """

    energies: Energies = Energies()

    @property
    def generalized_forces(self) -> sp.Matrix:
        r""":math:`Q = (0,\; a u - c\dot\phi)`: motor torque and axle friction act on :math:`\phi` only."""
        return sp.Matrix([0, a * u - c * phi_t.diff(t)])

    @cached_property
    def residuals(self) -> sp.Matrix:
        r"""In plain symbols from the start: :math:`L(q, \dot q)` has no explicit time, so
        :math:`\frac{d}{dt} = \sum_q \dot q\,\partial_q + \ddot q\,\partial_{\dot q}` (the chain rule),
        which gives the same expanded residuals as differentiating the functions of time, in a third
        of the time."""
        L = to_plain(self.energies.lagrangian)
        Q = to_plain(self.generalized_forces)
        coordinates = ((theta, theta_d, theta_dd), (phi, phi_d, phi_dd))

        def d_dt(expr: sp.Expr) -> sp.Expr:
            return sum((expr.diff(q) * q_d + expr.diff(q_d) * q_dd for q, q_d, q_dd in coordinates), sp.Integer(0))

        rows = [d_dt(L.diff(q_d)) - L.diff(q) - Q[k] for k, (q, q_d, _) in enumerate(coordinates)]
        return sp.Matrix([sp.expand(r) for r in rows])


@dataclass(frozen=True)
class MotionEquations:
    r"""Equations (1)-(2) in matrix form and the paper's coefficient names :math:`M_0\ldots M_4`.

    .. math::
        \underbrace{\begin{bmatrix} M_2(\theta) & M_0(\theta)\\ M_0(\theta) & M_1\end{bmatrix}}_{
        \mathcal M(\theta)\ (2\times2)}
        \begin{bmatrix}\ddot\theta\\ \ddot\phi\end{bmatrix}
        = \begin{bmatrix} M_3\dot\theta^2 + M_4 \\ M_3\dot\theta^2 - c\dot\phi + a u\end{bmatrix}

    The mass matrix is the Hessian of :math:`T` in the rates, the Coriolis term the remainder of
    the residual at zero acceleration without gravity and forces, and the gravity term
    :math:`-\partial V/\partial\theta`. Row 2 is (1), row 1 is (2).
    """

    euler_lagrange: EulerLagrange = EulerLagrange()

    @cached_property
    def mass_matrix(self) -> sp.Matrix:
        """2x2 :math:`\\mathcal M(\\theta)`, rows/columns (theta, phi)."""
        res = self.euler_lagrange.residuals
        # trigsimp: what simplify does to these polynomials (sin^2 + cos^2 = 1), in half the time.
        return sp.Matrix(2, 2, lambda r, k: sp.trigsimp(res[r].diff((theta_dd, phi_dd)[k])))

    @cached_property
    def bias(self) -> sp.Matrix:
        r"""2-vector :math:`b` with :math:`\mathcal M\ddot q + b = 0` (all terms without accelerations)."""
        res = self.euler_lagrange.residuals
        # The residuals are expanded polynomials: one denominator is all simplify made of them (30x faster).
        return sp.together(res.subs({theta_dd: 0, phi_dd: 0}))

    @cached_property
    def gravity(self) -> sp.Matrix:
        r"""Gravity torque :math:`-\partial V/\partial q` (theta, phi) in plain symbols."""
        V = to_plain(self.euler_lagrange.energies.potential)
        return sp.Matrix([-V.diff(theta), -V.diff(phi)])

    @cached_property
    def coriolis(self) -> sp.Matrix:
        r"""Velocity-product terms :math:`C(q,\dot q)` of the bias (gravity, forces removed)."""
        b = self.bias.subs({u: 0, c: 0}) + self.gravity
        return sp.together(b)

    @property
    def M0(self) -> sp.Expr:
        """Coupling inertia, the off-diagonal of the mass matrix."""
        return self.mass_matrix[0, 1]

    @property
    def M1(self) -> sp.Expr:
        """Wheel-side inertia, the (phi, phi) entry (constant)."""
        return self.mass_matrix[1, 1]

    @property
    def M2(self) -> sp.Expr:
        """Body-side inertia, the (theta, theta) entry."""
        return self.mass_matrix[0, 0]

    @cached_property
    def M3(self) -> sp.Expr:
        r"""Coefficient with :math:`C = -M_3\dot\theta^2 (1, 1)^T`; the same in both rows."""
        return sp.together(-self.coriolis[1] / theta_d**2)

    @property
    def M4(self) -> sp.Expr:
        """Gravity torque on the body, :math:`-\\partial V/\\partial\\theta`."""
        return self.gravity[0]

    @cached_property
    def forcing(self) -> sp.Matrix:
        r"""Right-hand side :math:`f = -b` with :math:`\mathcal M\ddot q = f`."""
        return -self.bias

    @cached_property
    def accelerations(self) -> sp.Matrix:
        r""":math:`(\ddot\theta, \ddot\phi) = \mathcal M^{-1} f` by Cramer's rule (2x2)."""
        Mq = self.mass_matrix
        det = Mq.det()
        adj = Mq.adjugate()
        return sp.Matrix([sp.together(e) for e in (adj * self.forcing) / det])
