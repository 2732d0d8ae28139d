r"""The plant: the emitted full nonlinear model ``plant_ode`` and its fixed-step RK4 integration.

State :math:`x = (\theta, \dot\theta, \phi, \dot\phi)`, input the motor current :math:`u` [A],
parameters :math:`p` in the order of ``controller_config.json`` (``plant_parameter_names``).
The plant parameters are an argument everywhere, so the simulated plant can differ from the
controller's nominal model.
"""
import functools
import threading
from typing import TYPE_CHECKING, Any, Callable, Sequence, TypeVar

import numpy as np

from enuvo_gen.conventions import packaged_conventions

if TYPE_CHECKING:
    from .loader import EmittedModel

__all__ = ["rk4_step", "rk4", "measurement", "open_loop", "FALL_ANGLE", "BufferedFunction", "buffered"]

#: |theta| at or beyond which the robot has fallen (the run ends there).
FALL_ANGLE = np.pi / 2

#: For each entry of the measurement y, its index in the plant state x (controller_config.json).
_Y_IN_X = packaged_conventions().y_in_x()

V = TypeVar("V")


def rk4_step(f: Callable[[Any], Any], x: V, h: Any) -> V:
    r"""One classical RK4 step of size ``h`` of :math:`\dot x = f(x)`: the only RK4 in the Python code.

    Works on CasADi SX/MX and on NumPy arrays alike.
    """
    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def rk4(f: Callable[[Any, Any, Any], Any], x: V, u: Any, p: Any, h: Any, n: int) -> V:
    r"""``n`` RK4 steps (:func:`rk4_step`) of size ``h`` of :math:`\dot x = f(x, u, p)` with ``u`` held.

    ``f`` is the CasADi ``plant_ode`` (or any function of the same signature).
    """
    for _ in range(n):
        x = rk4_step(lambda v: f(v, u, p), x, h)
    return x


def measurement(x: Sequence[Any]) -> list[Any]:
    r"""The controller's measurement :math:`y = (\theta, \phi, \dot\theta, \dot\phi)` from the plant state."""
    return [x[j] for j in _Y_IN_X]


def open_loop(model: "EmittedModel", x0: Sequence[float], duration: float, p: Sequence[float], u: float = 0.0,
              rtol: float = 1e-10, atol: float = 1e-12, t_eval: Sequence[float] | None = None) -> Any:
    """Integrate the plant alone with constant input ``u`` by scipy ``solve_ivp`` (DOP853).

    Returns the ``OdeResult``; used as the reference the fixed-step integration is checked against.
    """
    from scipy.integrate import solve_ivp

    f = model["plant_ode"]
    p = list(p)

    def rhs(_t: float, x: np.ndarray) -> np.ndarray:
        return np.asarray(f(x, u, p), dtype=float).ravel()

    return solve_ivp(rhs, (0.0, duration), np.asarray(x0, dtype=float), method="DOP853",
                     rtol=rtol, atol=atol, t_eval=t_eval)


class BufferedFunction:
    """A CasADi Function evaluated through its buffer: ``call(*free)`` sets the leading inputs (floats or float
    vectors), the trailing ``held`` inputs are set once, and returns every output as a new float array.

    The same evaluation as ``f(*free, *held)``, without building a DM per argument and per result (tens of
    microseconds a call, which a Python loop of 15 000 periods otherwise spends there). Not re-entrant: one
    per thread (:func:`buffered`).
    """

    def __init__(self, f: Any, *held: Sequence[float] | float) -> None:
        buffer: Any = f.buffer()
        self._buf, self._run = buffer
        n_free = f.n_in() - len(held)
        self._free = [np.zeros(f.nnz_in(j)) for j in range(n_free)]
        self._held = [np.ascontiguousarray(v, dtype=float).ravel() for v in held]
        for j, v in enumerate(self._free + self._held):
            self._buf.set_arg(j, v.data)
        self._out = [np.zeros(f.nnz_out(j)) for j in range(f.n_out())]
        for j, o in enumerate(self._out):
            self._buf.set_res(j, o.data)

    def __call__(self, *free: Any) -> list[np.ndarray]:
        for target, value in zip(self._free, free):
            target[:] = value
        self._run()
        return [o.copy() for o in self._out]


@functools.cache
def _buffered(model: "EmittedModel", name: str, held: tuple, thread: int) -> BufferedFunction:
    return BufferedFunction(model[name], *held)


def buffered(model: "EmittedModel", name: str, *held: float | tuple[float, ...]) -> BufferedFunction:
    """The generated function ``name`` of ``model`` with the trailing inputs ``held`` as a
    :class:`BufferedFunction`, memoised per model, function, held values and thread."""
    return _buffered(model, name, held, threading.get_ident())
