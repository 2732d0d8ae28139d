r"""The bench estimates turned into parameter-file values: which plant keys a set of bench logs determines, given the fixed ones.

Beyond the paper (docs/identify.md, "From bench estimates to a parameter file"). The benches determine ratios
(:mod:`enuvo_gen.identify.bench`): the wheel :math:`\alpha = a/J_w`, :math:`\beta = c/J_w`,
:math:`\gamma = \tau_c/J_w` with :math:`J_w = J_t + i^2 J_m`; the clamped-wheel pendulum
:math:`\kappa = m g l/J_{piv}` with :math:`J_{piv} = J_p + m l^2 + (i-1)^2 J_m` (derive/bench.py). One absolute
number per bench must be *fixed* (measured by other means and given with ``--fix``), and only then are the
others values:

* wheel, ``a`` fixed (the motor's torque constant times the gear): :math:`J_w = a/\alpha`,
  :math:`c = a\beta/\alpha`, :math:`\tau_c = a\gamma/\alpha`, and :math:`J_t = J_w - i^2 J_m` (or, with
  :math:`J_t` fixed, :math:`J_m = (J_w - J_t)/i^2`);
* wheel, ``J_t`` and ``J_m`` fixed (the wheel's inertia from its geometry and mass, the rotor's from the
  datasheet): :math:`a = \alpha J_w`, :math:`c = \beta J_w`, :math:`\tau_c = \gamma J_w`;
* pendulum, ``m`` and ``l`` fixed (the body weighed, balanced on an edge):
  :math:`J_p = m g l/\kappa - m l^2 - (i-1)^2 J_m`.

Intervals by the delta method (:func:`enuvo_gen.identify.regression.derived_estimate`) from each fit's
covariance; the fixed numbers are taken as exact, the two benches' logs as independent. What is not determined is
named with the measurement that would fix it, never given a value.
"""
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..errors import UsageError
from .bench import PENDULUM_ROUTINE, WHEEL_ROUTINES, PendulumEstimate, WheelEstimate
from .errors import IdentificationError
from .imu import IMU_ROUTINE, ImuEstimate
from .regression import Estimate, derived_estimate

__all__ = ["Identified", "NotIdentified", "BenchResult", "combine", "BENCH_ROUTINES"]

#: The bench of each log routine (the estimator that reads its rows).
BENCH_ROUTINES = {"wheel": WHEEL_ROUTINES, "pendulum": (PENDULUM_ROUTINE,), "imu": (IMU_ROUTINE,)}


@dataclass(frozen=True)
class Identified:
    """One identified number: ``key`` (a plant key when ``plant`` is True, else a bench quantity recorded in
    ``[identified]`` only), its ``estimate``, the ``bench`` and ``log`` it came from, ``how`` (its formula and what
    was fixed)."""

    key: str
    estimate: Estimate
    bench: str
    log: str
    how: str
    plant: bool


@dataclass(frozen=True)
class NotIdentified:
    """A plant key the logs did not determine, and why (with what would determine it)."""

    key: str
    why: str


@dataclass(frozen=True)
class BenchResult:
    """``values`` identified (plant keys and bench quantities), ``missing`` plant keys with the reason, and
    ``hardware``: [hardware] keys raised to cover a measurement (key -> (value, source))."""

    values: tuple[Identified, ...]
    missing: tuple[NotIdentified, ...]
    hardware: Mapping[str, tuple[float, str]]

    def get(self, key: str) -> Identified:
        for v in self.values:
            if v.key == key:
                return v
        raise KeyError(key)

    @property
    def plant_values(self) -> dict[str, Identified]:
        return {v.key: v for v in self.values if v.plant}


def _ratio_covariance(wheel: WheelEstimate) -> tuple[np.ndarray, int]:
    sd = np.array([e.sd for e in wheel.ratios])
    return np.asarray(wheel.correlation) * np.outer(sd, sd), wheel.windows - len(wheel.ratios)


@dataclass(frozen=True)
class _WheelRatios:
    r"""The wheel bench's ratios :math:`\alpha = a/J_w`, :math:`\beta = c/J_w` and (when estimated)
    :math:`\gamma = \tau_c/J_w`, their covariance and degrees of freedom, the gear ratio ``i`` and the log."""

    alpha: float
    beta: float
    gamma: float | None
    covariance: np.ndarray
    dof: int
    n: int
    i: float
    log: str

    def estimate(self, name: str, unit: str, value: float, gradient: list[float]) -> Estimate:
        """A quantity derived from the ratios with its ``gradient`` with respect to them (delta method)."""
        return derived_estimate(name, unit, value, np.array(gradient[:self.n]), self.covariance, self.dof)

    def identified(self, key: str, e: Estimate, how: str, plant: bool) -> Identified:
        """``e`` recorded as the wheel bench's, with ``how`` it follows (``plant``: a value the file takes)."""
        return Identified(key, e, "wheel", self.log, how, plant)


def _wheel(plant: Mapping[str, float], fixed: Mapping[str, float], wheel: WheelEstimate, log: str,
           out: list[Identified], missing: list[NotIdentified]) -> dict[str, float]:
    """The wheel bench's values given the fixed scale; returns the plant values it set (for the pendulum's J_m)."""
    values = [e.value for e in wheel.ratios]
    covariance, dof = _ratio_covariance(wheel)
    ratios = _WheelRatios(values[0], values[1], values[2] if len(values) > 2 else None, covariance, dof,
                          len(values), plant["i"], log)
    for e in wheel.ratios:
        out.append(Identified(e.name, e, "wheel", log, "the wheel bench's ratio (J_w = J_t + i^2 J_m)", False))
    a_fixed, jt_fixed, jm_fixed = "a" in fixed, "J_t" in fixed, "J_m" in fixed
    if a_fixed and jt_fixed and jm_fixed:
        raise UsageError("--fix a, J_t and J_m over-determine the wheel bench's one free scale (a / J_w with "
                         "J_w = J_t + i^2 J_m); leave one of them out")
    if a_fixed:
        return _wheel_scaled_by_gain(ratios, plant, fixed, out, missing)
    if jt_fixed and jm_fixed:
        return _wheel_scaled_by_inertia(ratios, fixed, out)
    why = ("the wheel bench gives a/J_w and c/J_w only (one common scale is free): fix a (--fix a=..., the "
           "motor's torque constant times the gear) or the wheel's inertia (--fix J_t=... --fix J_m=...)")
    for key in ("a", "J_t", "c"):
        if key not in fixed:
            missing.append(NotIdentified(key, why))
    return {}


def _wheel_scaled_by_gain(ratios: _WheelRatios, plant: Mapping[str, float], fixed: Mapping[str, float],
                          out: list[Identified], missing: list[NotIdentified]) -> dict[str, float]:
    r"""With the torque gain ``a`` fixed: :math:`J_w = a/\alpha`, :math:`c = a\beta/\alpha` (and
    :math:`\tau_c = a\gamma/\alpha`); :math:`J_w` is split into J_t and J_m (:func:`_wheel_inertia_split`)."""
    alpha, beta, gamma = ratios.alpha, ratios.beta, ratios.gamma
    a = fixed["a"]
    scale = f"a = {a:.6g} N m/A fixed"
    J_w = ratios.estimate("J_w", "kg m^2", a / alpha, [-a / alpha**2, 0.0, 0.0])
    out.append(ratios.identified("J_w", J_w, f"a / (a/J_w), {scale}", False))
    c = ratios.estimate("c", "N m s/rad", a * beta / alpha, [-a * beta / alpha**2, a / alpha, 0.0])
    set_ = _wheel_inertia_split(ratios, J_w, scale, plant, fixed, out, missing)
    out.append(ratios.identified("c", c, f"a (c/J_w) / (a/J_w), {scale}", True))
    set_["c"] = c.value
    if gamma is not None:
        tau = ratios.estimate("tau_c", "N m", a * gamma / alpha, [-a * gamma / alpha**2, 0.0, a / alpha])
        out.append(ratios.identified("tau_c", tau, f"a (tau_c/J_w) / (a/J_w), {scale}", False))
    return set_


def _wheel_inertia_split(ratios: _WheelRatios, J_w: Estimate, scale: str, plant: Mapping[str, float],
                         fixed: Mapping[str, float], out: list[Identified],
                         missing: list[NotIdentified]) -> dict[str, float]:
    r""":math:`J_w = J_t + i^2 J_m` split: J_m from a fixed J_t, else J_t from J_m (fixed, or the parameter file's,
    which the bench cannot separate: then J_m is reported missing)."""
    i = ratios.i
    if "J_t" in fixed:
        J_m_value = (J_w.value - fixed["J_t"]) / i**2
        J_m = _scaled("J_m", "kg m^2", J_m_value, J_w, 1 / i**2)
        how = f"(J_w - J_t) / i^2 with J_t = {fixed['J_t']:.6g} fixed, {scale}"
        _require_positive(J_m, how)
        out.append(ratios.identified("J_m", J_m, how, True))
        return {"J_m": J_m.value}
    jm_fixed = "J_m" in fixed
    J_m_value = fixed.get("J_m", plant["J_m"])
    source = "fixed" if jm_fixed else "the parameter file's (not separable: only J_t + i^2 J_m is)"
    J_t = _scaled("J_t", "kg m^2", J_w.value - i**2 * J_m_value, J_w, 1.0)
    how = f"J_w - i^2 J_m with J_m = {J_m_value:.6g} {source}, {scale}"
    _require_positive(J_t, how)
    out.append(ratios.identified("J_t", J_t, how, True))
    if not jm_fixed:
        missing.append(NotIdentified("J_m", "the wheel bench sees J_t + i^2 J_m only; kept from the "
                                            "parameter file (the rotor's datasheet value: --fix J_m=...)"))
    return {"J_t": J_t.value}


def _wheel_scaled_by_inertia(ratios: _WheelRatios, fixed: Mapping[str, float],
                             out: list[Identified]) -> dict[str, float]:
    r"""With J_t and J_m fixed, :math:`J_w = J_t + i^2 J_m` scales the ratios: :math:`a = \alpha J_w`,
    :math:`c = \beta J_w` (and :math:`\tau_c = \gamma J_w`)."""
    J_w_value = fixed["J_t"] + ratios.i**2 * fixed["J_m"]
    scale = f"J_w = J_t + i^2 J_m = {J_w_value:.6g} kg m^2 fixed"
    gain = ratios.estimate("a", "N m/A", ratios.alpha * J_w_value, [J_w_value, 0.0, 0.0])
    c = ratios.estimate("c", "N m s/rad", ratios.beta * J_w_value, [0.0, J_w_value, 0.0])
    out.append(ratios.identified("a", gain, f"(a/J_w) J_w, {scale}", True))
    out.append(ratios.identified("c", c, f"(c/J_w) J_w, {scale}", True))
    if ratios.gamma is not None:
        tau = ratios.estimate("tau_c", "N m", ratios.gamma * J_w_value, [0.0, 0.0, J_w_value])
        out.append(ratios.identified("tau_c", tau, f"(tau_c/J_w) J_w, {scale}", False))
    return {"a": gain.value, "c": c.value}


def _scaled(name: str, unit: str, value: float, of: Estimate, factor: float) -> Estimate:
    """An estimate ``value`` whose spread is ``factor`` times that of ``of`` (a shift or scale of it)."""
    sd = abs(factor) * of.sd
    q = (of.high - of.value) / of.sd if of.sd else 0.0
    return Estimate(name, value, sd, value - q * sd, value + q * sd, unit)


def _require_positive(e: Estimate, how: str) -> None:
    if not e.value > 0:
        raise IdentificationError(f"{e.name} = {how} is {e.value:.6g} {e.unit}, not positive: the fixed values "
                                  "contradict the log (check them and the log's units)")


def _pendulum(plant: Mapping[str, float], fixed: Mapping[str, float], wheel_set: Mapping[str, float],
              pendulum: PendulumEstimate, log: str, out: list[Identified], missing: list[NotIdentified]) -> None:
    for e in (pendulum.kappa, pendulum.period, pendulum.delta, pendulum.gamma):
        if e.name != "gamma" or e.sd > 0:
            out.append(Identified(e.name, e, "pendulum", log, "the swing's (J_piv = J_p + m l^2 + (i-1)^2 J_m)",
                                  False))
    if "J_p" in fixed:
        return
    if not ("m" in fixed and "l" in fixed):
        missing.append(NotIdentified("J_p", "the swing gives m g l / J_piv only: fix m and l (--fix m=... weighed, "
                                            "--fix l=... the body balanced on an edge)"))
        return
    m, l, g, i = fixed["m"], fixed["l"], plant["g"], plant["i"]
    J_m = fixed.get("J_m", wheel_set.get("J_m", plant["J_m"]))
    kappa = pendulum.kappa
    value = m * g * l / kappa.value - m * l**2 - (i - 1) ** 2 * J_m
    J_p = _scaled("J_p", "kg m^2", value, kappa, m * g * l / kappa.value**2)
    how = (f"m g l / kappa - m l^2 - (i-1)^2 J_m with m = {m:.6g}, l = {l:.6g} fixed, J_m = {J_m:.6g}")
    _require_positive(J_p, how)
    out.append(Identified("J_p", J_p, "pendulum", log, how, True))


def _imu(hardware_tilt_bias_deg: float, imu: ImuEstimate, log: str, out: list[Identified],
         hardware: dict[str, tuple[float, str]]) -> None:
    for e in imu.estimates:
        out.append(Identified(e.name, e, "imu", log, imu.how.get(e.name, "at rest in the known poses"), False))
    offset = imu.tilt_offset
    worst = math.degrees(max(abs(offset.low), abs(offset.high)))
    if worst > hardware_tilt_bias_deg:
        hardware["tilt_bias"] = (float(f"{worst:.4g}"), f"enuvo-gen identify: raised to the measured tilt offset's "
                                                        f"95 % bound ({log}); the law does not remove it")


def combine(plant: Mapping[str, float], fixed: Mapping[str, float], *, wheel: WheelEstimate | None = None,
            pendulum: PendulumEstimate | None = None, imu: ImuEstimate | None = None,
            logs: Mapping[str, str] | None = None, tilt_bias_deg: float = 0.0) -> BenchResult:
    """The parameter values the bench estimates determine (module docstring), given ``plant`` (the parameter
    file's values, [plant] keys) and ``fixed`` (keys of ``plant`` measured by other means). ``logs``: bench ->
    the log it came from (for the provenance); ``tilt_bias_deg``: the [hardware] bound the IMU bench may raise.
    Raises UsageError for over-determined fixes, IdentificationError when a fixed value contradicts a log."""
    logs = logs or {}
    out: list[Identified] = []
    missing: list[NotIdentified] = []
    hardware: dict[str, tuple[float, str]] = {}
    wheel_set: dict[str, float] = {}
    if wheel is not None:
        wheel_set = _wheel(plant, fixed, wheel, logs.get("wheel", ""), out, missing)
    else:
        missing += [NotIdentified(k, "no wheel bench log (routine wheel_steps or wheel_chirp)")
                    for k in ("a", "J_t", "c") if k not in fixed]
    if pendulum is not None:
        _pendulum(plant, fixed, wheel_set, pendulum, logs.get("pendulum", ""), out, missing)
    elif "J_p" not in fixed:
        missing.append(NotIdentified("J_p", f"no pendulum bench log (routine {PENDULUM_ROUTINE})"))
    if imu is not None:
        _imu(tilt_bias_deg, imu, logs.get("imu", ""), out, hardware)
    out = _fixed_kept(out, fixed)
    missing += _never_identified(plant, fixed, out, missing)
    order = {k: j for j, k in enumerate(plant)}
    missing.sort(key=lambda m: order.get(m.key, len(order)))
    return BenchResult(tuple(out), tuple(missing), hardware)


def _fixed_kept(out: list[Identified], fixed: Mapping[str, float]) -> list[Identified]:
    """A fixed key is never replaced: what a bench says of it is recorded only (not written, said in its how)."""
    return [replace(v, plant=False, how=f"{v.how} (not written: {v.key} is fixed)") if v.plant and v.key in fixed
            else v for v in out]


#: The plant keys no bench determines, and what to do instead.
_NEVER_IDENTIFIED = {"m": "no bench determines it: weigh the body (--fix m=...)",
                     "l": "no bench determines it alone: balance the body on an edge (--fix l=...)",
                     "M": "no bench determines it: weigh the wheel (--fix M=...)",
                     "r_t": "no bench determines it: measure the wheel's radius (--fix r_t=...)",
                     "i": "no bench determines it: count the gear's teeth (--fix i=...)",
                     "g": "standard gravity, kept (--fix g=... for a local value)"}


def _never_identified(plant: Mapping[str, float], fixed: Mapping[str, float], out: Sequence[Identified],
                      missing: Sequence[NotIdentified]) -> list[NotIdentified]:
    """The plant keys of :data:`_NEVER_IDENTIFIED` not identified, fixed or already reported missing."""
    named = {v.key for v in out if v.plant} | {m.key for m in missing} | set(fixed)
    return [NotIdentified(k, why) for k, why in _NEVER_IDENTIFIED.items() if k in plant and k not in named]
