r"""The supply window of both driver modes (beyond the paper): the current a driver can deliver at a wheel speed.

Beyond the paper (issue 27, docs/floor.md). Both drivers are an H-bridge on the supply :math:`V_s`, and
the motor's electrical equation (derive/motor.py, inductance neglected) ties the terminal voltage to the
current and the wheel speed relative to the body:

.. math::
    V = R u + k_e i\dot\phi,\quad |V| \le V_s \iff
    u \in [u_\mathrm{low}, u_\mathrm{high}] = \Big[\frac{-V_s - k_e i\dot\phi}{R},
                                                   \frac{V_s - k_e i\dot\phi}{R}\Big].

* **Voltage mode** (the package writes a duty): the commanded current :math:`u_c` is converted to a duty
  and the duty is clipped to :math:`\pm1`, so the motor gets :math:`\mathrm{clip}(u_c, u_\mathrm{low},
  u_\mathrm{high})`. (The law's own :math:`\pm u_\max` clamp comes before and is the law's, not the driver's.)
* **Current mode** (the package writes a current): the driver is the same voltage source with a current
  loop. Its set point is clamped to its limit :math:`\pm u_\max`; the loop then drives the voltage until the
  current is the set point, or the voltage saturates at :math:`\pm V_s`, where the current is what that
  voltage drives:

  .. math::
      u = \mathrm{clip}\big(\mathrm{clip}(u_c, -u_\max, u_\max),\ u_\mathrm{low},\ u_\mathrm{high}\big).

  An ideal current source (the paper's, and today's ``--driver current``) is the limit
  :math:`V_s \to \infty`. At a wheel speed where the back-EMF alone exceeds :math:`V_s + R u_\max` the
  window lies outside :math:`\pm u_\max` and the loop cannot hold its limit (the current is
  :math:`u_\mathrm{low}` or :math:`u_\mathrm{high}`, whatever the set point).
"""
from dataclasses import dataclass
from functools import cached_property

import sympy as sp

from .motor import V_s, VoltageDrive
from .symbols import u

__all__ = ["u_cmd", "u_max", "DRIVER_MODES", "SupplyWindow"]

u_cmd = sp.Symbol("u_cmd", real=True)        # the current the law commands [A]
u_max = sp.Symbol("u_max", positive=True)    # the current driver's limit [A] ([hardware] current_limit)

#: The two driver modes, as [hardware] driver names them.
DRIVER_MODES = ("current", "voltage")


def _clip(value: sp.Expr, low: sp.Expr, high: sp.Expr) -> sp.Expr:
    r""":math:`\min(\max(v, \mathrm{low}), \mathrm{high})` (for :math:`\mathrm{low} \le \mathrm{high}`)."""
    return sp.Min(sp.Max(value, low), high)


@dataclass(frozen=True)
class SupplyWindow:
    r"""The deliverable current of each driver mode at the wheel speed :math:`\dot\phi` (module doc).

    ``low``/``high``: the supply's window :math:`u_\mathrm{low}, u_\mathrm{high}`, solved from the
    electrical equation at :math:`V = \mp V_s`; :meth:`delivered` the motor's current for the command
    :math:`u_c`; :meth:`window` the ends of the current each mode can deliver at all.
    """

    drive: VoltageDrive = VoltageDrive()

    def _at_voltage(self, voltage: sp.Expr) -> sp.Expr:
        (current,) = sp.solve(sp.Eq(self.drive.voltage, voltage), self.drive_current)
        return sp.expand(current)

    @property
    def drive_current(self) -> sp.Symbol:
        """The current symbol of the electrical equation (the plant's input :math:`u`)."""
        return u

    @cached_property
    def low(self) -> sp.Expr:
        r""":math:`u_\mathrm{low} = (-V_s - k_e i\dot\phi)/R` [A]: the current at the full negative supply."""
        return self._at_voltage(-V_s)

    @cached_property
    def high(self) -> sp.Expr:
        r""":math:`u_\mathrm{high} = (V_s - k_e i\dot\phi)/R` [A]: the current at the full positive supply."""
        return self._at_voltage(V_s)

    def delivered(self, mode: str) -> sp.Expr:
        r"""The motor's current [A] for the command :math:`u_c`: voltage mode
        :math:`\mathrm{clip}(u_c, u_\mathrm{low}, u_\mathrm{high})`, current mode
        :math:`\mathrm{clip}(\mathrm{clip}(u_c, \pm u_\max), u_\mathrm{low}, u_\mathrm{high})`."""
        if mode == "voltage":
            return _clip(u_cmd, self.low, self.high)
        if mode == "current":
            return _clip(_clip(u_cmd, -u_max, u_max), self.low, self.high)
        raise ValueError(f"driver mode must be one of {DRIVER_MODES}, not {mode!r}")

    def window(self, mode: str) -> tuple[sp.Expr, sp.Expr]:
        r"""(lowest, highest) current [A] the mode can deliver at :math:`\dot\phi`: the delivered current at
        the commands :math:`\mp\infty` (voltage mode :math:`[u_\mathrm{low}, u_\mathrm{high}]`, current mode
        :math:`[\mathrm{clip}(-u_\max), \mathrm{clip}(u_\max)]` into the supply's window)."""
        if mode == "voltage":
            return self.low, self.high
        if mode == "current":
            return _clip(-u_max, self.low, self.high), _clip(u_max, self.low, self.high)
        raise ValueError(f"driver mode must be one of {DRIVER_MODES}, not {mode!r}")
