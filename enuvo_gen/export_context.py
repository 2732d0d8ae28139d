"""The typed, frozen template context of an export (export-c): one record per part, assembled by export.py.

Every decision the exported files show is made here or in the hook that returns its part (export.py, export_lqg.py,
supervisor.add_supervisor, integration.add_verdict / add_integration, export_gate); the templates only print
``ctx.part.field``, loop over finished rows and test whether an optional part is present. A hook never changes a
context: it returns its part, and its additions to the folder and the build (:class:`BuildAddition`), and
export.py puts them together with :func:`dataclasses.replace` (the records are frozen).

The README, Makefile, CMakeLists.txt, verdict header, integration and harness templates read everything through
``ctx``. The C templates of the paper and lqg examples and the supervisor (``main*.c``, ``lqg*``,
``supervisor*``, kept by other modules) still print the same values under their short table names (``c``,
``l``, ``h``, ``s``, ``v``, ``ig`` and the controller part's fields); :func:`template_namespace` gives both.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Mapping, Sequence

if TYPE_CHECKING:
    from .export_lqg import GateRow

__all__ = ["ExportFile", "BuildAddition", "CSources", "BuildPart", "ControllerPart", "ReadmePart", "GateTableRow",
           "HardwareTable", "SizeRow", "GatePart", "DesignText", "EvidenceTable",
           "PaperGainsPart", "HardwareText", "LqgPart", "DriveFigures", "TablePart", "HarnessPart",
           "ExportContext", "build_with", "part_additions", "frozen_table", "gate_table_rows", "size_rows", "template_namespace", "render_export"]


def frozen_table(table: Mapping[str, Any]) -> Mapping[str, Any]:
    """A read-only copy of a name table (``c``, ``l``, ``h``, ``s``...), nested tables and lists included (lists
    become tuples): a template or a later hook cannot change what an earlier part decided."""
    return MappingProxyType({key: _frozen(value) for key, value in table.items()})


def _frozen(value: Any) -> Any:
    if isinstance(value, Mapping):
        return frozen_table(value)
    if isinstance(value, (list, tuple)):
        return tuple(_frozen(v) for v in value)
    return value


@dataclass(frozen=True)
class ExportFile:
    """One file of the export folder and the README's one-line description of it."""

    name: str
    description: str


@dataclass(frozen=True)
class BuildAddition:
    """What one part adds to the folder (its files) and to the library (its C sources and headers; each source's
    object is the source with ``.o``)."""

    files: tuple[ExportFile, ...] = ()
    library_sources: tuple[str, ...] = ()
    headers: tuple[str, ...] = ()


@dataclass(frozen=True)
class CSources:
    """C sources compiled together and their objects (Makefile: objects; CMakeLists.txt: sources)."""

    sources: tuple[str, ...]
    objects: tuple[str, ...]


@dataclass(frozen=True)
class BuildPart:
    """The library and the example (Makefile, CMakeLists.txt), the headers beyond the controller's and the model's,
    and every file of the folder, sorted by name."""

    library: CSources
    example: CSources
    extra_headers: tuple[str, ...]
    files: tuple[ExportFile, ...]



def build_with(build: BuildPart, *additions: BuildAddition) -> BuildPart:
    """``build`` with ``additions`` (in order: library sources keep the order of the parts); a file added twice
    is a ValueError. (A function, not a method: the records the templates see carry data only.)"""
    sources = tuple(s for a in additions for s in a.library_sources)
    files = {f.name: f for f in build.files}
    for a in additions:
        for f in a.files:
            if f.name in files:
                raise ValueError(f"export file {f.name} is added twice")
            files[f.name] = f
    library = CSources(build.library.sources + sources,
                       build.library.objects + tuple(str(Path(s).with_suffix(".o")) for s in sources))
    return BuildPart(library, build.example, build.extra_headers + tuple(h for a in additions for h in a.headers),
                     tuple(files[name] for name in sorted(files)))


@dataclass(frozen=True)
class ControllerPart:
    """The exported controller and its example: names, rate, precision and every number as printed (C literals
    of the export's precision, or the text the documents show)."""

    version: str
    precision: str
    real: str
    csv_format: str
    mode: str
    mode_enum: str
    c: Mapping[str, str]
    rate: str
    dt: str
    dt_text: str
    n_steps: str
    substeps: str
    duration: str
    theta0_deg: str
    theta0: str
    saturate: bool
    u_max: str
    u_max_text: str
    fall_deg: str
    float_bound: str
    fall_angle: str
    zero: str
    half: str
    two: str
    six: str
    params_text: str
    regenerate: str
    gate_angles: str
    settle_theta_deg: str
    settle_phi_d: str
    settle_band_deg: str
    settle_theta: str
    settle_phi_d_lit: str
    settle_from_step: str
    deg_to_rad: str
    host_ns: str
    m4_insns: str
    timing_source: str
    exception_slots: tuple[int, ...]
    arm_flags: str


@dataclass(frozen=True)
class ReadmePart:
    """The README's sentences that depend on the export's settings (decided in export.py)."""

    mode_entry: str
    saturation: str
    period: str
    qemu_flags: str | None
    warning_flags: str
    m4_note: str
    measured_object: str
    measured_step: str
    ram: str
    timing_note: str


@dataclass(frozen=True)
class GateTableRow:
    """One 10-minute condition as the README's table prints it (every cell a finished text)."""

    name: str
    verdict: str
    agrees: str
    max_theta_deg: str
    max_phi_d: str
    drift: str
    peak_u: str
    rms_u: str


def gate_table_rows(rows: "Sequence[GateRow]") -> tuple[GateTableRow, ...]:
    """The README rows of ``export_lqg.GateRow`` results."""
    return tuple(GateTableRow(r.name, r.verdict, "yes" if r.converged else "no", f"{r.max_theta_deg:.3g}",
                              f"{r.max_phi_d:.3g}", f"{r.drift:.2g}", f"{r.peak_u:.3g}", f"{r.rms_u:.3g}")
                 for r in rows)


@dataclass(frozen=True)
class HardwareTable:
    """The 10-minute conditions of the declared hardware: how they ran when every one held (``proved_how``), or
    the failure an ``--allow-unstable`` export was written despite (``unproved_failure``); one of the two is set."""

    proved_how: str | None
    unproved_failure: str | None
    rows: tuple[GateTableRow, ...]


@dataclass(frozen=True)
class SizeRow:
    """One target of export-c's size and stack measurement (all texts)."""

    target: str
    compiler: str
    text: str
    data: str
    bss: str
    stack: str


def size_rows(rows: Sequence[Mapping[str, Any]]) -> tuple[SizeRow, ...] | None:
    """The README's size rows of export._measure's dicts; None when no compiler was found."""
    return tuple(SizeRow(*(str(r[f.name]) for f in dataclasses.fields(SizeRow))) for r in rows) or None


@dataclass(frozen=True)
class GatePart:
    """What export-c proved before it wrote the folder, and ``how`` its gate ran. Exactly one of: ``lqg_proof``
    (an lqg export that held every 10-minute condition: their rows), ``nominal_hardware`` (a paper-structure mode
    that balanced the nominal plant from every gate angle: its table of the declared hardware), ``failure`` (the
    gate failed; written with ``--allow-unstable``). ``memory``: the size rows (None: no compiler)."""

    how: str
    lqg_proof: tuple[GateTableRow, ...] | None
    nominal_hardware: HardwareTable | None
    failure: str | None
    memory: tuple[SizeRow, ...] | None


@dataclass(frozen=True)
class DesignText:
    """The README's figures of an ``enuvo-gen design`` (lq_est) export, as printed."""

    theta_max_deg: str
    phi_max_rad: str
    phi_d_max_rad_s: str
    u_max_a: str
    estimator_bandwidth_rad_s: str
    loop_spectral_radius: str


@dataclass(frozen=True)
class EvidenceTable:
    """The closed loop of a paper-structure export in enuvo-gen's Python simulator: (what, result) rows."""

    substeps: str
    rows: tuple[tuple[str, str], ...]


@dataclass(frozen=True)
class PaperGainsPart:
    """The gains of a paper-structure mode (lq_est, bs_est, bs_sf): designed (``design``) or as written in the
    parameter file (``from_file``, the sentence); the table's rows, what the law measures, the evidence."""

    design: DesignText | None
    from_file: str | None
    rows: tuple[tuple[str, str, str, str], ...]
    measurements: str
    evidence: EvidenceTable


@dataclass(frozen=True)
class HardwareText:
    """The declared ``[hardware]`` the lqg law was designed for, as its README prints it; ``gyro``: the gyro's
    clause of the sensor sentence, ``bias_estimate``: what the filter estimates beyond the rates ("" without one)."""

    sensor_set: str
    encoder_counts: str
    tilt_noise: str
    tilt_bias: str
    gyro: str
    bias_estimate: str
    delay: str
    current_limit: str
    driver: str             # the driver's sentence: "" for a current-mode driver, the supply and duty in voltage mode


@dataclass(frozen=True)
class LqgPart:
    """The hardware-aware lqg export: the ``l`` (law) and ``h`` (hardware) tables of the C templates and the
    README's design figures as printed."""

    l: Mapping[str, Any]
    h: Mapping[str, Any]
    hardware: HardwareText
    candidates: str
    K: str
    gain_rows: tuple[tuple[str, str, str, str], ...]
    rho: str
    roa: str
    bound: str
    ratio: str
    adds: BuildAddition


@dataclass(frozen=True)
class DriveFigures:
    """The drive plot of the supervised lqg export and its figures, as printed."""

    png: str
    max_tilt: str
    peak: str
    stop_cm: str
    overshoot: str          # the speed's largest excess over the command [%]
    held: str               # its excess while the command is held [%]
    final_speed: str
    fell: bool


@dataclass(frozen=True)
class TablePart:
    """A hook's part: the name table its C templates print (``s`` of the supervisor, with ``drive``; ``v`` of the
    verdict header; ``ig`` of the integration example) and what it adds to the folder and the build."""

    table: Mapping[str, Any]
    adds: BuildAddition


@dataclass(frozen=True)
class HarnessPart:
    """export_gate's harness of a paper-structure export (never written into the folder): the declared hardware
    ``h`` (as for the lqg example) and ``g`` (the driver's clamp as a C literal, the delay)."""

    h: Mapping[str, Any]
    g: Mapping[str, Any]


@dataclass(frozen=True)
class ExportContext:
    """Everything an export's templates print, one frozen part per concern (optional parts: None when absent)."""

    controller: ControllerPart
    build: BuildPart
    readme: ReadmePart
    gate: GatePart | None = None
    gains: PaperGainsPart | None = None
    lqg: LqgPart | None = None
    supervisor: TablePart | None = None
    verdict: TablePart | None = None
    integration: TablePart | None = None
    harness: HarnessPart | None = None


def part_additions(ctx: ExportContext) -> tuple[BuildAddition, ...]:
    """The build additions of the optional parts of ``ctx`` present (lqg, supervisor, verdict, integration)."""
    return tuple(part.adds for part in (ctx.lqg, ctx.supervisor, ctx.verdict, ctx.integration) if part is not None)


def template_namespace(ctx: ExportContext) -> dict[str, Any]:
    """The names a template sees: ``ctx``, and (for the C templates) the controller part's fields and the short
    table names of the parts present (``l``, ``h``, ``s``, ``v``, ``ig``; ``integration`` when it is)."""
    names: dict[str, Any] = {f.name: getattr(ctx.controller, f.name) for f in dataclasses.fields(ctx.controller)}
    names["ctx"] = ctx
    if ctx.lqg is not None:
        names.update(l=ctx.lqg.l, h=ctx.lqg.h)
    if ctx.supervisor is not None:
        names["s"] = ctx.supervisor.table
    if ctx.verdict is not None:
        names["v"] = ctx.verdict.table
    if ctx.integration is not None:
        names.update(ig=ctx.integration.table, integration=True)
    return names


def render_export(template: str, ctx: ExportContext) -> str:
    """Render one export template with ``ctx`` (:func:`template_namespace`)."""
    from .codegen.jinja_env import render_template

    return render_template(template, template_namespace(ctx))
