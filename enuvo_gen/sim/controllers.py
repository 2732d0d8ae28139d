r"""The controllers of Sections 3-6 on the emitted CasADi laws: continuous-time and sampled-data.

Every controller is one generated law ``controller_<mode>(s[10], y[4], gains[14], p[11]) -> (u, sdot)``
(``derive/controller.py``) with a gain vector and the controller's *nominal* plant parameters.

Decisions (taken from the derivation, documented in ``docs/simulation.md``):

* ``gamma_3`` carries the sign of :math:`g(0)`: the update law is :math:`\dot{\hat g} = \gamma_3 e_2
  (\xi + \hat\Gamma)` with :math:`\gamma_3 = \gamma_1/g` (Section 3.2, :math:`\dot V_3`), and
  :math:`g(0) = -0.0265 < 0` at the paper's parameters, so the paper's "6" is used as -6.
* initial estimates: :math:`\hat g(0) = g(0)` and :math:`\hat\Gamma(0) = \Gamma(0, 0) = 0` of the
  nominal model; the differentiators start at the first measurement with zero rate and zero bound.
* the LQ law is :math:`u = +Kz`, :math:`z = (\theta, \phi, \dot\theta, \dot\phi)`: the only order
  and sign under which the printed K stabilises the derived linearisation.
* sampled data (identical to the generated C): :math:`u_k = \mathrm{law}(s_k, y_k).u`,
  :math:`s_{k+1} = s_k + \Delta t\,\dot s_k` (forward Euler), :math:`u_k` held over the interval
  (ZOH), optionally clamped to :math:`\pm u_\max` after the law.

Beyond the paper (clearly labelled, never used in the paper's scenarios): the LQ law with a K from
the Riccati equation of the derived linearisation, and backstepping without the wheel term.
"""
import functools
import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, Sequence

import casadi as ca
import numpy as np

from enuvo_gen.conventions import packaged_conventions

from .errors import SimulationError
from .plant import STEPS, measurement, rk4_function, rk4_step, substepped_function

if TYPE_CHECKING:
    from enuvo_gen.params import Parameters

    from .loader import EmittedModel

__all__ = ["ControllerSpec", "paper_controller", "riccati_gain", "lqr_controller",
           "without_wheel_term", "controller", "CONTROLLER_NAMES", "PAPER_CONTROLLERS",
           "RICCATI_Q", "RICCATI_R", "loop_symbols", "split_loop_state", "step_function", "law_function",
           "plant_substep", "joint_rhs", "continuous_step_function"]

#: The paper's controllers: one per generated mode, in the paper's order (controller_config.json).
PAPER_CONTROLLERS = packaged_conventions().modes
#: Every controller the simulator knows; the last three are beyond the paper.
CONTROLLER_NAMES = PAPER_CONTROLLERS + ("lq_est_riccati", "bs_sf_nowheel", "bs_est_nowheel")

#: LQR weights for the Riccati variant, on z = (theta, phi, theta', phi') [rad, rad/s] and u [A].
#: Bryson-style: 5 deg of body angle, 1 rad of wheel angle and 1 A of current cost the same.
RICCATI_Q = (1.0 / math.radians(5.0) ** 2, 1.0, 0.0, 0.0)
RICCATI_R = 1.0

#: Labels of the controllers beyond the paper (the paper's modes are labelled in controller_config.json).
_LABELS = {
    "lq_est_riccati": "LQ (Riccati K) + velocity estimators [beyond the paper]",
    "bs_sf_nowheel": "backstepping, state feedback, no wheel term [beyond the paper]",
    "bs_est_nowheel": "backstepping + estimators, no wheel term [beyond the paper]",
}


@dataclass(frozen=True)
class ControllerSpec:
    """One controller: generated law ``mode``, its gains (config order) and nominal plant vector."""

    name: str
    mode: str
    gains: tuple[float, ...]
    nominal: tuple[float, ...]
    label: str = ""

    def law(self, model: "EmittedModel") -> ca.Function:
        return model[f"controller_{self.mode}"]

    def g0(self, model: "EmittedModel") -> float:
        return model.g0(self.nominal)

    def initial_state(self, model: "EmittedModel", x0: "Sequence[float] | np.ndarray") -> np.ndarray:
        """s(0) by the rules of ``controller_config.json`` (``initial_state``), with g(0) of this
        controller's nominal model and the measurement of the plant state ``x0``."""
        conventions = model.conventions
        y0 = {name: float(x0[j]) for name, j in zip(conventions.measurement_names, conventions.y_in_x())}
        return np.array(conventions.initial_controller_state(self.g0(model), y0))

    def evaluate(self, model: "EmittedModel", s: Sequence[float], y: Sequence[float]) -> tuple[float, np.ndarray]:
        """(u, sdot) of the continuous-time law at controller state ``s`` and measurement ``y``."""
        u, sdot = self.law(model)(s, y, list(self.gains), list(self.nominal))
        return float(u), np.asarray(sdot, dtype=float).ravel()


def paper_controller(model: "EmittedModel", mode: str, params: "Parameters | None" = None) -> ControllerSpec:
    """The paper's controller ``mode`` with the paper's gains.

    Without ``params`` the gains and nominal plant come from ``controller_config.json``; with a
    :class:`enuvo_gen.params.Parameters` they come from that file (the gains of
    ``gains_signed_by_g0`` signed by its g(0), :func:`enuvo_gen.conventions.signed_gains`).
    """
    if mode not in PAPER_CONTROLLERS:
        raise SimulationError(f"unknown controller mode {mode!r}; known: {', '.join(PAPER_CONTROLLERS)}")
    if params is None:
        gains, nominal = model.gains(mode), model.plant_parameters
    else:
        nominal = tuple(params.plant_vector())
        gains = tuple(model.conventions.signed_gains(params.gain_vector(model.gain_set(mode)), model.g0(nominal)))
    return ControllerSpec(mode, mode, tuple(float(v) for v in gains), tuple(float(v) for v in nominal),
                          model.conventions.mode(mode).label)


def riccati_gain(model: "EmittedModel", p: Sequence[float], Q: Sequence[float] = RICCATI_Q,
                 R: float = RICCATI_R) -> tuple[float, ...]:
    r"""K (order z = (theta, phi, theta', phi'), law u = +K z) from the continuous Riccati equation.

    Solves :math:`A^TP + PA - PBR^{-1}B^TP + Q = 0` on the derived linearisation at ``p``
    (state order (theta, theta', phi, phi')) and returns :math:`K = -R^{-1}B^TP` reordered to z.
    """
    from scipy.linalg import solve_continuous_are

    A, B = model.linearization(p)
    order = model.conventions.z_in_x()        # z index -> x index (lq_state_names in plant_state_names)
    n = len(order)
    Qx = np.zeros((n, n))
    Qx[order, order] = Q
    P = solve_continuous_are(A, B, Qx, np.array([[R]]))
    Kx = -(B.T @ P) / R
    return tuple(float(v) for v in Kx.ravel()[order])


def lqr_controller(model: "EmittedModel", params: "Parameters | None" = None) -> ControllerSpec:
    """[beyond the paper] lq_est with K from :func:`riccati_gain` at the nominal model."""
    base = paper_controller(model, "lq_est", params)
    gains = list(base.gains)
    for j, value in zip(model.conventions.group_indices("lq"), riccati_gain(model, base.nominal)):
        gains[j] = value
    return replace(base, name="lq_est_riccati", gains=tuple(gains), label=_LABELS["lq_est_riccati"])


def without_wheel_term(spec: ControllerSpec) -> ControllerSpec:
    """[beyond the paper] the backstepping law with q_1 = q_2 = q_3 = 0 (friction compensation kept)."""
    gains = list(spec.gains)
    for j in packaged_conventions().group_indices("wheel"):
        gains[j] = 0.0
    name = f"{spec.name}_nowheel"
    return replace(spec, name=name, gains=tuple(gains), label=_LABELS.get(name, name))


def controller(model: "EmittedModel", name: str, params: "Parameters | None" = None) -> ControllerSpec:
    """Any controller of :data:`CONTROLLER_NAMES` by name."""
    if name in PAPER_CONTROLLERS:
        return paper_controller(model, name, params)
    if name == "lq_est_riccati":
        return lqr_controller(model, params)
    if name in ("bs_sf_nowheel", "bs_est_nowheel"):
        return without_wheel_term(paper_controller(model, name[: -len("_nowheel")], params))
    raise SimulationError(f"unknown controller {name!r}; known: {', '.join(CONTROLLER_NAMES)}")


def loop_symbols(model: "EmittedModel", kind: Any = ca.SX) -> tuple[Any, Any, Any, Any]:
    """Symbols ``w`` (closed-loop state (s, x)), ``gains``, ``p_nom``, ``p_plant`` sized by the model's conventions."""
    n = model.conventions.sizes
    return (kind.sym("w", model.conventions.loop_state_size), kind.sym("gains", n["gains"]),
            kind.sym("p_nom", n["plant_parameters"]), kind.sym("p_plant", n["plant_parameters"]))


def split_loop_state(model: "EmittedModel", w: Any) -> tuple[Any, Any]:
    """(s, x) of the closed-loop state w = (s, x)."""
    n_s = model.conventions.sizes["controller_state"]
    return w[:n_s], w[n_s:]


def _sampled_law(model: "EmittedModel", mode: str) -> tuple[list, Any, Any, Any]:
    r"""The controller half of a sampling interval in SX: the symbols (w, gains, p_nom, p_plant, dt, u_max) and
    x, :math:`u_k = \mathrm{sat}_{u_\max}(\mathrm{law}(s_k, y_k).u)`, :math:`s_{k+1} = s_k + \Delta t\,\dot s_k`."""
    w, gains, p_nom, p_plant = loop_symbols(model)
    dt = ca.SX.sym("dt")
    u_max = ca.SX.sym("u_max")
    s, x = split_loop_state(model, w)
    u_law, sdot = model[f"controller_{mode}"](s, ca.vertcat(*measurement(x)), gains, p_nom)
    u = ca.fmin(ca.fmax(u_law, -u_max), u_max)
    return [w, gains, p_nom, p_plant, dt, u_max], x, u, s + dt * sdot


def step_function(model: "EmittedModel", mode: str, substeps: int) -> ca.Function:
    r"""One sampling interval as a CasADi function (the sampled-data rule of the generated C).

    ``step(w[14], gains[14], p_nom[11], p_plant[11], dt, u_max) -> (w_next[14], u)`` with
    :math:`w = (s, x)`: :math:`u_k = \mathrm{sat}_{u_\max}(\mathrm{law}(s_k, y_k).u)`,
    :math:`s_{k+1} = s_k + \Delta t\,\dot s_k`, and :math:`x_{k+1}` from ``substeps`` RK4 steps of
    the plant over :math:`\Delta t` with :math:`u_k` held. ``u_max = inf`` means no saturation. The
    substeps are calls of one RK4 step (:func:`~enuvo_gen.sim.plant.substepped_function`: the C does not
    grow with their count).
    """
    inputs, x, u, s_next = _sampled_law(model, mode)
    dt, p_plant = inputs[4], inputs[3]
    return substepped_function(
        f"step_{mode}_{substeps}", inputs, ["w", "gains", "p_nom", "p_plant", "dt", "u_max"], ["w_next", "u"],
        x, dt / substeps, [u, p_plant], [s_next, u], plant_substep(model), substeps,
        lambda x_next, s_k, u_k: [ca.vertcat(s_k, x_next), u_k])


def law_function(model: "EmittedModel", mode: str) -> ca.Function:
    """The controller half of :func:`step_function` alone: ``law_<mode>(w, gains, p_nom, dt, u_max) -> (s_next,
    u)`` (the batch driver, ``sim/batch.py``, runs the plant's substeps after it with :func:`plant_substep`)."""
    inputs, _, u, s_next = _sampled_law(model, mode)
    w, gains, p_nom, _, dt, u_max = inputs
    return ca.Function(f"law_{mode}", [w, gains, p_nom, dt, u_max], [s_next, u],
                       ["w", "gains", "p_nom", "dt", "u_max"], ["s_next", "u"])


@functools.cache
def plant_substep(model: "EmittedModel", method: str = "rk4") -> ca.Function:
    """One RK4 step of the plant with the current held: ``rk4_plant(x[4], h, u, p[11]) -> x_next`` (memoised
    per model); ``method`` "dp5": one Dormand-Prince 5 step instead (``dp5_plant``, sim/plant.py's ``STEPS``)."""
    return rk4_function(f"{method}_plant", model["plant_ode"], len(model.conventions.plant_state_names),
                        [("u", 1), ("p", model.conventions.sizes["plant_parameters"])], step=STEPS[method])


def joint_rhs(model: "EmittedModel", mode: str) -> tuple[ca.Function, ca.Function]:
    r"""Continuous-time closed loop :math:`\dot w = (\dot s, f(x, u))` as an SX function with Jacobian.

    ``rhs(w[14], gains, p_nom, p_plant) -> (wdot[14], u)``, ``jac(w, gains, p_nom, p_plant) -> J``.
    """
    w, gains, p_nom, p_plant = loop_symbols(model)
    s, x = split_loop_state(model, w)
    u, sdot = model[f"controller_{mode}"](s, ca.vertcat(*measurement(x)), gains, p_nom)
    wdot = ca.vertcat(sdot, model["plant_ode"](x, u, p_plant))
    rhs = ca.Function(f"joint_{mode}", [w, gains, p_nom, p_plant], [wdot, u])
    jac = ca.Function(f"joint_jac_{mode}", [w, gains, p_nom, p_plant], [ca.jacobian(wdot, w)])
    return rhs, jac


def continuous_step_function(model: "EmittedModel", mode: str, h: float, n_inner: int) -> ca.Function:
    r"""``n_inner`` RK4 steps of size ``h`` of the joint continuous-time closed loop.

    ``macro(w[14], gains, p_nom, p_plant) -> (w_next[14], u)``, ``u`` the law at ``w``. The law is
    re-evaluated at every RK4 stage (no hold): the continuous-time controller.
    """
    rhs, _ = joint_rhs(model, mode)
    w, gains, p_nom, p_plant = loop_symbols(model)

    def f(v: Any) -> Any:
        return rhs(v, gains, p_nom, p_plant)[0]

    one = ca.Function("rk4_joint", [w, gains, p_nom, p_plant], [rk4_step(f, w, h)])
    inner = one.mapaccum("rk4_inner", n_inner)
    W, G, PN, PP = loop_symbols(model, ca.MX)
    w_all = inner(W, G, PN, PP)
    u0 = rhs(W, G, PN, PP)[1]
    tag = f"{h:.3e}".replace(".", "p").replace("-", "m").replace("+", "")
    return ca.Function(f"cont_{mode}_{tag}_{n_inner}", [W, G, PN, PP], [w_all[:, -1], u0],
                       ["w", "gains", "p_nom", "p_plant"], ["w_next", "u"])
