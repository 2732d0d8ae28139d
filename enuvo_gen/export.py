"""export-c: write the generated C controller as a self-contained, drop-in firmware folder."""
import csv
import functools
import io
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

from . import __version__
from .c_names import c_literal_text, export_names, mode_constant, precision_named, with_regenerate_command
from .conventions import packaged_conventions
from .design.lqr import DesignLimits, design, design_json, design_toml, designed_parameters
from .design.verdict import SETTLE_PHI_D, SETTLE_PHI_DRIFT, SETTLE_THETA_DEG, SETTLE_WINDOW_S
from .sim.metrics import SETTLE_BAND_DEG
from .errors import CompileError, UnstableError, UsageError
from .export_context import (BuildAddition, BuildPart, Clamp, CNames, ControllerPart, CSources, DesignText,
                             EvidenceTable, ExportContext, ExportFile, GatePart, HardwareTable, HardwareText, LqgPart,
                             PaperGainsPart, ReadmePart, build_with, gate_table_rows, part_additions, plant_order,
                             render_export, size_rows)
from .quoting import shell_word

if TYPE_CHECKING:
    import argparse

    from .atomic import FolderWriter
    from .cache import SymbolicCache
    from .design.hardware import Hardware
    from .design.lqg import LqgDesign
    from .params import Parameters
    from .sim.loader import EmittedModel

__all__ = ["ExportConfig", "export_context", "export_c", "run_export", "EXPORT_MARKER", "SUBSTEPS",
           "DURATION_S", "THETA0_DEG", "FALL_DEG", "FLOAT_BOUND_RAD", "SOURCE_FILES", "step_timing",
           "STEP_TIMING_FILE", "STEP_TIMING_SOURCE", "GATE_ANGLES_DEG", "GAIN_SOURCES", "DEFAULT_MODE", "gate", "GateResult",
           "lqg_part"]

#: File that marks a folder as an export (only such a folder may be replaced by a new export).
EXPORT_MARKER = "enuvo_export.json"
#: RK4 substeps of the example's plant per control period (u held constant over the period).
SUBSTEPS = 10
#: Length of the example's closed-loop run [s].
DURATION_S = 10.0
#: Initial pendulum angle of the example [deg] (all other plant states zero).
THETA0_DEG = 5.0
#: The example stops when |theta| reaches this angle [deg] (the pendulum fell).
FALL_DEG = 90.0
#: Documented bound on |theta_float - theta_double| [rad] at 1 kHz: the example's 10 s lq_est run (measured
#: 2.0e-6 rad with gcc 12 on x86-64, also on the emulated Cortex-M4F) and the ctypes SIL runs of fig3-fig6 up to
#: the fall, theta and phi (largest measured 3.8e-5 rad: phi of bs_sf from 60 deg just before it falls); tested.
FLOAT_BOUND_RAD = 1e-4
#: The measured cost of one step, (precision, mode) -> (host ns, Cortex-M4F instructions): a bench result
#: (``enuvo_gen/data/step_timing.json``, written by ``bench/bench_export.py``; bench/README.md, Export), not
#: measured per export (host timing is not reproducible); a test checks the M4F float figure is current.
STEP_TIMING_FILE = "step_timing.json"


def step_timing() -> dict[tuple[str, str], tuple[float, float]]:
    """(precision, mode) -> (ns per step on the host, instructions per step on the emulated Cortex-M4F)."""
    from importlib.resources import files

    doc = json.loads(files("enuvo_gen.data").joinpath(STEP_TIMING_FILE).read_text())
    return {(r["precision"], r["mode"]): (float(r["host_ns_per_step"]), float(r["m4_instructions_per_step"]))
            for r in doc["rows"]}


#: Where :func:`step_timing` comes from (printed in the exported README).
STEP_TIMING_SOURCE = "enuvo-gen's `bench/bench_export.py` (results in its `bench/README.md`, section Export)"
#: Initial angles [deg] from which export-c runs the controller it is about to write (the gate), nominal plant.
GATE_ANGLES_DEG = (-10.0, -5.0, 5.0, 10.0)
#: Where the exported gains come from: ``design`` (enuvo-gen design at the export's rate, the default) or
#: ``file`` (as written in --params; with the shipped file these are the paper's Section 6 gains).
GAIN_SOURCES = ("design", "file")
#: Mode of a designed export: the hardware-aware clamped LQ + Kalman law (design/observer.py; beyond the paper).
DEFAULT_MODE = "lqg"
#: Every mode export-c writes: the generated ones and the hardware-aware lqg.

#: The C and build names the templates print (one table: ``enuvo_gen/c_names.py``).
_C_NAMES = export_names()
#: Generated sources copied into the export (from generated/c or generated/c_float).
SOURCE_FILES = tuple(_C_NAMES[role] for role in ("controller_c", "controller_h", "model_c", "model_h"))
#: Cortex-M vector table entries after the initial stack pointer and the reset handler (16 - 2).
_EXCEPTION_SLOTS = 14
#: The controller modes (derive's decision, read from the shipped controller_config.json).
_CONVENTIONS = packaged_conventions()
EXPORT_MODES = tuple(_CONVENTIONS.modes) + ("lqg",)
#: template -> file it renders to.
_TEMPLATES = {
    "export/main.c.jinja": "main.c",
    "export/Makefile.jinja": "Makefile",
    "export/CMakeLists.txt.jinja": "CMakeLists.txt",
    "export/README.md.jinja": "README.md",
    "export/startup_mps2.c.jinja": "qemu/startup_mps2.c",
    "export/mps2_an386.ld.jinja": "qemu/mps2_an386.ld",
}
_FILE_DESCRIPTIONS = {
    _C_NAMES["controller_c"]: "the controller (generated; the only file a firmware needs, with its header)",
    _C_NAMES["controller_h"]: "controller API: modes, status codes, state and config structs",
    _C_NAMES["model_c"]: "the plant model (generated; for host tests and the example)",
    _C_NAMES["model_h"]: "plant model API",
    "main.c": "closed-loop example printing CSV",
    "Makefile": f"builds {_C_NAMES['library']} and {_C_NAMES['example']}",
    "CMakeLists.txt": f"the same with CMake (target {_C_NAMES['target']})",
    "README.md": "this file",
    "qemu/startup_mps2.c": "Cortex-M4F start-up for the example under qemu mps2-an386 (semihosting)",
    "qemu/mps2_an386.ld": "linker script for the example under qemu mps2-an386",
    EXPORT_MARKER: "what was exported and how (lets export-c replace this folder)",
}
_ARM_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard")


@dataclass(frozen=True)
class ExportConfig:
    """What to export: precision ``float``/``double``, control rate [Hz], mode, optional current limit [A]."""

    precision: str = "float"
    rate: float = 1000.0
    mode: str = DEFAULT_MODE
    saturation: float | None = None
    params_path: str | Path | None = None
    gains: str = "design"
    allow_unstable: bool = False
    driver: str | None = None        # lqg: --driver (None: the [hardware] table's)

    def __post_init__(self) -> None:
        if self.precision not in ("float", "double"):
            raise UsageError(f"precision must be float or double, not {self.precision!r}")
        if self.mode not in EXPORT_MODES:
            raise UsageError(f"mode must be one of {', '.join(EXPORT_MODES)}, not {self.mode!r}")
        if not (math.isfinite(self.rate) and self.rate > 0.0):
            raise UsageError(f"--rate must be a finite positive number of Hz, not {self.rate!r}")
        steps = DURATION_S * self.rate
        if steps > 1e8:
            raise UsageError(f"--rate {self.rate!r}: the {DURATION_S} s example would take more than 1e8 periods")
        if abs(steps - round(steps)) > 1e-9 * steps or round(steps) < 1:
            raise UsageError(f"--rate {self.rate!r}: {DURATION_S} s is not a whole number of periods")
        if self.saturation is not None and not (math.isfinite(self.saturation) and self.saturation > 0.0):
            raise UsageError(f"--saturation must be a finite positive current in A, not {self.saturation!r}")
        if self.gains not in GAIN_SOURCES:
            raise UsageError(f"--gains must be one of {', '.join(GAIN_SOURCES)}, not {self.gains!r}")


@functools.lru_cache(maxsize=8)
def _render_c(params: "Parameters", cache: "SymbolicCache | None" = None) -> dict[str, bytes]:
    """{relative path: bytes} of the C sources generated for the loaded ``params`` (only those: not the CasADi
    functions and the report; memoised by content for the process: a test session renders each file once)."""
    from .codegen.generate import GenerateConfig, render_c

    return render_c(GenerateConfig(params_path=params.path, cache=cache, parameters=params))


def _sources(config: ExportConfig, params: "Parameters | None", cache: "SymbolicCache | None" = None
             ) -> dict[str, bytes]:
    """{file name: bytes} of the generated C of the chosen precision for the loaded ``params`` (a file or a
    design held in memory); None: the shipped model's C (the paper's values)."""
    folder = precision_named(config.precision).folder
    if params is None:
        from .resources import packaged_model_dir
        files = {f"{folder}/{name}": (packaged_model_dir() / folder / name).read_bytes() for name in SOURCE_FILES}
    else:
        files = _render_c(params, cache)
    return {name: with_regenerate_command(files[f"{folder}/{name}"], _regenerate_command(config))
            for name in SOURCE_FILES}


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
    (``export_lqg.c_gate``): the program is written and run only when they are not there."""
    from .design.store import cached_json, sources
    from .export_lqg import GATE_PROGRAM, gate_program    # the same build (compile memo) as the lqg gate's

    program = gate_program(folder, ["main.c", _C_NAMES["controller_c"], _C_NAMES["model_c"]])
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


def _gate_runs_python(config: ExportConfig, params: "Parameters") -> list[Any]:
    """No C compiler: the same runs on enuvo-gen's Python sampled-data simulator (double)."""
    from .design.verdict import balanced
    from .sim.scenarios import initial_state
    from .sim.simulate import SimOptions, Simulator

    model, spec = _python_controller(config.mode, params)
    runs = []
    for substeps in (SUBSTEPS, 2 * SUBSTEPS):
        sim = Simulator(model, SimOptions(rate=config.rate, max_substep=1.0 / (config.rate * substeps) * (1 + 1e-9),
                                          u_max=config.saturation))
        x0s = [list(initial_state(a)) for a in GATE_ANGLES_DEG]
        for angle, run in zip(GATE_ANGLES_DEG, sim.sampled_batch(spec, x0s, DURATION_S)):
            status = 2 if run.fell else (0 if balanced(run) else 3)
            runs.append((angle, substeps, status, run.t_end if run.fell else None, float(max(abs(run.u)))))
    return sorted(runs)


def _python_controller(mode: str, params: "Parameters") -> tuple[Any, Any]:
    """(model, ControllerSpec) of what is exported (mode ``mode`` with the loaded ``params``), for enuvo-gen's
    Python simulator."""
    from .sim.controllers import paper_controller
    from .sim.loader import load_model

    model = load_model()
    return model, paper_controller(model, mode, params)


def gate(folder: Path, config: ExportConfig, params: "Parameters | None" = None) -> "GateResult":
    """Run the controller about to be exported in closed loop with the nominal plant (docs/export.md).

    With a C compiler: the package's own example (the exported controller and plant C, in the export's
    precision) from every angle of GATE_ANGLES_DEG at SUBSTEPS and 2*SUBSTEPS plant substeps; without one,
    enuvo-gen's Python sampled-data simulator (double) with ``params`` (default: the paper's). Passes when
    every run balances (example exit 0: design.verdict's bands over the last second).
    """
    if shutil.which("cc") or shutil.which("gcc"):
        how = f"the exported {config.precision} C example, host cc"
        runs = _gate_runs_c(folder, config)
    else:
        how = "enuvo-gen's Python sampled-data simulator (double; no C compiler found)"
        from .params import load_parameters
        runs = _gate_runs_python(config, params if params is not None else load_parameters())
    bad = next((r for r in runs if r[2] != 0), None)
    if bad is None:
        return GateResult(how, tuple(runs), True, "")
    angle, substeps, status, fell, _ = bad
    what = (f"falls at t = {fell:.3f} s" if status == 2 else
            "does not settle within 10 s" if status == 3 else f"returns a bad status (example exit {status})")
    return GateResult(how, tuple(runs), False, f"from {angle:g} deg {what}")


def _measured_names(mode: str) -> "Mapping[str, str]":
    """The C names of what export-c measures for ``mode``: the controller file, its object and its step function
    (the lqg law's for lqg, the generated controller's otherwise)."""
    if mode != "lqg":
        return _C_NAMES
    from .export_lqg import LQG_FILES, lqg_names

    return {**_C_NAMES, "controller_c": LQG_FILES[0], "controller_o": str(Path(LQG_FILES[0]).with_suffix(".o")),
            "step": lqg_names()["step"]}


def _measure(folder: Path, config: ExportConfig) -> list[dict[str, Any]]:
    """Object sizes and the step function's stack use, host gcc -O2 and (float) Cortex-M4F -O2.

    Returns a list of dicts (target, compiler, text, data, bss, stack) for every compiler present;
    the figures depend only on the sources and the compiler version (deterministic).
    """
    targets: list[tuple[str, str, tuple[str, ...]]] = [("host (x86-64)", "gcc", ())]
    if precision_named(config.precision).m4f_hardware:
        targets.append(("Cortex-M4F", "arm-none-eabi-gcc", _ARM_FLAGS))
    from .design.compile_memo import compile_memoised, toolchain

    rows: list[dict[str, Any]] = []
    names = _measured_names(config.mode)
    su = str(Path(names["controller_o"]).with_suffix(".su"))
    for target, cc, flags in targets:
        size_tool = "size" if cc == "gcc" else "arm-none-eabi-size"
        chain = toolchain(cc) if shutil.which(size_tool) is not None else None
        if chain is None:
            continue
        # the objects and their .su by everything the compile reads (design/compile_memo.py): a warm export
        # runs no compiler; names relative to the folder, as the key must not hold its path
        done = compile_memoised(chain, ["-std=c99", "-O2", *flags, "-fstack-usage", "-c", names["controller_c"]],
                                folder, [names["controller_o"], su], link=False)
        if done.returncode != 0 and cc != "gcc":   # an optional cross compiler without its C library
            print(f"enuvo-gen export-c: note: {cc} cannot compile the controller (is its C library "
                  f"installed?); the {target} size measurement is skipped", file=sys.stderr)
            continue
        if done.returncode != 0:
            raise CompileError(f"{cc} failed on the exported controller", done.stderr)
        with tempfile.TemporaryDirectory() as tmp:
            obj = done.write(Path(tmp), names["controller_o"], 0o600)
            size = subprocess.run([size_tool, str(obj)], capture_output=True, text=True, check=True).stdout
        text, data, bss = (int(v) for v in size.splitlines()[1].split()[:3])
        stack = "not reported"
        for line in done.files[su].decode().splitlines():
            if f":{names['step']}\t" in line:
                stack = " ".join(line.split("\t")[1:])
        version = chain.dumpversion
        rows.append({"target": target, "compiler": f"{cc} {version}", "text": text, "data": data, "bss": bss,
                     "stack": stack})
    return rows


#: Unit and meaning of the lqg's LQ gain on each plant state, by state name (issue 16: every gain's meaning and
#: unit in the exported README); the order is derive's (the plant state x of design.observer).
_LQG_STATE_GAINS = {"theta": ("A/rad", "tilt estimate (theta > 0 leans towards +x)"),
                    "theta_d": ("A s/rad", "tilt-rate estimate"),
                    "phi": ("A/rad", "wheel angle relative to the body (minus the supervisor's reference)"),
                    "phi_d": ("A s/rad", "wheel-rate estimate")}


def _lqg_gain_rows(K: "Sequence[float]") -> list[tuple[str, str, str, str]]:
    """(symbol, value, unit, meaning) of each lqg gain: u = +K (x_hat, u_{k-1}, ..., u_{k-d}) [A], x_hat in
    derive's plant state order."""
    states = _CONVENTIONS.plant_state_names
    rows = [(f"K_{name}", f"{k:.6g}", *_LQG_STATE_GAINS[name]) for name, k in zip(states, K)]
    rows += [(f"K_u{j}", f"{k:.6g}", "A/A", f"the current commanded {j} sample(s) ago (the delay line)")
             for j, k in enumerate(K[len(states):], start=1)]
    return rows


def export_context(config: ExportConfig) -> ExportContext:
    """The template context of an export before its gate ran: the controller part, the files every export has,
    the README's sentences of the settings (the hooks' parts and the gate's evidence are added by export-c)."""
    n_steps = int(round(DURATION_S * config.rate))
    real = config.precision
    timing = step_timing().get((real, config.mode), (math.nan, math.nan))
    controller = ControllerPart(
        version=__version__, precision=real, real=real,
        csv_format=f"%.{precision_named(real).repr_digits}g",   # digits that round-trip this precision
        plant=plant_order(_CONVENTIONS.plant_state_names),
        mode=config.mode, mode_enum=mode_constant(config.mode), c=CNames(**_C_NAMES),
        rate=repr(float(config.rate)), dt=c_literal_text(1.0 / config.rate, real), dt_text=repr(1.0 / config.rate),
        n_steps=str(n_steps), substeps=str(SUBSTEPS), duration=repr(DURATION_S), theta0_deg=repr(THETA0_DEG),
        theta0=c_literal_text(math.radians(THETA0_DEG), real),
        clamp=None if config.saturation is None else Clamp(c_literal_text(config.saturation, real)),
        u_max_text=repr(config.saturation) if config.saturation is not None else "",
        fall_deg=repr(FALL_DEG), float_bound=f"{FLOAT_BOUND_RAD:g}",
        fall_angle=c_literal_text(math.radians(FALL_DEG), real), zero=c_literal_text(0.0, real),
        half=c_literal_text(0.5, real), two=c_literal_text(2.0, real), six=c_literal_text(6.0, real),
        params_text="the paper's values shipped with enuvo-gen" if config.params_path is None
        else f"`{Path(config.params_path).name}`",
        regenerate=_regenerate_command(config), gate_angles=", ".join(f"{a:g}" for a in GATE_ANGLES_DEG),
        settle_theta_deg=repr(SETTLE_THETA_DEG), settle_phi_d=repr(SETTLE_PHI_D), settle_drift=repr(SETTLE_PHI_DRIFT),
        settle_band_deg=repr(SETTLE_BAND_DEG),
        settle_theta=c_literal_text(math.radians(SETTLE_THETA_DEG), real),
        settle_phi_d_lit=c_literal_text(SETTLE_PHI_D, real),
        settle_from_step=str(n_steps - int(round(SETTLE_WINDOW_S * config.rate))),
        deg_to_rad=repr(math.pi / 180.0), host_ns=f"{timing[0]:.1f}", m4_insns=f"{timing[1]:.0f}",
        timing_source=STEP_TIMING_SOURCE, exception_slots=tuple(range(_EXCEPTION_SLOTS)),
        arm_flags=" ".join(_ARM_FLAGS))
    build = BuildPart(library=CSources((_C_NAMES["controller_c"],), (_C_NAMES["controller_o"],)),
                      example=CSources(("main.c", _C_NAMES["model_c"]),
                                       ("main.o", str(Path(_C_NAMES["model_c"]).with_suffix(".o")))), extra_headers=(),
                      files=tuple(ExportFile(name, _FILE_DESCRIPTIONS[name]) for name in
                                  sorted(list(SOURCE_FILES) + list(_TEMPLATES.values()) + [EXPORT_MARKER])))
    m4f_fpu = precision_named(config.precision).m4f_hardware
    # the lqg law is designed at the rate too, but the README's sample-time section speaks of the paper
    # controller (enuvo_controller.c), whose gains are the file's unless enuvo-gen design made them
    designed = config.gains == "design" and config.mode != "lqg"
    measured_names = _measured_names(config.mode)
    step, measured = measured_names["step"], measured_names["controller_o"]
    if config.mode == "lqg":    # the law of enuvo_lqg.c: no enum of the paper controller; its RAM: see _export_lqg
        mode_entry, ram = f"`{step}`, beyond the paper", ""
        timing_note = ("The figures were taken with the default `[hardware]` at 1 kHz (gyro, one sample of delay); "
                       "another delay\nor sensor set changes the law's size, other values only its constants.")
    else:
        sizes = _CONVENTIONS.sizes
        mode_entry = f"`{controller.mode_enum}`"
        ram = (f"`sizeof({_C_NAMES['state_t']})` and `sizeof({_C_NAMES['config_t']})` hold the whole RAM need\n"
               f"({sizes['controller_state']} + 1 and {sizes['gains']} + 1 reals).")
        timing_note = ("The figures were taken with the paper's parameters at 1 kHz; other parameter values change\n"
                       "constants, not the code's structure.")
    readme = ReadmePart(
        mode_entry=mode_entry, measured_object=measured, measured_step=step, ram=ram, timing_note=timing_note,
        saturation=f"output clamped to ±{controller.u_max_text} A" if controller.clamp is not None else "no output saturation",
        period="the gains were designed for this period" if designed else
        "the gains were designed for continuous time",
        qemu_flags=controller.arm_flags if m4f_fpu else None,
        warning_flags=" `-Wdouble-promotion`" if m4f_fpu else "",
        m4_note="" if m4f_fpu else " (double is soft-float on the M4F's single-precision FPU: use `--precision "
        "float` there)")
    return ExportContext(controller=controller, build=build, readme=readme)


def _regenerate_command(config: ExportConfig) -> str:
    parts = ["enuvo-gen export-c --out DIR"]
    if config.params_path is not None:
        parts.append(f"--params {shell_word(Path(config.params_path).name)}")
    parts += [f"--precision {config.precision}", f"--rate {config.rate!r}", f"--mode {config.mode}",
              f"--gains {config.gains}"]
    if config.saturation is not None:
        parts.append(f"--saturation {config.saturation!r}")
    if config.driver is not None:
        parts.append(f"--driver {config.driver}")
    if config.allow_unstable:
        parts.append("--allow-unstable")
    return " ".join(parts)


#: Said when a previous export holds files export-c did not write (build products, a user's file).
_CLEAN_HINT = " (`make clean` removes what make built)"


def _check_out(out: Path) -> None:
    from .atomic import check_folder

    check_folder(out, EXPORT_MARKER, "an enuvo-gen export", hint=_CLEAN_HINT)


@functools.lru_cache(maxsize=16)
def _evidence(mode: str, rate: float, params: "Parameters", u_limit: float | None) -> Any:
    """design.verdict.summary of what is exported (Python sampled-data simulator, converged in the substep) and
    the README's gain rows; memoised per process for the same controller, rate and limit (it does not depend
    on the precision; the loaded parameters hash by content)."""
    from .design.verdict import summary

    model, spec = _python_controller(mode, params)
    used = model.conventions.gains_used[mode]          # README table: the gains the law reads
    parameters = model.conventions.parameter_table
    described = {row.key: (row.unit, row.meaning) for row in parameters.controller}
    # K_1..K_4: the entries of the lq row, whose unit lists one unit per entry of z
    lq_units = [u.strip() for u in parameters.lq.unit.split(",")]
    described.update({f"{parameters.lq.key}_{j}": (unit, f"entry {j} of {parameters.lq.meaning}")
                      for j, unit in enumerate(lq_units, start=1)})
    rows = [(name, repr(value), *described[name]) for name, value in zip(model.gain_names, spec.gains) if name in used]
    return summary(model, spec, rate, u_limit), rows


def _refusal(config: ExportConfig, result: "GateResult") -> str:
    """The one line export-c prints when the gate fails: what failed, where, and the design command to run."""
    params = f" --params {config.params_path}" if config.params_path else ""
    if config.gains == "design":
        fix = (f"inspect the design with `enuvo-gen design{params} --rate {config.rate:g} --json` and try a smaller "
               f"--u-max or a higher --rate (then export with --params FILE --gains file)")
    else:
        fix = (f"run `enuvo-gen design{params} --rate {config.rate:g} --out design.toml` and export it with "
               f"`--params design.toml --gains file --mode lq_est`")
    return (f"not exported: mode {config.mode} at {config.rate:g} Hz ({config.precision}, gains {config.gains}) "
            f"{result.failure} on the nominal plant; {fix}, or pass --allow-unstable")


def export_c(out_dir: str | Path, params_path: str | Path | None = None, precision: str = "float",
             rate: float | None = None, mode: str | None = None, saturation: float | None = None,
             gains: str = "design", allow_unstable: bool = False, cache: "SymbolicCache | None" = None,
             driver: str | None = None) -> Path:
    """Design (by default), prove in the loop, then write the export folder ``out_dir`` atomically; return its Path.

    Raises :class:`UnstableError` (exit 3) without writing anything when the controller does not balance
    the nominal plant from every gate angle, unless ``allow_unstable``. ``cache``: a
    :class:`enuvo_gen.cache.SymbolicCache` used when the C sources need a fresh generation.
    """
    if mode is None:             # --gains file exports the file's LQ gains (lq_est); a design is lqg
        mode = DEFAULT_MODE if gains == "design" else "lq_est"
    if mode == "lqg":
        return _export_lqg(out_dir, params_path, precision, rate, saturation, gains, allow_unstable, cache, driver)
    if driver is not None:
        raise UsageError(f"--driver {driver}: the driver is chosen for --mode lqg only (the paper's modes output the current)")
    config = ExportConfig(precision=precision, rate=1000.0 if rate is None else float(rate), mode=mode,
                          saturation=None if saturation is None else float(saturation), params_path=params_path,
                          gains=gains, allow_unstable=bool(allow_unstable))
    from .atomic import clean_debris, replace_folder

    out = Path(os.path.abspath(out_dir))
    clean_debris(out, EXPORT_MARKER)
    _check_out(out)
    design_text, design_info, u_limit = None, None, DesignLimits().u_max
    # The file is read once (with every check generate makes on it, before any design); what is exported travels
    # as loaded Parameters from here on: the file's, or the design's built in memory (never written and re-read).
    if config.params_path is not None:
        from .numbers import derived_functions, load_checked
        from .params import check_float_build
        model, params = load_checked(config.params_path, cache)
        check_float_build(params, derived_functions(model))
    else:
        from .params import load_parameters
        params = load_parameters()
    exported: "Parameters | None" = params if config.params_path is not None else None
    if config.gains == "design":
        if config.mode != "lq_est":
            raise UsageError(f"--mode {config.mode}: enuvo-gen design designs lqg and lq_est only (backstepping "
                                 f"is not designed, see docs/design.md); use --gains file for the paper's gains")
        try:
            d = design(params_path, rate=config.rate, params=params)
        except UnstableError as exc:
            # export-c has no --u-max: name the two commands that give a slower design to export.
            flag = f" --params {config.params_path}" if config.params_path else ""
            raise UnstableError(
                f"not exported: {exc.finding}; export at a higher --rate, or design a slower loop "
                f"with `enuvo-gen design{flag} --rate {config.rate:g} --u-max A --out design.toml` (A below the "
                f"default 1) and export it with `--params design.toml --gains file`") from None
        design_text, design_info, u_limit = design_toml(d), design_json(d), d.limits.u_max
        exported = params = designed_parameters(d, design_text)
    if config.saturation is not None:
        u_limit = config.saturation
    sources = _sources(config, exported, cache)
    ctx = export_context(config)
    from .integration import add_verdict
    verdict, verdict_files = add_verdict(ctx)      # enuvo_verdict.h: main.c's one-line verdict (issue 16)
    ctx = replace(ctx, verdict=verdict)
    sources.update(verdict_files)
    # The gate: run what is about to be written, before anything is written.
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for name in sorted(sources):
            (work / name).write_bytes(sources[name])
        (work / "main.c").write_text(render_export("export/main.c.jinja", ctx), encoding="utf-8")
        result = gate(work, config, params)
        from .export_gate import hardware_gate      # issue 15: the 10-minute conditions of the declared hardware
        hardware = hardware_gate(work, ctx, config, params=params) if result.passed else None
        sizes = _measure(work, config)
    if not result.passed and not config.allow_unstable:
        raise UnstableError(_refusal(config, result))
    if hardware is not None and not hardware.passed:
        if not config.allow_unstable:
            raise UnstableError(hardware.refusal)
        print(f"enuvo-gen export-c: warning: --allow-unstable: exported although {hardware.failure}: "
              f"not proved under the declared hardware", file=sys.stderr)
    if not result.passed:   # written anyway: say on stderr what was not proved (the README says it too)
        print(f"enuvo-gen export-c: warning: --allow-unstable: exported although mode {config.mode} at {config.rate:g} Hz "
              f"{result.failure} on the nominal plant: not proved to balance", file=sys.stderr)
    hardware_table = None if hardware is None else HardwareTable(
        hardware.how if hardware.passed else None, None if hardware.passed else hardware.failure,
        gate_table_rows(hardware.rows))
    gate_part = GatePart(how=result.how, lqg_proof=None, nominal_hardware=hardware_table,
                         failure=None if result.passed else result.failure, memory=size_rows(sizes))
    evidence, gain_rows = _evidence(config.mode, config.rate, params, u_limit)
    additions = []
    if design_text is not None:
        additions.append(BuildAddition(files=(ExportFile("design.toml", (
            "the designed gains (enuvo-gen design; a parameter file: `--params design.toml --gains file` exports them "
            "again)")),)))
    ctx = replace(ctx, gate=gate_part, gains=_paper_gains(ctx, design_info, gain_rows, evidence, config),
                  build=build_with(ctx.build, *additions, *part_additions(ctx)))

    def fill(writer: "FolderWriter") -> None:
        for name in sorted(sources):
            writer.write(name, sources[name])
        if design_text is not None:
            writer.write("design.toml", design_text.encode("utf-8"))
        for template, name in sorted(_TEMPLATES.items()):
            writer.write(name, render_export(template, ctx).encode("utf-8"))
        marker = {"generator": "enuvo-gen", "version": __version__, "precision": config.precision,
                  "rate_hz": config.rate, "mode": config.mode, "saturation_a": config.saturation,
                  "substeps": SUBSTEPS, "duration_s": DURATION_S, "theta0_deg": THETA0_DEG,
                  "gains": config.gains, "gate_passed": result.passed and (hardware is None or hardware.passed),
                  "allow_unstable": config.allow_unstable,
                  "regenerate": ctx.controller.regenerate, "files": sorted(writer.names)}
        writer.write(EXPORT_MARKER, (json.dumps(marker, indent=2, sort_keys=True) + "\n").encode("utf-8"))

    return replace_folder(out, EXPORT_MARKER, fill, "an enuvo-gen export", hint=_CLEAN_HINT)


def _paper_gains(ctx: ExportContext, design_info: dict[str, Any] | None, rows: "Sequence[tuple[str, str, str, str]]",
                 evidence: dict[str, Any], config: ExportConfig) -> PaperGainsPart:
    """The README's gains part of a paper-structure mode: where the gains come from, their rows, what the law
    measures (derive's Mode record) and the Python simulator's evidence rows."""
    c = ctx.controller
    design_text = None if design_info is None else DesignText(
        f"{design_info['limits']['theta_max_deg']:g}", f"{design_info['limits']['phi_max_rad']:.4g}",
        f"{design_info['limits']['phi_d_max_rad_s']:g}", f"{design_info['limits']['u_max_a']:g}",
        f"{design_info['estimator_bandwidth_rad_s']:.4g}", f"{design_info['loop_spectral_radius']:.6f}")
    from_file = None if design_info is not None else (
        f"The gains written in the parameter file ({c.params_text})"
        + (": the paper's Section 6 gains\n(a paper variant, not designed for this rate)" if config.params_path is None
           else "") + ".")
    if _CONVENTIONS.mode(config.mode).reads_measured_rates:
        measurements = (f"`{c.mode}` reads theta, phi and both rates (a gyro gives theta', an encoder gives phi;\n"
                        f"phi' must be differentiated or measured).")
    else:
        measurements = (f"`{c.mode}` reads theta and phi only (an encoder gives phi; theta from\nthe tilt sensor's "
                        f"fusion); it estimates both rates with the differentiator (14)-(15). A gyro's theta' is not "
                        f"used.")
    return PaperGainsPart(design=design_text, from_file=from_file, rows=tuple(rows),
                          measurements=measurements, evidence=_evidence_table(c, evidence))


def _evidence_table(c: ControllerPart, e: dict[str, Any]) -> EvidenceTable:
    """The README's rows of design.verdict.summary (each result as the sentence it reads)."""
    balanced = "yes" if e["balanced_from_5deg"] else "no"
    if e["fell_at_s"] is not None:
        balanced += f" (falls at t = {e['fell_at_s']:.3f} s)"
    settling = "never" if e["settling_time_5deg_s"] is None else f"{e['settling_time_5deg_s']:.3f} s"
    roa = f"every start up to {e['roa_deg']:g} deg" if e["roa_deg"] > 0 else "none (not even 1 deg)"
    saturated = f"{e['roa_saturated_deg']:g} deg" if e["roa_saturated_deg"] > 0 else "none"
    rows = (("balanced from 5 deg", balanced),
            (f"settling time from 5 deg (theta stays within +-{c.settle_band_deg} deg, as `enuvo-gen simulate` "
             f"reports it)", settling),
            ("peak current from 5 deg, no saturation", f"{e['peak_current_5deg_a']:.3g} A"),
            (f"region of attraction at {c.rate} Hz, no saturation", roa),
            (f"largest start recovered with the current clamped at ±{e['u_limit_a']:g} A", saturated),
            ("±20 % in m, l and J_p (all 8 combinations), from 5 deg",
             f"{e['robust_balanced']} of {e['robust_total']} balance"))
    return EvidenceTable(f"{SUBSTEPS} and {2 * SUBSTEPS}", rows)


def _export_lqg(out_dir: str | Path, params_path: str | Path | None, precision: str, rate: float | None,
                saturation: float | None, gains: str, allow_unstable: bool, cache: "SymbolicCache | None",
                driver: str | None = None) -> Path:
    """The hardware-aware export (mode lqg): design for the declared hardware, prove it for 10 minutes per
    condition in the exported C (export_lqg.py), then write. ``rate``/``saturation`` override [hardware]."""
    from .atomic import clean_debris, replace_folder
    from .design.lqg import GATE_DURATION_S, design_lqg, lqg_toml
    from .export_lqg import LQG_FILES, c_gate, gate_sources, motor_sources, python_gate, refusal_hint
    from .params import load_parameters
    from .sim.loader import load_model

    if gains != "design":
        raise UsageError("--mode lqg is designed for the declared hardware: use --gains design (the default)")
    if params_path is not None:     # read once, with every check generate makes on the file
        from .numbers import derived_functions, load_checked
        from .params import check_float_build
        model_sym, params = load_checked(params_path, cache)
        check_float_build(params, derived_functions(model_sym))
    else:
        params = load_parameters()
    config = ExportConfig(precision=precision, rate=params.hardware.rate if rate is None else float(rate), mode="lqg",
                          saturation=params.hardware.current_limit if saturation is None else float(saturation),
                          params_path=params_path, gains="design", allow_unstable=bool(allow_unstable), driver=driver)
    hw = params.hardware.override(rate=config.rate, current_limit=config.saturation, driver=driver)
    out = Path(os.path.abspath(out_dir))
    clean_debris(out, EXPORT_MARKER)
    _check_out(out)
    model = load_model()
    p = params.plant_vector()
    d = design_lqg(model, p, hw)
    # the shipped model's C without --params; banners name this export's own command (issue 18, item 12)
    sources = _sources(config, None if config.params_path is None else params, cache)
    sources.update(motor_sources(hw, config.precision, _regenerate_command(config),   # voltage mode only
                                 None if config.params_path is None else _render_c(params, cache)))
    ctx = export_context(config)
    design_text = lqg_toml(params, d, ctx.controller.regenerate)
    lqg = lqg_part(d, hw, model, p, config)
    ram = f"`sizeof({lqg.law.state_t})` holds the whole RAM need of the law ({lqg.law.n_state} + 1 reals and a magic word)."
    ctx = replace(ctx, lqg=lqg, readme=replace(ctx.readme, ram=ram))
    for name, template in ((LQG_FILES[0], "export/lqg.c.jinja"), (LQG_FILES[1], "export/lqg.h.jinja")):
        sources[name] = render_export(template, ctx).encode("utf-8")
    from .integration import add_verdict

    verdict, verdict_files = add_verdict(ctx)     # enuvo_verdict.h: the example's one-line verdict (issue 16)
    ctx = replace(ctx, verdict=verdict)
    sources.update(verdict_files)
    main_c = render_export("export/main_lqg.c.jinja", ctx)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for name in sorted(sources):
            (work / name).write_bytes(sources[name])
        (work / "main.c").write_text(main_c, encoding="utf-8")
        if shutil.which("cc") or shutil.which("gcc"):
            how = f"the exported {config.precision} C example, host cc"
            rows = c_gate(work, gate_sources(hw, _C_NAMES["model_c"]), hw.rate)
        else:
            how = "enuvo-gen's Python simulator (double; no C compiler found)"
            rows = python_gate(model, d, p)
        sizes = _measure(work, config)
    bad = next((r for r in rows if not r.passed), None)
    failure = "" if bad is None else (f"{bad.name}: {bad.verdict}" if bad.converged else
                                      f"{bad.name}: the verdict changes with a halved plant substep")
    if bad is not None and not config.allow_unstable:
        raise UnstableError(f"not exported: mode lqg at {hw.rate:g} Hz ({config.precision}) fails the 10-minute "
                            f"condition '{failure}'; {refusal_hint(hw)}")
    if bad is not None:
        import sys
        print(f"enuvo-gen export-c: warning: exported although the gate failed ({failure}): --allow-unstable",
              file=sys.stderr)
    ctx = replace(ctx, gate=GatePart(how=how, lqg_proof=gate_table_rows(rows) if bad is None else None,
                                     nominal_hardware=None, failure=None if bad is None else failure,
                                     memory=size_rows(sizes)))
    from .supervisor import add_supervisor          # issue 16: the supervisor around the lqg step
    supervisor, supervisor_files = add_supervisor(ctx, model, p, d, config.precision)
    ctx = replace(ctx, supervisor=supervisor)
    sources.update(supervisor_files)
    from .integration import add_integration
    integration, integration_files = add_integration(ctx, config.rate, config.precision)
    sources.update(integration_files)
    ctx = replace(ctx, integration=integration)
    ctx = replace(ctx, build=build_with(ctx.build, *part_additions(ctx)))

    def fill(writer: "FolderWriter") -> None:
        for name in sorted(sources):
            writer.write(name, sources[name])
        writer.write("main.c", main_c.encode("utf-8"))
        writer.write("design.toml", design_text.encode("utf-8"))
        for template, name in sorted(_TEMPLATES.items()):
            if name != "main.c":
                writer.write(name, render_export(template, ctx).encode("utf-8"))
        marker = {"generator": "enuvo-gen", "version": __version__, "precision": config.precision,
                  "rate_hz": config.rate, "mode": "lqg", "saturation_a": hw.current_limit, "hardware": hw.as_dict(),
                  "duration_s": DURATION_S, "gate_duration_s": GATE_DURATION_S, "gains": "design",
                  "gate_passed": bad is None,
                  "allow_unstable": config.allow_unstable, "regenerate": ctx.controller.regenerate,
                  "files": sorted(writer.names)}
        writer.write(EXPORT_MARKER, (json.dumps(marker, indent=2, sort_keys=True) + "\n").encode("utf-8"))

    return replace_folder(out, EXPORT_MARKER, fill, "an enuvo-gen export", hint=_CLEAN_HINT)


def lqg_part(d: "LqgDesign", hw: "Hardware", model: "EmittedModel", p: "Sequence[float]",
             config: ExportConfig) -> LqgPart:
    """The lqg part of design ``d`` for the declared ``hw``: the law's C records (export_lqg.py: the law, its
    voltage-mode driver and delay line when present, the simulated hardware of its example), the README's design
    figures, and its files (the law's C, its header, design.toml)."""
    from .export_lqg import (LQG_FILES, delay_line, driver_addition, driver_text, hardware_context, lqg_context,
                             voltage_context)

    gyro = (f", gyro noise {hw.gyro_noise} deg/s (bias up to {hw.gyro_bias} deg/s, estimated)" if hw.gyro else "")
    hardware = HardwareText(sensor_set=hw.sensor_set, encoder_counts=str(hw.encoder_counts),
                            tilt_noise=str(hw.tilt_noise), tilt_bias=str(hw.tilt_bias), gyro=gyro,
                            bias_estimate=" and the gyro's bias" if hw.gyro else "", delay=str(hw.delay),
                            current_limit=str(hw.current_limit), driver=driver_text(hw))
    adds = BuildAddition(
        files=(ExportFile(LQG_FILES[0], "the hardware-aware controller lqg (the file a firmware needs)"),
               ExportFile(LQG_FILES[1], "its API (includes the controller header for the status codes)"),
               ExportFile("design.toml", "the parameter file of this export: the plant, the [hardware] it was "
                                         "designed and proved for, the design's provenance")),
        library_sources=(LQG_FILES[0],), headers=(LQG_FILES[1],))
    motor = driver_addition(hw)          # voltage mode: the generated motor conversions
    if motor is not None:
        adds = BuildAddition(files=adds.files + motor.files, library_sources=adds.library_sources + motor.library_sources,
                             headers=adds.headers + motor.headers)
    return LqgPart(law=lqg_context(d, config.precision), voltage=voltage_context(d, config.precision),
                   delay_line=delay_line(d.law.delay),
                   simulated=hardware_context(model, p, hw, config.precision, DURATION_S), hardware=hardware, candidates=str(d.candidates),
                   K=", ".join(f"{v:.6g}" for v in d.law.K), gain_rows=tuple(_lqg_gain_rows(d.law.K)),
                   rho=f"{d.loop_spectral_radius:.6f}", roa=f"{d.roa_deg:.1f}",
                   bound="not available" if d.bound_deg is None else f"{d.bound_deg:.1f}",
                   ratio="—" if d.ratio is None else f"{100 * d.ratio:.1f} %", adds=adds)


def run_export(args: "argparse.Namespace") -> int:
    """CLI entry point of ``enuvo-gen export-c``."""
    from .derive_cmd import command_cache

    out = export_c(args.out, params_path=args.params, precision=args.precision, rate=args.rate, mode=args.mode,
                   saturation=args.saturation, gains=args.gains, allow_unstable=args.allow_unstable,
                   cache=command_cache(args), driver=args.driver)
    print(f"wrote {out}")
    return 0
