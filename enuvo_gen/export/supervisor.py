"""The supervisor's C in the lqg export (enuvo_supervisor.c/.h of design/supervisor.py) and its drive evidence."""
import base64
import math
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any, Sequence

from ..c_names import c_literal_text, c_name, precision_named
from ..design import supervisor as supervisor_design
from ..design.lqg import LqgDesign
from ..io.store import cached_json, sources
from ..design.supervisor import CURRENT_FRACTION, design_supervisor
from ..sim import hardware_loop, noise, plant, supervised
from ..sim import law as law_module
from ..sim import supervisor as supervisor_twin
from ..sim.loader import EmittedModel
from ..sim.supervised import drive_run
from ..sim.supervisor import (DT_TOLERANCE, MAX_STEPS, PHI_REF_LIMIT_RAD, REFERENCE_INDEX, SUPERVISOR_STATUS,
                             SupervisorDesign)
from .context import (BuildAddition, DelayLine, DriveFigures, ExportContext, ExportFile, ReferenceText,
                      SupervisorDesignText, SupervisorNames, SupervisorPart, c_list, c_rows, render_export)

__all__ = ["SUPERVISOR_FILES", "SUPERVISOR_TEMPLATES", "DRIVE_PNG", "supervisor_names", "supervisor_context",
           "reference_context", "render_supervisor", "supervisor_part", "add_supervisor", "drive_evidence"]

#: The two files of the supervisor.
SUPERVISOR_FILES = (c_name("file", "supervisor", "c"), c_name("file", "supervisor", "h"))
#: template -> file of the supervisor's C.
SUPERVISOR_TEMPLATES = {"export/supervisor.c.jinja": SUPERVISOR_FILES[0], "export/supervisor.h.jinja": SUPERVISOR_FILES[1]}
#: The drive plot in the export folder (its README shows it).
DRIVE_PNG = "drive.png"


def supervisor_names() -> SupervisorNames:
    """The C names of the supervisor (one place; the templates print them)."""
    s = "supervisor"
    last = len(SUPERVISOR_STATUS) - 1
    names: dict[str, Any] = {"source": SUPERVISOR_FILES[0], "header": SUPERVISOR_FILES[1], "guard": c_name("guard", s),
            "t": c_name("type", s), "config_t": c_name("type", s, "config"), "status_t": c_name("type", s, "status"),
            "init": c_name("function", s, "init"), "step": c_name("function", s, "step"),
            "set_speed": c_name("function", s, "set_speed"), "default_config": c_name("function", s, "default_config"),
            "shift_phi": c_name("function", s, "shift_phi"),
            "verdict": c_name("function", s, "verdict"),
            "rate_macro": c_name("constant", s, "rate", "hz"), "dt_macro": c_name("constant", s, "dt"),
            "tolerance_macro": c_name("constant", s, "dt", "tolerance"),
            "magic_macro": c_name("constant", s, "magic"),
            "status": tuple((c_name("constant", s, suffix), value, meaning, "," if j < last else "")
                            for j, (suffix, value, meaning) in enumerate(SUPERVISOR_STATUS)),
            **{f"status_{suffix.lower()}": c_name("constant", s, suffix) for suffix, _, _ in SUPERVISOR_STATUS}}
    return SupervisorNames(**names)


def supervisor_context(design: SupervisorDesign, precision: str) -> SupervisorDesignText:
    """The supervisor's design and defaults as the templates print them: every number as a C literal."""
    def lit(v: float) -> str:
        return c_literal_text(float(v), precision)

    cfg = design.default
    return SupervisorDesignText(**{"rate": lit(design.rate), "dt": lit(design.dt), "tolerance": lit(DT_TOLERANCE),
            "tolerance_percent": f"{100 * DT_TOLERANCE:g}", "u_max": lit(design.u_max),
            "fall_tilt": lit(cfg.fall_tilt), "fall_tilt_deg": f"{math.degrees(cfg.fall_tilt):.2f}",
            "soft_start": lit(cfg.soft_start), "soft_start_text": f"{cfg.soft_start:g}",
            "max_accel": lit(cfg.max_accel), "max_accel_text": f"{cfg.max_accel:.4g}",
            "max_accel_ms2": f"{cfg.max_accel * design.wheel_radius:.3g}",
            "fraction_percent": f"{100 * CURRENT_FRACTION:g}", "wheel_radius": f"{design.wheel_radius:g}",
            "bu": c_list([lit(v) for v in design.bu]), "phi_index": str(design.phi_index),
            "theta_index": str(design.theta_index), "max_steps": f"{MAX_STEPS}u",
            "zero": lit(0.0), "pi": lit(math.pi), "soft_max": lit(60.0),
            "fabs": "fabs" + precision_named(precision).func_suffix,     # libm's spelling (c_names.PRECISIONS)
            "phi_ref_limit": lit(PHI_REF_LIMIT_RAD)})


def reference_context(design: SupervisorDesign, precision: str) -> ReferenceText:
    """The reference model as the supervisor's C prints it (C literals; measurement j is compared with entry
    ``meas_ref[j][1]`` of the reference state)."""
    def lits(values: Any) -> list[str]:
        return [c_literal_text(float(v), precision) for v in values]

    ref = design.reference
    index = REFERENCE_INDEX
    return ReferenceText(
        ref_A=c_rows([lits(row) for row in ref.A]), ref_B=c_list(lits(ref.B)), ref_K=c_list(lits(ref.K)),
        ref_K_line=c_list(lits(ref.K_line)), ref_k_speed=c_literal_text(float(ref.k_speed), precision),
        ref_delay=str(ref.delay), line=DelayLine(ref.delay) if ref.delay > 0 else None,
        line_slots=str(max(ref.delay, 1)),
        meas_ref=tuple((str(j), str(index[m])) for j, m in enumerate(design.measurements)),
        speed_weight_text=f"{ref.speed_weight:.3g}", lag_text=f"{ref.lag:.3f}",
        stop_cm=f"{100 * design.stop_distance:.1f}", design_speed_ms=f"{design.design_speed_ms:g}")


def render_supervisor(ctx: ExportContext) -> dict[str, str]:
    """{file: text} of the supervisor's C for an export context holding the lqg and the supervisor parts."""
    return {name: render_export(template, ctx) for template, name in sorted(SUPERVISOR_TEMPLATES.items())}


def supervisor_part(sd: SupervisorDesign, precision: str, figures: "dict[str, float] | None" = None) -> SupervisorPart:
    """The export's supervisor part of ``sd``: names, design, reference model, the drive's ``figures``
    (:func:`drive_evidence`; None: not run, reported as a fall) and its additions to the folder and the library."""
    fell = figures is None or bool(figures["fell"])
    drive = None if fell or figures is None else DriveFigures(
        max_tilt=f"{figures['max_tilt_deg']:.1f}", peak=f"{figures['peak_current_a']:.2f}",
        stop_cm=f"{100 * figures['distance_after_stop_m']:.1f}", overshoot=f"{figures['overshoot_percent']:.1f}",
        held=f"{figures['held_overshoot_percent']:.1f}", final_speed=f"{figures['final_speed_ms']:.2g}")
    adds = BuildAddition(files=(
        ExportFile(SUPERVISOR_FILES[0], "the supervisor: speed command, fall cut-off, soft start, rate check (wraps "
                                        "the lqg step)"),
        ExportFile(SUPERVISOR_FILES[1], "its API, every measurement's unit, sign and zero"),
        ExportFile(DRIVE_PNG, "the drive 0.3 m/s - stop - hold of this design (Python twin, declared hardware)")),
        library_sources=(SUPERVISOR_FILES[0],), headers=(SUPERVISOR_FILES[1],))
    return SupervisorPart(names=supervisor_names(), design=supervisor_context(sd, precision),
                          reference=reference_context(sd, precision), png=DRIVE_PNG, drive=drive,
                          fall="**It fell**: do not drive this design." if fell else None, adds=adds)


def add_supervisor(ctx: ExportContext, model: EmittedModel, p: Sequence[float], d: LqgDesign,
                   precision: str) -> tuple[SupervisorPart, dict[str, bytes]]:
    """The export hook: design the supervisor of ``d`` (``ctx`` holds the lqg part); its part
    (:func:`supervisor_part` with the drive's figures) and its files (C, the drive plot)."""
    sd = design_supervisor(model, p, d)
    figures, png = drive_evidence(model, p, d, sd, ctx.controller.params_text.strip("`"))
    part = supervisor_part(sd, precision, figures)
    files = {name: text.encode("utf-8") for name, text in render_supervisor(replace(ctx, supervisor=part)).items()}
    return part, {**files, DRIVE_PNG: png}


def drive_evidence(model: EmittedModel, p: Sequence[float], d: LqgDesign, sd: SupervisorDesign,
                   source: str) -> tuple[dict[str, float], bytes]:
    """(figures, PNG bytes) of :func:`drive_run`, kept in the design store (``io/store.py``: trusted as the
    symbolic cache is) by everything they depend on (the law, the supervisor design, the plant, the hardware keys
    in effect, the parameter file's name in the title, the simulating sources, matplotlib's version: a
    current-mode design does not read the voltage-mode keys, so their values do not make a new entry)."""
    import matplotlib      # heavy third-party: only the lqg export's drive evidence needs it (its version)

    hardware = sorted(d.hardware.as_dict().items())
    # the generated model's manifest: the runs integrate its plant_ode
    key = b"\0".join([repr((d.law, sd, tuple(p), hardware, source, matplotlib.__version__)).encode(),
                      (Path(model.directory) / "manifest.json").read_bytes(),
                      sources(__file__, supervisor_design, supervisor_twin, supervised, law_module, hardware_loop, noise, plant)])

    def build() -> dict[str, Any]:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "drive.png"
            figures = drive_run(model, p, d.law, d.hardware, sd, str(path), source)
            return {"figures": figures, "png": base64.b64encode(path.read_bytes()).decode("ascii")}
    doc = cached_json("drive", key, build)
    return doc["figures"], base64.b64decode(doc["png"])
