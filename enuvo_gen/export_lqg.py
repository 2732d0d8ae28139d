"""export-c of the hardware-aware mode ``lqg``: its C (numbers from Python), its example and its 10-minute gate.

Beyond the paper (docs/export.md, docs/design.md). The law's matrices are printed by
``c_names.c_literal_text`` into ``templates/export/lqg.{c,h}.jinja`` (const arrays, no math in the
template); the example ``main_lqg.c.jinja`` simulates the declared hardware with the same noise as
``sim/hardware_loop.py``. The gate runs every condition of ``design.lqg.gate_conditions`` in that C
(the exported precision), judges each with ``design.verdict.settled`` and repeats the first
``CONVERGENCE_S`` seconds of each at 1 and 2 plant substeps (the verdict must not change).

A voltage-mode driver (``[hardware] driver = "voltage"``, docs/export.md "Voltage-mode driver") adds the
generated ``enuvo_motor.c/h`` (derive/motor.py printed by the C printer, from ``generated/``) to the
package: the law clamps into the supply's window and leaves the duty in its state, and the example drives
its plant by the terminal voltage (:func:`motor_sources`, :func:`driver_addition`).
"""
import dataclasses
import math
import shutil
import subprocess
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

from .c_names import c_literal_text, c_name, precision_named, with_regenerate_command
from .conventions import packaged_conventions
from .design.lqg import CONVERGENCE_S, Condition, gate_conditions, plant_substeps
from .design.store import keep, lookup, sources
from .design.verdict import (SETTLE_PHI_D, SETTLE_PHI_DRIFT, SETTLE_THETA_DEG, SETTLE_WINDOW_FRACTION,
                             SETTLE_WINDOW_S, WindowStats, settled)
from .errors import CompileError
from .sim.noise import CHANNELS, DEFAULT_SEED

if TYPE_CHECKING:
    from .design.compile_memo import Compiled
    from .design.hardware import Hardware
    from .export_context import BuildAddition, DelayLine, LqgLaw, SimulatedHardware, VoltageLaw
    from .design.lqg import LqgDesign
    from .sim.loader import EmittedModel

__all__ = ["LQG_FILES", "MOTOR_FILES", "lqg_names", "lqg_context", "voltage_context", "hardware_context", "plant_with_parameters", "delay_line", "condition_args", "GateRow",
           "GATE_PROGRAM", "gate_program", "c_gate", "python_gate", "parse_stats", "motor_sources", "driver_addition", "driver_text", "gate_sources", "refusal_hint"]

#: The two files of the lqg controller (beside the generated enuvo_controller.h for the status codes).
LQG_FILES = (c_name("file", "lqg", "c"), c_name("file", "lqg", "h"))
#: The generated motor conversions a voltage-mode export adds (generated/c*/enuvo_motor.c/h).
MOTOR_FILES = (c_name("file", "motor", "c"), c_name("file", "motor", "h"))
#: The gate's program, built in (and run from) the gate's private build folder, never part of the export.
GATE_PROGRAM = "gate_example"


def motor_sources(hw: "Hardware", precision: str, regenerate: str,
                  rendered: "dict[str, bytes] | None" = None) -> dict[str, bytes]:
    """{file: bytes} of the generated motor conversions for a voltage-mode ``hw`` ({} for a current-mode one),
    their banner saying how the export is regenerated: from ``rendered`` (the generation of the export's parameter
    file, ``{"c/enuvo_motor.c": ...}``) or, None, from the shipped generated/ (the paper's file)."""
    from .resources import packaged_model_dir

    if not hw.voltage:
        return {}
    folder = precision_named(precision).folder
    if rendered is None:
        rendered = {f"{folder}/{name}": (packaged_model_dir() / folder / name).read_bytes() for name in MOTOR_FILES}
    return {name: with_regenerate_command(rendered[f"{folder}/{name}"], regenerate) for name in MOTOR_FILES}


def gate_sources(hw: "Hardware", model_c: str) -> list[str]:
    """The C files the gate builds its example from."""
    return ["main.c", LQG_FILES[0], model_c] + ([MOTOR_FILES[0]] if hw.voltage else [])


def driver_addition(hw: "Hardware") -> "BuildAddition | None":
    """What a voltage-mode driver adds to the export (the generated motor conversions: files, library, header);
    None for a current-mode driver (its export is unchanged)."""
    if not hw.voltage:
        return None
    from .export_context import BuildAddition, ExportFile

    return BuildAddition(files=(
        ExportFile(MOTOR_FILES[0], "the voltage-mode driver's conversions V = R_m u + k_e i phi', duty = V/V_s "
                                   "(generated from derive/motor.py)"),
        ExportFile(MOTOR_FILES[1], "their API (drive = i, R_m, k_e, V_s)")),
        library_sources=(MOTOR_FILES[0],), headers=(MOTOR_FILES[1],))


def driver_text(hw: "Hardware") -> str:
    """The README's sentence on the driver after the hardware's list: "" for a current-mode driver."""
    if not hw.voltage:
        return ""
    return (f" The driver sets a voltage (beyond the paper; enuvo-gen's `docs/design.md`, \"Voltage-mode driver\"): a "
            f"PWM H-bridge on a {hw.supply_voltage:g} V supply, motor resistance {hw.resistance:g} ohm and back-EMF "
            f"constant {hw.k_e:g} V s/rad; the law clamps its current into what the supply drives at its speed "
            f"estimate and leaves the duty in `state.duty` ([-1, 1]; `{MOTOR_FILES[0]}` holds the conversions, "
            f"generated from derive/motor.py). Write the duty after an OK status and 0 otherwise.")


def refusal_hint(hw: "Hardware") -> str:
    """What to change in [hardware] when the gate fails: the driver's numbers name the supply in voltage mode."""
    if hw.voltage:
        return (f"the supply drives at most {hw.supply_voltage / hw.resistance:.3g} A at standstill "
                f"(supply_voltage {hw.supply_voltage:g} V / resistance {hw.resistance:g} ohm) and less when the wheel "
                f"turns; change [hardware] (a higher supply_voltage, a motor of lower resistance, a faster rate, "
                f"less noise) or pass --allow-unstable")
    return "change [hardware] (a faster rate, a larger current_limit, less noise) or pass --allow-unstable"


def lqg_names() -> dict[str, str]:
    """The C names of the lqg controller (one place; the templates print them)."""
    return {"source": LQG_FILES[0], "header": LQG_FILES[1], "guard": c_name("guard", "lqg"),
            "init": c_name("function", "lqg", "init"), "step": c_name("function", "lqg", "step"),
            "state_t": c_name("type", "lqg", "state"), "n_state_macro": c_name("constant", "lqg", "n", "state"),
            "n_meas_macro": c_name("constant", "lqg", "n", "meas"), "magic_macro": c_name("constant", "lqg", "magic")}


def lqg_context(d: "LqgDesign", precision: str) -> "LqgLaw":
    """The lqg law's C record: names, sizes and the matrices as C literals."""
    from .export_context import LqgLaw, MeasurementIndex, c_list, c_rows

    law = d.law
    at = {name: j for j, name in enumerate(law.measurements)}
    a = law.arrays()

    def lit(v: float) -> str:
        return c_literal_text(float(v), precision)

    def lits(values: Any) -> list[str]:
        return [lit(v) for v in values]

    n_meas = len(law.measurements)
    return LqgLaw(**lqg_names(), n_state=len(law.states), n_meas=n_meas,
                  meas_text=", ".join(f"{n} [{'rad/s' if n.endswith('_d') else 'rad'}]" for n in law.measurements),
                  meas_enum=tuple((c_name("index", "lqg", "meas", n), j, "," if j < n_meas - 1 else "")
                                  for j, n in enumerate(law.measurements)),
                  y=MeasurementIndex(at["theta"], at["phi"], at.get("theta_d")),
                  states_text=", ".join(law.states), sensor_set=law.sensor_set, delay=law.delay,
                  Ac=c_rows([lits(row) for row in a["Ac"]]), Bu=c_list(lits(a["Bu"])),
                  By=c_rows([lits(row) for row in a["By"]]), Cc=c_list(lits(a["Cc"])), Dc=c_list(lits(a["Dc"])),
                  E=c_rows([lits(row) for row in a["E"]]), u_max=lit(law.u_max),
                  # the finite tests on the bit pattern (exact under -ffast-math, as the generated controller's)
                  bits_type=precision_named(precision).bits_type,
                  exponent_mask=precision_named(precision).exponent_mask)


def voltage_context(d: "LqgDesign", precision: str) -> "VoltageLaw | None":
    """The voltage-mode part of the lqg law's C; None for a current-mode driver."""
    from .export_context import VoltageLaw, c_list

    law = d.law
    if not law.voltage:
        return None
    gear, resistance, k_e, supply = law.drive
    return VoltageLaw(motor_header=MOTOR_FILES[1], motor_window=c_name("function", "motor", "window"),
                      motor_voltage=c_name("function", "motor", "voltage"),
                      motor_current=c_name("function", "motor", "current"),
                      set_current=c_name("function", "lqg", "set_current"),
                      Cv=c_list([c_literal_text(v, precision) for v in law.Cv]),
                      Dv=c_list([c_literal_text(v, precision) for v in law.Dv]),
                      drive=c_list([c_literal_text(v, precision) for v in law.drive]),
                      one=c_literal_text(1.0, precision), gear_text=f"{gear:g}", resistance_text=f"{resistance:g}",
                      k_e_text=f"{k_e:g}", supply_text=f"{supply:g}")


def plant_with_parameters() -> str:
    """The C name of the generated plant that takes the parameter vector p (codegen's ``<name>_p`` of a function
    with baked-in parameters): what the examples' RK4 integrates under the declared hardware."""
    return c_name("function", "plant_ode") + "_p"


def hardware_context(model: "EmittedModel", p: Sequence[float], hw: "Hardware", precision: str,
                     duration: float) -> "SimulatedHardware":
    """The declared hardware as the lqg example (main_lqg.c.jinja) and the gate's harness simulate it: the plant,
    the noise, the encoder, the delay line and the verdict's bands."""
    from .export_context import GyroChannel, SimulatedHardware, c_list

    names = list(model.config["plant_parameter_names"])
    gyro_bias, gyro_sigma = repr(math.radians(hw.gyro_bias) if hw.gyro else 0.0), repr(math.radians(hw.gyro_noise))
    return SimulatedHardware(
        counts=str(hw.encoder_counts), gyro=GyroChannel(gyro_bias, gyro_sigma) if hw.gyro else None,
        theta0_deg="5.0", duration=repr(duration), seed=str(DEFAULT_SEED), n_p=len(names),
        p=c_list([repr(float(v)) for v in p]), index_m=names.index("m"), index_l=names.index("l"),
        index_jp=names.index("J_p"), channels=str(CHANNELS), two_m53=repr(2.0 ** -53), two_pi=repr(2.0 * math.pi),
        quantum=repr(hw.phi_quantum), tilt_bias=repr(math.radians(hw.tilt_bias)), gyro_bias=gyro_bias,
        tilt_sigma=repr(math.radians(hw.tilt_noise)), gyro_sigma=gyro_sigma, delay_slots=str(max(1, hw.delay)),
        window_s=repr(SETTLE_WINDOW_S), window_fraction=repr(SETTLE_WINDOW_FRACTION),
        settle_theta_deg=repr(SETTLE_THETA_DEG), settle_phi_d=repr(SETTLE_PHI_D), settle_drift=repr(SETTLE_PHI_DRIFT),
        settle_theta=repr(math.radians(SETTLE_THETA_DEG)),
        plant_call="example_plant" if hw.voltage else plant_with_parameters(),
        command="command" if hw.voltage else "u")


def delay_line(delay: int) -> "DelayLine | None":
    """The examples' delay line of a computation delay of ``delay`` samples; None without one."""
    from .export_context import DelayLine

    return DelayLine(delay) if delay > 0 else None


def condition_args(c: Condition, substeps: int, duration: float | None = None, csv: bool = False) -> list[str]:
    """The example's command line for a condition (main_lqg.c.jinja's usage; ``c.x0`` in derive's plant order)."""
    f = dict(c.factors)
    x0 = dict(zip(packaged_conventions().plant_state_names, c.x0))
    imp_t, imp_v = c.impulse if c.impulse is not None else (-1.0, 0.0)
    return [repr(math.degrees(x0["theta"])), str(substeps), repr(c.duration if duration is None else duration),
            repr(x0["theta_d"]), repr(c.bias_sign), "1" if c.noise else "0", str(DEFAULT_SEED), repr(f.get("m", 1.0)),
            repr(f.get("l", 1.0)), repr(f.get("J_p", 1.0)), repr(imp_t), repr(imp_v), "1" if csv else "0"]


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


def gate_program(folder: Path, sources: Sequence[str]) -> "Compiled":
    """The export's example built with the host cc from ``sources`` (names in ``folder``, so the program names its
    sources as "main.c", not by the folder's path), or taken from the compile memo when the same compiler built
    the same bytes before (design/compile_memo.py); its bytes are in ``.files[GATE_PROGRAM]``, written nowhere
    yet (``.write(folder, GATE_PROGRAM)``)."""
    from .design.compile_memo import compile_memoised, toolchain

    cc = shutil.which("cc") or shutil.which("gcc")
    chain = None if cc is None else toolchain(cc)
    if chain is None:
        raise CompileError("no C compiler (cc or gcc) on PATH: export-c runs the example it writes")
    built = compile_memoised(chain, ["-std=c99", "-O2", *sources, "-lm"], folder, [GATE_PROGRAM], link=True)
    if built.returncode != 0:
        raise CompileError(f"{cc} failed on the export's example", built.stderr)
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


def _c_runs(exe: Path, folder: Path, rate: float, conditions: Sequence[Condition]) -> list[GateRow]:
    """Every condition in the built example: the full run and the first CONVERGENCE_S s at 1x and 2x substeps."""
    n = plant_substeps(rate)
    jobs: list[tuple[Condition, int, float | None]] = []
    for c in conditions:
        jobs.append((c, n, None))
        short = min(CONVERGENCE_S, c.duration)
        jobs += [(c, n, short), (c, 2 * n, short)]

    def run(job: tuple) -> tuple[WindowStats, float, float]:
        c, substeps, duration = job
        r = subprocess.run([str(exe), *condition_args(c, substeps, duration)], capture_output=True, text=True,
                           cwd=folder, timeout=600)
        line = next(ln for ln in reversed(r.stderr.splitlines()) if ln.startswith("stats,"))
        values = line.split(",")
        return parse_stats(r.stderr, c.duration if duration is None else duration), float(values[7]), float(values[8])

    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(run, jobs))
    rows = []
    for j, c in enumerate(conditions):
        (full, peak, rms), (a, _, _), (b, _, _) = results[3 * j:3 * j + 3]
        rows.append(_row(c.name, full, settled(a) == settled(b), peak, rms))
    return rows


def _gate_keys(program: bytes, rate: float, conditions: Sequence[Condition]) -> list[bytes]:
    """What each condition's runs depend on: the program (the built example's bytes), the rate, the condition, the
    convergence window, and this module (which reads the program's output)."""
    fixed = b"\0".join([program, f"{rate!r}\0{CONVERGENCE_S!r}".encode(), sources(__file__)])
    return [fixed + b"\0" + repr(c).encode() for c in conditions]


def python_gate(model: "EmittedModel", d: "LqgDesign", p: Sequence[float],
                conditions: Sequence[Condition] | None = None) -> list[GateRow]:
    """No C compiler: the same conditions on enuvo-gen's Python simulator (double)."""
    from .design.lqg import python_verdicts
    from .sim.hardware_loop import HardwareLoop

    results = python_verdicts(HardwareLoop(model), d.law, d.hardware, p,
                              gate_conditions() if conditions is None else conditions)
    return [_row(r.condition.name, r.stats, r.converged, r.peak_current, r.rms_current) for r in results]
