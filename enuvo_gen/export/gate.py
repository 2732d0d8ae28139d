"""export-c's gates: the exported C run in closed loop before anything is written (docs/export.md, "The gate").

* The nominal gate of the paper-structure modes (:func:`gate`): the package's own example from every angle of
  ``GATE_ANGLES_DEG`` at SUBSTEPS and 2*SUBSTEPS plant substeps (without a C compiler: enuvo-gen's Python
  sampled-data simulator).
* The 10-minute conditions (``design.lqg.gate_conditions``), judged by ``design.verdict.settled``, each with the
  first ``CONVERGENCE_S`` seconds repeated at 1 and 2 plant substeps (the verdict must not change):
  :func:`c_gate` runs them in a built example (the lqg example ``main_lqg.c.jinja``; cached by the program's
  bytes), :func:`python_gate` on the Python simulator when there is no C compiler.
* The hardware gate of the paper-structure modes (:func:`hardware_gate`, beyond the paper): the same 10-minute
  conditions of the declared hardware in the exported C and precision at the export's rate, through
  ``templates/export/hardware_gate.c.jinja`` (the generated controller and plant C, the same sensor model and
  noise as the lqg example: tilt + bias + noise, encoder quantisation, the rates a state-feedback mode reads from
  the gyro or a backward difference, the driver's clamp at ``[hardware].current_limit``, ``[hardware].delay``
  samples of delay). The base condition "declared hardware" runs first and alone, so that a controller that drifts
  is refused in one 10-minute run. Under noise the paper's differentiator (lq_est, bs_est) winds up: its bound
  estimate eps_hat' = |xhat - x| integrates the noise (docs/design.md, "Hardware-aware design").
"""
import csv
import dataclasses
import io
import math
import shutil
import subprocess
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from ..io.atomic import write_checked
from ..c_names import c_literal_text
from ..codegen.jinja_env import render_template
from ..conventions import packaged_conventions
from ..io.compile_memo import Compiled, compile_memoised, toolchain
from ..hardware import Hardware
from ..design.lqg import CONVERGENCE_S, Condition, LqgDesign, gate_conditions, plant_substeps, python_verdicts
from ..io.store import cached_json, keep, lookup, sources
from ..design.verdict import DURATION_S, SUBSTEPS, WindowStats, balanced, settled
from ..errors import CompileError
from ..params import Parameters, load_parameters
from ..sim.controllers import paper_controller
from ..sim.hardware_loop import HardwareLoop
from ..sim.loader import EmittedModel, load_model
from ..sim.noise import DEFAULT_SEED
from ..sim.scenarios import initial_state
from ..sim.simulate import SimOptions, Simulator
from .config import C_NAMES, GATE_ANGLES_DEG, ExportConfig
from .context import ExportContext, GateTableRow, HarnessPart, template_namespace
from .lqg import LQG_FILES, MOTOR_FILES, delay_line, hardware_context, plant_with_parameters

__all__ = ["has_c_compiler", "GateResult", "gate", "python_controller", "GATE_PROGRAM", "GateRow", "gate_sources",
           "condition_args", "condition_jobs", "run_example", "judged_row", "parse_stats", "gate_program", "c_gate", "python_gate", "gate_table_rows",
           "HARNESS_FILE", "HARNESS_TEMPLATE", "HardwareGate", "hardware_of", "is_ideal", "harness_context",
           "render_harness", "run_harness", "hardware_gate"]

#: The gate's program, built in (and run from) the gate's private build folder, never part of the export.
GATE_PROGRAM = "gate_example"


def has_c_compiler() -> bool:
    """True when the host has a C compiler (cc or gcc on PATH): the gates run the exported C, else Python."""
    return bool(shutil.which("cc") or shutil.which("gcc"))


@dataclass(frozen=True)
class GateResult:
    """The gate's runs: (theta0 [deg], substeps, exit status, time of the fall or None, peak |u|) per run."""

    how: str
    runs: tuple
    passed: bool
    failure: str


def _gate_runs_c(folder: Path, config: ExportConfig) -> list[Any]:
    """Build the package's own example with the host cc and run it from each gate angle, twice
    (SUBSTEPS and 2*SUBSTEPS RK4 plant substeps per period); rows as in :class:`GateResult`.

    The runs are kept in the design store by the built program's bytes (the program comes from the compile memo
    when its sources were built before), the rate and this module, as the lqg gate's rows are
    (:func:`c_gate`): the program is written and run only when they are not there."""
    program = gate_program(folder, ["main.c", C_NAMES["controller_c"], C_NAMES["model_c"]])
    key = b"\0".join([program.files[GATE_PROGRAM], repr((config.rate, GATE_ANGLES_DEG, SUBSTEPS)).encode(),
                      sources(__file__)])
    runs = cached_json("nominal-gate", key, lambda: _run_gate(program.write(folder, GATE_PROGRAM), folder, config))
    return [tuple(run) for run in runs]


def _run_gate(exe: Path, folder: Path, config: ExportConfig) -> list[Any]:
    """The runs of the gate's program ``exe`` (see :func:`_gate_runs_c`)."""
    runs = []
    for angle in GATE_ANGLES_DEG:
        for substeps in (SUBSTEPS, 2 * SUBSTEPS):
            r = subprocess.run([str(exe), repr(angle), str(substeps)], capture_output=True, text=True, cwd=folder)
            rows = list(csv.DictReader(io.StringIO(r.stdout)))     # columns by name (header: derive's order)
            u = [abs(float(row["u"])) for row in rows] or [0.0]
            fell = float(rows[-1]["t"]) + 1.0 / config.rate if r.returncode == 2 and rows else None
            runs.append((angle, substeps, r.returncode, fell, max(u)))
    return runs


def _gate_runs_python(config: ExportConfig, params: Parameters) -> list[Any]:
    """No C compiler: the same runs on enuvo-gen's Python sampled-data simulator (double)."""
    model, spec = python_controller(config.mode, params)
    runs = []
    for substeps in (SUBSTEPS, 2 * SUBSTEPS):
        sim = Simulator(model, SimOptions(rate=config.rate, max_substep=1.0 / (config.rate * substeps) * (1 + 1e-9),
                                          u_max=config.saturation))
        x0s = [list(initial_state(a)) for a in GATE_ANGLES_DEG]
        for angle, run in zip(GATE_ANGLES_DEG, sim.sampled_batch(spec, x0s, DURATION_S)):
            status = 2 if run.fell else (0 if balanced(run) else 3)
            runs.append((angle, substeps, status, run.t_end if run.fell else None, float(max(abs(run.u)))))
    return sorted(runs)


def python_controller(mode: str, params: Parameters) -> tuple[Any, Any]:
    """(model, ControllerSpec) of what is exported (mode ``mode`` with the loaded ``params``), for enuvo-gen's
    Python simulator."""
    model = load_model()
    return model, paper_controller(model, mode, params)


def gate(folder: Path, config: ExportConfig, params: Parameters | None = None) -> GateResult:
    """Run the controller about to be exported in closed loop with the nominal plant (docs/export.md).

    With a C compiler: the package's own example (the exported controller and plant C, in the export's
    precision) from every angle of GATE_ANGLES_DEG at SUBSTEPS and 2*SUBSTEPS plant substeps; without one,
    enuvo-gen's Python sampled-data simulator (double) with ``params`` (default: the paper's). Passes when
    every run balances (example exit 0: design.verdict's bands over the last second).
    """
    if has_c_compiler():
        how = f"the exported {config.precision} C example, host cc"
        runs = _gate_runs_c(folder, config)
    else:
        how = "enuvo-gen's Python sampled-data simulator (double; no C compiler found)"
        runs = _gate_runs_python(config, params if params is not None else load_parameters())
    bad = next((r for r in runs if r[2] != 0), None)
    if bad is None:
        return GateResult(how, tuple(runs), True, "")
    angle, substeps, status, fell, _ = bad
    what = (f"falls at t = {fell:.3f} s" if status == 2 else
            "does not settle within 10 s" if status == 3 else f"returns a bad status (example exit {status})")
    return GateResult(how, tuple(runs), False, f"from {angle:g} deg {what}")


def gate_sources(hw: Hardware, model_c: str) -> list[str]:
    """The C files the gate builds its example from."""
    return ["main.c", LQG_FILES[0], model_c] + ([MOTOR_FILES[0]] if hw.voltage else [])


def condition_args(c: Condition, substeps: int, duration: float | None = None, csv: bool = False,
                   seed: int = DEFAULT_SEED, plant_factors: Sequence[float] = ()) -> list[str]:
    """The example's command line for a condition (main_lqg.c.jinja's usage; ``c.x0`` in derive's plant order):
    the noise ``seed`` (the gate's: DEFAULT_SEED) and ``plant_factors``, a factor on each plant parameter in the
    model's order (none: the export's robot; enuvo-gen certify's sampled robots)."""
    f = dict(c.factors)
    x0 = dict(zip(packaged_conventions().plant_state_names, c.x0))
    imp_t, imp_v = c.impulse if c.impulse is not None else (-1.0, 0.0)
    return [repr(math.degrees(x0["theta"])), str(substeps), repr(c.duration if duration is None else duration),
            repr(x0["theta_d"]), repr(c.bias_sign), "1" if c.noise else "0", str(seed), repr(f.get("m", 1.0)),
            repr(f.get("l", 1.0)), repr(f.get("J_p", 1.0)), repr(imp_t), repr(imp_v), "1" if csv else "0",
            *(repr(float(v)) for v in plant_factors)]


def parse_stats(stderr: str, duration: float) -> WindowStats:
    """The example's ``stats,...`` line as :class:`WindowStats`."""
    line = next((ln for ln in reversed(stderr.splitlines()) if ln.startswith("stats,")), None)
    if line is None:
        raise CompileError("the export's example printed no stats line", stderr)
    v = line.split(",")[1:]
    return WindowStats(v[0] == "1", float(v[1]), duration, float(v[2]), float(v[3]), float(v[4]), float(v[5]))


@dataclass(frozen=True)
class GateRow:
    """One condition of the gate: its verdict (``verdict.settled``), whether the halved substep agrees, stats."""

    name: str
    verdict: str
    converged: bool
    max_theta_deg: float
    max_phi_d: float
    drift: float
    peak_u: float
    rms_u: float

    @property
    def passed(self) -> bool:
        return self.verdict == "balanced" and self.converged


def _row(name: str, stats: WindowStats, converged: bool, peak: float, rms: float) -> GateRow:
    return GateRow(name, settled(stats), converged, math.degrees(stats.max_theta), stats.max_phi_d, stats.drift,
                   peak, rms)


def gate_program(folder: Path, sources: Sequence[str]) -> Compiled:
    """The export's example built with the host cc from ``sources`` (names in ``folder``, so the program names its
    sources as "main.c", not by the folder's path), or taken from the compile memo when the same compiler built
    the same bytes before (io/compile_memo.py); its bytes are in ``.files[GATE_PROGRAM]``, written nowhere
    yet (``.write(folder, GATE_PROGRAM)``)."""
    cc = shutil.which("cc") or shutil.which("gcc")
    chain = None if cc is None else toolchain(cc)
    if chain is None:
        raise CompileError("no C compiler (cc or gcc) on PATH: export-c runs the example it writes")
    built = compile_memoised(chain, ["-std=c99", "-O2", *sources, "-lm"], folder, [GATE_PROGRAM], link=True)
    if built.returncode != 0:
        raise CompileError(f"{cc} failed on the export's example", built.stderr)   # (a write failure raised above)
    return built


def c_gate(folder: Path, sources: Sequence[str], rate: float,
           conditions: Sequence[Condition] | None = None) -> list[GateRow]:
    """Build the export's example with the host cc and run every condition (two at a time).

    Each condition's row is kept in the design store by the built program's bytes, the rate, the condition and
    the convergence window (:func:`_gate_keys`): comments and banners compile to the same program, so the same
    law exported again (another folder, ``--allow-unstable``, a parameter file that differs only in keys the
    law does not read) runs no condition twice, and a new condition list runs only its new conditions. The
    program comes from the compile memo when its sources were built before (:func:`gate_program`), and is
    written into ``folder`` only when a condition must run."""
    program = gate_program(folder, sources)
    conditions = gate_conditions() if conditions is None else conditions
    keys = _gate_keys(program.files[GATE_PROGRAM], rate, conditions)
    found = [lookup("gate", k) for k in keys]
    missing = [c for c, (hit, _) in zip(conditions, found) if not hit]
    exe = program.write(folder, GATE_PROGRAM) if missing else folder / GATE_PROGRAM
    fresh = iter(_c_runs(exe, folder, rate, missing))
    rows = []
    for c, k, (hit, row) in zip(conditions, keys, found):
        if not hit:
            row = dataclasses.asdict(next(fresh))
            keep("gate", k, row)
        rows.append(GateRow(**row))
    return rows


def condition_jobs(c: Condition, substeps: int) -> list[tuple[Condition, int, float | None]]:
    """The three runs that judge condition ``c`` at ``substeps`` plant substeps per period: the full run, and the
    first CONVERGENCE_S s at 1x and 2x substeps (duration None: the condition's)."""
    short = min(CONVERGENCE_S, c.duration)
    return [(c, substeps, None), (c, substeps, short), (c, 2 * substeps, short)]


def run_example(exe: Path, folder: Path, c: Condition, substeps: int, duration: float | None, seed: int = DEFAULT_SEED,
                plant_factors: Sequence[float] = ()) -> tuple[WindowStats, float, float]:
    """One run of the built example ``exe`` (in ``folder``): its stats line, peak and rms current."""
    r = subprocess.run([str(exe), *condition_args(c, substeps, duration, seed=seed, plant_factors=plant_factors)],
                       capture_output=True, text=True, cwd=folder, timeout=600)
    stats = parse_stats(r.stderr, c.duration if duration is None else duration)
    values = next(ln for ln in reversed(r.stderr.splitlines()) if ln.startswith("stats,")).split(",")
    return stats, float(values[7]), float(values[8])


def judged_row(name: str, runs: Sequence[tuple[WindowStats, float, float]]) -> GateRow:
    """The gate's row of a condition from its three runs (:func:`condition_jobs`): the full run's verdict, counted
    only when the first CONVERGENCE_S s give the same verdict at 1x and 2x substeps."""
    (full, peak, rms), (a, _, _), (b, _, _) = runs
    return _row(name, full, settled(a) == settled(b), peak, rms)


def _c_runs(exe: Path, folder: Path, rate: float, conditions: Sequence[Condition]) -> list[GateRow]:
    """Every condition in the built example: the full run and the first CONVERGENCE_S s at 1x and 2x substeps."""
    n = plant_substeps(rate)
    jobs = [job for c in conditions for job in condition_jobs(c, n)]
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(lambda job: run_example(exe, folder, *job), jobs))
    return [judged_row(c.name, results[3 * j:3 * j + 3]) for j, c in enumerate(conditions)]


def _gate_keys(program: bytes, rate: float, conditions: Sequence[Condition]) -> list[bytes]:
    """What each condition's runs depend on: the program (the built example's bytes), the rate, the condition, the
    convergence window, and this module (which reads the program's output)."""
    fixed = b"\0".join([program, f"{rate!r}\0{CONVERGENCE_S!r}".encode(), sources(__file__)])
    return [fixed + b"\0" + repr(c).encode() for c in conditions]


def python_gate(model: EmittedModel, d: LqgDesign, p: Sequence[float],
                conditions: Sequence[Condition] | None = None) -> list[GateRow]:
    """No C compiler: the same conditions on enuvo-gen's Python simulator (double)."""
    results = python_verdicts(HardwareLoop(model), d.law, d.hardware, p,
                              gate_conditions() if conditions is None else conditions)
    return [_row(r.condition.name, r.stats, r.converged, r.peak_current, r.rms_current) for r in results]


def gate_table_rows(rows: Sequence[GateRow]) -> tuple[GateTableRow, ...]:
    """The README rows of :class:`GateRow` results."""
    return tuple(GateTableRow(r.name, r.verdict, "yes" if r.converged else "no", f"{r.max_theta_deg:.3g}",
                              f"{r.max_phi_d:.3g}", f"{r.drift:.2g}", f"{r.peak_u:.3g}", f"{r.rms_u:.3g}")
                 for r in rows)


#: The harness file (written into the gate's temporary folder, never into the export) and its template.
HARNESS_FILE = "hardware_gate.c"
HARNESS_TEMPLATE = "export/hardware_gate.c.jinja"


@dataclass(frozen=True)
class HardwareGate:
    """The hardware gate's rows (:class:`GateRow`, in condition order; the run stops after the base
    condition when it fails, unless --allow-unstable), how it ran, and what failed ("" when every condition held)."""

    how: str
    rows: tuple
    failure: str

    @property
    def passed(self) -> bool:
        return not self.failure

    @property
    def refusal(self) -> str:
        """The one line export-c prints when it refuses (exit 3)."""
        return f"not exported: {self.failure}; export the default lqg, or pass --allow-unstable"


def _loaded(config: ExportConfig, params: Parameters | None) -> Parameters:
    """The export's parameters as loaded by export-c (read here only when called on its own)."""
    return params if params is not None else load_parameters(config.params_path)


def hardware_of(config: ExportConfig, params: Parameters | None = None) -> Hardware:
    """The declared ``[hardware]`` of the export's parameters, at the export's rate."""
    return _loaded(config, params).hardware.override(rate=config.rate)


def is_ideal(hw: Hardware) -> bool:
    """True when the hardware declares ideal sensors (no noise, no bias, no delay): then nothing feeds the
    differentiator's bound estimate but the encoder's (fine or coarse) quantisation."""
    return hw.tilt_noise == 0 and hw.tilt_bias == 0 and hw.delay == 0 and (
        not hw.gyro or (hw.gyro_noise == 0 and hw.gyro_bias == 0))


def harness_context(ctx: ExportContext, hw: Hardware, p: Sequence[float]) -> dict[str, Any]:
    """The names the harness template sees: ``ctx`` with its harness part (``context.HarnessPart``: the
    declared hardware as for the lqg example, the driver's clamp as a C literal of the export's precision, the
    delay), as ``context.template_namespace`` gives them."""
    precision = ctx.controller.precision
    harness = HarnessPart(hardware_context(load_model(), p, hw, precision, gate_conditions()[0].duration),
                          u_limit=c_literal_text(hw.current_limit, precision), current_limit=repr(hw.current_limit),
                          delay=hw.delay, delay_line=delay_line(hw.delay),
                          plant_call=plant_with_parameters())
    return template_namespace(dataclasses.replace(ctx, harness=harness))


def render_harness(ctx: ExportContext, hw: Hardware, p: Sequence[float]) -> str:
    """The C text of the harness for the export's context."""
    return render_template(HARNESS_TEMPLATE, harness_context(ctx, hw, p))


def run_harness(folder: Path, ctx: ExportContext, hw: Hardware, p: Sequence[float], rate: float,
                conditions: Sequence[Condition]) -> list[GateRow]:
    """Write the harness into ``folder`` (which holds the export's C) and run ``conditions`` in it."""
    write_checked(folder / HARNESS_FILE, render_harness(ctx, hw, p).encode("utf-8"))
    c = ctx.controller.c
    return c_gate(folder, [HARNESS_FILE, c.controller_c, c.model_c], rate, conditions)


def _describe(hw: Hardware) -> str:
    gyro = f", gyro noise {hw.gyro_noise:g} deg/s, bias {hw.gyro_bias:g} deg/s" if hw.gyro else ", no gyro"
    return (f"tilt noise {hw.tilt_noise:g} deg, bias {hw.tilt_bias:g} deg{gyro}, {hw.encoder_counts} encoder counts, "
            f"delay {hw.delay}, limit {hw.current_limit:g} A")


def hardware_gate(folder: Path, ctx: ExportContext, config: ExportConfig,
                  conditions: Sequence[Condition] | None = None, params: Parameters | None = None) -> HardwareGate:
    """Run the export in ``folder`` under the declared hardware (module doc); the failure line names the
    condition and the reason. No C compiler: not proved (a failure), since the Python simulator does not run
    the paper's controllers under the hardware."""
    params = _loaded(config, params)
    hw = hardware_of(config, params)
    head = f"mode {config.mode} at {config.rate:g} Hz ({config.precision}, gains {config.gains})"
    if not has_c_compiler():
        return HardwareGate("not run (no C compiler)", (), f"{head} is not proved under the declared hardware "
                            f"({_describe(hw)}): no C compiler (cc or gcc) on PATH to run its 10-minute "
                            f"conditions (install one)")
    p = params.plant_vector()
    conditions = list(gate_conditions() if conditions is None else conditions)
    how = f"the exported {config.precision} C under the declared hardware, host cc"
    rows = list(run_harness(folder, ctx, hw, p, config.rate, conditions[:1]))
    if (rows[0].passed or config.allow_unstable) and len(conditions) > 1:   # --allow-unstable: the whole table
        rows += run_harness(folder, ctx, hw, p, config.rate, conditions[1:])
    bad = next((r for r in rows if not r.passed), None)
    if bad is None:
        return HardwareGate(how, tuple(rows), "")
    what = bad.verdict if bad.converged else "gives a verdict that changes with a halved plant substep"
    if bad.verdict.startswith("drifting"):
        what = "drifts " + what[len("drifting "):]
    elif bad.verdict == "fell":
        what = "falls"
    # a mode whose velocities come from the paper's differentiator (derive's Mode record): eps_hat integrates
    # |xhat - x|, so noise alone makes it grow
    estimates = packaged_conventions().mode(config.mode).uses_estimates
    reason = (": the differentiator's bound estimate eps_hat integrates the noise"
              if estimates and not is_ideal(hw) else "")
    return HardwareGate(how, tuple(rows), f"{head} {what} under the 10-minute condition '{bad.name}' of the "
                        f"declared hardware ({_describe(hw)}){reason}")
