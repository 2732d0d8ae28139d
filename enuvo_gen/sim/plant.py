r"""The plant: the emitted full nonlinear model ``plant_ode`` and its fixed-step RK4 integration.

State :math:`x = (\theta, \dot\theta, \phi, \dot\phi)`, input the motor current :math:`u` [A],
parameters :math:`p` in the order of ``controller_config.json`` (``plant_parameter_names``).
The plant parameters are an argument everywhere, so the simulated plant can differ from the
controller's nominal model.
"""
import numpy as np

__all__ = ["rk4", "measurement", "open_loop", "FALL_ANGLE"]

#: |theta| at or beyond which the robot has fallen (the run ends there).
FALL_ANGLE = np.pi / 2


def rk4(f, x, u, p, h, n):
    r"""``n`` classical RK4 steps of size ``h`` of :math:`\dot x = f(x, u, p)` with ``u`` held.

    Works on CasADi SX/MX and on NumPy arrays alike (``f`` is the CasADi ``plant_ode``).
    """
    for _ in range(n):
        k1 = f(x, u, p)
        k2 = f(x + h / 2 * k1, u, p)
        k3 = f(x + h / 2 * k2, u, p)
        k4 = f(x + h * k3, u, p)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def measurement(x):
    r"""The controller's measurement :math:`y = (\theta, \phi, \dot\theta, \dot\phi)` from the plant state."""
    return [x[0], x[2], x[1], x[3]]


def open_loop(model, x0, duration, p, u=0.0, rtol=1e-10, atol=1e-12, t_eval=None):
    """Integrate the plant alone with constant input ``u`` by scipy ``solve_ivp`` (DOP853).

    Returns the ``OdeResult``; used as the reference the fixed-step integration is checked against.
    """
    from scipy.integrate import solve_ivp

    f = model["plant_ode"]
    p = list(p)

    def rhs(_t, x):
        return np.asarray(f(x, u, p), dtype=float).ravel()

    return solve_ivp(rhs, (0.0, duration), np.asarray(x0, dtype=float), method="DOP853",
                     rtol=rtol, atol=atol, t_eval=t_eval)
