r"""The controllers of Sections 3-6 as one state-space law per mode, ready for code generation.

A law maps (controller state :math:`s`, measurement :math:`y`, gains, plant parameters) to the
motor current :math:`u` and the state rate :math:`\dot s`:

* ``s = (x_1, phi_int, ghat, Gammahat, xhat_theta, theta1hat_theta, epsilonhat_theta,
  xhat_phi, theta1hat_phi, epsilonhat_phi)`` (10 entries),
* ``y = (theta, phi, theta_d, phi_d)``: measured angles and, in state feedback, measured rates,
* ``gains = (c_1, c_2, lambda_1, gamma_2, gamma_3, q_1, q_2, q_3, k, gamma, K_1, K_2, K_3, K_4)``.

Modes: ``bs_sf`` (adaptive backstepping + wheel term, measured rates), ``bs_est`` (the same with
the rates replaced by the differentiator estimates of Section 5) and ``lq_est`` (Section 6.3's
LQ law on the estimates). The sampled-data controller advances :math:`s` by one forward-Euler
step :math:`s_{k+1} = s_k + \Delta t\,\dot s_k` with :math:`u_k` computed from :math:`s_k`
(zero-order hold): the same rule in the Python simulator, CasADi and C.
"""
from dataclasses import dataclass
from typing import Literal, Sequence

import sympy as sp

from . import backstepping as bs
from . import differentiator as df
from .symbols import phi, phi_d, theta, theta_d

__all__ = ["Mode", "MODE_TABLE", "MODES", "MODE_ENUM", "CONTROLLER_STATE", "MEASUREMENT", "LQ_STATE", "GAINS",
           "GAIN_GROUPS", "GAINS_SIGNED_BY_G", "InitialRule", "INITIAL_STATE", "ControllerLaw"]


@dataclass(frozen=True)
class Mode:
    """One controller mode: every fact about it that a consumer needs, decided here once.

    Written into ``controller_config.json`` (``modes.<name>``) by ``codegen/controller_config.py``;
    the C context, the specs, the simulator and the export read it there (or from the Model).

    Attributes
    ----------
    name : str
        ``bs_sf``, ``bs_est`` or ``lq_est`` (the generated function is ``controller_<name>``).
    law : {"backstepping", "lq"}
        Adaptive backstepping + wheel term (Sections 3-4) or the LQ law (Section 6.3).
    uses_estimates : bool
        The law reads the differentiator estimates of Section 5 instead of measured rates.
    gain_set : str
        The parameter file's gain table (Section 6: state vs output feedback).
    label : str
        A human name (plots, tables, the export README).
    equations : str
        The paper's equations the law implements (comments of the generated C).
    """

    name: str
    law: Literal["backstepping", "lq"]
    uses_estimates: bool
    gain_set: str
    label: str
    equations: str

    @property
    def enum_value(self) -> int:
        """The C enum value: the index in :data:`MODE_ENUM`."""
        return MODE_ENUM.index(self.name)


#: The controller modes in the paper's order (Section 6: fig3 bs_sf, fig4 bs_est, fig5/6 lq_est).
MODE_TABLE = (
    Mode("bs_sf", "backstepping", False, "state_feedback", "backstepping, state feedback (paper)",
         "(6)-(9), Section 3.2 update laws, Section 4 wheel term"),
    Mode("bs_est", "backstepping", True, "output_feedback", "backstepping + velocity estimators (paper)",
         "(6)-(9), Section 3.2 update laws, Section 4 wheel term, differentiator (14)-(15)"),
    Mode("lq_est", "lq", True, "output_feedback", "LQ (paper K) + velocity estimators (paper)",
         "Section 6.3 LQ law, differentiator (14)-(15)"),
)
MODES = tuple(m.name for m in MODE_TABLE)
#: The same modes in the order of their C enum values 0, 1, 2 and of the generated functions.
MODE_ENUM = tuple(sorted(MODES))


def _estimator_state(tag: str) -> tuple[sp.Symbol, ...]:
    return tuple(sp.Symbol(f"{name}_{tag}", real=True) for name in ("xhat", "theta1hat", "epsilonhat"))


XHAT_THETA = _estimator_state("theta")
XHAT_PHI = _estimator_state("phi")

CONTROLLER_STATE = (bs.x_1, bs.phi_int, bs.g_hat, bs.Gamma_hat) + XHAT_THETA + XHAT_PHI

MEASUREMENT = (theta, phi, theta_d, phi_d)


@dataclass(frozen=True)
class InitialRule:
    """How one controller state starts: a constant, g(0) of the nominal model, or a first measurement.

    ``kind`` is ``"constant"`` (``value``), ``"g0"`` (g at the upright of the controller's nominal
    plant) or ``"measurement"`` (``measurement``: the name of an entry of :data:`MEASUREMENT`, its
    value at t = 0). Written into ``controller_config.json`` as ``{"kind": ..., ...}``; one
    interpreter per side reads it (``enuvo_gen.conventions.initial_controller_state`` for the
    simulator, ``codegen/c_context.py`` for the C init function).
    """

    kind: Literal["constant", "g0", "measurement"]
    value: float = 0.0
    measurement: str = ""

    def __post_init__(self) -> None:
        if self.kind == "measurement" and self.measurement not in {s.name for s in MEASUREMENT}:
            raise ValueError(f"initial rule: {self.measurement!r} is not a measurement")
        if self.kind not in ("constant", "g0", "measurement"):
            raise ValueError(f"initial rule: unknown kind {self.kind!r}")


_ZERO = InitialRule("constant", 0.0)

#: s(0) per controller state. ghat(0) = g(0) and Gammahat(0) = Gamma(0, 0) = 0 start the estimates
#: at the nominal model; theta1hat(0) = 0 is what (16) assumes; the observers start at the first
#: measured angle with a zero bound estimate.
INITIAL_STATE: dict[sp.Symbol, InitialRule] = {
    bs.x_1: _ZERO, bs.phi_int: _ZERO, bs.g_hat: InitialRule("g0"), bs.Gamma_hat: _ZERO,
    XHAT_THETA[0]: InitialRule("measurement", measurement=theta.name), XHAT_THETA[1]: _ZERO, XHAT_THETA[2]: _ZERO,
    XHAT_PHI[0]: InitialRule("measurement", measurement=phi.name), XHAT_PHI[1]: _ZERO, XHAT_PHI[2]: _ZERO,
}
#: The LQ law's state z = (theta, phi, theta', phi') (Section 6.3; u = +K z is the only convention
#: under which the printed K stabilises the derived linearisation); decided with the law in backstepping.py.
LQ_STATE = bs.LQ_STATE

#: The gain vector by group, in vector order: the backstepping law (Section 3), the wheel term
#: (Section 4), the differentiator (Section 5) and the LQ gain (Section 6.3).
GAIN_GROUPS = {
    "backstepping": (bs.c_1, bs.c_2, bs.lambda_1, bs.gamma_2, bs.gamma_3),
    "wheel": (bs.q_1, bs.q_2, bs.q_3),
    "differentiator": (df.k, df.gamma),
    "lq": bs.LQ_GAIN,
}
GAINS = tuple(s for group in GAIN_GROUPS.values() for s in group)

#: Gains the controller uses with the sign of g(0): the update law needs gamma_3 = gamma_1/g
#: (Section 3.2, V3_dot; verify id ``update_law_approx``), so the parameter file's gamma_3 gives
#: the magnitude and g(0) of the nominal model the sign (negative at the paper's values).
GAINS_SIGNED_BY_G = (bs.gamma_3,)


def _differentiator_rates(state: Sequence[sp.Symbol], measured: sp.Symbol) -> list[sp.Expr]:
    """(14)-(15) for one signal, with the generic symbols replaced by this signal's."""
    d = df.Differentiator()
    subs = {df.x_hat: state[0], df.theta1_hat: state[1], df.eps_hat: state[2], df.x_meas: measured}
    return [r.subs(subs, simultaneous=True) for r in d.rhs]


@dataclass(frozen=True)
class ControllerLaw:
    """u and s_dot of one mode, in the symbols above (theta_ref = 0 as in the paper)."""

    mode: Mode

    @classmethod
    def named(cls, name: str) -> "ControllerLaw":
        """The law of the mode called ``name`` in :data:`MODE_TABLE`."""
        for mode in MODE_TABLE:
            if mode.name == name:
                return cls(mode)
        raise ValueError(f"unknown controller mode {name!r}; known: {', '.join(MODES)}")

    @property
    def uses_estimates(self) -> bool:
        return self.mode.uses_estimates

    def _rates_used(self) -> tuple[sp.Symbol, sp.Symbol]:
        """(omega, phi') used by the law: measured, or the differentiator estimates theta1hat."""
        if self.uses_estimates:
            return XHAT_THETA[1], XHAT_PHI[1]
        return theta_d, phi_d

    def _reference_free(self, expr: sp.Expr) -> sp.Expr:
        return expr.subs({bs.theta_ref: 0, bs.theta_ref_d: 0, bs.theta_ref_dd: 0})

    @property
    def signals(self) -> dict[str, sp.Expr]:
        """Named intermediate signals (e1, e2, xi) with theta_ref = 0 and the rates used."""
        omega_used, _ = self._rates_used()
        base = bs.Backstepping()
        return {name: self._reference_free(expr).subs(theta_d, omega_used)
                for name, expr in (("e1", base.e1), ("e2", base.e2), ("xi", base.xi))}

    @property
    def u(self) -> sp.Expr:
        omega_used, phi_d_used = self._rates_used()
        if self.mode.law == "lq":
            return bs.LQLaw().u.subs({theta_d: omega_used, phi_d: phi_d_used}, simultaneous=True)
        u_a = self._reference_free(bs.AdaptiveBackstepping().u_a)
        u_w = bs.WheelTerm().u_w
        return (u_a + u_w).subs({theta_d: omega_used, phi_d: phi_d_used}, simultaneous=True)

    @property
    def state_rate(self) -> sp.Matrix:
        omega_used, _ = self._rates_used()
        adaptive = bs.AdaptiveBackstepping()
        if self.mode.law == "lq":
            x1_rate = phi_int_rate = g_hat_rate = Gamma_hat_rate = sp.Integer(0)
        else:
            x1_rate = self._reference_free(bs.Backstepping().e1)
            phi_int_rate = phi
            g_hat_rate = self._reference_free(adaptive.g_hat_rate).subs(theta_d, omega_used)
            Gamma_hat_rate = self._reference_free(adaptive.Gamma_hat_rate).subs(theta_d, omega_used)
        if self.uses_estimates:
            est = _differentiator_rates(XHAT_THETA, theta) + _differentiator_rates(XHAT_PHI, phi)
        else:
            est = [sp.Integer(0)] * 6
        return sp.Matrix([x1_rate, phi_int_rate, g_hat_rate, Gamma_hat_rate] + est)
