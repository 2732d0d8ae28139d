"""`enuvo-gen simulate` and `enuvo-gen sweep`: run, print a metrics table or JSON, write a PNG."""
import json
import math

from .controllers import controller
from .errors import SimulationError
from .loader import load_model
from .metrics import metrics
from .scenarios import initial_state, scenario
from .simulate import SimOptions, Simulator

__all__ = ["run_simulate", "run_sweep", "simulate_scenario", "format_table"]


def _params(args):
    if getattr(args, "params", None) is None:
        return None
    from enuvo_gen.params import load_parameters

    return load_parameters(args.params)


def simulate_scenario(model, name, options=SimOptions(), duration=None, params=None):
    """(Scenario, [Run]) for a scenario name; every (controller, theta(0)) pair of it."""
    sc = scenario(name)
    duration = sc.duration if duration is None else duration
    sim = Simulator(model, options)
    runs = []
    for cname in sc.controllers:
        spec = controller(model, cname, params)
        for deg in sc.theta0_deg:
            runs.append(sim.run(spec, initial_state(deg), duration))
    return sc, runs


def _fmt(v, spec):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return format(v, spec)


def format_table(rows):
    head = ("controller", "theta0", "fell", "t_end[s]", "max|th|[deg]", "final|th|[deg]", "settle[s]",
            "final phi[rad]", "max|u|[A]")
    lines = [" | ".join(head)]
    for r in rows:
        lines.append(" | ".join([
            r["controller"], _fmt(r["theta0_deg"], "g"), ("%s (%s)" % ("yes", r["reason"])) if r["fell"] else "no",
            _fmt(r["t_end_s"], ".3f"), _fmt(r["max_abs_theta_deg"], ".3g"), _fmt(r["final_abs_theta_deg"], ".3g"),
            _fmt(r["settling_time_s"], ".3f"), _fmt(r["final_phi_rad"], ".3g"), _fmt(r["max_abs_u_A"], ".3g")]))
    return "\n".join(lines)


def run_simulate(args):
    model = load_model(args.model)
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise SimulationError(f"--duration must be a positive number of seconds, got {args.duration}")
    if args.saturation is not None and not (args.saturation > 0 and math.isfinite(args.saturation)):
        raise SimulationError(f"--saturation must be a positive number of amperes, got {args.saturation}")
    if args.saturation is not None and args.continuous:
        raise SimulationError("--saturation applies to sampled-data runs; drop --continuous")
    options = SimOptions(rate=args.rate, continuous=args.continuous, u_max=args.saturation)
    sc, runs = simulate_scenario(model, args.scenario, options, args.duration, _params(args))
    rows = [metrics(r) for r in runs]
    if args.plot:
        from .plots import plot_scenario

        mode = "continuous time" if args.continuous else f"sampled data at {args.rate:g} Hz"
        plot_scenario(model, sc, runs, args.plot, subtitle=f" ({mode})")
    if args.json:
        print(json.dumps({"scenario": sc.name, "paper_claim": sc.paper_claim, "runs": rows}, indent=2))
    else:
        print(f"{sc.title} — paper: {sc.paper_claim}")
        print(format_table(rows))
    return 0


def run_sweep(args):
    from .sweep import sweep

    if args.samples < 1:
        raise SimulationError(f"--samples must be at least 1, got {args.samples}")
    model = load_model(args.model)
    sim = Simulator(model, SimOptions())
    result = sweep(sim, model, _params(args), samples=args.samples, seed=args.seed)
    if args.plot:
        from .plots import plot_sweep

        plot_sweep(result, args.plot)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"Region of attraction along theta(0) (sampled data, {result['rate_hz']:g} Hz, 10 s runs):")
    for name, r in result["roa"].items():
        print(f"  {name:16s} largest {r['largest_deg']:2d} deg   recovered at: "
              f"{_ranges(r['any_recovered_deg']) or 'none'}")
    rob = result["robustness"]
    print(f"Robustness: {rob['samples']} plants, {', '.join(rob['perturbed'])} x U({1 - rob['spread']:g}, "
          f"{1 + rob['spread']:g}), theta(0) = {rob['theta0_deg']:g} deg, seed {rob['seed']}:")
    for name, r in rob["controllers"].items():
        ws = r["worst_settling_s"]
        print(f"  {name:16s} recovered {100 * r['fraction_recovered']:5.1f} %   worst settling "
              f"{'-' if ws is None else f'{ws:.2f} s'}")
    return 0


def _ranges(values):
    out, start, prev = [], None, None
    for v in values:
        if start is None:
            start = prev = v
        elif v == prev + 1:
            prev = v
        else:
            out.append(f"{start}-{prev}" if start != prev else f"{start}")
            start = prev = v
    if start is not None:
        out.append(f"{start}-{prev}" if start != prev else f"{start}")
    return ", ".join(out)
