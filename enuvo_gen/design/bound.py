r"""The physical limit of recovery: the largest tilt from rest that some current within the limit brings back.

Beyond the paper (which states no current limit). The bound is what any controller at this current limit can
at best achieve, so ``design`` reports its region of attraction as a fraction of it.

**Problem** (on the derived plant ``plant_ode``, the paper's (1)-(2), state :math:`x = (\theta, \dot\theta,
\phi, \dot\phi)`, input the current :math:`u`): over a horizon :math:`T`, with :math:`N` intervals of
piecewise-constant current, find

.. math::

    \max_{\theta_0,\,u_0\ldots u_{N-1}} \theta_0 \quad\text{s.t.}\quad
    x_0 = (\theta_0, 0, 0, 0),\; x_{k+1} = \mathrm{RK4}(x_k, u_k, T/N),\;
    |u_k| \le u_\max,\; |\theta_k| \le 90^\circ,\; \theta_N = \dot\theta_N = 0

(direct multiple shooting, one RK4 step per interval, solved by IPOPT through ``casadi.Opti`` with the CasADi
graph expanded to SX). Only :math:`\theta` and :math:`\dot\theta` must return to zero: the wheel may end
anywhere and at any speed, since stopping the wheel is a second, slower task that does not limit recovery.

**Convergence**: the problem is solved twice, on :math:`(T, N)` and on :math:`(1.5T, 2N)`; the bound counts as
converged when the two agree within ``tol_deg`` (a longer horizon or a finer grid would find more otherwise).

**Initial guess**: the *static* angle :math:`\theta_s` at which the full current just cancels the body's angular
acceleration at rest (:math:`\ddot\theta(\theta_s, 0, 0, 0, u_\max) = 0`); beyond it the body accelerates away
at once whatever the current, so the optimum lies below it. It is reported too (``static_deg``).
"""
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

from ..errors import EnuvoError
from ..sim.plant import FALL_ANGLE, rk4_step

if TYPE_CHECKING:
    from ..sim.loader import EmittedModel

__all__ = ["BoundResult", "BoundError", "recoverable_tilt_bound", "static_tilt_limit"]

#: Default horizon [s] and intervals: 50 ms per interval; the result changed by < 1e-4 deg between
#: (2 s, 40), (3 s, 60), (3 s, 300) and (6 s, 300) at the paper's plant (1 A and 2 A).
HORIZON_S = 3.0
INTERVALS = 60


class BoundError(EnuvoError, RuntimeError):
    """The optimal-control bound could not be computed (solver failure, no finite answer)."""


@dataclass(frozen=True)
class BoundResult:
    """The largest recoverable tilt from rest at ``u_max`` [A], and the evidence behind it."""

    theta_max_deg: float    #: bound from (horizon_s, intervals)
    refined_deg: float      #: the same problem on (1.5 horizon, 2 intervals)
    static_deg: float       #: the initial guess: full current just cancels the tilt acceleration at rest
    u_max: float
    horizon_s: float
    intervals: int
    tol_deg: float

    @property
    def converged(self) -> bool:
        return abs(self.theta_max_deg - self.refined_deg) <= self.tol_deg

    @property
    def solver_note(self) -> str:
        """How the number was found, for reports: method, grids and both answers."""
        return (f"IPOPT on direct multiple shooting, {self.intervals} RK4 intervals over {self.horizon_s:g} s: "
                f"{self.theta_max_deg:.4f} deg; {2 * self.intervals} over {1.5 * self.horizon_s:g} s: "
                f"{self.refined_deg:.4f} deg; static limit {self.static_deg:.4f} deg")


def _tilt_acceleration(model: "EmittedModel", p: Sequence[float], theta: float, u: float) -> float:
    return float(model["plant_ode"]([theta, 0.0, 0.0, 0.0], u, list(p))[1])


def static_tilt_limit(model: "EmittedModel", p: Sequence[float], u_max: float) -> float:
    """Angle [rad] in (0, 90 deg) where the full current ``u_max`` just cancels the tilt acceleration at rest.

    Raises :class:`BoundError` when the full current overcomes gravity at every angle below 90 deg or at none.
    """
    from scipy.optimize import brentq

    lo, hi = 1e-9, FALL_ANGLE - 1e-9
    f_lo, f_hi = _tilt_acceleration(model, p, lo, u_max), _tilt_acceleration(model, p, hi, u_max)
    if not (f_lo < 0.0 < f_hi):
        raise BoundError(f"no static tilt limit below 90 deg at u_max = {u_max:g} A "
                         f"(tilt acceleration at rest {f_lo:.3g} at 0 deg, {f_hi:.3g} at 90 deg with full current)")
    return float(brentq(lambda th: _tilt_acceleration(model, p, th, u_max), lo, hi, xtol=1e-12))


def _solve(model: "EmittedModel", p: Sequence[float], u_max: float, horizon: float, intervals: int, guess: float) -> float:
    import casadi as ca

    f = model["plant_ode"]
    pv = ca.DM(list(p))
    opti = ca.Opti()
    X = opti.variable(4, intervals + 1)
    U = opti.variable(1, intervals)
    theta0 = opti.variable()
    h = horizon / intervals
    for k in range(intervals):
        def rhs(v: Any, u: Any = U[k]) -> Any:
            return f(v, u, pv)

        opti.subject_to(X[:, k + 1] == rk4_step(rhs, X[:, k], h))
    opti.subject_to(X[:, 0] == ca.vertcat(theta0, 0, 0, 0))
    opti.subject_to(opti.bounded(-u_max, U, u_max))
    opti.subject_to(opti.bounded(-FALL_ANGLE, X[0, :], FALL_ANGLE))
    opti.subject_to(X[0, intervals] == 0)
    opti.subject_to(X[1, intervals] == 0)
    opti.minimize(-theta0)
    opti.set_initial(theta0, guess)
    for k in range(intervals + 1):
        opti.set_initial(X[0, k], guess * (1.0 - k / intervals))
    opti.set_initial(U, u_max)
    opti.solver("ipopt", {"expand": True, "print_time": False},
                {"print_level": 0, "sb": "yes", "max_iter": 3000, "tol": 1e-10})
    try:
        solution: Any = opti.solve()
    except RuntimeError as exc:
        raise BoundError(f"optimal-control bound at u_max = {u_max:g} A: IPOPT did not converge "
                         f"({str(exc).splitlines()[-1][:120]})") from None
    value = float(solution.value(theta0))
    if not (math.isfinite(value) and 0.0 < value < FALL_ANGLE):
        raise BoundError(f"optimal-control bound at u_max = {u_max:g} A: no tilt in (0, 90) deg ({value!r} rad)")
    return math.degrees(value)


def recoverable_tilt_bound(model: "EmittedModel", p: Sequence[float], u_max: float, horizon_s: float = HORIZON_S,
                           intervals: int = INTERVALS, tol_deg: float = 0.01) -> BoundResult:
    """The largest tilt from rest [deg] that some current within ``u_max`` [A] brings upright (module docstring).

    ``p`` is the plant parameter vector (``plant_parameter_names`` order). Raises :class:`BoundError`.
    """
    if not (math.isfinite(u_max) and u_max > 0.0):
        raise BoundError(f"optimal-control bound: u_max must be a positive number of amperes, not {u_max!r}")
    static = static_tilt_limit(model, p, u_max)
    guess = 0.9 * static
    coarse = _solve(model, p, u_max, horizon_s, intervals, guess)
    refined = _solve(model, p, u_max, 1.5 * horizon_s, 2 * intervals, math.radians(coarse))
    return BoundResult(theta_max_deg=coarse, refined_deg=refined, static_deg=math.degrees(static), u_max=float(u_max),
                       horizon_s=float(horizon_s), intervals=int(intervals), tol_deg=float(tol_deg))
