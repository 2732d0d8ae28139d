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
    import casadi as ca

    from .loader import EmittedModel

__all__ = ["rk4_step", "dormand_prince5_step", "DP_TABLEAU", "STEPS", "rk4", "rk4_function", "substepped_function", "measurement", "open_loop", "FALL_ANGLE",
           "BufferedFunction", "buffered"]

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


# The fifth-order solution of Dormand & Prince (1980), "A family of embedded Runge-Kutta formulae", J. Comput.
# Appl. Math. 6(1), Table 2 (the method behind MATLAB's ode45 and SciPy's RK45), used with a fixed step.
_DP_A = ((),
         (1 / 5,),
         (3 / 40, 9 / 40),
         (44 / 45, -56 / 15, 32 / 9),
         (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
         (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656))
_DP_B = (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84)
#: (A rows, b) of that formula, as the C floor harness prints it (export/floor_harness.py).
DP_TABLEAU = (_DP_A, _DP_B)


def dormand_prince5_step(f: Callable[[Any], Any], x: Any, h: Any) -> Any:
    r"""One fixed step of size ``h`` of :math:`\dot x = f(x)` by the Dormand-Prince fifth-order formula (six
    stages; the seventh only estimates the error); CasADi or NumPy values. The second integrator of the gates'
    verdicts (another tableau and order than :func:`rk4_step`)."""
    stages: list[Any] = []
    for row in _DP_A:
        stages.append(f(x + h * sum((a * k for a, k in zip(row, stages)), 0 * x)))
    return x + h * sum((b * k for b, k in zip(_DP_B, stages)), 0 * x)


#: name -> one fixed step (f, x, h) -> x_next: the explicit Runge-Kutta methods a simulated plant may use.
STEPS: dict[str, Callable[[Callable[[Any], Any], Any, Any], Any]] = {"rk4": rk4_step, "dp5": dormand_prince5_step}


def rk4(f: Callable[[Any, Any, Any], Any], x: V, u: Any, p: Any, h: Any, n: int) -> V:
    r"""``n`` RK4 steps (:func:`rk4_step`) of size ``h`` of :math:`\dot x = f(x, u, p)` with ``u`` held.

    ``f`` is the CasADi ``plant_ode`` (or any function of the same signature).
    """
    for _ in range(n):
        x = rk4_step(lambda v: f(v, u, p), x, h)
    return x


def rk4_function(name: str, f: Callable[..., Any], n_x: int, held: Sequence[tuple[str, int]],
                 step: Callable[[Callable[[Any], Any], Any, Any], Any] = rk4_step) -> "ca.Function":
    r"""One RK4 step (:func:`rk4_step`; ``step``: another of :data:`STEPS`) of :math:`\dot x = f(x, a_1, \dots)`
    with the arguments :math:`a_j` held, as the SX function ``name(x[n_x], h, a_1, ...) -> x_next``; ``held``:
    (name, size) of each :math:`a_j`. The substep of :func:`substepped_function`."""
    import casadi as ca

    x, h = ca.SX.sym("x", n_x), ca.SX.sym("h")
    args = [ca.SX.sym(arg, size) for arg, size in held]
    return ca.Function(name, [x, h, *args], [step(lambda v: f(v, *args), x, h)],
                       ["x", "h", *(arg for arg, _ in held)], ["x_next"])


def substepped_function(name: str, inputs: Sequence[Any], input_names: Sequence[str], output_names: Sequence[str],
                        x: Any, h: Any, held: Sequence[Any], rest: Sequence[Any], substep: "ca.Function",
                        substeps: int, outputs: Callable[..., list]) -> "ca.Function":
    r"""A sampled-data step whose plant moves by ``substeps`` calls of the RK4 step ``substep``
    (:func:`rk4_function`): ``name(*inputs) -> outputs(x_next, *rest)``.

    ``inputs`` are SX symbols; ``x`` (the state the substeps start from), ``h`` (their size), ``held`` (the
    substep's held arguments) and ``rest`` (the other parts of the outputs) are SX expressions of them, and
    ``outputs`` only concatenates. With one substep this is one SX function (``substep`` inlined: the same
    function as :func:`rk4` gives). With more it is an MX function: one SX function of everything but the
    substeps, then ``substeps`` calls of ``substep``, so the generated C holds the code of one RK4 step
    however many substeps there are (inlined, the C grows with the count: 10 substeps were 10 copies of the
    plant and 1.3-2.4 s of ``cc -O2``). Each call does the same floating-point operations in the same order
    as the inlined steps, so the results are bit-identical (tests/test_sim_substeps.py compares them; CasADi's
    VM runs the inlined form faster: ``Function.expand()``).
    """
    import casadi as ca

    if substeps == 1:
        return ca.Function(name, list(inputs), outputs(substep(x, h, *held), *rest), list(input_names),
                           list(output_names))
    parts = ca.Function(f"{name}_parts", list(inputs), [x, h, *held, *rest])
    symbols = [ca.MX.sym(n, v.sparsity()) for n, v in zip(input_names, inputs)]
    values = parts(*symbols)
    x_next, h_mx = values[0], values[1]
    held_mx, rest_mx = values[2:2 + len(held)], values[2 + len(held):]
    for _ in range(substeps):
        x_next = substep(x_next, h_mx, *held_mx)
    return ca.Function(name, symbols, outputs(x_next, *rest_mx), list(input_names), list(output_names))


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
