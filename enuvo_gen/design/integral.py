r"""Integral action for the lqg law: the robot holds where it is told on a slope and with an offset centre of gravity.

Beyond the paper (issue 27 item 2; docs/floor.md, "Integral action"). The default lqg law (``design/observer.py``)
regulates the wheel angle :math:`\phi` like a spring: a constant torque (a slope, an offset centre of gravity)
is held by a constant :math:`\phi` error. This module augments its LQ design with the integral of the encoder's
angle,

.. math::
    z_{k+1} = z_k + T\,\phi_{m,k} + k_\mathrm{aw}\,(u_k - u^\mathrm{cmd}_k),

and solves the discrete Riccati equation of the delayed plant (``observer.delayed_lqr``'s state
:math:`(x_k, u_{k-1}, \dots, u_{k-d})`) with :math:`z` appended, weights :math:`Q = \mathrm{diag}(q_\theta,
q_{\dot\theta}, q_\phi, q_{\dot\phi}, 0\dots, q_z)`, :math:`R = 1`, for the gain :math:`(K_x, K_d, K_z)`. The filter
is the default law's (its gain :math:`L` unchanged); the command is

.. math::
    u^\mathrm{cmd}_k = K_x\hat x_{k|k} + K_d(u_{k-1}, \dots, u_{k-d}) + K_z z_k,\qquad
    u_k = \mathrm{clamp}(u^\mathrm{cmd}_k, \pm u_\max).

At rest :math:`z` stops only where :math:`\phi_m = 0`: the wheel is back at its reference angle relative to the
body whatever constant torque acts (the travel along the floor :math:`s = r_t(\theta + \phi)` is then
:math:`r_t\theta^*`, :math:`\theta^*` the lean the slope needs: 0.6 mm on 5 deg). The integrator reads the encoder,
not the IMU's tilt, so an IMU bias does not move that rest.

**Anti-windup** by back-calculation: while the clamp cuts the command, :math:`k_\mathrm{aw}(u_k - u^\mathrm{cmd}_k)`
bleeds :math:`z` with the time constant :data:`ANTI_WINDUP_S` (:math:`k_\mathrm{aw}K_z = T/\tau_\mathrm{aw}`);
unclamped the term is zero. It is linear in :math:`(\xi, y, u_k)`, so the law stays a
:class:`~enuvo_gen.sim.law.DiscreteLaw` (:math:`\xi = (\hat\eta, u_{k-1..k-d}, z)`) that the simulators
and the C emitter read as they read the default one.
"""
import dataclasses
from typing import TYPE_CHECKING, Sequence

import numpy as np

from ..errors import UnstableError
from ..sim.hardware_loop import HardwareLoop
from ..sim.linear import zoh
from ..hardware import Hardware
from .lqg import LqgDesign, cached_region
from ..sim.law import DiscreteLaw, LQWeights, measurement_matrix
from .observer import delay_augmented, lq_gain, lqg_law

if TYPE_CHECKING:
    from ..sim.loader import EmittedModel

__all__ = ["ANTI_WINDUP_S", "INTEGRAL_WEIGHT", "integral_lqr", "integral_law", "integral_design"]

#: Time constant [s] with which the anti-windup bleeds the integrator while the clamp cuts the command.
ANTI_WINDUP_S = 0.1
#: The integral state's LQ weight q_z [1/(rad s)^2 per A^2] (docs/floor.md, "Integral action": the weights tried).
INTEGRAL_WEIGHT = 3e-3


def integral_lqr(Ad: np.ndarray, Bd: np.ndarray, delay: int, q: Sequence[float], q_integral: float,
                 dt: float) -> np.ndarray:
    """LQ gain (u = +K (x, u_{k-1}, ..., u_{k-d}, z)) of the ZOH plant with ``delay`` samples of input delay and the
    integral z_{k+1} = z_k + dt phi_k appended (module doc)."""
    Ax, Bx = delay_augmented(Ad, Bd, delay)
    size = Ax.shape[0] + 1
    A = np.zeros((size, size))
    A[:-1, :-1] = Ax
    A[-1, -1] = 1.0
    A[-1, 2] = dt                      # z integrates phi, the plant state's third entry (theta, theta', phi, phi')
    B = np.vstack([Bx, [[0.0]]])
    return lq_gain(A, B, np.diag(list(q) + [0.0] * delay + [q_integral]))


def integral_law(model: "EmittedModel", p: Sequence[float], hardware: Hardware, weights: LQWeights,
                 q_integral: float = INTEGRAL_WEIGHT, anti_windup_s: float = ANTI_WINDUP_S) -> DiscreteLaw:
    """The default lqg law for ``hardware`` and ``weights`` (``observer.lqg_law``: its filter) with the integral of
    the encoder's angle (module doc). Raises UnstableError when the augmented Riccati equation has no stabilising
    solution or the law has no encoder."""
    if hardware.voltage:
        raise UnstableError("integral action: the voltage-mode law is not augmented yet", "use the current driver")
    base = lqg_law(model, p, hardware, weights)
    if "phi" not in base.measurements:
        raise UnstableError("integral action needs the encoder's angle among the law's measurements")
    dt, d, n = hardware.dt, hardware.delay, 4
    A, B = model.linearization(p)
    Ad, Bd = zoh(A, B, dt)
    try:
        K = integral_lqr(Ad, Bd, d, weights.diagonal(), q_integral, dt)[0]
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise UnstableError(f"integral action at {hardware.rate:g} Hz: the Riccati equation has no stabilising "
                            f"solution ({exc})") from None
    Kx, Kd, Kz = K[:n], K[n:n + d], K[-1]
    a = base.arrays()
    L = np.array(base.L)
    ne = L.shape[0]
    S = np.zeros((n, ne))
    S[:, :n] = np.eye(n)
    IminusLC = np.eye(ne) - L @ measurement_matrix(hardware.sensor_set)   # x_hat_{k|k} = (I - L C) eta + L y
    y_phi = base.measurements.index("phi")
    nxi = a["Ac"].shape[0] + 1
    Cc = np.concatenate([Kx @ S @ IminusLC, Kd, [Kz]])
    Dc = Kx @ S @ L
    Ac = np.zeros((nxi, nxi))
    Ac[:-1, :-1] = a["Ac"]
    Ac[-1, -1] = 1.0
    Bu = np.concatenate([a["Bu"], [0.0]])
    By = np.vstack([a["By"], np.zeros(len(base.measurements))])
    By[-1, y_phi] = dt
    # back-calculation: z += k_aw (u - u_cmd), u_cmd = Cc xi + Dc y; k_aw Kz = dt / tau_aw
    k_aw = dt / (anti_windup_s * Kz) if Kz != 0 and anti_windup_s > 0 else 0.0
    Bu[-1] += k_aw
    Ac[-1] -= k_aw * Cc
    By[-1] -= k_aw * Dc
    E = np.vstack([a["E"], np.zeros(len(base.measurements))])
    return dataclasses.replace(base, states=tuple(base.states) + ("phi_integral",), Ac=_tuple(Ac), Bu=_tuple(Bu),
                               By=_tuple(By), Cc=_tuple(Cc), Dc=_tuple(Dc), E=_tuple(E), K=_tuple(K))


def integral_design(model: "EmittedModel", p: Sequence[float], d: LqgDesign,
                    loop: HardwareLoop | None = None) -> LqgDesign:
    """The lqg design ``d`` (its weights, its hardware, its bound) with :func:`integral_law` in place of its law:
    the loop's spectral radius and the region at the limit measured again for the augmented law (the region is
    ``design/lqg.py``'s, cached on disk by the law's numbers); ``extra["integral"]`` holds q_z and the anti-windup
    time constant (design.toml's provenance). Raises UnstableError as :func:`integral_law` does."""
    hw = d.hardware
    law = integral_law(model, p, hw, d.weights)
    A, B = model.linearization(p)
    rho = float(np.max(np.abs(np.linalg.eigvals(law.loop_matrix(*zoh(A, B, hw.dt))))))
    if not rho < 1.0:
        raise UnstableError(f"integral action at {hw.rate:g} Hz: the linearised loop has spectral radius "
                            f"{rho:.6f} >= 1 (unstable)", "try a higher rate")
    roa, converged = cached_region(HardwareLoop(model) if loop is None else loop, law, hw, p)
    return dataclasses.replace(d, law=law, roa_deg=roa, roa_converged=converged, loop_spectral_radius=rho,
                               extra={**d.extra, "integral": {"integral_weight": INTEGRAL_WEIGHT,
                                                              "anti_windup_s": ANTI_WINDUP_S}})


def _tuple(a: np.ndarray) -> tuple:
    a = np.asarray(a, dtype=float)
    return tuple(float(v) for v in a) if a.ndim == 1 else tuple(tuple(float(v) for v in row) for row in a)

