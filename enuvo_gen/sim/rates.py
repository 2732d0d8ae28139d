r"""`enuvo-gen rates`: the lowest control rate at which each controller's sampled-data loop recovers.

For every controller (the paper's three and the labelled variants) and each initial angle in
:data:`RATE_ANGLES`: the lowest sampling rate at which the nonlinear sampled-data loop (the
generated C's rule: forward Euler at dt, ZOH, plant by RK4 inside the hold) *recovers* on the
ideal plant — does not fall and |theta| stays within 0.5 deg from at least 2 s before the end of a
10 s horizon (:func:`~enuvo_gen.sim.metrics.recovered`: the paper's Section 6 question). Recovery is
named so because it is not the one verdict *balanced* (``design.verdict.settled``: also |phi'| and the
wheel's drift, under the declared hardware, for 10 minutes) of ``design``, ``export-c`` and
``design/rates.py:hardware_rates`` (``rates --hardware``), which is what a robot's rate is chosen by. Method: the bracket :data:`RATE_BRACKET` is checked first
(no recovery at its top: "none up to" it; recovery at its bottom: "at or below" it), then bisection
on log(rate) down to :data:`RATE_RESOLUTION`. Recovery need not be monotone in the rate; the
bisection finds a boundary (the verdict just below and just above it is reported), and the rates
2x, 4x, ... above it up to the bracket's top are re-checked to say whether it recovers there too.
The run at the found rate must pass the halved-substep check (``convergence.py``: verdict,
settling time, max |u| within 1 %), and the verdict (not recovered) just below it must survive the
same halving (verdict and settling time: ``convergence.VERDICT``; the numbers of a run that blows
up while falling need not converge); otherwise the rate is reported as unconverged. "None up to"
the bracket's top likewise needs a converged verdict there (a bracket end whose verdict is not published is
not checked: the search goes on from it). Every run goes through one
:class:`~enuvo_gen.sim.batch.BatchRunner` (the compiled loop that keeps only a run's verdict numbers), which
runs each exact case once per command: the checks at the found rate and below it reuse the bisection's runs
there, and the searches of the (controller, angle) pairs run on the runner's threads.

For the linear controllers (lq_est, lq_est_riccati) also the spectral radius of the linearised
sampled-data closed loop: exact ZOH discretisation of the derived linearisation
(:math:`\exp` of :math:`[[A, B], [0, 0]]\,\Delta t`) joined with the controller's own
forward-Euler update :math:`s_{k+1} = s_k + \Delta t\,(A_s s_k + A_y y_k)`,
:math:`u_k = K_s s_k + K_y y_k`, from the Jacobians of the emitted law at the upright with
:math:`e = \hat x - x = 0` and :math:`\hat\epsilon = 0`. There the switching term
:math:`\hat\epsilon\,\mathrm{sgn}(e)` has zero derivative (sgn' = 0, sgn(0) = 0) and
:math:`\dot{\hat\epsilon} = |e|` is of second order: the linearisation drops them, so the
:math:`\hat\epsilon` states (and the states the LQ law neither reads nor moves) are left out.
"""
import math
import sys
from typing import TYPE_CHECKING, Any

from ..hardware import DEFAULT_RATE
from . import linear
from .batch import BatchRunner, RunSummary
from .controllers import CONTROLLER_NAMES, ControllerSpec, controller
from .convergence import FULL, VERDICT
from .linear import loop_matrix
from .scenarios import initial_state
from .simulate import SimOptions, Simulator

if TYPE_CHECKING:
    from enuvo_gen.params import Parameters

    from .loader import EmittedModel

__all__ = ["RATE_ANGLES", "RATE_BRACKET", "RATE_RESOLUTION", "RATE_HORIZON", "LINEAR_CONTROLLERS",
           "spectral_radius", "lowest_rate", "rates", ]

#: Initial body angles [deg] at which each controller must recover.
RATE_ANGLES = (5.0, 60.0)
#: Search bracket of the control rate [Hz].
RATE_BRACKET = (50.0, 100_000.0)
#: Bisection stops when the upper and lower rate differ by less than this factor.
RATE_RESOLUTION = 1.01
#: Horizon of each run [s].
RATE_HORIZON = 10.0
#: Controllers whose law is linear in (y, s) at the upright: they get the spectral radius.
LINEAR_CONTROLLERS = ("lq_est", "lq_est_riccati")


def spectral_radius(model: "EmittedModel", spec: ControllerSpec, rate: float) -> float:
    """max |eigenvalue| of the linearised sampled-data loop (:func:`~enuvo_gen.sim.linear.loop_matrix`)."""
    return linear.spectral_radius(loop_matrix(model, spec, rate)[0])


def _verdict(runner: BatchRunner, spec: ControllerSpec, deg: float, rate: float, duration: float,
             check: bool = False, criterion: tuple[str, ...] = FULL) -> tuple[bool, Any, RunSummary]:
    x0 = initial_state(deg)
    if not check:
        run = runner.summaries(spec, [x0], duration, rate=rate)[0]
        return run.recovered, None, run
    run, record = runner.checked(spec, [x0], duration, rate=rate, criterion=criterion)[0]
    return run.recovered, record, run


def _describe(run: RunSummary) -> dict[str, Any]:
    return {"fell": run.fell, "t_end_s": run.t_end, "settling_time_s": run.settling_time_s,
            "max_abs_u_A": run.max_abs_u_A, "recovered": run.recovered}


def lowest_rate(sim: Simulator, spec: ControllerSpec, deg: float, bracket: tuple[float, float] = RATE_BRACKET,
                resolution: float = RATE_RESOLUTION, duration: float = RATE_HORIZON,
                runner: BatchRunner | None = None) -> dict:
    """The lowest rate [Hz] in ``bracket`` at which ``spec`` recovers from ``deg`` (see module doc).

    Runs go through ``runner`` (default: a new :class:`~enuvo_gen.sim.batch.BatchRunner` of ``sim``), which
    runs each exact case once: the checks at the found rate and below it reuse the bisection's runs there.

    Returns a dict: ``status`` ("found", "none" — no recovery at the top, "below" — recovers at
    the bottom, "unconverged"), ``rate_hz`` (found: the lowest rate that recovered), ``below_hz``
    (the highest rate that did not), ``converged``, the runs' numbers at both, and
    ``recovers_above`` (the re-checked rates above it and whether each recovered).
    """
    lo, hi = float(bracket[0]), float(bracket[1])
    runner = BatchRunner(sim) if runner is None else runner
    # a verdict "does not recover" is judged on fell / recovered / settling (VERDICT); the run at
    # the rate that is reported as found must pass the FULL check (below). A bracket end is checked where
    # its verdict is published (the top when it does not recover, the bottom when it does); otherwise the
    # search goes on, and its halved-substep run is done only if the final check lands on that end.
    ok_hi, _, run_hi = _verdict(runner, spec, deg, hi, duration)
    out = {"theta0_deg": deg, "bracket_hz": [lo, hi]}
    if not ok_hi:
        _, rec_hi, run_hi = _verdict(runner, spec, deg, hi, duration, check=True, criterion=VERDICT)
        return {**out, "status": "none" if rec_hi["converged"] else "unconverged", "rate_hz": None,
                "below_hz": hi, "converged": rec_hi["converged"], "at_top": _describe(run_hi)}
    ok_lo, _, run_lo = _verdict(runner, spec, deg, lo, duration)
    if ok_lo:
        _, rec_lo, run_lo = _verdict(runner, spec, deg, lo, duration, check=True)
        return {**out, "status": "below" if rec_lo["converged"] else "unconverged", "rate_hz": lo,
                "below_hz": None, "converged": rec_lo["converged"], "at_rate": _describe(run_lo)}
    while hi / lo > resolution:
        mid = math.sqrt(lo * hi)
        ok, _, _ = _verdict(runner, spec, deg, mid, duration)
        if ok:
            hi = mid
        else:
            lo = mid
    ok_hi, rec_hi, run_hi = _verdict(runner, spec, deg, hi, duration, check=True)
    ok_lo, rec_lo, run_lo = _verdict(runner, spec, deg, lo, duration, check=True, criterion=VERDICT)
    converged = bool(rec_hi["converged"] and ok_hi and not ok_lo)
    # below the rate only the verdict (fell / not recovered) must survive: the numbers of a run
    # that blows up (u ~ 1e5 A and more) need not converge and are not published.
    below_agrees = rec_lo["converged"]
    above = []
    r = 2 * hi
    while r < bracket[1]:
        above.append([r, bool(_verdict(runner, spec, deg, r, duration)[0])])
        r *= 2
    return {**out, "status": "found" if converged and below_agrees else "unconverged", "rate_hz": hi,
            "below_hz": lo, "converged": converged, "below_verdict_converged": bool(below_agrees),
            "at_rate": _describe(run_hi), "below_rate": _describe(run_lo), "recovers_above": above}


def rates(model: "EmittedModel", params: "Parameters | None" = None, names: tuple[str, ...] = CONTROLLER_NAMES,
          angles: tuple[float, ...] = RATE_ANGLES, bracket: tuple[float, float] = RATE_BRACKET,
          progress: bool = True, options: SimOptions = SimOptions(), jobs: int | None = None) -> dict:
    """Per controller: the lowest rate for each angle, and the spectral radius for linear ones. The searches run
    on ``jobs`` threads (default: every CPU this process may use; the result does not depend on it)."""
    from tqdm import tqdm

    sim = Simulator(model, options)
    runner = BatchRunner(sim, jobs)
    out: dict[str, Any] = {"bracket_hz": list(bracket), "resolution": RATE_RESOLUTION, "horizon_s": RATE_HORIZON,
           "angles_deg": list(angles), "controllers": {}}
    specs = {name: controller(model, name, params) for name in names}
    pairs = [(name, deg) for name in names for deg in angles]
    with tqdm(total=len(pairs), desc="rates", file=sys.stderr, disable=not progress, leave=False) as bar:
        def search(pair: tuple[str, float]) -> dict:
            found = lowest_rate(sim, specs[pair[0]], pair[1], bracket, runner=runner)
            bar.update(1)
            return found

        # the bisections are independent: one thread each (runner.jobs), their runs shared through the runner
        searched = dict(zip(pairs, runner.map(search, pairs)))
    for name in names:
        spec = specs[name]
        entry: dict[str, Any] = {"label": spec.label,
                                 "angles": {f"{deg:g}": searched[(name, deg)] for deg in angles}}
        if name in LINEAR_CONTROLLERS:
            found = sorted({a["rate_hz"] for a in entry["angles"].values() if a["rate_hz"]})
            at = [DEFAULT_RATE] + (found or [float(bracket[1])])      # none found: at the bracket's top
            entry["spectral_radius"] = {f"{r:.6g}": spectral_radius(model, spec, r) for r in at}
            kept = loop_matrix(model, spec, DEFAULT_RATE)[1]
            entry["linear_states"] = [n for n in kept if n not in model.conventions.plant_state_names]
        out["controllers"][name] = entry
    return out
