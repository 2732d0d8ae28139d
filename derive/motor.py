r"""The motor's electrical equation: the conversion between current and terminal voltage of a voltage-mode driver.

Beyond the paper (the paper commands the current :math:`u` directly; docs/design.md, "Voltage-mode
driver"). A DC motor with terminal resistance :math:`R`, back-EMF constant :math:`k_e` (motor side)
and gear ratio :math:`i` turns at :math:`i\dot\phi` relative to the body (:math:`\phi` is the wheel
angle relative to the body), so its back-EMF is :math:`k_e i\dot\phi` and

.. math::

   V = R\,u + k_e\,i\,\dot\phi,\qquad d = V / V_s,\qquad
   u = \frac{V - k_e\,i\,\dot\phi}{R},\qquad
   u \in \Big[\frac{-V_s - k_e i\dot\phi}{R},\ \frac{V_s - k_e i\dot\phi}{R}\Big]\ \text{for}\ |V| \le V_s,

with :math:`d` the PWM duty of an H-bridge on the supply :math:`V_s`. The inductance :math:`L` is
neglected: the electrical time constant :math:`L/R` of a small DC motor (tens of microseconds) is far
below the sample period (1 ms), so the current follows the voltage within a period.

Sign: the model's generalised force on :math:`\phi` is :math:`Q_\phi = a u` (derive/lagrangian.py), so
the motor's mechanical power is :math:`a u\dot\phi`; the electrical power the back-EMF absorbs is
:math:`k_e i\dot\phi\,u`, the same when :math:`k_e = a / i` (in SI a motor's back-EMF constant equals its
torque constant, and :math:`a` is the torque at the wheel per ampere, the gear included).
tests/test_voltage_motor.py checks that power balance and each expression against a hand computation.
"""
from dataclasses import dataclass

import sympy as sp

from .symbols import i, phi_d, u

__all__ = ["R_m", "k_e", "V_s", "V", "VoltageDrive"]

R_m = sp.Symbol("R_m", positive=True)   # terminal resistance [ohm]
k_e = sp.Symbol("k_e", positive=True)   # back-EMF constant, motor side [V s/rad]
V_s = sp.Symbol("V_s", positive=True)   # supply voltage [V]: the largest terminal voltage
V = sp.Symbol("V", real=True)           # terminal voltage [V]


@dataclass(frozen=True)
class VoltageDrive:
    r"""The voltage-mode driver's conversions (module doc), in plain Symbols.

    ``parameters``: the driver vector :math:`(i, R, k_e, V_s)` every emitted conversion takes;
    ``voltage`` :math:`V(u, \dot\phi)`, ``duty`` :math:`d(u, \dot\phi)`, ``current`` :math:`u(V, \dot\phi)`
    and the current window at the supply ``current_low``, ``current_high`` :math:`(\dot\phi)`.
    """

    parameters: tuple = (i, R_m, k_e, V_s)
    voltage_symbol: sp.Symbol = V

    @property
    def back_emf(self) -> sp.Expr:
        r""":math:`k_e i\dot\phi` [V]: the rotor turns at :math:`i\dot\phi` relative to the body."""
        return k_e * i * phi_d

    @property
    def voltage(self) -> sp.Expr:
        r""":math:`V = R u + k_e i\dot\phi` [V]."""
        return R_m * u + self.back_emf

    @property
    def duty(self) -> sp.Expr:
        r""":math:`d = V / V_s` [1] (positive: the sense of positive :math:`u`)."""
        return self.voltage / V_s

    @property
    def current(self) -> sp.Expr:
        r""":math:`u = (V - k_e i\dot\phi) / R` [A]: the current a terminal voltage drives at the speed."""
        return (V - self.back_emf) / R_m

    @property
    def current_low(self) -> sp.Expr:
        r""":math:`(-V_s - k_e i\dot\phi) / R` [A]: the current at the full negative supply."""
        return self.current.subs(V, -V_s)

    @property
    def current_high(self) -> sp.Expr:
        r""":math:`(V_s - k_e i\dot\phi) / R` [A]: the current at the full positive supply."""
        return self.current.subs(V, V_s)
