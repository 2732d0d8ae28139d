"""The `identify` command: bench logs to a parameter file with intervals, or bench logs of a simulated robot (--simulate-bench)."""
import argparse
import math
from pathlib import Path

from ..io.atomic import check_file_destination, replace_file
from ..errors import OutputError, UsageError
from ..design.lqg import design_lqg
from ..params import load_parameters
from ..sim.loader import load_model
from .experiment import Multisine, plan_experiment
from .pipeline import BenchIdentification, identified_toml, identify_bench, parse_fixes, written_by_identify
from .log import log_written_by_enuvo_gen
from .simulate import BENCH_FILES, truth_of, write_bench_logs

__all__ = ["run_identify", "identification_table", "PLAN_FREE"]

#: The plant keys identify --plan predicts (the tilt bias with them); the others are the file's.
PLAN_FREE = ("J_p", "c", "a")


def identification_table(ident: BenchIdentification) -> str:
    """The printed table: every identified value (the [plant] ones first), its 95 % interval and relative half
    width, its bench; then the fixed values and what was not identified, with why."""
    rows = [("parameter", "value", "unit", "95 % interval", "+-", "from")]
    ordered = sorted(ident.result.values, key=lambda v: not v.plant)
    for v in ordered:
        e = v.estimate
        width = f"{100 * e.relative_half_width:.2g} %" if math.isfinite(e.relative_half_width) else "-"
        rows.append((v.key + ("" if v.plant else " *"), f"{e.value:.6g}", e.unit, f"[{e.low:.6g}, {e.high:.6g}]",
                     width, f"{v.bench} ({v.log})"))
    widths = [max(len(r[j]) for r in rows) for j in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(r, widths)).rstrip() for r in rows]
    lines.append("* a bench quantity, recorded in [identified] only (the parameter file has no key for it)")
    for key, (value, how) in ident.result.hardware.items():
        lines.append(f"hardware.{key} = {value:g}: {how}")
    if ident.fixed:
        lines.append("fixed: " + ", ".join(f"{k} = {v:.6g}" for k, v in ident.fixed.items()))
    if ident.result.missing:
        lines.append("not identified (kept from the parameter file):")
        lines += [f"  {m.key}: {m.why}" for m in ident.result.missing]
    return "\n".join(lines)


def _simulate(args: argparse.Namespace) -> int:
    if args.logs or args.out or args.fix:
        raise UsageError("--simulate-bench writes logs; give no LOG, --fix or --out with it")
    folder = Path(args.simulate_bench)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"--simulate-bench {folder}: is not a folder")
    if not folder.parent.is_dir():
        raise OutputError(f"--simulate-bench {folder}: folder {folder.parent} does not exist")
    truth = truth_of(load_parameters(args.params), args.coulomb)
    if folder.is_dir():   # before the work: a log a robot recorded is never replaced
        for name in BENCH_FILES.values():
            check_file_destination(folder / name, "--simulate-bench", ours=log_written_by_enuvo_gen)
    folder.mkdir(exist_ok=True)
    paths = write_bench_logs(folder, truth, seed=args.seed)
    print(f"wrote {', '.join(str(p) for p in paths)}: the bench logs of the robot of "
          f"{args.params or 'the paper'} (Coulomb friction {args.coulomb:g} A x a, seed {args.seed})")
    return 0


def _plan(args: argparse.Namespace) -> int:
    """identify --plan: the predicted accuracy of the closed-loop experiment on the robot of --params under the lqg
    law its export would use (identify/experiment.py), and the duration for --target."""
    if args.logs or args.out or args.fix or args.simulate_bench is not None:
        raise UsageError("--plan predicts before a run; give no LOG, --fix, --out or --simulate-bench with it")
    params = load_parameters(args.params)
    hw, model = params.hardware, load_model()
    keys = [row.key for row in params.table.plant]
    law = design_lqg(model, [params.plant[k] for k in keys], hw, bound=False).law
    plan = plan_experiment(model["plant_ode"], params.plant, keys, PLAN_FREE, law,
                           Multisine.in_band(args.dither, 0.3, 11.0), args.duration, rate=hw.rate,
                           tilt_noise=math.radians(hw.tilt_noise), phi_quantum=hw.phi_quantum,
                           current_limit=hw.current_limit)
    print(f"the experiment on {args.params or 'the paper'}'s robot: its lqg law balancing, a {args.dither:g} A rms "
          "multisine current dither (6 tones, 0.3-11 Hz)")
    print(plan.table(args.target))
    return 0


def run_identify(args: argparse.Namespace) -> int:
    """CLI entry point of ``enuvo-gen identify``."""
    if args.plan:
        return _plan(args)
    if args.simulate_bench is not None:
        return _simulate(args)
    if not args.logs:
        raise UsageError("give one bench LOG or more (or --simulate-bench DIR to write some)")
    if args.out is None:
        raise UsageError("--out FILE.toml is required with LOGs")
    check_file_destination(Path(args.out), "--out", (".toml",), ours=written_by_identify)   # before the work
    params = load_parameters(args.params)
    fixed = parse_fixes(args.fix, params)
    ident = identify_bench(args.logs, params, fixed)
    text = identified_toml(ident, args.out)
    replace_file(Path(args.out), text.encode("utf-8"), ours=written_by_identify)
    print(identification_table(ident))
    print(f"wrote {args.out}")
    return 0
