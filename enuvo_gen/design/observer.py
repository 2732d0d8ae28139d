r"""The hardware-aware discrete controller: LQ state feedback on a steady-state Kalman filter, clamped.

Beyond the paper (docs/design.md, "Hardware-aware design"). Everything is built from the exact
zero-order-hold model of the derived linearisation at the declared rate (``sim.linear.zoh``):

* **Estimator model.** :math:`\eta = (x, b_g)` (the gyro bias :math:`b_g` only with a gyro),
  :math:`x = (\theta, \dot\theta, \phi, \dot\phi)`,
  :math:`\eta_{k+1} = A_e\eta_k + B_e u_{k-d}` (:math:`A_e = \mathrm{diag}(A_d, 1)`,
  :math:`B_e = (B_d, 0)`), measurement :math:`y = C_e\eta + v`: :math:`\theta`, :math:`\phi` and, with
  a gyro, :math:`\dot\theta + b_g`. :math:`d` is the declared computation delay in samples: the
  :math:`d` last commands are controller states (a shift register), known exactly.
* **Steady-state Kalman filter** (filtered form): :math:`R_n = \mathrm{diag}(\sigma_\theta^2, q^2/12,
  \sigma_g^2)` from the declared noises and the encoder's quantum :math:`q`; process noise
  :math:`Q_n = \sigma_w^2 B_eB_e^T + \sigma_b^2 e_be_b^T` (a current disturbance
  :data:`PROCESS_CURRENT_SIGMA` and a slow bias walk :data:`BIAS_WALK_SIGMA`); the predicted
  covariance :math:`P` from ``scipy.linalg.solve_discrete_are`` on the dual pair and
  :math:`L = PC_e^T(C_ePC_e^T + R_n)^{-1}`.
* **LQ on the delayed plant**: the discrete Riccati equation of :math:`(x_k, u_{k-1}, \dots, u_{k-d})`
  with input :math:`u_k`, weights :math:`Q = \mathrm{diag}(q_\theta, q_{\dot\theta}, q_\phi,
  q_{\dot\phi}, 0\dots)`, :math:`R = 1`; the weights come from the region-of-attraction search
  (``design/search.py``), not from Bryson's rule.

The result is one record, :class:`DiscreteLaw`, that the Python simulator and the C emitter both read:

.. math::

   u^\mathrm{cmd}_k = C_c\xi_k + D_cy_k,\quad u_k = \mathrm{clamp}(u^\mathrm{cmd}_k, \pm u_\max),\quad
   \xi_{k+1} = A_c\xi_k + B_uu_k + B_yy_k,\quad \xi_0 = Ey_0,

:math:`\xi = (\hat\eta_{k|k-1}, u_{k-1}, \dots, u_{k-d})`. The filter is fed the clamped :math:`u_k`,
the current actually commanded, so nothing winds up while the output is clamped.

**Voltage-mode driver** (``driver = "voltage"``; docs/design.md, "Voltage-mode driver"): the window is no
longer :math:`\pm u_\max` but the current the supply can drive at the estimated speed,

.. math::

   \hat{\dot\phi}_k = C_v\xi_k + D_vy_k,\quad
   u_k \in \Big[\frac{-V_s - k_e i\hat{\dot\phi}_k}{R}, \frac{V_s - k_e i\hat{\dot\phi}_k}{R}\Big]
   \cap [-u_\max, u_\max],\quad V_k = R u_k + k_e i\hat{\dot\phi}_k,\quad
   d_k = \mathrm{clamp}(V_k / V_s, \pm 1),

:math:`\hat{\dot\phi}_k` the filtered estimate (row :math:`\dot\phi` of
:math:`(I - L C_e)\hat\eta_{k|k-1} + L y_k`); the window and :math:`V` are the generated motor functions
(derive/motor.py; ``motor_window``, ``motor_voltage``). The delay line then holds duties.
"""
import math
from typing import TYPE_CHECKING, Sequence

import numpy as np

from ..errors import UnstableError
from ..sim.linear import zoh
from ..sim.law import DiscreteLaw, LQWeights, measurement_matrix, measurement_names
from ..hardware import Hardware

if TYPE_CHECKING:
    from ..sim.loader import EmittedModel

__all__ = ["delay_augmented", "lq_gain", "PROCESS_CURRENT_SIGMA", "BIAS_WALK_SIGMA", "MIN_SENSOR_SIGMA",
           "kalman_gain", "delayed_lqr", "lqg_law", "LAW_MODE"]

#: Mode name of the hardware-aware law in the export (beyond the paper).
LAW_MODE = "lqg"
#: Process noise of the filter: a disturbance current [A] per sample (driver error, floor torque).
PROCESS_CURRENT_SIGMA = 0.05
#: Random walk of the gyro bias per sample [rad/s] (lets the filter follow a slowly drifting bias).
BIAS_WALK_SIGMA = 1e-5
#: Smallest sensor standard deviation the filter assumes [rad, rad/s] (an ideal 0 makes R_n singular).
MIN_SENSOR_SIGMA = 1e-6


def kalman_gain(Ae: np.ndarray, Be: np.ndarray, Ce: np.ndarray, Rn: np.ndarray, Qn: np.ndarray) -> np.ndarray:
    """Steady-state Kalman gain in filtered form, L = P C^T (C P C^T + R)^-1, P the predicted covariance."""
    from scipy.linalg import solve_discrete_are

    P = solve_discrete_are(Ae.T, Ce.T, Qn, Rn)
    return np.asarray(P @ Ce.T @ np.linalg.inv(Ce @ P @ Ce.T + Rn))


def delay_augmented(Ad: np.ndarray, Bd: np.ndarray, delay: int) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the ZOH plant with ``delay`` samples of input delay, the state (x, u_{k-1}, ..., u_{k-d})."""
    n = Ad.shape[0]
    size = n + delay
    A = np.zeros((size, size))
    B = np.zeros((size, 1))
    A[:n, :n] = Ad
    if delay == 0:
        B[:n] = Bd
    else:
        A[:n, n + delay - 1] = Bd[:, 0]
        B[n, 0] = 1.0
        for j in range(1, delay):
            A[n + j, n + j - 1] = 1.0
    return A, B


def lq_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """The discrete LQ gain K (u = +K x) of (A, B) for the state weight Q and a unit input weight."""
    from scipy.linalg import solve_discrete_are

    R = np.array([[1.0]])
    P = solve_discrete_are(A, B, Q, R)
    return np.asarray(-np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A))


def delayed_lqr(Ad: np.ndarray, Bd: np.ndarray, delay: int, q: Sequence[float]) -> np.ndarray:
    """LQ gain K (u = +K (x, u_{k-1}, ..., u_{k-d})) of the ZOH plant with ``delay`` samples of input delay."""
    A, B = delay_augmented(Ad, Bd, delay)
    return lq_gain(A, B, np.diag(list(q) + [0.0] * delay))


def _tuple(a: np.ndarray) -> tuple:
    a = np.asarray(a, dtype=float)
    return tuple(float(v) for v in a) if a.ndim == 1 else tuple(tuple(float(v) for v in row) for row in a)


def lqg_law(model: "EmittedModel", p: Sequence[float], hardware: Hardware, weights: LQWeights) -> DiscreteLaw:
    """The clamped LQ + steady-state Kalman law for ``hardware`` (module doc). Raises UnstableError when a
    Riccati equation has no stabilising solution."""
    dt = hardware.dt
    A, B = model.linearization(p)
    Ad, Bd = zoh(A, B, dt)
    n, d = 4, hardware.delay
    gyro = hardware.gyro
    ne = n + (1 if gyro else 0)
    Ae = np.eye(ne)
    Ae[:n, :n] = Ad
    Be = np.zeros((ne, 1))
    Be[:n] = Bd
    Ce = measurement_matrix(hardware.sensor_set)
    sig_t = max(math.radians(hardware.tilt_noise), MIN_SENSOR_SIGMA)
    q = hardware.phi_quantum
    sig_g = max(math.radians(hardware.gyro_noise), MIN_SENSOR_SIGMA)
    Rn = np.diag([sig_t**2, max(q**2 / 12.0, MIN_SENSOR_SIGMA**2)] + ([sig_g**2] if gyro else []))
    Qn = PROCESS_CURRENT_SIGMA**2 * (Be @ Be.T)
    if gyro:
        Qn[n, n] = BIAS_WALK_SIGMA**2
    Qn += np.eye(ne) * 1e-14          # keeps the pair (A, Q^1/2) stabilisable for every declared noise
    try:
        L = kalman_gain(Ae, Be, Ce, Rn, Qn)
        K = delayed_lqr(Ad, Bd, d, weights.diagonal())
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise UnstableError(f"design at {hardware.rate:g} Hz: a Riccati equation has no stabilising solution "
                            f"({exc})") from None
    ny = Ce.shape[0]
    nxi = ne + d
    Kx, Kd = K[0, :n], K[0, n:]
    S = np.zeros((n, ne))
    S[:, :n] = np.eye(n)
    IminusLC = np.eye(ne) - L @ Ce
    Cc = np.concatenate([Kx @ S @ IminusLC, Kd])
    Dc = Kx @ S @ L
    Ac = np.zeros((nxi, nxi))
    Bu = np.zeros(nxi)
    By = np.zeros((nxi, ny))
    Ac[:ne, :ne] = Ae @ IminusLC
    By[:ne] = Ae @ L
    if d == 0:
        Bu[:ne] = Be[:, 0]
    else:
        Ac[:ne, ne + d - 1] = Be[:, 0]
        Bu[ne] = 1.0
        for j in range(1, d):
            Ac[ne + j, ne + j - 1] = 1.0
    E = np.zeros((nxi, ny))
    E[0, 0] = 1.0                      # theta_hat(0) = first tilt reading
    E[2, 1] = 1.0                      # phi_hat(0) = first encoder reading; rates, bias, delay line 0
    states = ("theta_hat", "theta_d_hat", "phi_hat", "phi_d_hat") + (("gyro_bias_hat",) if gyro else ()) + \
        tuple(f"u_minus_{j}" for j in range(1, d + 1))
    drive: tuple = ()
    Cv, Dv = np.zeros(0), np.zeros(0)
    if hardware.voltage:             # the filtered speed estimate phi'_hat = row phi' of (I - L C) eta + L y
        names = list(model.config["plant_parameter_names"])
        drive = hardware.drive_vector(p[names.index("i")])
        Cv = np.concatenate([IminusLC[3], np.zeros(d)])
        Dv = L[3]
    return DiscreteLaw(rate=hardware.rate, u_max=hardware.current_limit, delay=d, sensor_set=hardware.sensor_set,
                       measurements=measurement_names(hardware.sensor_set), states=states, Ac=_tuple(Ac),
                       Bu=_tuple(Bu), By=_tuple(By), Cc=_tuple(Cc), Dc=_tuple(Dc), E=_tuple(E), K=_tuple(K[0]),
                       L=_tuple(L), weights=weights, noise=(sig_t, q, sig_g if gyro else 0.0), drive=drive,
                       Cv=_tuple(Cv), Dv=_tuple(Dv))
