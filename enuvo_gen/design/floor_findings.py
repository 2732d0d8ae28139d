r"""Issue 27's findings on the real floor, measured: where a law settles on a slope or with an offset centre of
gravity, and the limit cycle Coulomb friction drives (beyond the paper; docs/floor.md, "Closed loop on the real
floor").

Every number is measured by :class:`~enuvo_gen.sim.floor_loop.FloorLoop` under three integrations
(:data:`INTEGRATIONS`: RK4 at one step per control period, RK4 at the halved step, and the fifth-order
Dormand-Prince formula at one step), and stands only when the three agree (:func:`converged`). The travel is the
axle's along the floor, :math:`s = r_t(\theta + \phi)` (derive/floor.py), from where the run started.

* :func:`settled` -- a run that comes to rest: the mean travel, tilt and current over the last
  ``window_s`` seconds and their spread (a run that still moves has a spread, not a rest);
* :func:`limit_cycle` -- a run that keeps moving: the travel's peak-to-peak over the last ``window_s`` seconds
  and the period, the mean time between upward crossings of its mean.
"""
import argparse
import dataclasses
import json
import math
from dataclasses import dataclass
from typing import Callable, Sequence, cast

import numpy as np

from ..params import load_parameters
from ..sim.floor_loop import FloorConditions, FloorLoop, ImuModel, Supply, wheel_travel
from ..sim.hardware_loop import HwRun
from ..sim.loader import load_model
from .integral import integral_law
from .lqg import design_lqg
from ..sim.law import DiscreteLaw

__all__ = ["INTEGRATIONS", "Rest", "Cycle", "settled", "limit_cycle", "converged", "FloorCase", "measure_case",
           "REST_TOLERANCE", "CYCLE_TOLERANCE", "COULOMB_AMPS", "SLOPES_DEG", "OFFSETS_DEG", "CYCLE_SMOOTHING",
           "CYCLE_INTEGRATIONS", "SMOOTHING_CHECK", "SMOOTHING_AGREE", "CYCLE_DURATION_S", "CYCLE_WINDOW_S",
           "findings",
           "main"]

#: (method, substeps per control period) of the three integrations a number must survive.
INTEGRATIONS = (("rk4", 1), ("rk4", 2), ("dp5", 1))


@dataclass(frozen=True)
class Rest:
    """Where a run settled: mean travel [m], tilt [rad] and current [A] over the window, and the travel's spread
    (max - min) [m] there; ``fell`` if it fell."""

    travel: float
    tilt: float
    current: float
    travel_spread: float
    fell: bool


@dataclass(frozen=True)
class Cycle:
    """A run's steady motion over the window: the travel's peak-to-peak [m], its period [s] (nan: fewer than two
    upward crossings of the mean), the tilt's peak-to-peak [rad] and the current's peak |u| [A]."""

    travel_pp: float
    period: float
    tilt_pp: float
    peak_current: float
    fell: bool


def _window(run: HwRun, window_s: float) -> slice:
    return slice(max(0, len(run.t) - int(round(window_s / (run.t[1] - run.t[0])))), None)


def settled(run: HwRun, wheel_radius: float, window_s: float = 5.0) -> Rest:
    """The :class:`Rest` of ``run`` over its last ``window_s`` seconds."""
    w = _window(run, window_s)
    s = wheel_travel(run, wheel_radius)[w] - wheel_travel(run, wheel_radius)[0]
    return Rest(float(np.mean(s)), float(np.mean(run.x[w, 0])), float(np.mean(run.u[w])),
                float(np.max(s) - np.min(s)), run.fell)


def limit_cycle(run: HwRun, wheel_radius: float, window_s: float = 60.0) -> Cycle:
    """The :class:`Cycle` of ``run`` over its last ``window_s`` seconds."""
    w = _window(run, window_s)
    s = wheel_travel(run, wheel_radius)[w]
    t = run.t[w]
    centred = s - np.mean(s)
    up = np.nonzero((centred[:-1] < 0) & (centred[1:] >= 0))[0]
    # a crossing's time by linear interpolation between the two samples around it
    times = t[up] + (t[up + 1] - t[up]) * (-centred[up]) / (centred[up + 1] - centred[up])
    period = float(np.mean(np.diff(times))) if len(times) >= 2 else math.nan
    return Cycle(float(np.ptp(s)), period, float(np.ptp(run.x[w, 0])), float(np.max(np.abs(run.u[w]))), run.fell)


def converged(values: Sequence[float], rel: float, absolute: float) -> bool:
    """True when every value is within ``absolute + rel * |value|`` of the first (nan never converges)."""
    ref = values[0]
    return all(math.isfinite(v) and abs(v - ref) <= absolute + rel * abs(ref) for v in values)


@dataclass(frozen=True)
class FloorCase:
    """One closed-loop case: its name, the floor, the IMU, the supply (None: ideal), start, duration [s]."""

    name: str
    floor: FloorConditions
    imu: ImuModel
    supply: Supply | None
    x0: tuple[float, float, float, float]
    duration: float


def measure_case(loop: FloorLoop, law: DiscreteLaw, case: FloorCase, measure: Callable[[HwRun], object],
                 quantum: float, p_plant: Sequence[float] | None = None,
                 integrations: Sequence[tuple[str, int]] = INTEGRATIONS) -> list[object]:
    """``measure`` of the case's run under each integration of ``integrations`` (the caller compares them with
    :func:`converged`)."""
    return [measure(loop.run(law, case.x0, case.duration, case.floor, case.imu, case.supply, p_plant=p_plant,
                             quantum=quantum, method=method, substeps=substeps))
            for method, substeps in integrations]


#: Agreement a number needs across :data:`INTEGRATIONS`: (relative, absolute) for a rest's travel [m] and tilt
#: [rad], and for a cycle's peak-to-peak [m] and period [s].
REST_TOLERANCE = (1e-3, 1e-4)
CYCLE_TOLERANCE = (0.02, 1e-3)
#: The Coulomb friction's equivalent currents [A] issue 27 names, the slopes [deg] and offsets [deg] it tries.
COULOMB_AMPS = (0.01, 0.02, 0.05)
SLOPES_DEG = (2.0, 5.0, -5.0)
OFFSETS_DEG = (3.0, -3.0)
#: The Coulomb term's smoothing rate omega_c [rad/s] of the cycles, and their three integrations (RK4 at 8 substeps
#: per period, at 16, Dormand-Prince 5 at 8): the friction's stiffness tau_c/omega_c over the wheel's inertia needs
#: the small step. The table's 0.05 rad/s (derive/floor_parameters.py) shortens the cycle's period by 40 %.
CYCLE_SMOOTHING = 0.001
CYCLE_INTEGRATIONS = (("rk4", 8), ("rk4", 16), ("dp5", 8))
#: Other smoothing rates [rad/s] with their RK4 substeps: a cycle's numbers stand when those of the rates below
#: CYCLE_SMOOTHING's neighbourhood (SMOOTHING_AGREE) agree with it; the others are shown for the dependence.
SMOOTHING_CHECK = ((0.05, 1), (0.01, 2), (0.003, 4), (0.0003, 32))
SMOOTHING_AGREE = (0.003, 0.0003)
#: A cycle's run [s] and the window at its end it is measured over [s]: 300 s hold 15-90 periods (over 60 s the
#: 0.01 A cycle's period came out 2 % apart between the integrations, over 300 s 0.7 %).
CYCLE_DURATION_S = 420.0
CYCLE_WINDOW_S = 300.0


def _rest_row(name: str, rests: Sequence[Rest]) -> dict[str, object]:
    travel, tilt = [r.travel for r in rests], [r.tilt for r in rests]
    ok = (not any(r.fell for r in rests) and converged(travel, *REST_TOLERANCE)
          and converged(tilt, REST_TOLERANCE[0], 2e-5) and all(r.travel_spread < 1e-3 for r in rests))
    r = rests[0]
    return {"case": name, "kind": "rest", "travel_m": r.travel, "tilt_deg": math.degrees(r.tilt),
            "current_a": r.current, "spread_m": max(x.travel_spread for x in rests),
            "travel_by_integration_m": travel, "tilt_by_integration_deg": [math.degrees(v) for v in tilt],
            "converged": ok, "fell": any(x.fell for x in rests)}


def _cycle_row(name: str, cycles: Sequence[Cycle], smoothing: Sequence[Cycle]) -> dict[str, object]:
    pp, period = [c.travel_pp for c in cycles], [c.period for c in cycles]
    ok = (not any(c.fell for c in cycles) and converged(pp, *CYCLE_TOLERANCE)
          and converged(period, *CYCLE_TOLERANCE))
    smooth_ok = None if not smoothing else all(converged([pp[0], c.travel_pp], 0.05, 1e-3) and converged([period[0], c.period], 0.05, 1e-3)
                    for (rate, _), c in zip(SMOOTHING_CHECK, smoothing) if rate in SMOOTHING_AGREE)
    c = cycles[0]
    return {"case": name, "kind": "cycle", "travel_pp_m": c.travel_pp, "period_s": c.period,
            "tilt_pp_deg": math.degrees(c.tilt_pp), "peak_current_a": c.peak_current,
            "pp_by_integration_m": pp, "period_by_integration_s": period,
            "smoothing_rates": [rate for rate, _ in SMOOTHING_CHECK][:len(smoothing)],
            "pp_by_smoothing_m": [x.travel_pp for x in smoothing], "period_by_smoothing_s": [x.period for x in smoothing],
            "converged": ok, "smoothing_independent": smooth_ok, "fell": any(x.fell for x in cycles)}


def findings(loop: FloorLoop, law: DiscreteLaw, p: Sequence[float], supply: Supply, quantum: float,
             wheel_radius: float, torque_constant: float) -> list[dict[str, object]]:
    """Every finding of the module doc for ``law`` on the plant ``p`` (noise off, IMU biases 0, the supply's window
    on; the cycles also with the declared IMU noise): one dict per case with its numbers per integration and
    whether they agree."""
    rows: list[dict[str, object]] = []
    quiet, noisy = ImuModel(noise=False), ImuModel(noise=True)
    level = FloorConditions(coulomb_torque=0.0)

    def rest(name: str, floor: FloorConditions, imu: ImuModel = quiet, duration: float = 30.0) -> None:
        case = FloorCase(name, floor, imu, supply, (0.0, 0.0, 0.0, 0.0), duration)
        runs = measure_case(loop, law, case, lambda r: settled(r, wheel_radius), quantum, p)
        rows.append(_rest_row(name, cast("list[Rest]", runs)))     # settled() gives a Rest per integration

    for deg in SLOPES_DEG:
        rest(f"slope {deg:+g} deg", FloorConditions(slope=math.radians(deg), coulomb_torque=0.0))
    for deg in OFFSETS_DEG:
        rest(f"centre-of-gravity offset {deg:+g} deg, level", FloorConditions(cog_offset=math.radians(deg),
                                                                           coulomb_torque=0.0))
    rest("accelerometer bias b_ax +50 mg, level", level,
         ImuModel(noise=False, accel_bias=(0.05 * 9.80665, 0.0)))

    def cycle(run: HwRun) -> Cycle:
        return limit_cycle(run, wheel_radius, CYCLE_WINDOW_S)

    def cycles(name: str, floor: FloorConditions, imu: ImuModel, x0: tuple[float, float, float, float],
               smoothing: bool) -> None:
        case = FloorCase(name, floor, imu, supply, x0, CYCLE_DURATION_S)
        measured = measure_case(loop, law, case, cycle, quantum, p, CYCLE_INTEGRATIONS)
        other = [cycle(loop.run(law, x0, case.duration, dataclasses.replace(floor, coulomb_smoothing=rate), imu,
                                supply, p_plant=p, quantum=quantum, substeps=substeps))
                 for rate, substeps in (SMOOTHING_CHECK if smoothing else ())]
        rows.append(_cycle_row(name, measured, other))  # type: ignore[arg-type]

    start = (math.radians(5.0), 0.0, 0.0, 0.0)
    for amps in COULOMB_AMPS:
        floor = FloorConditions(coulomb_torque=torque_constant * amps, coulomb_smoothing=CYCLE_SMOOTHING)
        cycles(f"Coulomb {amps:g} A, level, from 5 deg", floor, quiet, start, True)
        cycles(f"Coulomb {amps:g} A, level, from 5 deg, IMU noise", floor, noisy, start, False)
    cycles("Coulomb 0.015 A (the table's), slope +5 deg, from rest",
           FloorConditions(slope=math.radians(5.0), coulomb_torque=torque_constant * 0.015,
                           coulomb_smoothing=CYCLE_SMOOTHING), quiet, (0.0, 0.0, 0.0, 0.0), False)
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m enuvo_gen.design.floor_findings [--integral]``: design the default lqg law as export-c does (the
    shipped parameter file's [hardware]; ``--integral``: with design/integral.py's integral action, beyond the
    paper), measure :func:`findings` and print them as JSON."""
    parser = argparse.ArgumentParser(prog="python -m enuvo_gen.design.floor_findings")
    parser.add_argument("--integral", action="store_true", help="the law with integral action (design/integral.py)")
    args = parser.parse_args(argv)
    params = load_parameters()
    model, p, hw = load_model(), params.plant_vector(), params.hardware
    design = design_lqg(model, p, hw, bound=False)
    law = design.law
    if args.integral:
        law = integral_law(model, p, hw, design.weights)
    names = list(model.config["plant_parameter_names"])
    rows = findings(FloorLoop(model), law, p, Supply(hw.supply_voltage, hw.resistance, hw.k_e), hw.phi_quantum,
                    p[names.index("r_t")], p[names.index("a")])
    print(json.dumps({"law": {"rate_hz": law.rate, "K": list(law.K), "delay": law.delay, "states": list(law.states)},
                      "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
