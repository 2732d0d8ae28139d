"""`enuvo-gen simulate` and `enuvo-gen sweep`: run, print a metrics table or JSON, write a PNG."""
import argparse
import json
import sys
from typing import Any, Sequence

from enuvo_gen.io.atomic import check_file_destination
from enuvo_gen.params import Parameters, check_derived, load_parameters

from .continuous import COMMAND_CALL_BUDGET, CallBudget
from .controllers import ControllerSpec, controller
from .convergence import checked_batch, summary
from .errors import SimulationError
from .loader import EmittedModel, load_model
from .metrics import metrics, ranges_text
from .plots import is_enuvo_plot, plot_scenario, plot_sweep
from .scenarios import Scenario, initial_state, scenario
from .simulate import Run, SimOptions, Simulator
from .sweep import sweep
from ..io.quoting import shown_name

__all__ = ["run_simulate", "run_sweep", "params_of", "check_derived_numbers", "format_rates", "RATES_HEADING", "simulate_scenario",
           "simulate_scenario_checked", "format_table",
           "CONVERGENCE_KEYS"]

#: Per-run JSON keys of ``simulate --json`` beyond the metrics (documented in docs/simulation.md).
CONVERGENCE_KEYS = {
    "integrator": "lsoda / radau (continuous time) or rk4-zoh (sampled data: RK4 inside each hold)",
    "rtol": "relative tolerance (continuous time)",
    "atol": "absolute tolerance (continuous time)",
    "sgn_width": "width w of tanh(e/w) replacing sgn(e) of the differentiator (continuous time) [rad]",
    "substep_s": "RK4 step of the plant inside one hold interval (sampled data) [s]",
    "converged": "the verdict survived every repetition in 'convergence' (see REL_TOL = 1 %)",
    "convergence": "list of repetitions: against, how it was integrated, its numbers, relative "
                   "differences and agree",
}


#: Figure formats --plot accepts (by file name suffix).
PLOT_SUFFIXES = (".png", ".pdf", ".svg")


def _check_plot(args: argparse.Namespace) -> None:
    """--plot must name a new image file, or a plot enuvo-gen wrote, in an existing, writable folder (checked
    before the run: a user's picture is never replaced)."""
    if getattr(args, "plot", None):
        check_file_destination(args.plot, "--plot", PLOT_SUFFIXES, ours=is_enuvo_plot)


def params_of(args: argparse.Namespace) -> "Parameters | None":
    """The --params file, validated the way every command validates it (file checks first, cheap)."""
    if getattr(args, "params", None) is None:
        return None
    return load_parameters(args.params)


def check_derived_numbers(model: EmittedModel, params: "Parameters | None") -> None:
    """The derived-number checks of generate, evaluated with the CasADi functions of generated/."""
    if params is None:
        return
    check_derived(params, model.derived_functions())


def _scenario_batches(model: EmittedModel, name: str, options: SimOptions, duration: float | None,
                      params: "Parameters | None"
                      ) -> tuple[Scenario, Simulator, list[tuple[ControllerSpec, list]], float]:
    """The scenario, a simulator, (controller, initial states) per controller of it, and the duration. The
    simulator's continuous-time runs share one :data:`COMMAND_CALL_BUDGET`: a command's cost is bounded."""
    sc = scenario(name)
    batches = [(controller(model, cname, params), [initial_state(deg) for deg in sc.theta0_deg])
               for cname in sc.controllers]
    return sc, Simulator(model, options, CallBudget(COMMAND_CALL_BUDGET)), batches, sc.duration if duration is None else duration


def simulate_scenario(model: EmittedModel, name: str, options: SimOptions = SimOptions(), duration: float | None = None,
                      params: "Parameters | None" = None) -> tuple[Scenario, list[Run]]:
    """(Scenario, [Run]) for a scenario name; every (controller, theta(0)) pair of it."""
    sc, sim, batches, duration = _scenario_batches(model, name, options, duration, params)
    return sc, [sim.run(spec, x0, duration) for spec, x0s in batches for x0 in x0s]


def simulate_scenario_checked(model: EmittedModel, name: str, options: SimOptions = SimOptions(),
                              duration: float | None = None, params: "Parameters | None" = None) -> tuple:
    """(Scenario, [(Run, convergence record)]): every run of the scenario with its repetitions."""
    sc, sim, batches, duration = _scenario_batches(model, name, options, duration, params)
    return sc, [row for spec, x0s in batches for row in checked_batch(sim, spec, x0s, duration)]


def _row(run: Run, record: dict[str, Any]) -> dict[str, Any]:
    row = metrics(run)
    for key in ("integrator", "rtol", "atol", "sgn_width", "substep_s"):
        row[key] = record.get(key)
    row["converged"] = record["converged"]
    row["convergence"] = record["comparisons"]
    row["_summary"] = summary(record)
    return row


def _fmt(v: Any, spec: str) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return format(v, spec)


def format_table(rows: Sequence[dict[str, Any]]) -> str:
    head = ("controller", "theta0", "fell", "t_end[s]", "max|th|[deg]", "final|th|[deg]", "settle[s]",
            "final phi[rad]", "max|u|[A]", "converged")
    lines = [" | ".join(head)]
    for r in rows:
        lines.append(" | ".join([
            r["controller"], _fmt(r["theta0_deg"], "g"), ("%s (%s)" % ("yes", r["reason"])) if r["fell"] else "no",
            _fmt(r["t_end_s"], ".3f"), _fmt(r["max_abs_theta_deg"], ".3g"), _fmt(r["final_abs_theta_deg"], ".3g"),
            _fmt(r["settling_time_s"], ".3f"), _fmt(r["final_phi_rad"], ".3g"), _fmt(r["max_abs_u_A"], ".3g"),
            r.get("_summary", "-")]))
    return "\n".join(lines)


def _parameter_source(args: argparse.Namespace) -> str:
    """Which parameters a plot shows, in words (its title names them)."""
    if args.params:
        return shown_name(str(args.params))
    return f"those of the model in {args.model}" if args.model else "the paper's (paper.toml, shipped)"


def _check_simulate_options(args: argparse.Namespace) -> None:
    """The combinations of simulate's options, checked before any work (each number is held to its range by
    the parser, cli.ranged, in one place)."""
    scenario(args.scenario)  # an unknown name is refused before anything is loaded
    if args.saturation is not None and args.continuous:
        raise SimulationError("--saturation applies to sampled-data runs; drop --continuous")
    for name in ("rtol", "atol", "sgn_width"):
        if getattr(args, name, None) is not None and not args.continuous:
            raise SimulationError(f"--{name.replace('_', '-')} applies to continuous-time runs; add --continuous")
    _check_plot(args)


def _plot_simulation(args: argparse.Namespace, model: EmittedModel, sc: Scenario,
                     checked: "list[tuple[Run, dict[str, Any]]]") -> None:
    """The scenario's figure, its subtitle saying how it was simulated and whether the numerics converged."""
    mode = "continuous time" if args.continuous else f"sampled data at {args.rate:g} Hz"
    check = ("rtol/100, Radau, sgn width/10" if args.continuous else "half the plant step")
    # Numerical convergence (the verdict survives a tighter integration), not the controller's result,
    # which each run's legend entry states.
    mode += (f"; numerics converged: every verdict holds at {check}" if all(rec["converged"] for _, rec in checked)
             else "; UNCONVERGED runs marked")
    plot_scenario(model, sc, [r for r, _ in checked], args.plot, subtitle=f" ({mode})",
                  converged=[rec["converged"] for _, rec in checked], parameters=_parameter_source(args))
    _wrote(args.plot, args.json)


def _stopped(checked: "list[tuple[Run, dict[str, Any]]]") -> list[str]:
    """Why integrations stopped before their end (a call cap, the command's budget), each reason once."""
    return list(dict.fromkeys(c["stopped"] for _, rec in checked for c in [rec, *rec["comparisons"]]
                              if "stopped" in c))


def _print_simulation(args: argparse.Namespace, sc: Scenario, options: SimOptions,
                      checked: "list[tuple[Run, dict[str, Any]]]") -> None:
    """The runs' table (or JSON), with how they were simulated and what converged means."""
    rows = [_row(r, rec) for r, rec in checked]
    if args.json:
        clean = [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows]
        print(json.dumps({"scenario": sc.name, "paper_claim": sc.paper_claim, "runs": clean}, indent=2))
        return
    print(f"{sc.title} — paper: {sc.paper_claim}")
    how = (f"continuous time, {options.integrator} rtol {options.rtol:g} atol {options.atol:g}, "
           f"sgn(e) ~ tanh(e/{options.sgn_width:g})" if args.continuous else
           f"sampled data at {args.rate:g} Hz, plant RK4 substep {options.substep:g} s")
    repeats = list(dict.fromkeys(c["against"] for _, rec in checked for c in rec["comparisons"]))
    print(f"({how}; converged = same verdict, settling time, max|u| and fall time within 1 % when "
          f"repeated: {', '.join(repeats)})")
    print(format_table(rows))
    if not all(rec["converged"] for _, rec in checked):
        print("A run that did not converge is not a finding: its numbers depend on the integration.")
        for stopped in _stopped(checked):
            print(f"An integration stopped: {stopped} (loosen --rtol, --atol or --sgn-width, or shorten "
                  "--duration).")


def run_simulate(args: argparse.Namespace) -> int:
    _check_simulate_options(args)
    params = params_of(args)
    model = load_model(args.model)
    check_derived_numbers(model, params)
    tol = {k: getattr(args, k) for k in ("rtol", "atol", "sgn_width") if getattr(args, k, None) is not None}
    options = SimOptions(rate=args.rate, continuous=args.continuous, u_max=args.saturation, **tol)
    sc, checked = simulate_scenario_checked(model, args.scenario, options, args.duration, params)
    if args.plot:
        _plot_simulation(args, model, sc, checked)
    _print_simulation(args, sc, options, checked)
    return 0


def run_sweep(args: argparse.Namespace) -> int:
    _check_plot(args)
    params = params_of(args)
    model = load_model(args.model)
    check_derived_numbers(model, params)
    sim = Simulator(model, SimOptions())
    result = sweep(sim, model, params, samples=args.samples, seed=args.seed)
    if args.plot:
        plot_sweep(result, args.plot, parameters=_parameter_source(args))
        _wrote(args.plot, args.json)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"Region of attraction along theta(0) (sampled data, {result['rate_hz']:g} Hz, 10 s runs):")
    for name, r in result["roa"].items():
        print(f"  {name:16s} largest {r['largest_deg']:2d} deg   recovered at: "
              f"{ranges_text(r['any_recovered_deg'])}")
    rob = result["robustness"]
    print(f"Robustness: {rob['samples']} plants, {', '.join(rob['perturbed'])} x U({1 - rob['spread']:g}, "
          f"{1 + rob['spread']:g}), theta(0) = {rob['theta0_deg']:g} deg, seed {rob['seed']}:")
    for name, r in rob["controllers"].items():
        ws = r["worst_settling_s"]
        print(f"  {name:16s} recovered {100 * r['fraction_recovered']:5.1f} %   worst settling "
              f"{'-' if ws is None else f'{ws:.2f} s'}")
    return 0


def _rate_cell(a: dict[str, Any]) -> str:
    if a["status"] == "found":
        return f"{a['rate_hz']:.4g} Hz"
    if a["status"] == "below":
        return f"<= {a['rate_hz']:.4g} Hz"
    if a["status"] == "none":
        return f"none up to {a['bracket_hz'][1]:.4g} Hz"
    return "unconverged" + (f" (near {a['rate_hz']:.4g} Hz)" if a.get("rate_hz") else
                            f" at {a['bracket_hz'][1]:.4g} Hz")


#: What plain ``rates`` judges, printed above its table: *recovery* of the paper-structure controllers on the
#: ideal plant (``sim.metrics.recovered``), named so because it is not the one verdict "balanced"
#: (``design.verdict.settled``) of ``design``, ``export-c`` and ``rates --hardware``.
RATES_HEADING = ("Lowest control rate at which the sampled-data loop RECOVERS on the ideal plant (no sensor noise, "
                 "no delay, no current limit): does not fall and |theta| <= {band:g} deg from at least {dwell:g} s "
                 "before the end of {horizon:g} s (recovery, the paper's Section 6 question; not the verdict "
                 "'balanced' of design, export-c and `rates --hardware`, which also bounds phi' and the wheel's "
                 "drift, under the declared hardware, for 10 minutes); bisection on the rate in {lo:g}-{hi:g} Hz "
                 "to {resolution:.0f} %, verdict checked with the plant substep halved:")


def format_rates(result: dict) -> str:
    """The table `enuvo-gen rates` prints."""
    angles = [f"{d:g}" for d in result["angles_deg"]]
    head = ["controller"] + [f"from {a} deg" for a in angles] + ["spectral radius (linearised)"]
    lines = [" | ".join(head)]
    for name, entry in result["controllers"].items():
        cells = [name] + [_rate_cell(entry["angles"][a]) for a in angles]
        rho = entry.get("spectral_radius")
        cells.append("-" if rho is None else ", ".join(f"{v:.7f} at {float(r):.4g} Hz" for r, v in rho.items()))
        lines.append(" | ".join(cells))
    return "\n".join(lines)


def _wrote(path: Any, json_on_stdout: bool) -> None:
    """Say what was written; on stderr when stdout carries JSON (so it stays parseable)."""
    print(f"wrote {path}", file=sys.stderr if json_on_stdout else sys.stdout)
