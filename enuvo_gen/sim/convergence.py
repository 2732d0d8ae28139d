r"""Every verdict proves it has converged: the same run repeated with a tighter integration.

A run's verdict (fell / recovered, settling time, max |u|, fall time) counts only if it survives

* continuous time: the tolerances 100x tighter (rtol/100, atol/100), the independent second
  integrator (Radau instead of LSODA), and — for laws with the differentiator's sgn term — the
  regularisation width w/10;
* sampled data: the RK4 substep of the plant inside each hold interval halved (the controller's
  own forward-Euler update at dt is the law being simulated, not an integration error, so it
  is not refined).

Agreement (:func:`compare`): fell and recovered equal, and settling time, max |u| and — when it
fell — the fall time each within :data:`REL_TOL` (1 %) (``FULL``, used by ``simulate`` and for the
run at the rate ``rates`` reports). Studies that publish only the verdict and the settling time
(``sweep``) use ``VERDICT``: fell / recovered equal and settling time within 1 %; the max |u| of a
run that blows up while falling (1e5 A and more) need not converge and is not published there.
A run that fails its criterion is *unconverged*: reported as such, never as a finding.
"""
import math
from dataclasses import replace
from typing import TYPE_CHECKING, Any

from .continuous import uses_switching
from .metrics import max_abs_u, recovered, settling_time
from .summary import RunSummary

if TYPE_CHECKING:
    from collections.abc import Sequence

    from .controllers import ControllerSpec
    from .loader import EmittedModel
    from .simulate import Run, SimOptions, Simulator

__all__ = ["REL_TOL", "TIGHTEN", "FULL", "VERDICT", "refinements", "compare", "check", "checked_batch",
           "summary"]

#: Relative agreement required of settling time, max |u| and fall time.
REL_TOL = 0.01
#: Factor by which the continuous-time tolerances are tightened for the check.
TIGHTEN = 100.0
#: Criteria: which numbers besides fell / recovered must agree within REL_TOL.
FULL = ("settling_time", "max_abs_u", "fall_time")
VERDICT = ("settling_time",)


def refinements(model: "EmittedModel", spec: "ControllerSpec", options: "SimOptions") -> list[tuple[str, "SimOptions"]]:
    """(label, SimOptions) of each repetition a run of ``spec`` under ``options`` must survive."""
    if options.continuous:
        if options.integrator == "rk4":
            out = [("step/2", replace(options, continuous_step=options.continuous_step / 2))]
        else:
            second = "radau" if options.integrator == "lsoda" else "lsoda"
            out = [("tol/100", replace(options, rtol=options.rtol / TIGHTEN, atol=options.atol / TIGHTEN)),
                   (second, replace(options, integrator=second))]
            if uses_switching(model, spec.mode):
                out.append(("sgn_width/10", replace(options, sgn_width=options.sgn_width / 10)))
        return out
    return [("substep/2", replace(options, max_substep=options.substep / 2))]


def _rel(a: float | None, b: float | None) -> float | None:
    if a is None or b is None:
        return None if a is None and b is None else math.inf
    scale = max(abs(a), abs(b))
    return 0.0 if scale == 0 else abs(a - b) / scale


def _numbers(run: "Run | RunSummary") -> dict[str, Any]:
    if isinstance(run, RunSummary):             # a batched run carries its numbers, without the trajectory
        return run.numbers()
    ts = None if run.fell else settling_time(run.t, run.plant("theta"))
    return {"fell": bool(run.fell), "reason": run.reason, "recovered": recovered(run),
            "t_end_s": run.t_end, "settling_time_s": ts, "max_abs_u_A": max_abs_u(run)}


def compare(ref: "Run | RunSummary", other: "Run | RunSummary", criterion: tuple[str, ...] = FULL) -> dict:
    """Agreement of two runs of the same case: the numbers of ``other`` and the relative
    differences to ``ref``; ``agree`` applies ``criterion`` (:data:`FULL` or :data:`VERDICT`)."""
    a, b = _numbers(ref), _numbers(other)
    d_settle = _rel(a["settling_time_s"], b["settling_time_s"])
    d_u = _rel(a["max_abs_u_A"], b["max_abs_u_A"])
    d_fall = _rel(a["t_end_s"], b["t_end_s"]) if (a["fell"] or b["fell"]) else None
    failed = "failed" in (ref.reason, other.reason)
    agree = not failed and a["fell"] == b["fell"] and a["recovered"] == b["recovered"]
    agree = agree and _within_criterion(criterion, ref, a, b, d_settle, d_u, d_fall)
    return {**b, "settling_rel_diff": d_settle, "max_abs_u_rel_diff": d_u, "fall_time_rel_diff": d_fall,
            "agree": bool(agree)}


def _within_criterion(criterion: tuple[str, ...], ref: "Run | RunSummary", a: dict[str, Any], b: dict[str, Any],
                      d_settle: float | None, d_u: float | None, d_fall: float | None) -> bool:
    """Whether the relative differences the ``criterion`` names are within :data:`REL_TOL`: the settling time
    (when either settles), the peak current, and the fall time (or the same fall on the sample grid)."""
    ok = True
    if "settling_time" in criterion:
        ok = ok and (d_settle is None or d_settle <= REL_TOL)
    if "max_abs_u" in criterion:
        ok = ok and d_u is not None and d_u <= REL_TOL
    if "fall_time" in criterion:
        ok = ok and (d_fall is None or d_fall <= REL_TOL or _same_fall(ref, a, b))
    return ok


def _same_fall(ref: "Run | RunSummary", a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Both runs fell at most one of ``ref``'s samples apart."""
    # A sampled run's fall is detected on the sample grid: one sample apart is the same fall, however
    # early it comes (1 % of a 5 ms fall is a fifth of a 1 kHz sample).
    one_sample = 1.0 / ref.rate if (not ref.continuous and ref.rate) else 0.0
    return bool(a["fell"] and b["fell"] and abs(a["t_end_s"] - b["t_end_s"]) <= one_sample * (1 + 1e-9))


def _how(run: "Run | RunSummary") -> dict[str, Any]:
    e = dict(run.extra or {})
    keys = ("integrator", "rtol", "atol", "sgn_width", "substep_s", "step_s")
    how = {k: e[k] for k in keys if k in e}
    if run.reason == "failed" and e.get("message"):
        how["stopped"] = str(e["message"])     # why the integration stopped (a call cap, a budget)
    return how


def check(ref: "Run | RunSummary", repeats: "Sequence[tuple[str, Run | RunSummary]]",
          criterion: tuple[str, ...] = FULL) -> dict:
    """The convergence record of ``ref`` against ``repeats`` = [(label, Run)] (runs or batch summaries)."""
    comparisons = []
    for label, run in repeats:
        comparisons.append({"against": label, **_how(run), **compare(ref, run, criterion)})
    converged = ref.reason != "failed" and all(c["agree"] for c in comparisons)
    return {**_how(ref), "criterion": list(criterion), "converged": bool(converged), "comparisons": comparisons}


def checked_batch(sim: "Simulator", spec: "ControllerSpec", x0s: list, duration: float, p_plants: list | None = None,
                  criterion: tuple[str, ...] = FULL) -> list[tuple["Run", dict]]:
    """[(Run, check record)] for each initial state: the run under ``sim``'s options and its check."""
    runs = _batch(sim, spec, x0s, duration, p_plants)
    others = [(label, _batch(sim.with_options(opts), spec, x0s, duration, p_plants))
              for label, opts in refinements(sim.model, spec, sim.options)]
    return [(run, check(run, [(label, rs[j]) for label, rs in others], criterion))
            for j, run in enumerate(runs)]


def _batch(sim: "Simulator", spec: "ControllerSpec", x0s: list, duration: float,
           p_plants: list | None) -> list["Run"]:
    if sim.options.continuous:
        return sim.continuous_batch(spec, x0s, duration, p_plants)
    return sim.sampled_batch(spec, x0s, duration, p_plants)


def summary(record: dict) -> str:
    """One short line: 'yes' or what disagreed."""
    if record["converged"]:
        return "yes"
    bad = [c["against"] for c in record["comparisons"] if not c["agree"]]
    return "NO (" + ", ".join(bad) + ")" if bad else "NO (failed)"
