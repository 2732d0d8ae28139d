r"""The discrete linear law with clamp that the hardware-aware design produces: one record, run by the simulator.

:class:`DiscreteLaw` is what ``design/observer.py:lqg_law`` (and ``design/integral.py``) compute and what every
consumer reads: the Python loops (``sim/hardware_loop.py``, ``sim/floor_loop.py``, the supervisor's twin) step it,
the export prints its matrices as C. The equations are in ``design/observer.py``'s module doc:

.. math::

   u^\mathrm{cmd}_k = C_c\xi_k + D_cy_k,\quad u_k = \mathrm{clamp}(u^\mathrm{cmd}_k, \pm u_\max),\quad
   \xi_{k+1} = A_c\xi_k + B_uu_k + B_yy_k,\quad \xi_0 = Ey_0.

With Coulomb friction compensation (``coulomb`` = :math:`(\hat c, w)`, design/friction.py; beyond the paper) the
command gets the friction's smooth sign at the filter's wheel-rate estimate :math:`\hat{\dot\phi} = C_v\xi + D_vy`
and the update sees the current without it:

.. math::

   f_k = \hat c\tanh(\hat{\dot\phi}_k/w),\quad u_k = \mathrm{clamp}(u^\mathrm{cmd}_k + f_k, \pm u_\max),\quad
   \xi_{k+1} = A_c\xi_k + B_u(u_k - f_k) + B_yy_k.

It lives in sim/ (below design/, which imports sim/ to judge its designs): the record and its sample step are
what runs; how its numbers are chosen is design/'s.
"""
import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np

from ..conventions import packaged_conventions
from ..hardware import GYRO_MEASUREMENT, MEASURED
from .plant import buffered

if TYPE_CHECKING:
    from .loader import EmittedModel

__all__ = ["DiscreteLaw", "LQWeights", "measurement_names", "measurement_matrix"]


@dataclass(frozen=True)
class LQWeights:
    """Diagonal LQ weights on x = (theta, theta', phi, phi') with R = 1 [1/A^2]."""

    theta: float
    theta_d: float
    phi: float
    phi_d: float

    def diagonal(self) -> tuple[float, float, float, float]:
        return (self.theta, self.theta_d, self.phi, self.phi_d)


@dataclass(frozen=True)
class DiscreteLaw:
    """A discrete linear controller with clamp (equations in the module doc); matrices as nested tuples.

    ``measurements``: names of y in order (theta, phi[, theta_d]); ``states``: names of xi.
    """

    rate: float
    u_max: float
    delay: int
    sensor_set: str
    measurements: tuple
    states: tuple
    Ac: tuple
    Bu: tuple
    By: tuple
    Cc: tuple
    Dc: tuple
    E: tuple
    K: tuple                 # LQ gain on (x, u_{k-1..k-d}), x order (theta, theta', phi, phi')
    L: tuple                 # Kalman gain (filtered form), rows eta, columns y
    weights: LQWeights
    noise: tuple             # (sigma_theta [rad], q [rad], sigma_gyro [rad/s]) the filter assumed
    drive: tuple = ()        # voltage mode: (i, R_m [ohm], k_e [V s/rad], V_s [V]) of derive/motor.py; () current
    Cv: tuple = ()           # voltage mode or coulomb: phi'_hat = Cv xi + Dv y [rad/s] (the filtered speed estimate)
    Dv: tuple = ()
    coulomb: tuple = ()      # Coulomb friction compensation (c_hat [A], w [rad/s]) (module doc); () none

    @property
    def voltage(self) -> bool:
        """The law drives a voltage-mode driver (module doc)."""
        return bool(self.drive)

    @property
    def dt(self) -> float:
        return 1.0 / self.rate

    def arrays(self) -> dict[str, np.ndarray]:
        """The matrices as float arrays (Ac n x n, Bu n, By n x ny, Cc n, Dc ny, E n x ny); the caller's own copies."""
        return {name: a.copy() for name, a in self._arrays.items()}

    @functools.cached_property
    def _arrays(self) -> dict[str, np.ndarray]:
        """The matrices as read-only float arrays, built once per law (the per-sample steps read them)."""
        out = {name: np.array(getattr(self, name), dtype=float) for name in ("Ac", "Bu", "By", "Cc", "Dc", "E")}
        for a in out.values():
            a.setflags(write=False)
        return out

    def initial_state(self, y0: Sequence[float]) -> np.ndarray:
        return self._arrays["E"] @ np.asarray(y0, dtype=float)

    def step(self, xi: np.ndarray, y: Sequence[float]) -> tuple[np.ndarray, float]:
        """One sample in NumPy: (xi_{k+1}, u_k) (the reference the C and the CasADi loop are tested against)."""
        a = self._arrays
        y = np.asarray(y, dtype=float)  # type: ignore[assignment]
        if self.coulomb:         # the compensated law (module doc)
            term = self.friction_term(xi, y)
            u = float(np.clip(a["Cc"] @ xi + a["Dc"] @ y + term, -self.u_max, self.u_max))
            return a["Ac"] @ xi + a["Bu"] * (u - term) + a["By"] @ y, u
        u = float(np.clip(a["Cc"] @ xi + a["Dc"] @ y, -self.u_max, self.u_max))
        return a["Ac"] @ xi + a["Bu"] * u + a["By"] @ y, u

    def friction_term(self, xi: np.ndarray, y: Sequence[float]) -> float:
        """The Coulomb friction compensation's current c_hat tanh((Cv xi + Dv y)/w) [A] (module doc); 0.0 without."""
        if not self.coulomb:
            return 0.0
        c_hat, width = self.coulomb
        return c_hat * math.tanh(self.speed_estimate(xi, y) / width)

    def voltage_step(self, model: "EmittedModel", xi: np.ndarray, y: Sequence[float], speed_offset: float = 0.0
                     ) -> tuple[np.ndarray, float, float, float]:
        """One sample of a voltage-mode law in NumPy: (xi_{k+1}, u_k [A], V_k [V], duty d_k) (module doc), the
        window and the voltage from the generated motor functions. ``speed_offset`` [rad/s] is added to the
        speed estimate (a supervisor's reference speed: its y holds phi - phi_ref)."""
        a = self._arrays
        y = np.asarray(y, dtype=float)  # type: ignore[assignment]
        speed = self.speed_estimate(xi, y, speed_offset)
        low, high = self.window(model, speed, self.u_max)
        u_cmd = float(a["Cc"] @ xi + a["Dc"] @ y)
        u = min(max(u_cmd, low), high)
        volts, duty = self.drive_of(model, u, speed)
        return a["Ac"] @ xi + a["Bu"] * u + a["By"] @ y, u, volts, duty

    def speed_estimate(self, xi: np.ndarray, y: Sequence[float], speed_offset: float = 0.0) -> float:
        """Voltage mode: the filtered speed estimate Cv xi + Dv y + ``speed_offset`` [rad/s] (module doc)."""
        return float(np.dot(self.Cv, xi) + np.dot(self.Dv, np.asarray(y, dtype=float))) + speed_offset

    def window(self, model: "EmittedModel", speed: float, limit: float) -> tuple[float, float]:
        """Voltage mode: the currents [A] the supply drives at ``speed`` [rad/s], within +-``limit``."""
        low, high = (float(v[0]) for v in buffered(model, "motor_window", self.drive)(speed))
        return max(low, -limit), min(high, limit)

    def drive_of(self, model: "EmittedModel", u: float, speed: float) -> tuple[float, float]:
        """Voltage mode: (terminal voltage [V], duty clamped to +-1) that drives ``u`` [A] at ``speed`` [rad/s]."""
        volts, duty = (float(v[0]) for v in buffered(model, "motor_voltage", self.drive)(u, speed))
        return volts, min(max(duty, -1.0), 1.0)

    def loop_matrix(self, Ad: np.ndarray, Bd: np.ndarray) -> np.ndarray:
        """The linear closed loop (no clamp) of the law with the ZOH plant (Ad, Bd) and the delay line."""
        a = self.arrays()
        n, d = Ad.shape[0], self.delay
        C = _measurement_matrix(self.sensor_set)[:, :n]
        nxi = a["Ac"].shape[0]
        size = n + d + nxi
        F = np.zeros((size, size))
        # u_k = Cc xi + Dc C x  (clamp off)
        urow = np.concatenate([a["Dc"] @ C, np.zeros(d), a["Cc"]])
        if d == 0:
            F[:n] = np.concatenate([Ad, np.zeros((n, 0)), np.zeros((n, nxi))], axis=1) + Bd @ urow[None, :]
        else:
            F[:n, :n] = Ad
            F[:n, n + d - 1] = Bd[:, 0]
            F[n] = urow
            for j in range(1, d):
                F[n + j, n + j - 1] = 1.0
        F[n + d:, :n] = a["By"] @ C
        F[n + d:, n + d:] = a["Ac"]
        F[n + d:] += np.outer(a["Bu"], urow)
        return F


def measurement_names(sensor_set: str) -> tuple[str, ...]:
    """The law's measurement vector y of ``sensor_set`` (:data:`~enuvo_gen.hardware.MEASURED`)."""
    return MEASURED[sensor_set]


def measurement_matrix(sensor_set: str) -> np.ndarray:
    """C_e of ``sensor_set`` (:func:`_measurement_matrix`): the filter's measurement matrix on eta."""
    return _measurement_matrix(sensor_set)


def _measurement_matrix(sensor_set: str) -> np.ndarray:
    """C_e on eta = (plant state in derive's order[, b_g]): a row per measurement, 1 at its state, and the
    gyro's bias on its own measurement (the bias state exists with a gyro only)."""
    names = measurement_names(sensor_set)
    order = packaged_conventions().plant_state_names
    biased = GYRO_MEASUREMENT in names
    C = np.zeros((len(names), len(order) + biased))
    for row, name in enumerate(names):
        C[row, order.index(name)] = 1.0
        if name == GYRO_MEASUREMENT:
            C[row, len(order)] = 1.0
    return C
