r"""Continuous-time closed loop with local error control: LSODA (primary) or Radau, ending at a fall.

Why these integrators. The joint plant + controller ODE is stiff: the adaptation drives
:math:`\hat g` from :math:`g(0) = -0.026` to hundreds within milliseconds, and the loop's fastest
mode moves with it (the bs_sf wheel loop alone is :math:`q_2\delta \approx 4.6\cdot10^4` rad/s).
A fixed explicit step without error control cannot follow that (the former fixed-step RK4 at
10 us published a fall from 60 deg that vanished at 5 us). Both integrators here have local error
control with step rejection and cope with stiffness:

* **LSODA** (primary): ODEPACK's Fortran LSODA through scipy ``solve_ivp``: variable-order
  Adams (non-stiff) / BDF (stiff) multistep with automatic stiffness detection, Newton on the
  exact Jacobian of the compiled CasADi right-hand side. Chosen as the primary because its
  stepping runs in Fortran: 5-10x faster here than scipy's Python Radau at the same tolerance,
  which keeps a checked fig3 (six integrations) within the 2 s budget.
* **Radau** (second, independent): ``solve_ivp(method="Radau")``, 3-stage Radau IIA (order 5,
  L-stable, one-step implicit), same Jacobian — a different method family, error estimator and
  implementation. Both share ``solve_ivp``'s event location, so the fall (|theta| = 90 deg,
  terminal event) is located, not integrated into a blow-up; CasADi's CVODES (BDF like LSODA's
  stiff branch, so less independent) has no such terminal event in a simple form.

The switching term. The differentiator (14) has :math:`-\hat\epsilon\,\mathrm{sgn}(\hat x - x)`,
which makes the right-hand side discontinuous on :math:`e = \hat x - x = 0`, where the observer
slides (Filippov) and an event locator would chatter (Zeno). It is regularised:
:math:`\mathrm{sgn}(e) \approx \tanh(e/w)` with width ``w`` (default
:data:`DEFAULT_SGN_WIDTH` = 1e-6 rad, far below any encoder's resolution). The emitted law is not
changed: the runtime adds :math:`\hat\epsilon\,(\mathrm{sgn}(e) - \tanh(e/w))` to the two
:math:`\dot{\hat x}` rates of the emitted ``controller_<mode>`` (only in laws whose
:math:`\dot{\hat x}` depends on :math:`\hat\epsilon`, i.e. the estimator modes). The sampled-data
law and the generated C keep the exact sgn. That the width does not decide a verdict is checked
on every run (``convergence.py``: ``w`` and ``w/10`` must agree).
"""
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

import casadi as ca
import numpy as np

from enuvo_gen.conventions import packaged_conventions

from .controllers import loop_symbols, split_loop_state
from .errors import SimulationError
from .plant import FALL_ANGLE, measurement

if TYPE_CHECKING:
    from .loader import EmittedModel

__all__ = ["INTEGRATORS", "DEFAULT_RTOL", "DEFAULT_ATOL", "DEFAULT_SGN_WIDTH", "MAX_RHS_CALLS",
           "CALL_COST", "COMMAND_CALL_BUDGET", "CallBudget", "regularised_rhs", "uses_switching", "ContinuousResult", "integrate"]

#: Continuous-time integrators (``SimOptions.integrator``); "rk4" is the former fixed-step scheme,
#: kept only to show its artefact (never used by the CLI).
INTEGRATORS = ("lsoda", "radau", "rk4")
#: Default relative / absolute local error tolerance (states are O(1) rad, rad/s, A s^2/rad).
DEFAULT_RTOL = 1e-6
DEFAULT_ATOL = 1e-9
#: Width w of tanh(e/w), the regularised sgn(e) of the differentiator (14) [rad].
DEFAULT_SGN_WIDTH = 1e-6
#: A run that needs more right-hand-side calls than this is stopped and reported as failed.
MAX_RHS_CALLS = 2_000_000
#: What one right-hand-side call of each integrator spends of a :class:`CallBudget`. A Radau call carries its
#: Newton iteration's LU solves: measured here (fig6 at rtol 1e-10), 128 us a call against LSODA's 54 us.
CALL_COST = {"lsoda": 1, "radau": 3}
#: The budget of one ``simulate`` command (its runs and their refinements together). The paper's scenarios at
#: the default tolerances spend at most 0.2 M; the documented edge (rtol 1e-10, atol 1e-12, sgn width 1e-7,
#: 100 s) would spend 5 M (3.5 minutes here) and stops at this budget within a minute, reported as a failed,
#: unconverged run, never as a verdict.
COMMAND_CALL_BUDGET = 1_200_000


class CallBudget:
    """Right-hand-side calls left to a group of runs that share it (a command's runs and their refinements): the
    run that exhausts it stops and is reported failed, so the group's cost is bounded whatever its tolerances."""

    def __init__(self, total: int) -> None:
        if total < 1:
            raise SimulationError(f"a call budget must be at least 1 call, got {total!r}")
        self.total = total
        self.left = total

    def spend(self, cost: int) -> bool:
        """Take ``cost`` calls from what is left; False (nothing taken) when that is not enough."""
        if cost > self.left:
            return False
        self.left -= cost
        return True


def _index(names: Sequence[str], name: str) -> int:
    return list(names).index(name)


def uses_switching(model: "EmittedModel", mode: str) -> bool:
    """True if the emitted law's xhat rates contain the differentiator's eps_hat sgn(e) term."""
    n = model.conventions.sizes
    s = ca.SX.sym("s", n["controller_state"])
    y = ca.SX.sym("y", n["measurement"])
    g = ca.SX.sym("g", n["gains"])
    p = ca.SX.sym("p", n["plant_parameters"])
    _, sdot = model[f"controller_{mode}"](s, y, g, p)
    names = model.controller_state_names
    return bool(ca.depends_on(sdot[_index(names, "xhat_theta")], s[_index(names, "epsilonhat_theta")]))


def regularised_rhs(model: "EmittedModel", mode: str) -> tuple[ca.Function, ca.Function]:
    r"""``f(w[14], gains, p_nom, p_plant, width) -> (wdot[14], u)`` and its Jacobian in w.

    :math:`w = (s, x)`; the law is the emitted ``controller_<mode>`` evaluated continuously, with
    sgn(e) of each differentiator replaced by tanh(e/width) (see the module docstring).
    """
    w, gains, p_nom, p_plant = loop_symbols(model)
    width = ca.SX.sym("width")
    s, x = split_loop_state(model, w)
    y = ca.vertcat(*measurement(x))
    u, sdot = model[f"controller_{mode}"](s, y, gains, p_nom)
    if uses_switching(model, mode):
        names, meas = model.controller_state_names, list(model.config["measurement_names"])
        rows = []
        for j in range(s.shape[0]):
            rows.append(sdot[j])
        for sig in ("theta", "phi"):
            i_x, i_e = _index(names, f"xhat_{sig}"), _index(names, f"epsilonhat_{sig}")
            e = s[i_x] - y[_index(meas, sig)]
            rows[i_x] = sdot[i_x] + s[i_e] * (ca.sign(e) - ca.tanh(e / width))
        sdot = ca.vertcat(*rows)
    wdot = ca.vertcat(sdot, model["plant_ode"](x, u, p_plant))
    args = [w, gains, p_nom, p_plant, width]
    names_in = ["w", "gains", "p_nom", "p_plant", "width"]
    rhs = ca.Function(f"creg_{mode}", args, [wdot, u], names_in, ["wdot", "u"])
    jac = ca.Function(f"creg_jac_{mode}", args, [ca.densify(ca.jacobian(wdot, w))], names_in, ["J"])
    return rhs, jac


class _Fast:
    """A CasADi function called through its buffer: set the parameters once, then x -> outputs."""

    def __init__(self, f: Any, params: Sequence[Any]) -> None:
        self.buf, self.run = f.buffer()
        self.w = np.zeros(f.nnz_in(0))
        self.params = [np.asarray(p, dtype=float).ravel().copy() for p in params]
        self.buf.set_arg(0, self.w.data)
        for j, p in enumerate(self.params):
            self.buf.set_arg(j + 1, p.data)
        self.outs = [np.zeros(f.nnz_out(j)) for j in range(f.n_out())]
        for j, o in enumerate(self.outs):
            self.buf.set_res(j, o.data)

    def __call__(self, w: np.ndarray) -> list[np.ndarray]:
        self.w[:] = w
        self.run()
        return self.outs


@dataclass(frozen=True)
class ContinuousResult:
    """``t`` output times (and the fall time last, if it fell), ``w`` (n x 14), ``u`` (n), max |u|
    over output times and accepted solver steps, ``status`` ("done", "fell", "failed"), ``nfev``."""

    t: np.ndarray
    w: np.ndarray
    u: np.ndarray
    max_abs_u: float
    status: str
    message: str
    nfev: int


def _u_along(rhs_f: ca.Function, W: np.ndarray, params: Sequence[Any]) -> np.ndarray:
    """The law's u at every row of W, in one mapped call (parameters broadcast)."""
    if len(W) == 0:
        return np.zeros(0)
    _, U = rhs_f.map(len(W))(np.asarray(W, dtype=float).T, *[np.asarray(p, dtype=float) for p in params])
    return np.asarray(U, dtype=float).ravel()


class _TooManyCalls(Exception):
    pass


#: Index of theta in the closed-loop state w = (s, x).
_THETA_IN_W = (packaged_conventions().sizes["controller_state"]
               + packaged_conventions().plant_state_names.index("theta"))


def _fall_event(_t: float, w: np.ndarray) -> float:
    return float(abs(w[_THETA_IN_W]) - FALL_ANGLE)


setattr(_fall_event, "terminal", True)        # solve_ivp: stop at the fall


def _check_integrator(integrator: str, rtol: float, atol: float) -> None:
    """SimulationError for an integrator other than radau or lsoda, or tolerances that are not positive numbers."""
    if integrator not in ("radau", "lsoda"):
        raise SimulationError(f"integrator must be radau or lsoda here, got {integrator!r}")
    if not (rtol > 0 and atol > 0 and math.isfinite(rtol) and math.isfinite(atol)):
        raise SimulationError(f"rtol and atol must be positive numbers, got {rtol!r}, {atol!r}")


class _CountedLoop:
    """The closed loop's right-hand side and Jacobian as ``solve_ivp`` calls them, the right-hand side's calls
    counted (more than :data:`MAX_RHS_CALLS`, or more than ``budget`` has left, raise _TooManyCalls)."""

    def __init__(self, rhs: "_Fast", jac: "_Fast", budget: "CallBudget | None", cost: int) -> None:
        self.rhs, self.jac = rhs, jac
        self.budget, self.cost = budget, cost
        self.calls = 0

    def f(self, _t: float, w: np.ndarray) -> np.ndarray:
        """dw/dt at ``w``."""
        self.calls += 1
        if self.calls > MAX_RHS_CALLS:
            raise _TooManyCalls(f"more than {MAX_RHS_CALLS} right-hand-side calls")
        if self.budget is not None and not self.budget.spend(self.cost):
            raise _TooManyCalls(f"the budget of {self.budget.total} right-hand-side calls shared by this run and "
                                "its refinements is spent")
        return self.rhs(w)[0].copy()

    def jf(self, _t: float, w: np.ndarray) -> np.ndarray:
        """The Jacobian of dw/dt at ``w`` (square, from CasADi's column-major output)."""
        return self.jac(w)[0].reshape(len(w), len(w), order="F").copy()


def integrate(functions: tuple[ca.Function, ca.Function], w0: np.ndarray, params: tuple, duration: float,
              output_rate: float, integrator: str = "lsoda", rtol: float = DEFAULT_RTOL,
              atol: float = DEFAULT_ATOL, budget: "CallBudget | None" = None) -> "ContinuousResult":
    """Integrate the joint closed loop from ``w0`` for ``duration`` with ``solve_ivp``.

    ``functions`` = (rhs, jac) from :func:`regularised_rhs` (compiled or not); ``params`` = (gains, p_nom, p_plant,
    width). Stops at |theta| = 90 deg (terminal event); a run that spends ``budget`` (each call costing
    :data:`CALL_COST` of the integrator) stops there, failed.
    """
    from scipy.integrate import solve_ivp

    _check_integrator(integrator, rtol, atol)
    rhs_f, jac_f = functions
    loop = _CountedLoop(_Fast(rhs_f, params), _Fast(jac_f, params), budget, CALL_COST[integrator])
    n = max(1, int(round(duration * output_rate)))
    t_out = np.arange(n + 1) / output_rate
    try:
        with np.errstate(all="ignore"):
            sol = solve_ivp(loop.f, (0.0, t_out[-1]), np.asarray(w0, dtype=float), method=integrator.upper()
                            if integrator == "lsoda" else "Radau", jac=loop.jf, rtol=rtol, atol=atol,
                            events=_fall_event, dense_output=True)
    except _TooManyCalls as stop:
        return ContinuousResult(np.array([0.0]), np.asarray(w0, dtype=float)[None, :], np.array([loop.rhs(w0)[1][0]]),
                                math.nan, "failed", str(stop), loop.calls)
    return _sampled_result(sol, t_out, w0, rhs_f, params, loop.calls)


def _sampled_result(sol: Any, t_out: np.ndarray, w0: np.ndarray, rhs_f: ca.Function, params: tuple,
                    calls: int) -> "ContinuousResult":
    """The solution at the output times up to where it stopped (its last state appended when it fell or failed
    between two output times), the current along it, the peak current over the output and the solver's steps,
    and the status (fell, done or failed)."""
    t_stop = float(sol.t[-1])
    fell = sol.status == 1 and len(sol.t_events[0]) > 0
    keep = t_out[t_out <= t_stop]
    W = sol.sol(keep).T if len(keep) > 1 else np.asarray(w0, dtype=float)[None, :]
    if fell or (len(keep) and keep[-1] < t_stop - 1e-12 and sol.status != 0):
        W = np.vstack([W, sol.y[:, -1]])
        keep = np.append(keep, t_stop)
    u = _u_along(rhs_f, W, params)
    u_steps = _u_along(rhs_f, sol.y.T, params)
    max_u = float(max(np.max(np.abs(u)), np.max(np.abs(u_steps))))
    status = "fell" if fell else ("done" if sol.status == 0 else "failed")
    return ContinuousResult(keep, W, u, max_u, status, sol.message, calls)
