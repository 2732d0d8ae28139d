r"""Bench estimators: the wheel spun in the air and the body swung upside down, each from its log, with 95 % intervals.

Beyond the paper (docs/identify.md, "Bench estimators"). Each fits the bench's equation of derive/bench.py
(tests/test_identify_bench.py checks the equations here against the derived ones) by equation error on
modulating-function integrals (:mod:`enuvo_gen.identify.regression`), over disjoint windows in which the rate
keeps its sign (so the Coulomb term is a constant there), with the measured current as the input:

* :func:`estimate_wheel`: :math:`\ddot\phi = \alpha u - \beta\dot\phi - \gamma\,\mathrm{sign}\dot\phi` with
  :math:`\alpha = a/J_w`, :math:`\beta = c/J_w`, :math:`\gamma = \tau_c/J_w`, :math:`J_w = J_t + i^2 J_m`.
  Only these ratios are identifiable with the body held: the log of :math:`(u, \phi)` is the same for
  :math:`(k a, k J_w, k c, k\tau_c)`. Given the torque gain :math:`a` (the motor's torque constant times the gear,
  from the datasheet), :math:`J_w = a/\alpha`, :math:`c = a\beta/\alpha`, :math:`\tau_c = a\gamma/\alpha`.
  :math:`J_t` and :math:`J_m` are not separable (only :math:`J_t + i^2 J_m`).
* :func:`estimate_pendulum`: the robot upside down with the wheel clamped, :math:`\ddot\psi = -\kappa\sin\psi
  - \delta\dot\psi - \gamma_p\,\mathrm{sign}\dot\psi` with :math:`\kappa = m g l/J_{piv}`,
  :math:`\delta = c/J_{piv}`, :math:`\gamma_p = \tau_c/J_{piv}`, :math:`J_{piv} = J_p + m l^2 + (i-1)^2 J_m`,
  from the encoder (:math:`\psi = -\phi` + an unknown offset). The swing gives :math:`\kappa` (so the period) and
  the decay; not :math:`m`, :math:`l` and :math:`J_p` apart: with :math:`m` weighed and :math:`l` found by
  balancing the body on an edge, :math:`J_p = m g l/\kappa - m l^2 - (i-1)^2 J_m`; with the wheel bench's
  :math:`c` (or :math:`\tau_c`), :math:`J_{piv} = c/\delta` is a second, independent route (:func:`pivot_inertia`).

Why equation error on integrals and not output error: the wheel in the air is lightly damped
(:math:`c/J_w \approx 0.5`/s for the paper's robot), so the current sensor's noise, integrated twice by an
output-error simulation, is a random walk in the simulated angle that is correlated over seconds, and the
least-squares interval of such a fit is far too narrow without a noise model. The integrals here take no
derivative of the encoder, start from no initial condition, and their errors are independent between disjoint
windows, so the least-squares (HC3) interval is calibrated; the bias of noisy regressors (the encoder in the
:math:`\dot\phi` regressor, the current sensor in :math:`u`) is below 1e-4 of the estimates at the noise of the
[hardware] table, which the coverage tests over 20 noise seeds check.
"""
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .errors import IdentificationError
from .log import EXPERIMENT_ORDER, Log, check_duration, check_excitation
from .regression import Estimate, LinearFit, Windows, derived_estimate, fit_linear, windows_at_turns, windows_between_turns, windows_in_runs

__all__ = ["WHEEL_ROUTINES", "PENDULUM_ROUTINE", "WheelEstimate", "PendulumEstimate", "estimate_wheel",
           "estimate_pendulum", "wheel_acceleration", "pendulum_acceleration", "pivot_inertia",
           "wheel_regressors", "pendulum_regressors", "MIN_WHEEL_SECONDS", "MIN_WHEEL_CURRENT_SPAN"]

#: The log routines of the wheel bench (enuvo_gen/identify/log.py:EXPERIMENTS).
WHEEL_ROUTINES = ("wheel_steps", "wheel_chirp")
PENDULUM_ROUTINE = "pendulum_wheel_held"
#: The shortest wheel-bench log and the smallest current span it must have.
MIN_WHEEL_SECONDS = 5.0
MIN_WHEEL_CURRENT_SPAN = 0.02   # A


def wheel_acceleration(alpha: float, beta: float, gamma: float, u: npt.ArrayLike, rate: npt.ArrayLike) -> npt.NDArray[np.float64]:
    r""":math:`\ddot\phi = \alpha u - \beta\dot\phi - \gamma\,\mathrm{sign}\dot\phi`: the equation the wheel
    estimator fits (derive/bench.py:WheelBench divided by :math:`J_w`)."""
    return np.asarray(alpha * np.asarray(u) - beta * np.asarray(rate) - gamma * np.sign(rate), dtype=np.float64)


def pendulum_acceleration(kappa: float, delta: float, gamma: float, angle: npt.ArrayLike,
                          rate: npt.ArrayLike) -> npt.NDArray[np.float64]:
    r""":math:`\ddot\psi = -\kappa\sin\psi - \delta\dot\psi - \gamma\,\mathrm{sign}\dot\psi`: the equation the
    pendulum estimator fits (derive/bench.py:Pendulum("wheel_held") at :math:`u = 0`, divided by :math:`J_{piv}`)."""
    return np.asarray(-kappa * np.sin(angle) - delta * np.asarray(rate) - gamma * np.sign(rate), dtype=np.float64)


@dataclass(frozen=True)
class WheelEstimate:
    """The wheel bench's result: ``ratios`` (a/J_w, c/J_w, tau_c/J_w) with their ``correlation``; with a given
    ``a``, ``absolute`` (J_w, c, tau_c); ``windows`` used, ``residual_rms``; what it identifies and not."""

    ratios: tuple[Estimate, ...]
    correlation: npt.NDArray[np.float64]
    absolute: tuple[Estimate, ...]
    a: float | None
    windows: int
    residual_rms: float
    identifies: str
    not_identified: str

    def get(self, name: str) -> Estimate:
        for e in self.ratios + self.absolute:
            if e.name == name:
                return e
        raise KeyError(name)


@dataclass(frozen=True)
class PendulumEstimate:
    """The pendulum bench's result: ``kappa`` = m g l / J_piv and the small-swing ``period`` 2 pi / sqrt(kappa)
    from the windows at the turning points, ``delta`` = c / J_piv and ``gamma`` = tau_c / J_piv from the windows
    between them (two fits on disjoint window sets of the same log: ``fits`` holds both, with their correlation
    matrices; the two are not independent, so no covariance between kappa and delta is claimed); what it
    identifies and not."""

    kappa: Estimate
    delta: Estimate
    gamma: Estimate
    period: Estimate
    fits: dict[str, LinearFit]
    identifies: str
    not_identified: str

    @property
    def windows(self) -> int:
        return sum(fit.dof + len(fit.names) for fit in self.fits.values())


def _rows_of(log: Log, routines: tuple[str, ...], what: str) -> Log:
    mask = np.zeros(len(log), dtype=bool)
    for name in routines:
        mask |= log.rows_of(name)
    if not mask.any():
        raise IdentificationError(f"{log.path}: column experiment: no rows of {' or '.join(routines)}; {what} "
                                  f"needs a log of that routine")
    return log.select(mask)


def _segments(log: Log) -> npt.NDArray[np.int64]:
    """An id per row that changes where the rows are not consecutive lines of the file (a routine's segments)."""
    return np.concatenate(([0], np.cumsum(np.diff(log.lines) != 1))).astype(np.int64)


def _rate_estimate(angle: npt.NDArray[np.float64], t: npt.NDArray[np.float64], half: int,
                   segment: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    """Central difference over 2 ``half`` periods (NaN where it would reach outside the row's segment): only for
    choosing windows, never in the regression."""
    rate = np.full(angle.size, np.nan)
    if angle.size > 2 * half:
        inner = slice(half, angle.size - half)
        rate[inner] = (angle[2 * half:] - angle[:-2 * half]) / (t[2 * half:] - t[:-2 * half])
        same = segment[2 * half:] == segment[:-2 * half]
        rate[inner] = np.where(same, rate[inner], np.nan)
    return rate


def _rate_half_span(quantum: float, min_rate: float, period: float) -> int:
    """Half the span of the rate estimate, so that one count over its span is at most a quarter of ``min_rate``."""
    return max(2, math.ceil(2 * quantum / (min_rate * period)) if quantum else 2)


def _sign_windows(log: Log, angle: npt.NDArray[np.float64], min_rate: float, window_s: float,
                  quantum: float) -> tuple[Windows, npt.NDArray[np.float64]]:
    """Disjoint windows of ``window_s`` in which the rate estimate stays beyond ``min_rate`` with one sign, and that
    sign per window."""
    segment = _segments(log)
    rate = _rate_estimate(angle, log.t, _rate_half_span(quantum, min_rate, 1.0 / log.rate_hz), segment)
    keep = np.abs(np.nan_to_num(rate)) >= min_rate
    sign = np.sign(np.nan_to_num(rate)).astype(np.int64)
    samples = max(8, round(window_s * log.rate_hz))
    windows, labels = windows_in_runs(log.t, keep, sign + 3 * segment, samples)
    return windows, ((labels + 1) % 3 - 1).astype(np.float64)


def wheel_regressors(windows: Windows, phi: npt.NDArray[np.float64], current: npt.NDArray[np.float64],
                     sign: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    r"""``(X, y)`` of :math:`\int w''\phi = \alpha\int w u + \beta\int w'\phi + \gamma(-s\int w)` per window, the
    wheel equation multiplied by :math:`w` and integrated by parts (``s`` the window's sign of :math:`\dot\phi`):
    :math:`\int w\ddot\phi = \int w''\phi` and :math:`-\beta\int w\dot\phi = \beta\int w'\phi`."""
    X = np.column_stack([windows.held_integral(current), windows.w1(phi), -sign * windows.ones()])
    return X, windows.w2(phi)


_WHEEL_NAMES = ("a/J_w", "c/J_w", "tau_c/J_w")
_WHEEL_UNITS = ("rad/(s^2 A)", "1/s", "rad/s^2")


def estimate_wheel(log: Log, a: float | None = None, a_relative_sd: float = 0.0, window_s: float = 0.2,
                   min_rate: float = 2.0, coulomb: bool = True) -> WheelEstimate:
    r"""Identify the wheel bench from the rows of ``log`` whose routine is one of :data:`WHEEL_ROUTINES`.

    The input is ``u_meas_A`` (the measured current) when the log has it, else ``u_cmd_A``; the angle is
    ``phi_rad`` or ``encoder_counts``. ``a`` [N m/A]: the torque gain referred to the wheel, if known (with a
    relative standard deviation ``a_relative_sd``, added to the intervals); without it only the ratios are given.
    ``window_s``: the modulating window; ``min_rate`` [rad/s]: the smallest :math:`|\dot\phi|` a window may
    contain (far above a simulation's Coulomb smoothing rate and the encoder's rate resolution). ``coulomb``:
    False fits the paper's friction (viscous only; then there is no tau_c). Raises LogError for a log too short
    or too quiet, IdentificationError when the ratios are not determined."""
    what = "the wheel bench estimate"
    bench = _rows_of(log, WHEEL_ROUTINES, what)
    check_duration(bench, MIN_WHEEL_SECONDS, what)
    name, current = bench.channel("u_meas_A", "u_cmd_A")
    check_excitation(bench, name, current, MIN_WHEEL_CURRENT_SPAN, "A", what)
    phi = bench.phi
    check_excitation(bench, "phi", phi, 20 * max(bench.phi_quantum, 1e-3), "rad", what)
    windows, sign = _sign_windows(bench, phi, min_rate, window_s, bench.phi_quantum)
    X, y = wheel_regressors(windows, phi, current, sign)
    terms = 3 if coulomb else 2
    fit = fit_linear(X[:, :terms], y, _WHEEL_NAMES[:terms], _WHEEL_UNITS[:terms], f"{log.path}: {what}")
    absolute = _absolute(fit, a, a_relative_sd) if a is not None else ()
    return WheelEstimate(
        fit.estimates, fit.correlation, absolute, a, int(windows.starts.size), fit.residual_rms,
        identifies="a/J_w, c/J_w and tau_c/J_w (J_w = J_t + i^2 J_m)" + ("; with the given a: J_w, c, tau_c"
                                                                       if a is not None else ""),
        not_identified="a, J_w, c and tau_c on their own (one common scale is free: fix a from the datasheet "
                       "or add a known inertia); J_t apart from J_m (only J_t + i^2 J_m)")


def _absolute(fit: LinearFit, a: float, a_relative_sd: float) -> tuple[Estimate, ...]:
    """(J_w, c, tau_c) = a (1, beta, gamma) / alpha by the delta method, plus ``a``'s own relative spread."""
    values = [float(v) for v in fit.values]
    alpha, terms = values[0], len(values)
    named = [("J_w", "kg m^2", a / alpha, np.array([-a / alpha**2, 0.0, 0.0])),
             ("c", "N m s/rad", a * values[1] / alpha, np.array([-a * values[1] / alpha**2, a / alpha, 0.0]))]
    if terms == 3:
        named.append(("tau_c", "N m", a * values[2] / alpha, np.array([-a * values[2] / alpha**2, 0.0, a / alpha])))
    out = []
    for name, unit, value, gradient in named:
        # a scales every one of them: its relative variance adds to each one's relative variance
        extended = np.zeros((terms + 1, terms + 1))
        extended[:terms, :terms] = fit.covariance
        extended[terms, terms] = (value * a_relative_sd) ** 2
        out.append(derived_estimate(name, unit, value, np.append(gradient[:terms], 1.0), extended, fit.dof))
    return tuple(out)


def pendulum_regressors(windows: Windows, angle: npt.NDArray[np.float64], switch: npt.NDArray[np.float64],
                        before: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    r"""``(X, y)`` of :math:`\int w''\psi_m = -\kappa_c\int w\sin\psi_m + \kappa_s\int w\cos\psi_m +
    \delta\int w'\psi_m - \gamma\int w\,\mathrm{sign}\dot\psi` with the measured angle :math:`\psi_m = \psi +
    \psi_0` (an unknown offset): :math:`\sin(\psi_m - \psi_0) = \sin\psi_m\cos\psi_0 - \cos\psi_m\sin\psi_0`,
    so :math:`\kappa_c = \kappa\cos\psi_0`, :math:`\kappa_s = \kappa\sin\psi_0` keep the regression linear; the
    rate's sign is ``before`` up to the time ``switch`` (inf: the whole window) and its opposite after it."""
    X = np.column_stack([-windows.w(np.sin(angle)), windows.w(np.cos(angle)), windows.w1(angle),
                         -windows.switched(switch, before)])
    return X, windows.w2(angle)


_PENDULUM_NAMES = ("kappa_c", "kappa_s", "delta", "gamma")
_PENDULUM_UNITS = ("1/s^2", "1/s^2", "1/s", "rad/s^2")


def estimate_pendulum(log: Log, min_rate: float = 0.15, coulomb: bool = True) -> PendulumEstimate:
    r"""Identify the upside-down pendulum with the wheel clamped from the rows of routine
    :data:`PENDULUM_ROUTINE`: the angle is :math:`\psi_m = -\phi` (the encoder; the clamp holds
    :math:`\theta + \phi`), the motor's driver open (no current: a shorted winding would brake like a viscous
    friction and count in :math:`\delta`).

    Two fits of the same equation on disjoint window sets: windows centred on the turning points
    (regression.windows_at_turns, the Coulomb term switching sign at the fitted turning time), where the
    acceleration is largest, give :math:`\kappa`; windows centred between them
    (regression.windows_between_turns), where the rate is largest, give :math:`\delta` and :math:`\gamma`.
    ``min_rate`` [rad/s]: the rate below which a sample counts as near a turning point; ``coulomb``: False fits
    viscous friction only (gamma is then reported as 0 with no interval)."""
    what = "the pendulum estimate"
    bench = _rows_of(log, (PENDULUM_ROUTINE,), what)
    check_duration(bench, 2.0, what)
    angle = -bench.phi
    check_excitation(bench, "phi", angle, max(20 * bench.phi_quantum, 0.01), "rad", what)
    segment = _segments(bench)
    rate = _rate_estimate(angle, bench.t, _rate_half_span(bench.phi_quantum, min_rate, 1.0 / bench.rate_hz), segment)
    at_turns, switch, before = windows_at_turns(bench.t, angle, rate, min_rate, segment)
    terms = 4 if coulomb else 3
    X, y = pendulum_regressors(at_turns, angle, switch, before)
    turns_fit = fit_linear(X[:, :terms], y, _PENDULUM_NAMES[:terms], _PENDULUM_UNITS[:terms],
                           f"{log.path}: {what} (windows at the turning points)")
    between, signs = windows_between_turns(bench.t, rate, min_rate, segment)
    X, y = pendulum_regressors(between, angle, np.full(signs.size, np.inf), signs)
    between_fit = fit_linear(X[:, :terms], y, _PENDULUM_NAMES[:terms], _PENDULUM_UNITS[:terms],
                             f"{log.path}: {what} (windows between the turns)")
    kc, ks = float(turns_fit.values[0]), float(turns_fit.values[1])
    kappa_value = math.hypot(kc, ks)
    unit_gradient = np.array([kc, ks] + [0.0] * (terms - 2)) / kappa_value
    kappa = derived_estimate("kappa", "1/s^2", kappa_value, unit_gradient, turns_fit.covariance, turns_fit.dof)
    period_value = 2 * math.pi / math.sqrt(kappa_value)
    period = derived_estimate("period", "s", period_value, unit_gradient * (-period_value / (2 * kappa_value)),
                              turns_fit.covariance, turns_fit.dof)
    return PendulumEstimate(
        kappa, between_fit.estimate("delta"),
        between_fit.estimate("gamma") if coulomb else Estimate("gamma", 0.0, 0.0, 0.0, 0.0, "rad/s^2"), period,
        {"at_turns": turns_fit, "between_turns": between_fit},
        identifies="kappa = m g l / J_piv (the small-swing period), delta = c / J_piv, gamma = tau_c / J_piv "
                   "with J_piv = J_p + m l^2 + (i-1)^2 J_m",
        not_identified="m, l and J_p apart (weigh m, balance the body on an edge for l), and J_piv itself unless "
                       "c or tau_c is known from the wheel bench (pivot_inertia)")


def pivot_inertia(pendulum: PendulumEstimate, wheel: WheelEstimate) -> Estimate:
    r""":math:`J_{piv} = c/\delta` from the wheel bench's :math:`c` (given its :math:`a`) and the swing's decay,
    the two independent (different logs): relative variances add."""
    c = wheel.get("c")
    value = c.value / pendulum.delta.value
    relative = math.hypot(c.sd / c.value, pendulum.delta.sd / pendulum.delta.value)
    return Estimate("J_piv", value, value * relative, value * (1 - 1.96 * relative), value * (1 + 1.96 * relative),
                    "kg m^2")


# The experiment order is part of the log format; the estimators rely on the routines being in it.
assert all(name in EXPERIMENT_ORDER for name in WHEEL_ROUTINES + (PENDULUM_ROUTINE,))
