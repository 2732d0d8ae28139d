"""export-c: write the generated C controller as a self-contained, drop-in firmware folder."""
import json
import math
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from . import __version__
from .codegen.jinja_env import render_template
from .errors import CompileError, ParameterError

__all__ = ["ExportConfig", "export_context", "export_c", "run_export", "EXPORT_MARKER", "SUBSTEPS",
           "DURATION_S", "THETA0_DEG", "FALL_DEG", "FLOAT_BOUND_RAD", "SOURCE_FILES", "STEP_TIMING",
           "STEP_TIMING_SOURCE"]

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
#: Cost of one ``enuvo_controller_step`` as measured by ``bench/bench_export.py`` with the paper's parameters:
#: (precision, mode) -> (ns per step on the host, instructions per step on the emulated Cortex-M4F).
#: Host: gcc 12 -O2, x86-64, 1e6 calls, best of 3, shared 2-core machine (an upper bound, +-20 % noise).
#: Cortex-M4F: arm-none-eabi-gcc 12.2.1 -O2 -mfpu=fpv4-sp-d16 -mfloat-abi=hard, qemu 7.2 mps2-an386 with
#: ``-icount shift=0`` and SysTick, loop overhead subtracted (deterministic; double is soft-float there).
#: Not measured per export (host timing is not reproducible); a test checks the M4F float figure is current.
STEP_TIMING = {
    ("double", "bs_est"): (21.1, 5450.5), ("double", "bs_sf"): (18.2, 4454.1), ("double", "lq_est"): (23.8, 3421.2),
    ("float", "bs_est"): (26.1, 308.0), ("float", "bs_sf"): (23.5, 284.0), ("float", "lq_est"): (22.0, 273.0),
}
#: Where STEP_TIMING comes from (printed in the exported README).
STEP_TIMING_SOURCE = "enuvo-gen's `bench/bench_export.py` (results in its `bench/README.md`, section Export)"
#: Generated sources copied into the export (from generated/c or generated/c_float).
SOURCE_FILES = ("enuvo_controller.c", "enuvo_controller.h", "enuvo_model.c", "enuvo_model.h")
_MODES = {"bs_est": "ENUVO_MODE_BS_EST", "bs_sf": "ENUVO_MODE_BS_SF", "lq_est": "ENUVO_MODE_LQ_EST"}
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
    "enuvo_controller.c": "the controller (generated; the only file a firmware needs, with its header)",
    "enuvo_controller.h": "controller API: modes, status codes, state and config structs",
    "enuvo_model.c": "the plant model (generated; for host tests and the example)",
    "enuvo_model.h": "plant model API",
    "main.c": "closed-loop example printing CSV",
    "Makefile": "builds libenuvo_controller.a and enuvo_example",
    "CMakeLists.txt": "the same with CMake (target enuvo_controller)",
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
    mode: str = "bs_est"
    saturation: float | None = None
    params_path: str | None = None

    def __post_init__(self):
        if self.precision not in ("float", "double"):
            raise ParameterError(f"precision must be float or double, not {self.precision!r}")
        if self.mode not in _MODES:
            raise ParameterError(f"mode must be one of {', '.join(sorted(_MODES))}, not {self.mode!r}")
        if not (math.isfinite(self.rate) and self.rate > 0.0):
            raise ParameterError(f"--rate must be a finite positive number of Hz, not {self.rate!r}")
        steps = DURATION_S * self.rate
        if steps > 1e8:
            raise ParameterError(f"--rate {self.rate!r}: the {DURATION_S} s example would take more than 1e8 periods")
        if abs(steps - round(steps)) > 1e-9 * steps or round(steps) < 1:
            raise ParameterError(f"--rate {self.rate!r}: {DURATION_S} s is not a whole number of periods")
        if self.saturation is not None and not (math.isfinite(self.saturation) and self.saturation > 0.0):
            raise ParameterError(f"--saturation must be a finite positive current in A, not {self.saturation!r}")


def _literal(value, precision):
    """A C literal of ``value`` that round-trips in double (``f`` suffix in float)."""
    text = repr(float(value))
    if "e" not in text and "." not in text:
        text += ".0"
    return text + ("f" if precision == "float" else "")


def _sources(config, cache=None):
    """{file name: bytes} of the generated C of the chosen precision for the parameter file."""
    sub = "c" if config.precision == "double" else "c_float"
    if config.params_path is None:
        from .resources import packaged_model_dir
        folder = packaged_model_dir() / sub
        return {name: (folder / name).read_bytes() for name in SOURCE_FILES}
    from .codegen.generate import GenerateConfig, render_all
    files = render_all(GenerateConfig(params_path=str(config.params_path), cache=cache))
    return {name: files[f"{sub}/{name}"] for name in SOURCE_FILES}


def _measure(folder, config):
    """Object sizes and the step function's stack use, host gcc -O2 and (float) Cortex-M4F -O2.

    Returns a list of dicts (target, compiler, text, data, bss, stack) for every compiler present;
    the figures depend only on the sources and the compiler version (deterministic).
    """
    targets = [("host (x86-64)", "gcc", ())]
    if config.precision == "float":
        targets.append(("Cortex-M4F", "arm-none-eabi-gcc", _ARM_FLAGS))
    rows = []
    for target, cc, flags in targets:
        if shutil.which(cc) is None or shutil.which("size" if cc == "gcc" else "arm-none-eabi-size") is None:
            continue
        size_tool = "size" if cc == "gcc" else "arm-none-eabi-size"
        with tempfile.TemporaryDirectory() as tmp:
            obj = Path(tmp) / "enuvo_controller.o"
            cmd = [cc, "-std=c99", "-O2", *flags, "-fstack-usage", "-c", str(folder / "enuvo_controller.c"),
                   "-o", str(obj)]
            done = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp)
            if done.returncode != 0:
                raise CompileError(f"{cc} failed on the exported controller", done.stderr)
            version = subprocess.run([cc, "-dumpversion"], capture_output=True, text=True).stdout.strip()
            size = subprocess.run([size_tool, str(obj)], capture_output=True, text=True, check=True).stdout
            text, data, bss = (int(v) for v in size.splitlines()[1].split()[:3])
            stack = "not reported"
            for line in (Path(tmp) / "enuvo_controller.su").read_text().splitlines():
                if ":enuvo_controller_step\t" in line:
                    stack = " ".join(line.split("\t")[1:])
        rows.append({"target": target, "compiler": f"{cc} {version}", "text": text, "data": data, "bss": bss,
                     "stack": stack})
    return rows


def export_context(config):
    """The template context of an export (every value the templates print)."""
    n_steps = int(round(DURATION_S * config.rate))
    real = config.precision
    return {
        "version": __version__,
        "precision": real,
        "real": real,
        "is_float": real == "float",
        "csv_format": "%.9g" if real == "float" else "%.17g",
        "mode": config.mode,
        "mode_enum": _MODES[config.mode],
        "rate": repr(float(config.rate)),
        "dt": _literal(1.0 / config.rate, real),
        "dt_text": repr(1.0 / config.rate),
        "n_steps": str(n_steps),
        "substeps": str(SUBSTEPS),
        "duration": repr(DURATION_S),
        "theta0_deg": repr(THETA0_DEG),
        "theta0": _literal(math.radians(THETA0_DEG), real),
        "saturate": config.saturation is not None,
        "u_max": _literal(config.saturation if config.saturation is not None else 0.0, real),
        "u_max_text": repr(config.saturation) if config.saturation is not None else "",
        "fall_deg": repr(FALL_DEG),
        "float_bound": f"{FLOAT_BOUND_RAD:g}",
        "fall_angle": _literal(math.radians(FALL_DEG), real),
        "zero": _literal(0.0, real),
        "half": _literal(0.5, real),
        "two": _literal(2.0, real),
        "six": _literal(6.0, real),
        "params_text": "the paper's values shipped with enuvo-gen" if config.params_path is None
        else f"`{Path(config.params_path).name}`",
        "regenerate": _regenerate_command(config),
        "library_sources": ["enuvo_controller.c"],
        "example_sources": ["main.c", "enuvo_model.c"],
        "library_objects": ["enuvo_controller.o"],
        "example_objects": ["main.o", "enuvo_model.o"],
        "files": sorted(list(SOURCE_FILES) + list(_TEMPLATES.values()) + [EXPORT_MARKER]),
        "sizes": [],
        "host_ns": f"{STEP_TIMING[(real, config.mode)][0]:.1f}",
        "m4_insns": f"{STEP_TIMING[(real, config.mode)][1]:.0f}",
        "m4_soft_float": real == "double",
        "timing_source": STEP_TIMING_SOURCE,
        "exception_slots": list(range(14)),
        "arm_flags": " ".join(_ARM_FLAGS),
        "file_descriptions": dict(_FILE_DESCRIPTIONS),
    }


def _regenerate_command(config):
    parts = ["enuvo-gen export-c --out DIR"]
    if config.params_path is not None:
        parts.append(f"--params {Path(config.params_path).name}")
    parts += [f"--precision {config.precision}", f"--rate {config.rate!r}", f"--mode {config.mode}"]
    if config.saturation is not None:
        parts.append(f"--saturation {config.saturation!r}")
    return " ".join(parts)


#: Said when a previous export holds files export-c did not write (build products, a user's file).
_CLEAN_HINT = " (`make clean` removes what make built)"


def _check_out(out):
    from .atomic import check_folder

    check_folder(out, EXPORT_MARKER, "an enuvo-gen export", hint=_CLEAN_HINT)


def export_c(out_dir, params_path=None, precision="float", rate=1000.0, mode="bs_est", saturation=None,
             cache=None):
    """Write the export folder ``out_dir`` atomically (:func:`enuvo_gen.atomic.replace_folder`); return its Path.

    ``cache``: a :class:`enuvo_gen.cache.SymbolicCache` used when ``params_path`` needs a fresh generation.
    """
    from .atomic import clean_debris, replace_folder

    config = ExportConfig(precision=precision, rate=float(rate), mode=mode,
                          saturation=None if saturation is None else float(saturation), params_path=params_path)
    out = Path(os.path.abspath(out_dir))
    clean_debris(out, EXPORT_MARKER)
    _check_out(out)
    sources = _sources(config, cache)

    def fill(writer):
        for name in sorted(sources):
            writer.write(name, sources[name])
        context = export_context(config)
        context["sizes"] = _measure(writer.root, config)
        for template, name in sorted(_TEMPLATES.items()):
            writer.write(name, render_template(template, context).encode("utf-8"))
        marker = {"generator": "enuvo-gen", "version": __version__, "precision": config.precision,
                  "rate_hz": config.rate, "mode": config.mode, "saturation_a": config.saturation,
                  "substeps": SUBSTEPS, "duration_s": DURATION_S, "theta0_deg": THETA0_DEG,
                  "regenerate": context["regenerate"], "files": sorted(writer.names)}
        writer.write(EXPORT_MARKER, (json.dumps(marker, indent=2, sort_keys=True) + "\n").encode("utf-8"))

    return replace_folder(out, EXPORT_MARKER, fill, "an enuvo-gen export", hint=_CLEAN_HINT)


def run_export(args):
    """CLI entry point of ``enuvo-gen export-c``."""
    from .derive_cmd import command_cache

    out = export_c(args.out, params_path=args.params, precision=args.precision, rate=args.rate, mode=args.mode,
                   saturation=args.saturation, cache=command_cache(args))
    print(f"wrote {out}")
    return 0
