r"""The linearised sampled-data closed loop at the upright: exact ZOH of the plant, forward Euler of the law.

One place for the linear analysis that ``enuvo-gen rates`` and ``enuvo-gen design`` both rest on:
:func:`zoh` discretises the derived linearisation exactly over one hold, :func:`loop_matrix` joins it
with the controller's own forward-Euler update, linearised from the emitted law (the generated C's
sampled-data rule), and :func:`spectral_radius` says whether that loop is stable (< 1).
"""
import functools
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .controllers import ControllerSpec
    from .loader import EmittedModel

__all__ = ["zoh", "loop_matrix", "spectral_radius"]


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Exact zero-order-hold discretisation :math:`(e^{A\Delta t}, \int_0^{\Delta t} e^{A\tau}d\tau B)`."""
    from scipy.linalg import expm

    n, m = A.shape[0], B.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = expm(M * dt)
    return E[:n, :n], E[:n, n:]


@functools.cache
def _law_jacobians(model: "EmittedModel", mode: str) -> Any:
    """CasADi function (s, y, gains, p) -> (du/ds, du/dy, dsdot/ds, dsdot/dy) of a mode's law, built once per
    loaded model (which hashes by identity)."""
    import casadi as ca

    n = model.conventions.sizes
    s, y = ca.SX.sym("s", n["controller_state"]), ca.SX.sym("y", n["measurement"])
    gains, p = ca.SX.sym("gains", n["gains"]), ca.SX.sym("p", n["plant_parameters"])
    u, sdot = model[f"controller_{mode}"](s, y, gains, p)
    return ca.Function("loop_jacobians", [s, y, gains, p], [ca.jacobian(u, s), ca.jacobian(u, y),
                                                             ca.jacobian(sdot, s), ca.jacobian(sdot, y)])


def loop_matrix(model: "EmittedModel", spec: "ControllerSpec", rate: float,
                p_plant: "tuple[float, ...] | None" = None) -> tuple[np.ndarray, list[str]]:
    r"""The full linearised sampled-data loop of ``spec`` at the upright, one period per step.

    State :math:`w = (x, s)`: :math:`x_{k+1} = A_dx_k + B_du_k` (exact ZOH of the derived
    linearisation at ``p_plant``, default the controller's nominal plant), :math:`u_k = D_{uy}Cx_k +
    D_{us}s_k`, :math:`s_{k+1} = s_k + \Delta t(D_{sy}Cx_k + D_{ss}s_k)`: the controller's Jacobians at
    its initial state for x = 0 (ghat = g(0)), :math:`y = Cx = (\theta, \phi, \dot\theta, \dot\phi)`.
    The differentiator's :math:`\hat\epsilon\,\mathrm{sgn}(e)` and :math:`|e|` have zero derivative at
    e = 0, so they drop out. Controller states whose linearised rate is identically zero (ghat, the
    bound estimates, states a mode does not use) hold their value: each only adds the eigenvalue 1
    (its row is a unit row), so they are removed. Returns (matrix, names of the kept states: the plant
    states first, then the kept controller states).
    """
    dt = 1.0 / rate
    p_plant = spec.nominal if p_plant is None else p_plant
    A, B = model.linearization(p_plant)
    Ad, Bd = zoh(A, B, dt)
    jac = _law_jacobians(model, spec.mode)
    conv = model.conventions
    nx, ny, ns = conv.sizes["plant_state"], conv.sizes["measurement"], conv.sizes["controller_state"]
    s0 = spec.initial_state(model, np.zeros(nx))
    Dus, Duy, Dss, Dsy = (np.array(v, dtype=float) for v in jac(s0, np.zeros(ny), list(spec.gains),
                                                                 list(spec.nominal)))
    C = np.zeros((ny, nx))
    C[range(ny), conv.y_in_x()] = 1.0                             # y = C x (measurement_names of x)
    F = np.block([[Ad + Bd @ Duy @ C, Bd @ Dus],
                  [dt * Dsy @ C, np.eye(ns) + dt * Dss]])
    keep = [j for j in range(nx + ns) if j < nx or np.any(Dss[j - nx] != 0.0) or np.any(Dsy[j - nx] != 0.0)]
    names = list(conv.plant_state_names) + list(model.controller_state_names)
    return F[np.ix_(keep, keep)], [names[j] for j in keep]


def spectral_radius(F: np.ndarray) -> float:
    """max |eigenvalue| of a loop matrix (< 1: the linearised sampled-data loop is stable)."""
    return float(np.max(np.abs(np.linalg.eigvals(F)))) if F.size else 0.0
