r"""The bench subsystems: the model's energies under a bench's constraints, and the one-coordinate equations they give.

Beyond the paper (docs/identify.md, "Bench subsystems"). A bench holds the axle still in space (the robot in a
clamp, or hung on a rod through the axle), so the wheel does not roll: the axle's position
:math:`x = r_t(\theta+\phi)` of derive/lagrangian.py becomes a constant and the wheel mass :math:`M` and radius
:math:`r_t` leave the kinetic energy (:class:`HeldAxleEnergies`, the same energies with :math:`x` fixed). The
generalised forces are the model's, with a Coulomb friction added (shared with the real-floor plant,
derive/floor.py): all act between body and wheel, referred to the wheel,

.. math:: Q_\phi = a u - c\dot\phi - \tau_c\,\mathrm{sign}(\dot\phi), \qquad Q_\theta = 0.

A constraint :math:`q = q(\psi)` leaves one coordinate :math:`\psi`; its equation is Lagrange's on the
constrained Lagrangian :math:`L(q(\psi), \dot q(\psi, \dot\psi))` with the force
:math:`Q_\psi = \sum_q Q_q\,\partial q/\partial\psi` (virtual work). The benches (:data:`BENCHES`):

* :class:`WheelBench`: body held still (:math:`\theta = \theta_0`), the wheel in the air:
  :math:`J_w\ddot\phi = a u - c\dot\phi - \tau_c\,\mathrm{sign}\dot\phi` with :math:`J_w = J_t + i^2 J_m`;
* :class:`Pendulum` ``"wheel_locked"``: upside down on a pivot through the axle (:math:`\theta = \pi + \psi`),
  the wheel locked to the body (:math:`\phi = \phi_0`): :math:`J_{piv}\ddot\psi = -m g l\sin\psi` with
  :math:`J_{piv} = J_p + m l^2 + J_t + J_m` (friction of the pivot is the rig's, not the model's);
* :class:`Pendulum` ``"wheel_held"``: upside down, the wheel clamped (:math:`\theta + \phi` constant), so the
  body swings the gear backwards: :math:`J_{piv}\ddot\psi = -m g l\sin\psi - c\dot\psi - \tau_c\,
  \mathrm{sign}\dot\psi - a u` with :math:`J_{piv} = J_p + m l^2 + (i - 1)^2 J_m`;
* :func:`free_wheel_pivot_inertia`: the wheel free on the pivot and no friction: the wheel keeps its momentum
  and the body swings with :math:`J_p + m l^2 + J_t + J_m - (J_t + i J_m)^2 / J_w`.
"""
from dataclasses import dataclass
from functools import cached_property

import sympy as sp

from .lagrangian import Energies
from .symbols import a, c, phi_t, t, theta_t, u

__all__ = ["tau_c", "psi_t", "psi", "psi_d", "psi_dd", "theta_0", "phi_0", "HeldAxleEnergies", "coulomb_force",
           "constrained_residual", "WheelBench", "Pendulum", "BENCHES", "free_wheel_pivot_inertia"]

#: Coulomb friction between body and wheel, referred to the wheel [N m] (beyond the paper).
tau_c = sp.Symbol("tau_c", nonnegative=True)
#: The bench's one coordinate as a function of time, and its plain symbols at the boundary.
psi_t = sp.Function("psi")(t)
psi, psi_d, psi_dd = sp.symbols("psi psi_d psi_dd", real=True)
#: The constants a constraint holds a coordinate at.
theta_0, phi_0 = sp.symbols("theta_0 phi_0", real=True)


@dataclass(frozen=True)
class HeldAxleEnergies(Energies):
    r"""The model's energies (derive/lagrangian.py) with the axle held in space: :math:`x` constant, so
    :math:`T = \tfrac12 J_t(\dot\theta+\dot\phi)^2 + \tfrac12(m l^2 + J_p)\dot\theta^2
    + \tfrac12 J_m(\dot\theta + i\dot\phi)^2`, :math:`V = m g l\cos\theta`."""

    @property
    def axle_position(self) -> sp.Expr:
        return sp.Integer(0)


def coulomb_force() -> sp.Matrix:
    r""":math:`Q = (0,\; a u - c\dot\phi - \tau_c\,\mathrm{sign}\,\dot\phi)` (theta, phi), functions of time."""
    phi_rate = phi_t.diff(t)
    return sp.Matrix([0, a * u - c * phi_rate - tau_c * sp.sign(phi_rate)])


def _plain(expr: sp.Expr) -> sp.Expr:
    """psi(t) and its derivatives as plain symbols (highest derivative first)."""
    return expr.subs(psi_t.diff(t, 2), psi_dd).subs(psi_t.diff(t), psi_d).subs(psi_t, psi)


def constrained_residual(theta_of_psi: sp.Expr, phi_of_psi: sp.Expr, energies: Energies | None = None) -> sp.Expr:
    r"""The residual :math:`\frac{d}{dt}\partial_{\dot\psi}L - \partial_\psi L - Q_\psi` of the one coordinate
    :math:`\psi` when :math:`\theta = \theta(\psi)`, :math:`\phi = \phi(\psi)` (expressions in ``psi_t``), in the
    plain symbols ``psi, psi_d, psi_dd``; :math:`Q_\psi = Q_\theta\,\partial\theta/\partial\psi +
    Q_\phi\,\partial\phi/\partial\psi` with :func:`coulomb_force`."""
    energies = energies or HeldAxleEnergies()
    substitution = {theta_t: theta_of_psi, phi_t: phi_of_psi}
    L = energies.lagrangian.subs(substitution).doit()
    Q = coulomb_force().subs(substitution).doit()
    rate = psi_t.diff(t)
    euler_lagrange = L.diff(rate).diff(t) - L.diff(psi_t)
    force = Q[0] * theta_of_psi.diff(psi_t) + Q[1] * phi_of_psi.diff(psi_t)
    return _pythagoras(sp.expand(_plain(euler_lagrange - force)), psi)


def _pythagoras(expr: sp.Expr, angle: sp.Expr) -> sp.Expr:
    """``expr`` expanded with sin(angle)^2 = 1 - cos(angle)^2 (the body's l^2 terms; trigsimp does the same
    in ten times the time)."""
    return sp.expand(sp.expand(expr).subs(sp.sin(angle) ** 2, 1 - sp.cos(angle) ** 2))


def _coefficient(residual: sp.Expr, term: sp.Expr) -> sp.Expr:
    """The coefficient of ``term`` (u, psi_d, psi_dd or sign(psi_d)) in a residual linear in it."""
    slot = sp.Dummy("slot")
    return sp.expand(residual.subs(term, slot)).coeff(slot)


@dataclass(frozen=True)
class WheelBench:
    r"""Body held still at :math:`\theta_0`, the wheel spinning in the air (:math:`\psi = \phi`).

    ``residual``: :math:`J_w\ddot\phi - a u + c\dot\phi + \tau_c\,\mathrm{sign}\dot\phi` (in ``psi``);
    ``inertia`` :math:`J_w` (the coefficient of :math:`\ddot\phi`); ``acceleration`` :math:`\ddot\phi`;
    ``ratios``: what a log of :math:`(u, \phi)` determines, :math:`(a, c, \tau_c)/J_w`: the equation divided by
    any constant is the same motion, so one absolute number (``a`` from the datasheet) must be fixed.
    """

    @cached_property
    def residual(self) -> sp.Expr:
        return constrained_residual(theta_0 + 0 * psi_t, psi_t)

    @property
    def inertia(self) -> sp.Expr:
        return _coefficient(self.residual, psi_dd)

    @property
    def acceleration(self) -> sp.Expr:
        return -self.residual.subs(psi_dd, 0) / self.inertia

    @property
    def ratios(self) -> dict[str, sp.Expr]:
        r"""``{"a/J_w", "c/J_w", "tau_c/J_w"}``: the coefficients of :math:`u`, :math:`-\dot\phi` and
        :math:`-\mathrm{sign}\dot\phi` in :math:`\ddot\phi`."""
        J = self.inertia
        return {"a/J_w": -_coefficient(self.residual, u) / J, "c/J_w": _coefficient(self.residual, psi_d) / J,
                "tau_c/J_w": _coefficient(self.residual, sp.sign(psi_d)) / J}


@dataclass(frozen=True)
class Pendulum:
    r"""The robot upside down, the body swinging about the held axle: :math:`\theta = \pi + \psi` (:math:`\psi`
    from hanging straight down, positive as :math:`\theta`).

    ``wheel``: ``"wheel_locked"`` (:math:`\phi = \phi_0`, the whole robot swings on a pivot) or ``"wheel_held"``
    (:math:`\theta + \phi = \pi + \phi_0`, the wheel clamped, the body drives the gear backwards).
    ``residual`` in ``psi``; ``pivot_inertia`` :math:`J_{piv}` (the coefficient of :math:`\ddot\psi`);
    ``stiffness`` :math:`m g l` (:math:`\partial^2 V/\partial\psi^2` at the bottom); ``kappa`` :math:`m g l /
    J_{piv}` [1/s^2], the square of the small-swing undamped frequency; ``period`` :math:`2\pi/\sqrt\kappa`;
    ``damping`` and ``coulomb``: the coefficients of :math:`-\dot\psi` and :math:`-\mathrm{sign}\dot\psi` in
    :math:`\ddot\psi` (zero with the wheel locked: the model has no pivot friction).
    """

    wheel: str = "wheel_locked"

    def __post_init__(self) -> None:
        if self.wheel not in ("wheel_locked", "wheel_held"):
            raise ValueError(f"wheel must be wheel_locked or wheel_held, not {self.wheel!r}")

    @cached_property
    def residual(self) -> sp.Expr:
        theta_of_psi = sp.pi + psi_t
        phi_of_psi = phi_0 + 0 * psi_t if self.wheel == "wheel_locked" else phi_0 - psi_t
        return constrained_residual(theta_of_psi, phi_of_psi)

    @property
    def pivot_inertia(self) -> sp.Expr:
        return _coefficient(self.residual, psi_dd)

    @property
    def stiffness(self) -> sp.Expr:
        return self.residual.subs({psi_dd: 0, psi_d: 0, u: 0}).diff(psi).subs(psi, 0)

    @property
    def kappa(self) -> sp.Expr:
        return self.stiffness / self.pivot_inertia

    @property
    def period(self) -> sp.Expr:
        return 2 * sp.pi / sp.sqrt(self.kappa)

    @property
    def acceleration(self) -> sp.Expr:
        return -self.residual.subs(psi_dd, 0) / self.pivot_inertia

    @property
    def damping(self) -> sp.Expr:
        return _coefficient(self.residual, psi_d) / self.pivot_inertia

    @property
    def coulomb(self) -> sp.Expr:
        return _coefficient(self.residual, sp.sign(psi_d)) / self.pivot_inertia


#: The benches by the name of their routine in the log (enuvo_gen/identify/log.py:EXPERIMENTS).
BENCHES = {"wheel_steps": WheelBench(), "wheel_chirp": WheelBench(),
           "pendulum_wheel_locked": Pendulum("wheel_locked"), "pendulum_wheel_held": Pendulum("wheel_held")}


def free_wheel_pivot_inertia() -> sp.Expr:
    r"""The body's inertia about the pivot when the wheel turns freely and nothing rubs (:math:`u = c = \tau_c =
    0`): the wheel's equation is the conservation of :math:`p_\phi = (J_t + i J_m)\dot\theta + J_w\dot\phi`,
    so with :math:`p_\phi = 0` :math:`\dot\phi = -(J_t + i J_m)\dot\theta/J_w` and the body sees
    :math:`J_p + m l^2 + J_t + J_m - (J_t + i J_m)^2/J_w`. With friction the free wheel is a second coordinate
    (no one-coordinate pendulum), which is why the estimators use the locked or the held wheel."""
    T = HeldAxleEnergies().kinetic
    theta_rate, phi_rate = theta_t.diff(t), phi_t.diff(t)
    hessian = sp.Matrix(2, 2, lambda r, k: T.diff((theta_rate, phi_rate)[r]).diff((theta_rate, phi_rate)[k]))
    return sp.factor(_pythagoras(hessian[0, 0], theta_t) - hessian[0, 1] ** 2 / hessian[1, 1])
