"""What an export is (ExportConfig), the numbers and names every export shares, and its regenerate command."""
import json
import math
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path

from ..c_names import export_names
from ..conventions import packaged_conventions
from ..design.verdict import DURATION_S
from ..errors import FieldError, UsageError
from ..hardware import DEFAULT_RATE
from ..io.quoting import shell_word

__all__ = ["ExportConfig", "EXPORT_MARKER", "THETA0_DEG", "FLOAT_BOUND_RAD",
           "STEP_TIMING_FILE", "STEP_TIMING_SOURCE", "step_timing", "GATE_ANGLES_DEG", "GAIN_SOURCES", "DEFAULT_MODE",
           "EXPORT_MODES", "C_NAMES", "SOURCE_FILES", "TEMPLATES", "FILE_DESCRIPTIONS", "ARM_FLAGS",
           "EXCEPTION_SLOTS", "CLEAN_HINT", "check_options", "regenerate_command"]

#: File that marks a folder as an export (only such a folder may be replaced by a new export).
EXPORT_MARKER = "enuvo_export.json"
#: Initial pendulum angle of the example [deg] (all other plant states zero).
THETA0_DEG = 5.0
#: Documented bound on |theta_float - theta_double| [rad] at 1 kHz: the example's 10 s lq_est run (measured
#: 2.0e-6 rad with gcc 12 on x86-64, also on the emulated Cortex-M4F) and the ctypes SIL runs of fig3-fig6 up to
#: the fall, theta and phi (largest measured 3.8e-5 rad: phi of bs_sf from 60 deg just before it falls); tested.
FLOAT_BOUND_RAD = 1e-4
#: The measured cost of one step, (precision, mode) -> (host ns, Cortex-M4F instructions): a bench result
#: (``enuvo_gen/data/step_timing.json``, written by ``bench/bench_export.py``; bench/README.md, Export), not
#: measured per export (host timing is not reproducible); a test checks the M4F float figure is current.
STEP_TIMING_FILE = "step_timing.json"
#: Where :func:`step_timing` comes from (printed in the exported README).
STEP_TIMING_SOURCE = "enuvo-gen's `bench/bench_export.py` (results in its `bench/README.md`, section Export)"
#: Initial angles [deg] from which export-c runs the controller it is about to write (the gate), nominal plant.
GATE_ANGLES_DEG = (-10.0, -5.0, 5.0, 10.0)
#: Where the exported gains come from: ``design`` (enuvo-gen design at the export's rate, the default) or
#: ``file`` (as written in --params; with the shipped file these are the paper's Section 6 gains).
GAIN_SOURCES = ("design", "file")
#: Mode of a designed export: the hardware-aware clamped LQ + Kalman law (design/observer.py; beyond the paper).
DEFAULT_MODE = "lqg"
#: Every mode export-c writes: the generated ones (derive's decision, read from the shipped
#: controller_config.json) and the hardware-aware lqg.
EXPORT_MODES = tuple(packaged_conventions().modes) + ("lqg",)
#: The C and build names the templates print (one table: ``enuvo_gen/c_names.py``).
C_NAMES = export_names()
#: Generated sources copied into the export (from generated/c or generated/c_float).
SOURCE_FILES = tuple(C_NAMES[role] for role in ("controller_c", "controller_h", "model_c", "model_h"))
#: Cortex-M vector table entries after the initial stack pointer and the reset handler (16 - 2).
EXCEPTION_SLOTS = 14
#: template -> file it renders to (every mode; main.c from the mode's own example template).
TEMPLATES = {
    "export/main.c.jinja": "main.c",
    "export/Makefile.jinja": "Makefile",
    "export/CMakeLists.txt.jinja": "CMakeLists.txt",
    "export/README.md.jinja": "README.md",
    "export/startup_mps2.c.jinja": "qemu/startup_mps2.c",
    "export/mps2_an386.ld.jinja": "qemu/mps2_an386.ld",
}
#: file -> the README's line on it (the files every export has).
FILE_DESCRIPTIONS = {
    C_NAMES["controller_c"]: "the controller (generated; the only file a firmware needs, with its header)",
    C_NAMES["controller_h"]: "controller API: modes, status codes, state and config structs",
    C_NAMES["model_c"]: "the plant model (generated; for host tests and the example)",
    C_NAMES["model_h"]: "plant model API",
    "main.c": "closed-loop example printing CSV",
    "Makefile": f"builds {C_NAMES['library']} and {C_NAMES['example']}",
    "CMakeLists.txt": f"the same with CMake (target {C_NAMES['target']})",
    "README.md": "this file",
    "qemu/startup_mps2.c": "Cortex-M4F start-up for the example under qemu mps2-an386 (semihosting)",
    "qemu/mps2_an386.ld": "linker script for the example under qemu mps2-an386",
    EXPORT_MARKER: "what was exported and how (lets export-c replace this folder)",
}
#: The Cortex-M4F flags of the size measurement and the qemu example.
ARM_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard")
#: Said when a previous export holds files export-c did not write (build products, a user's file).
CLEAN_HINT = " (`make clean` removes what make built)"


def step_timing() -> dict[tuple[str, str], tuple[float, float]]:
    """(precision, mode) -> (ns per step on the host, instructions per step on the emulated Cortex-M4F)."""
    doc = json.loads(files("enuvo_gen.data").joinpath(STEP_TIMING_FILE).read_text())
    return {(r["precision"], r["mode"]): (float(r["host_ns_per_step"]), float(r["m4_instructions_per_step"]))
            for r in doc["rows"]}


def check_options(precision: str, mode: str, rate: float | None, saturation: float | None, gains: str) -> None:
    """FieldError naming the field (``export.rate``) when one is out of range: precision, mode, the rate [Hz] (finite, positive,
    a whole number of periods in DURATION_S), the current limit [A] (finite, positive), the gains' source; None
    (not given: the mode's default) is not checked."""
    if precision not in ("float", "double"):
        raise FieldError("export.precision", f"must be float or double, not {precision!r}")
    if mode not in EXPORT_MODES:
        raise FieldError("export.mode", f"must be one of {', '.join(EXPORT_MODES)}, not {mode!r}")
    if rate is not None:
        if not (math.isfinite(rate) and rate > 0.0):
            raise FieldError("export.rate", f"must be a finite positive number of Hz, not {rate!r}")
        steps = DURATION_S * rate
        if steps > 1e8:
            raise FieldError("export.rate", f"{rate!r} Hz: the {DURATION_S:g} s example would take more than 1e8 periods")
        if abs(steps - round(steps)) > 1e-9 * steps or round(steps) < 1:
            raise FieldError("export.rate", f"{rate!r} Hz: the {DURATION_S:g} s example is not a whole number of periods")
    if saturation is not None and not (math.isfinite(saturation) and saturation > 0.0):
        raise FieldError("export.saturation", f"must be a finite positive current in A, not {saturation!r}")
    if gains not in GAIN_SOURCES:
        raise FieldError("export.gains", f"must be one of {', '.join(GAIN_SOURCES)}, not {gains!r}")


@dataclass(frozen=True)
class ExportConfig:
    """What to export: precision ``float``/``double``, control rate [Hz], mode, optional current limit [A]."""

    precision: str = "float"
    rate: float = DEFAULT_RATE
    mode: str = DEFAULT_MODE
    saturation: float | None = None
    params_path: str | Path | None = None
    gains: str = "design"
    allow_unstable: bool = False
    driver: str | None = None        # lqg: --driver (None: the [hardware] table's)
    integral: bool = False           # lqg: --integral (the law with integral action, beyond the paper)
    cautious: bool = False           # lqg: --cautious (one law for every corner of the box, beyond the paper)
    box: tuple[str, ...] = ()        # lqg --cautious: the --box items as given (NAME=LOW:HIGH)
    coulomb: float = 0.0             # lqg --integral: --coulomb AMPS (the declared Coulomb friction; 0: none)

    def __post_init__(self) -> None:
        check_options(self.precision, self.mode, self.rate, self.saturation, self.gains)


def regenerate_command(config: ExportConfig) -> str:
    """The export-c command line that writes this export again (``--out DIR`` for the folder; the parameter
    file by its name)."""
    parts = ["enuvo-gen export-c --out DIR"]
    if config.params_path is not None:
        parts.append(f"--params {shell_word(Path(config.params_path).name)}")
    parts += [f"--precision {config.precision}", f"--rate {config.rate!r}", f"--mode {config.mode}",
              f"--gains {config.gains}"]
    if config.saturation is not None:
        parts.append(f"--saturation {config.saturation!r}")
    if config.driver is not None:
        parts.append(f"--driver {config.driver}")
    if config.integral:
        parts.append("--integral")
    if config.coulomb:
        parts.append(f"--coulomb {config.coulomb!r}")
    if config.cautious:
        parts.append("--cautious")
    parts += [f"--box {shell_word(item)}" for item in config.box]
    if config.allow_unstable:
        parts.append("--allow-unstable")
    return " ".join(parts)
