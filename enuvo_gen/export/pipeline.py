"""export-c's one pipeline, every mode: load -> design -> build the context -> render -> gate -> write.

Each step is a function of its own; the mode's strategy (``export/modes.py``) decides what each step does for
its mode, the pipeline only runs them in this order (docs/export.md). Nothing is written before the gate has
run what is about to be written, and the folder is replaced atomically (``atomic.replace_folder``).
"""
import functools
import json
import math
import os
import sys
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Sequence

from .. import __version__
from ..io import atomic
from ..io.cache import SymbolicCache
from ..c_names import c_literal_text, mode_constant, precision_named, with_regenerate_command
from ..conventions import packaged_conventions
from ..design.verdict import DURATION_S, SETTLE_PHI_D, SETTLE_PHI_DRIFT, SETTLE_THETA_DEG, SETTLE_WINDOW_S, SUBSTEPS
from ..errors import UnstableError
from ..params import Parameters, check_float_build, load_parameters
from ..io.quoting import shown_name
from ..io.resources import packaged_model_dir
from ..sim.metrics import SETTLE_BAND_DEG
from ..sim.plant import FALL_ANGLE
from .config import (ARM_FLAGS, C_NAMES, CLEAN_HINT, EXCEPTION_SLOTS, EXPORT_MARKER,
                     FILE_DESCRIPTIONS, FLOAT_BOUND_RAD, GATE_ANGLES_DEG, SOURCE_FILES, STEP_TIMING_SOURCE,
                     TEMPLATES, THETA0_DEG, ExportConfig, check_options, regenerate_command, step_timing)
from .context import (BuildPart, CertifiedPart, Clamp, CNames, ControllerPart, CSources, ExportContext, ExportFile,
                      ReadmePart, build_with, part_additions, plant_order, render_export, size_rows)
from .integration import add_verdict
from .measure import measure
from .modes import MODES, Designed, ExportMode, ExportRequest, GateOutcome, resolve_mode

__all__ = ["export_c", "export", "Gated", "check_request", "render_gated", "load", "prepare_out", "render_generated", "generated_sources", "export_context",
           "render_main", "run_gate", "write"]

#: The templates rendered when the folder is written (main.c is the mode's example, rendered before the gate).
_WRITTEN_TEMPLATES = {template: name for template, name in TEMPLATES.items() if name != "main.c"}


def load(params_path: str | Path | None, cache: SymbolicCache | None) -> Parameters:
    """The export's parameters, read once: the shipped file's, or ``params_path`` with every check generate makes
    on a parameter file (before any design); what is exported travels as loaded Parameters from here on."""
    if params_path is None:
        return load_parameters()
    # the derive side (SymPy) is loaded only to check a user's file against the derivation: export-c of the
    # shipped parameters starts without it (tests/test_layering.py)
    from ..numbers import derived_functions, load_checked      # SymPy

    model, params = load_checked(params_path, cache)
    check_float_build(params, derived_functions(model))
    return params


def prepare_out(out_dir: str | Path) -> Path:
    """The absolute output folder, after the debris of an interrupted export is cleaned up; UsageError when it
    is a file or a folder that is not an earlier export."""
    out = Path(os.path.abspath(out_dir))
    atomic.clean_debris(out, EXPORT_MARKER)
    atomic.check_folder(out, EXPORT_MARKER, "an enuvo-gen export", hint=CLEAN_HINT)
    return out


@functools.lru_cache(maxsize=8)
def render_generated(params: Parameters, cache: SymbolicCache | None = None) -> dict[str, bytes]:
    """{relative path: bytes} of the C sources generated for the loaded ``params`` (only those: not the CasADi
    functions and the report; memoised by content for the process: a test session renders each file once)."""
    # codegen reads the derivation (SymPy): loaded only for a parameter file of the user's
    from ..codegen.generate import GenerateConfig, render_c      # SymPy

    return render_c(GenerateConfig(params_path=params.path, cache=cache, parameters=params))


def generated_sources(config: ExportConfig, generated: dict[str, bytes] | None) -> dict[str, bytes]:
    """{file name: bytes} of the generated C of the chosen precision: from ``generated`` (the generation of a
    parameter file or a design held in memory) or, None, the shipped model's C (the paper's values); each
    banner names the export's own regenerate command (issue 18, item 12)."""
    folder = precision_named(config.precision).folder
    if generated is None:
        generated = {f"{folder}/{name}": (packaged_model_dir() / folder / name).read_bytes() for name in SOURCE_FILES}
    return {name: with_regenerate_command(generated[f"{folder}/{name}"], regenerate_command(config))
            for name in SOURCE_FILES}


def export_context(config: ExportConfig) -> ExportContext:
    """The template context of an export before its gate ran: the controller part, the files every export has,
    the README's sentences of the settings (the mode's parts and the gate's evidence are added by the pipeline)."""
    mode = MODES[config.mode]
    n_steps = int(round(DURATION_S * config.rate))
    real = config.precision
    timing = step_timing().get((real, config.mode), (math.nan, math.nan))
    controller = ControllerPart(
        version=__version__, precision=real, real=real,
        csv_format=f"%.{precision_named(real).repr_digits}g",   # digits that round-trip this precision
        plant=plant_order(packaged_conventions().plant_state_names),
        mode=config.mode, mode_enum=mode_constant(config.mode), c=CNames(**C_NAMES),
        rate=repr(float(config.rate)), dt=c_literal_text(1.0 / config.rate, real), dt_text=repr(1.0 / config.rate),
        n_steps=str(n_steps), substeps=str(SUBSTEPS), duration=repr(DURATION_S), theta0_deg=repr(THETA0_DEG),
        theta0=c_literal_text(math.radians(THETA0_DEG), real),
        clamp=None if config.saturation is None else Clamp(c_literal_text(config.saturation, real)),
        u_max_text=repr(config.saturation) if config.saturation is not None else "",
        fall_deg=repr(math.degrees(FALL_ANGLE)), float_bound=f"{FLOAT_BOUND_RAD:g}",
        fall_angle=c_literal_text(FALL_ANGLE, real), zero=c_literal_text(0.0, real),
        half=c_literal_text(0.5, real), two=c_literal_text(2.0, real), six=c_literal_text(6.0, real),
        params_text="the paper's values shipped with enuvo-gen" if config.params_path is None
        else f"`{shown_name(Path(config.params_path).name)}`",
        regenerate=regenerate_command(config), gate_angles=", ".join(f"{a:g}" for a in GATE_ANGLES_DEG),
        settle_theta_deg=repr(SETTLE_THETA_DEG), settle_phi_d=repr(SETTLE_PHI_D), settle_drift=repr(SETTLE_PHI_DRIFT),
        settle_band_deg=repr(SETTLE_BAND_DEG),
        settle_theta=c_literal_text(math.radians(SETTLE_THETA_DEG), real),
        settle_phi_d_lit=c_literal_text(SETTLE_PHI_D, real),
        settle_from_step=str(n_steps - int(round(SETTLE_WINDOW_S * config.rate))),
        deg_to_rad=repr(math.pi / 180.0), host_ns=f"{timing[0]:.1f}", m4_insns=f"{timing[1]:.0f}",
        timing_source=STEP_TIMING_SOURCE, exception_slots=tuple(range(EXCEPTION_SLOTS)),
        arm_flags=" ".join(ARM_FLAGS))
    build = BuildPart(library=CSources((C_NAMES["controller_c"],), (C_NAMES["controller_o"],)),
                      example=CSources(("main.c", C_NAMES["model_c"]),
                                       ("main.o", str(Path(C_NAMES["model_c"]).with_suffix(".o")))), extra_headers=(),
                      files=tuple(ExportFile(name, FILE_DESCRIPTIONS[name]) for name in
                                  sorted(list(SOURCE_FILES) + list(TEMPLATES.values()) + [EXPORT_MARKER])))
    m4f_fpu = precision_named(config.precision).m4f_hardware
    names = mode.measured_names()
    mode_entry, ram, timing_note, designed = mode.readme(controller, config)
    readme = ReadmePart(
        mode_entry=mode_entry, measured_object=names["controller_o"], measured_step=names["step"], ram=ram,
        timing_note=timing_note,
        saturation=f"output clamped to ±{controller.u_max_text} A" if controller.clamp is not None else "no output saturation",
        period="the gains were designed for this period" if designed else
        "the gains were designed for continuous time",
        qemu_flags=controller.arm_flags if m4f_fpu else None,
        warning_flags=" `-Wdouble-promotion`" if m4f_fpu else "",
        m4_note="" if m4f_fpu else " (double is soft-float on the M4F's single-precision FPU: use `--precision "
        "float` there)")
    return ExportContext(controller=controller, build=build, readme=readme)


def render_main(mode: ExportMode, ctx: ExportContext) -> tuple[ExportContext, dict[str, bytes]]:
    """The context with the examples' verdict part, and the gated files it adds: the verdict header
    (``enuvo_verdict.h``, issue 16) and main.c, the mode's example."""
    verdict, files = add_verdict(ctx)
    ctx = replace(ctx, verdict=verdict)
    return ctx, {**files, "main.c": render_export(mode.main_template, ctx).encode("utf-8")}


def run_gate(mode: ExportMode, files: dict[str, bytes], ctx: ExportContext, config: ExportConfig,
             designed: Designed) -> tuple[GateOutcome, list[dict[str, Any]]]:
    """Run what is about to be written, before anything is written: ``files`` in a private temporary folder, the
    mode's gate and the size measurement there (the folder is removed after)."""
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for name in sorted(files):
            atomic.write_checked(work / name, files[name])
        outcome = mode.gate(work, ctx, config, designed)
        sizes = measure(work, config.precision, mode.measured_names())
    return outcome, sizes


def _judge(outcome: GateOutcome, config: ExportConfig) -> None:
    """UnstableError (exit 3, nothing written) when the gate failed, unless --allow-unstable: then its warnings
    on stderr (the README says it too)."""
    if outcome.passed:
        return
    if not config.allow_unstable:
        raise UnstableError(outcome.refusal)
    for line in outcome.warnings:
        print(line, file=sys.stderr)


def write(out: Path, files: dict[str, bytes], ctx: ExportContext, marker: dict[str, Any]) -> Path:
    """Replace the folder ``out`` atomically with ``files``, the templates rendered with the finished ``ctx`` and
    the marker (``marker`` and the list of every file written)."""
    def fill(writer: atomic.FolderWriter) -> None:
        for name in sorted(files):
            writer.write(name, files[name])
        for template, name in sorted(_WRITTEN_TEMPLATES.items()):
            writer.write(name, render_export(template, ctx).encode("utf-8"))
        doc = {**marker, "files": sorted(writer.names)}
        writer.write(EXPORT_MARKER, (json.dumps(doc, indent=2, sort_keys=True) + "\n").encode("utf-8"))

    return atomic.replace_folder(out, EXPORT_MARKER, fill, "an enuvo-gen export", hint=CLEAN_HINT)


@dataclass(frozen=True)
class Gated:
    """What the gate runs, before it runs: the mode's strategy, the export's settings, its loaded parameters, the
    design, the context and every file rendered so far ({name: bytes}, the example main.c among them)."""

    mode: ExportMode
    config: ExportConfig
    params: Parameters
    designed: Designed
    ctx: ExportContext
    files: dict


def check_request(request: ExportRequest) -> ExportMode:
    """The mode's strategy of ``request``, after its options are checked (UsageError naming the option)."""
    check_options(request.precision, request.mode, request.rate, request.saturation, request.gains)
    mode = MODES[request.mode]
    mode.check(request)
    return mode


def render_gated(request: ExportRequest, params: Parameters, cache: SymbolicCache | None = None) -> Gated:
    """The pipeline up to the gate: the mode's settings, design, generated sources, parts and example, rendered in
    memory (``params``: the export's loaded parameters). ``enuvo-gen certify`` runs the same files."""
    mode = check_request(request)
    config = mode.config(request, params)
    # every mode's gate runs the 10-minute conditions of [hardware] at the export's rate: its range (what they
    # do in seconds) holds for --rate, refused here before any work rather than at the gate
    params.hardware.override(rate=config.rate)
    designed = mode.design(config, params)
    generated = None if designed.rendered is None else render_generated(designed.rendered, cache)
    files = {**generated_sources(config, generated), **mode.sources(config, designed, generated)}
    ctx, parts = mode.parts(export_context(config), config, designed)
    ctx, examples = render_main(mode, ctx)
    files.update({**parts, **examples})
    return Gated(mode, config, params, designed, ctx, files)


def export(out_dir: str | Path, request: ExportRequest, cache: SymbolicCache | None = None,
           certifier: "Callable[[Gated], CertifiedPart] | None" = None) -> Path:
    """The pipeline: check the options, load, design, build the context, render, gate, write (module doc).

    ``certifier``: run on what the gate ran once it has passed, its line added to the README (``export-c
    --certify N``: certify/export_line.py; given from above, since certify itself runs this pipeline's steps)."""
    check_request(request)
    params = load(request.params_path, cache)
    out = prepare_out(out_dir)
    gated = render_gated(request, params, cache)
    mode, config, designed, ctx, files = gated.mode, gated.config, gated.designed, gated.ctx, dict(gated.files)
    outcome, sizes = run_gate(mode, files, ctx, config, designed)
    _judge(outcome, config)
    certified = certifier(gated) if certifier is not None and outcome.passed else None
    ctx = replace(ctx, gate=replace(outcome.part, memory=size_rows(sizes), certified=certified))
    ctx, additions, evidence_files = mode.evidence(ctx, config, designed)
    ctx = replace(ctx, build=build_with(ctx.build, *additions, *part_additions(ctx)))
    files.update(evidence_files)
    if designed.text is not None:
        files["design.toml"] = designed.text.encode("utf-8")
    marker = {"generator": "enuvo-gen", "version": __version__, "precision": config.precision,
              "rate_hz": config.rate, "mode": config.mode, "gains": config.gains, "gate_passed": outcome.passed,
              "allow_unstable": config.allow_unstable, "regenerate": ctx.controller.regenerate,
              **mode.marker(config, designed)}
    if certified is not None:
        marker["certified"] = {"held": int(certified.held), "samples": int(certified.samples)}
    return write(out, files, ctx, marker)


def export_c(out_dir: str | Path, params_path: str | Path | None = None, precision: str = "float",
             rate: float | None = None, mode: str | None = None, saturation: float | None = None,
             gains: str = "design", allow_unstable: bool = False, cache: SymbolicCache | None = None,
             driver: str | None = None, integral: bool = False, cautious: bool = False,
             box: Sequence[str] = (), coulomb: float = 0.0) -> Path:
    """Design (by default), prove in the loop, then write the export folder ``out_dir`` atomically; return its Path.

    Raises :class:`UnstableError` (exit 3) without writing anything when the controller does not balance
    (the mode's gate), unless ``allow_unstable``. ``cache``: a :class:`enuvo_gen.io.cache.SymbolicCache` used when
    the C sources need a fresh generation. ``mode`` None: lqg, or lq_est with ``gains="file"``. ``integral``: the
    lqg law with integral action on the encoder's angle and its anti-windup (design/integral.py, beyond the
    paper), gated also on the real floor (design/floor_gate.py). ``cautious``: one lqg law for every corner of the
    uncertainty box (``box``: ``NAME=LOW:HIGH`` factor ranges over the stated default; design/cautious.py, beyond
    the paper), gated at every corner. ``coulomb``: with ``integral``, the declared Coulomb friction [A equivalent]
    the law compensates (2x of it, design/friction.py), gated at 0, 1x and 2x of it on the real floor (0: none).
    """
    request = ExportRequest(params_path=params_path, precision=precision, rate=rate,
                            mode=resolve_mode(mode, gains), saturation=saturation, gains=gains,
                            allow_unstable=allow_unstable, driver=driver, integral=integral, cautious=cautious,
                            box=tuple(box), coulomb=coulomb)
    return export(out_dir, request, cache)
