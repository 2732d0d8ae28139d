"""`enuvo-gen rates`: the lowest control rate, of the paper's controllers on the ideal plant (``sim/rates.py``) and,
with ``--hardware``, of the hardware-aware design on the declared hardware (:func:`hardware_rates`).

The second question is a design's (``design --mode lqg`` at each rate tried), so it and the command that asks both
live in design/, above the simulator they run on (sim/ imports no design module).
"""
import argparse
import json
import math
from typing import Any

from ..errors import UnstableError
from ..params import Parameters, load_parameters
from ..sim.cli import RATES_HEADING, check_derived_numbers, format_rates, params_of
from ..sim.hardware_loop import HardwareLoop
from ..sim.loader import EmittedModel, load_model
from ..sim.metrics import SETTLE_BAND, SETTLE_DWELL
from ..sim.rates import RATE_BRACKET, rates
from .lqg import design_lqg, gate_conditions, python_verdicts

__all__ = ["HARDWARE_RATE_RESOLUTION", "hardware_rates", "format_hardware_rates", "run_rates"]


#: Bisection of ``rates --hardware`` stops when the upper and lower rate differ by less than this factor.
HARDWARE_RATE_RESOLUTION = 1.1


def hardware_rates(model: EmittedModel, params: Parameters, low: float = 10.0, high: float | None = None,
                   resolution: float = HARDWARE_RATE_RESOLUTION) -> dict:
    """The lowest control rate at which the hardware-aware design (``design --mode lqg`` at that rate: weights
    searched, Kalman filter and LQ redone) holds every 10-minute gate condition on the declared hardware.

    One verdict: the same ``design.lqg.gate_conditions`` judged by ``design.verdict.settled`` as ``design``
    and ``export-c``. Bisection on log(rate) between ``low`` and ``high`` (default: the declared rate); every
    rate tried is listed with its verdict (the first failing condition) and its region at the limit.
    """
    hw = params.hardware
    high = hw.rate if high is None else float(high)
    p = params.plant_vector()
    loop = HardwareLoop(model)
    tried: dict[float, dict[str, Any]] = {}

    def holds(rate: float) -> bool:
        if rate not in tried:
            entry: dict[str, Any] = {"rate_hz": rate}
            try:
                d = design_lqg(model, p, hw.override(rate=rate), loop, bound=False)
            except UnstableError as exc:
                entry.update(balanced=False, failure=exc.finding, roa_at_limit_deg=None)
            else:
                bad = None
                for condition in gate_conditions():     # up to the first failure: the one listed
                    result = python_verdicts(loop, d.law, d.hardware, p, [condition])[0]
                    if result.verdict != "balanced" or not result.converged:
                        bad = result
                        break
                entry.update(balanced=bad is None, roa_at_limit_deg=d.roa_deg,
                             failure=None if bad is None else f"{bad.condition.name}: "
                             f"{bad.verdict if bad.converged else 'verdict changes with a halved substep'}")
            tried[rate] = entry
        return bool(tried[rate]["balanced"])

    out: dict[str, Any] = {"hardware": hw.as_dict(), "bracket_hz": [low, high], "resolution": resolution}
    if not holds(high):
        status, lowest, below = "none", None, high
    elif holds(low):
        status, lowest, below = "below", low, None
    else:
        lo, hi = low, high
        while hi / lo > resolution:
            mid = math.sqrt(lo * hi)
            if holds(mid):
                hi = mid
            else:
                lo = mid
        status, lowest, below = "found", hi, lo
    return {**out, "status": status, "lowest_rate_hz": lowest, "fails_at_hz": below,
            "tried": [tried[r] for r in sorted(tried)]}


def format_hardware_rates(result: dict) -> str:
    """The text ``rates --hardware`` prints: the answer, then every rate tried."""
    hw = result["hardware"]
    lo, hi = result["bracket_hz"]
    what = (f"{hw['tilt_noise']:g} deg tilt noise, {'a gyro, ' if hw['gyro'] else 'no gyro, '}"
            f"{hw['encoder_counts']} encoder counts, {hw['delay']} sample(s) of delay, +-{hw['current_limit']:g} A")
    if result["status"] == "found":
        head = (f"Lowest control rate for the declared hardware ({what}): {result['lowest_rate_hz']:.4g} Hz "
                f"(the lqg design holds every 10-minute condition there; it fails at {result['fails_at_hz']:.4g} Hz)")
    elif result["status"] == "below":
        head = f"Lowest control rate for the declared hardware ({what}): at or below {lo:g} Hz (holds there)"
    else:
        head = f"No control rate up to {hi:g} Hz holds every 10-minute condition on the declared hardware ({what})"
    lines = [head, "| rate [Hz] | every condition holds | region at the limit [deg] | first failure |", "|---|---|---|---|"]
    for e in result["tried"]:
        roa = "—" if e["roa_at_limit_deg"] is None else f"{e['roa_at_limit_deg']:.1f}"
        lines.append(f"| {e['rate_hz']:.4g} | {'yes' if e['balanced'] else 'no'} | {roa} | {e['failure'] or '—'} |")
    return "\n".join(lines)


def run_rates(args: argparse.Namespace) -> int:
    if getattr(args, "hardware", False):            # the hardware-aware design (rates.hardware_rates)
        result = hardware_rates(load_model(args.model), params_of(args) or load_parameters())
        print(json.dumps(result, indent=2) if args.json else format_hardware_rates(result))
        return 0 if result["status"] != "none" else 3

    params = params_of(args)
    model = load_model(args.model)
    check_derived_numbers(model, params)
    result = rates(model, params, progress=not args.json, bracket=(RATE_BRACKET[0], args.max_rate))
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    lo, hi = result["bracket_hz"]
    print(RATES_HEADING.format(horizon=result["horizon_s"], lo=lo, hi=hi,
                               resolution=100 * (result["resolution"] - 1), band=math.degrees(SETTLE_BAND),
                               dwell=SETTLE_DWELL))
    print(format_rates(result))
    notes = []
    for name, entry in result["controllers"].items():
        for a, r in entry["angles"].items():
            if r["status"] == "unconverged" and "at_top" in r:
                top = r["at_top"]
                notes.append(f"  {name} from {a} deg: at {r['bracket_hz'][1]:g} Hz "
                             + (f"falls at {top['t_end_s']:.3g} s" if top["fell"] else "does not recover")
                             + ", but the run's numbers change with the substep halved (not a verdict)")
            bad = [f"{rate:.4g} Hz" for rate, ok in r.get("recovers_above", []) if not ok]
            if bad:
                notes.append(f"  {name} from {a} deg: does NOT recover at {', '.join(bad)} above the found rate "
                             "(recovery is not monotone in the rate)")
    if notes:
        print("Notes:")
        print("\n".join(notes))
    print("Spectral radius: exact ZOH of the derived linearisation + the controller's forward-Euler states "
          "(differentiators linearised at e = 0: the epsilonhat sgn(e) term drops); < 1 is stable.")
    return 0
