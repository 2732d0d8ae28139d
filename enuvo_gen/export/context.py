"""The typed, frozen template context of an export (export-c): one record per part, assembled by the pipeline.

Every decision the exported files show is made here or in the hook that returns its part (the mode's strategy in
``export/modes.py`` and the modules it calls: ``export/lqg.py``, ``export/paper.py``, ``export/gate.py``,
``export/supervisor.add_supervisor``, ``export/integration.add_verdict`` / ``add_integration``); the templates only
print ``ctx.part.field``, loop over finished rows and test whether an optional part is present. A hook never changes
a context: it returns its part, and its additions to the folder and the build (:class:`BuildAddition`), and
``export/pipeline.py`` puts them together with :func:`dataclasses.replace` (the records are frozen).

Every export template (README, Makefile, CMakeLists.txt, the examples, the lqg law, the supervisor, the verdict
header, the integration example and the gate's harness) sees one name, ``ctx`` (:func:`template_namespace`). The
name tables of the C are records too (:class:`CNames`, :class:`LqgLaw`, :class:`SupervisorNames`...): a field a
template names that the record lacks is an error of the strict environment, never an empty string. A choice of
code is an optional part (``None`` when absent): a voltage-mode driver (:class:`VoltageLaw`), a delay line
(:class:`DelayLine`), a gyro (:class:`GyroChannel`), a current clamp (:class:`Clamp`). Rows a C initialiser lists
carry their separator (``end``), vectors are finished lists of C literals.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from ..codegen.jinja_env import render_template

__all__ = ["PlantIndex", "PlantOrder", "plant_order", "MeasurementIndex", "ExportFile", "BuildAddition", "CSources", "BuildPart", "CNames", "Clamp", "ControllerPart", "ReadmePart",
           "GateTableRow", "FloorTableRow", "HuntTableRow", "FloorTable", "IntegralText", "HardwareTable", "SizeRow", "BoxRow", "GiveUpRow", "BoxTable", "GatePart", "DesignText", "EvidenceTable", "PaperGainsPart",
           "HardwareText", "Row", "DelayLine", "LqgLaw", "VoltageLaw", "GyroChannel", "SimulatedHardware", "LqgPart",
           "DriveFigures", "SupervisorNames", "SupervisorDesignText", "ReferenceText", "SupervisorPart", "VerdictPart",
           "IntegrationPart", "HarnessPart", "ExportContext", "build_with", "part_additions", "c_rows", "c_list",
           "size_rows", "template_namespace", "render_export"]


@dataclass(frozen=True)
class Row:
    """One row of a C array initialiser: its cells (C literals joined by ", ") and what follows it ("," or "")."""

    cells: str
    end: str


def c_list(values: Sequence[str]) -> str:
    """A C initialiser's cells: the literals ``values`` joined by ", "."""
    return ", ".join(values)


def c_rows(matrix: Sequence[Sequence[str]]) -> tuple[Row, ...]:
    """The rows of a matrix initialiser (each but the last ends with a comma)."""
    return tuple(Row(c_list(row), "," if j < len(matrix) - 1 else "") for j, row in enumerate(matrix))


@dataclass(frozen=True)
class PlantIndex:
    """A position of each plant state, by derive's state name."""

    theta: int
    theta_d: int
    phi: int
    phi_d: int


@dataclass(frozen=True)
class PlantOrder(PlantIndex):
    """derive's plant state order (``conventions.plant_state_names``) as the examples index it: the C index of each
    state in the plant state vector x (the inherited fields), the vector's ``size``, its ``indices`` in order (a CSV
    row prints x in this order), the CSV header's state columns (``csv_names``: the names in the same order) and
    the column of each state in a CSV row or the integration example's log (``column``: after t)."""

    size: int
    indices: tuple[int, ...]
    csv_names: str
    column: PlantIndex


def plant_order(names: Sequence[str]) -> PlantOrder:
    """The :class:`PlantOrder` of derive's plant state ``names`` (a name :class:`PlantIndex` lacks, or one it has
    that ``names`` misses, is a TypeError)."""
    at = {name: j for j, name in enumerate(names)}
    return PlantOrder(**at, size=len(names), indices=tuple(range(len(names))), csv_names=",".join(names),
                      column=PlantIndex(**{name: 1 + j for name, j in at.items()}))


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
class CNames:
    """The C and build names of the export by role (``c_names.export_names``, one field per role: a role the table
    lacks, or one it adds, is a TypeError where the record is built)."""

    controller_c: str
    controller_h: str
    controller_o: str
    model_c: str
    model_h: str
    library: str
    target: str
    example: str
    example_elf: str
    math_library: str
    state_t: str
    config_t: str
    status_t: str
    init: str
    step: str
    default_config: str
    plant_ode: str
    reset_handler: str
    default_handler: str
    vectors: str
    semihost_exit: str
    cpacr: str
    sys_exit: str
    adp_application_exit: str
    adp_runtime_error: str
    status_ok: str
    status_null_pointer: str
    status_not_initialised: str
    status_bad_dt: str
    status_bad_measurement: str
    status_bad_config: str
    status_nonfinite_result: str
    status_ok_value: str
    status_null_pointer_value: str
    status_not_initialised_value: str
    status_bad_dt_value: str
    status_bad_measurement_value: str
    status_bad_config_value: str
    status_nonfinite_result_value: str


@dataclass(frozen=True)
class Clamp:
    """The example's current clamp (``--saturation``): ``u_max`` as a C literal of the export's precision."""

    u_max: str


@dataclass(frozen=True)
class ControllerPart:
    """The exported controller and its example: names, rate, precision and every number as printed (C literals
    of the export's precision, or the text the documents show)."""

    version: str
    precision: str
    real: str
    csv_format: str
    plant: PlantOrder       # derive's plant state order: the examples' indices of x and CSV columns
    mode: str
    mode_enum: str
    c: CNames
    rate: str
    dt: str
    dt_text: str
    n_steps: str
    substeps: str
    duration: str
    theta0_deg: str
    theta0: str
    clamp: Clamp | None     # None: no output saturation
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
    settle_drift: str       # the largest drift of phi over the window [rad/s] a balanced run may have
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
    """The README's sentences that depend on the export's settings (decided by the mode, export/modes.py)."""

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


@dataclass(frozen=True)
class FloorTableRow:
    """One real-floor condition of an ``--integral`` export as the README prints it (design/floor_gate.py)."""

    name: str
    verdict: str
    agrees: str
    travel_cm: str
    max_travel_cm: str
    halved_travel_cm: str
    dp5_travel_cm: str
    theta_spread_deg: str
    max_phi_d: str
    current_a: str


@dataclass(frozen=True)
class HuntTableRow:
    """The Coulomb friction's hunting cycle of one friction, as printed (reported, not gated)."""

    coulomb_a: str
    travel_pp_cm: str
    period_s: str
    verdict: str = ""               # --coulomb: the gated verdict ("holds", or what failed)
    max_travel_cm: str = ""         # ... and the largest |travel| over the last minute under each integration


@dataclass(frozen=True)
class FloorTable:
    """The real floor's gate of an ``--integral`` export (design/floor_gate.py): how it ran, its bounds as printed,
    its rows, and the hunting cycles it reports."""

    how: str
    travel_bound_cm: str
    window_s: str
    duration_min: str
    theta0_deg: str
    hunt_window_s: str
    hunt_integrations: str
    rows: tuple[FloorTableRow, ...]
    hunting: tuple[HuntTableRow, ...]
    coulomb_text: str | None = None   # --coulomb: the declared friction as printed (None: hunting reported, not gated)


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
    """The README's size rows of export/measure.py's dicts; None when no compiler was found."""
    return tuple(SizeRow(*(str(r[f.name]) for f in dataclasses.fields(SizeRow))) for r in rows) or None


@dataclass(frozen=True)
class CertifiedPart:
    """``export-c --certify N``: the Monte-Carlo line of the README (``enuvo-gen certify`` on this export's own
    gate program; every field a finished text)."""

    held: str
    samples: str
    percent: str
    lower_percent: str
    spreads: tuple[str, ...]
    worst: str
    command: str
    command_note: str               # "" when `command` runs this very program, else what differs


@dataclass(frozen=True)
class BoxRow:
    """One corner of a ``--cautious`` export's box as the README prints it: its verdicts over the corner conditions
    and the largest figures over them (every cell a finished text)."""

    corner: str
    verdicts: str
    agrees: str
    max_theta_deg: str
    max_phi_d: str
    drift: str
    peak_u: str


@dataclass(frozen=True)
class GiveUpRow:
    """One figure of what a ``--cautious`` export gives up: the cautious law's value and the default lqg's."""

    figure: str
    cautious: str
    default: str


@dataclass(frozen=True)
class BoxTable:
    """The box part of a ``--cautious`` export's README (design/cautious.py): the box, how the law was chosen, the
    corners' rows, what it gives up against the default lqg, and the failures (an --allow-unstable export)."""

    how: str
    box: str
    corners: str
    conditions: str
    design_point: str
    weights: str
    worst_corner: str
    worst_decay: str
    screen_held: str
    rows: tuple[BoxRow, ...]
    gives_up: tuple[GiveUpRow, ...]
    failures: tuple[str, ...]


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
    floor: FloorTable | None          # --integral: the real floor's gate (None: not run)
    certified: CertifiedPart | None = None    # --certify N: the Monte-Carlo line (None: not run)
    box: BoxTable | None = None       # --cautious: every corner of the box (None: not a cautious export)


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
class DelayLine:
    """A computation delay of ``periods`` (>= 1) samples: the examples hold the command that many periods."""

    periods: int


@dataclass(frozen=True)
class MeasurementIndex:
    """The index of each measurement in the lqg law's vector y (the law's order, ``hardware.MEASURED``), by
    derive's state name; ``theta_d`` (the gyro): None for a sensor set without one."""

    theta: int
    phi: int
    theta_d: int | None


@dataclass(frozen=True)
class LqgLaw:
    """The lqg law's C (export/lqg.lqg_context): its names, sizes, the measurements, and its matrices as C
    literals (``Ac``, ``By``, ``E`` rows; ``Bu``, ``Cc``, ``Dc`` finished lists); ``meas_enum``: (index name,
    value, separator) of each measurement; ``y``: the index of each measurement by name (the examples' sensors)."""

    source: str
    header: str
    guard: str
    init: str
    step: str
    state_t: str
    n_state_macro: str
    n_meas_macro: str
    magic_macro: str
    n_state: int
    n_meas: int
    meas_text: str
    meas_enum: tuple[tuple[str, int, str], ...]
    y: MeasurementIndex
    states_text: str
    sensor_set: str
    delay: int
    Ac: tuple[Row, ...]
    Bu: str
    By: tuple[Row, ...]
    Cc: str
    Dc: str
    E: tuple[Row, ...]
    u_max: str
    bits_type: str
    exponent_mask: str


@dataclass(frozen=True)
class IntegralText:
    """An ``--integral`` law's part as the comments and the README print it (design/integral.py): the index of the
    integral state in xi, its gain K_z, the back-calculation gain k_aw, q_z and the anti-windup's time constant."""

    index: int
    k_z: str
    k_aw: str
    weight: str
    anti_windup_s: str


@dataclass(frozen=True)
class VoltageLaw:
    """A voltage-mode driver's part of the lqg law (docs/design.md, "Voltage-mode driver"): the generated motor
    functions' names, the speed estimate's rows ``Cv``, ``Dv`` and the drive vector (i, R_m, k_e, V_s) as C
    literals, and the driver's numbers as the comments print them."""

    motor_header: str
    motor_window: str
    motor_voltage: str
    motor_current: str
    set_current: str
    Cv: str
    Dv: str
    drive: str
    one: str
    gear_text: str
    resistance_text: str
    k_e_text: str
    supply_text: str


@dataclass(frozen=True)
class GyroChannel:
    """A declared gyro (the measurement theta'): its bias and noise [rad/s], as the simulated hardware draws them."""

    bias: str
    sigma: str


@dataclass(frozen=True)
class SimulatedHardware:
    """The declared hardware as the lqg example and the gate's harness simulate it (export/lqg.hardware_context):
    the plant vector ``p`` (a finished list), the noise, the encoder, the delay line's slots, the verdict's bands;
    ``plant_call``/``command``: what integrates the plant and what the delay line holds (the driver's choice)."""

    counts: str
    gyro: GyroChannel | None
    theta0_deg: str
    duration: str
    seed: str
    n_p: int
    p: str
    index_m: int
    index_l: int
    index_jp: int
    channels: str
    two_m53: str
    two_pi: str
    quantum: str
    tilt_bias: str
    gyro_bias: str
    tilt_sigma: str
    gyro_sigma: str
    delay_slots: str
    window_s: str
    window_fraction: str
    settle_theta_deg: str
    settle_phi_d: str
    settle_drift: str
    settle_theta: str
    plant_call: str
    command: str


@dataclass(frozen=True)
class LqgPart:
    """The hardware-aware lqg export: the law's C (``law``; ``voltage`` with a voltage-mode driver, ``delay_line``
    with a computation delay), the simulated hardware of its example, and the README's design figures as printed."""

    law: LqgLaw
    voltage: VoltageLaw | None
    integral: IntegralText | None        # --integral (design/integral.py); None: the default law
    delay_line: DelayLine | None
    simulated: SimulatedHardware
    hardware: HardwareText
    candidates: str
    K: str
    gain_rows: tuple[tuple[str, str, str, str], ...]
    rho: str
    roa: str
    bound: str
    ratio: str
    adds: BuildAddition
    coulomb: "CoulombLaw | None" = None  # --coulomb (design/friction.py); None: no friction compensation


@dataclass(frozen=True)
class CoulombLaw:
    """An ``--integral --coulomb`` law's friction compensation as its C and comments print it (design/friction.py):
    the wheel-rate estimate's rows Cv, Dv and c_hat, w as C literals, libm's tanh of the precision, and the
    declared friction, c_hat and w as text."""

    Cv: str
    Dv: str
    c_hat: str
    width: str
    tanh: str
    declared_text: str
    c_hat_text: str
    width_text: str
    factor_text: str


@dataclass(frozen=True)
class DriveFigures:
    """The figures of the supervised drive (0.3 m/s, stop, hold) that did not fall, as printed."""

    max_tilt: str
    peak: str
    stop_cm: str
    overshoot: str          # the speed's largest excess over the command [%]
    held: str               # its excess while the command is held [%]
    final_speed: str


@dataclass(frozen=True)
class SupervisorNames:
    """The supervisor's C names (export/supervisor.supervisor_names); ``status``: (constant, value, meaning, separator)."""

    source: str
    header: str
    guard: str
    t: str
    config_t: str
    status_t: str
    init: str
    step: str
    set_speed: str
    default_config: str
    shift_phi: str
    verdict: str
    rate_macro: str
    dt_macro: str
    tolerance_macro: str
    magic_macro: str
    status: tuple[tuple[str, int, str, str], ...]
    status_ok: str
    status_null_pointer: str
    status_not_initialised: str
    status_bad_dt: str
    status_bad_measurement: str
    status_bad_config: str
    status_nonfinite_result: str
    status_fallen: str


@dataclass(frozen=True)
class SupervisorDesignText:
    """The supervisor's design and defaults (export/supervisor.supervisor_context): C literals and the README's texts;
    ``bu`` a finished list, ``fabs`` the libm function of the export's precision."""

    rate: str
    dt: str
    tolerance: str
    tolerance_percent: str
    u_max: str
    fall_tilt: str
    fall_tilt_deg: str
    soft_start: str
    soft_start_text: str
    max_accel: str
    max_accel_text: str
    max_accel_ms2: str
    fraction_percent: str
    wheel_radius: str
    bu: str
    phi_index: str
    theta_index: str
    max_steps: str
    zero: str
    pi: str
    soft_max: str
    fabs: str
    phi_ref_limit: str


@dataclass(frozen=True)
class ReferenceText:
    """The supervisor's reference model (export/supervisor.reference_context) as C literals: ``ref_A`` rows, finished
    lists, ``line`` when it has a delay line; ``meas_ref``: (measurement, reference state) index pairs."""

    ref_A: tuple[Row, ...]
    ref_B: str
    ref_K: str
    ref_K_line: str
    ref_k_speed: str
    ref_delay: str
    line: DelayLine | None
    line_slots: str
    meas_ref: tuple[tuple[str, str], ...]
    speed_weight_text: str
    lag_text: str
    stop_cm: str
    design_speed_ms: str


@dataclass(frozen=True)
class SupervisorPart:
    """The supervisor around the lqg step: its names, design and reference model, the drive plot ``png`` and its
    figures (``drive``), or the sentence that it fell (``fall``; one of the two is set), its additions."""

    names: SupervisorNames
    design: SupervisorDesignText
    reference: ReferenceText
    png: str
    drive: DriveFigures | None
    fall: str | None
    adds: BuildAddition


@dataclass(frozen=True)
class VerdictPart:
    """The examples' one-line verdict header (export/integration.verdict_names): its names and the bands it states."""

    verdict_h: str
    verdict_guard: str
    verdict: str
    settle_theta_deg: str
    settle_phi_d: str
    settle_drift: str
    adds: BuildAddition


@dataclass(frozen=True)
class IntegrationPart:
    """The Cortex-M4 integration example (export/integration.integration_context): the board stubs' and SysTick's names,
    the measurement indices, the run's numbers, its additions."""

    app_c: str
    board_h: str
    board_qemu_c: str
    board_guard: str
    core_hz_macro: str
    core_hz: str
    counts_macro: str
    gear_macro: str
    board_init: str
    board_ticks: str
    board_encoder: str
    board_imu: str
    board_speed: str
    board_current: str
    board_duty: str
    board_coast: str
    board_status: str
    board_done: str
    board_finish: str
    systick_handler: str
    syst_csr: str
    syst_rvr: str
    syst_cvr: str
    rate_int: str
    phi_per_count: str
    theta_d0_macro: str
    n_steps: str
    substeps: str
    window_steps: str
    window_s: str
    elf: str
    index_theta: str
    index_phi: str
    index_theta_d: str
    adds: BuildAddition


@dataclass(frozen=True)
class HarnessPart:
    """export/gate.py's harness of a paper-structure export (never written into the folder): the declared hardware
    simulated as for the lqg example, the driver's clamp (``u_limit`` a C literal, ``current_limit`` its text) and
    the declared delay (``delay_line`` when it is at least one sample)."""

    simulated: SimulatedHardware
    u_limit: str
    current_limit: str
    delay: int
    delay_line: DelayLine | None
    plant_call: str         # the plant function the harness integrates (driven by the clamped current)


@dataclass(frozen=True)
class FloorHarness:
    """export-c's real-floor harness (export/floor_harness.py; not shipped): what its template prints (finished strings): the generated functions' names and
    headers, the argument vector's offsets (the template's Usage), the Dormand-Prince tableau, the noise's
    constants and the fall angle as C literals."""

    plant: str
    accelerometer: str
    window: str
    plant_h: str
    window_h: str
    n_p: int
    a_floor: int
    a_imu: int
    a_bg: int
    a_sigma: int
    a_gamma: int
    a_drive: int
    a_seed: int
    n_args: int
    dp_a: str
    dp_b: str
    channels: str
    two_m53: str
    two_pi: str
    fall_angle: str
    dt: str


@dataclass(frozen=True)
class ExportContext:
    """Everything an export's templates print, one frozen part per concern (optional parts: None when absent)."""

    controller: ControllerPart
    build: BuildPart
    readme: ReadmePart
    gate: GatePart | None = None
    gains: PaperGainsPart | None = None
    lqg: LqgPart | None = None
    supervisor: SupervisorPart | None = None
    verdict: VerdictPart | None = None
    integration: IntegrationPart | None = None
    harness: HarnessPart | None = None
    floor_harness: FloorHarness | None = None     # the real-floor gate's harness (floor_gate.c only)


def part_additions(ctx: ExportContext) -> tuple[BuildAddition, ...]:
    """The build additions of the optional parts of ``ctx`` present (lqg, supervisor, verdict, integration)."""
    return tuple(part.adds for part in (ctx.lqg, ctx.supervisor, ctx.verdict, ctx.integration) if part is not None)


def template_namespace(ctx: ExportContext) -> dict[str, Any]:
    """The names an export template sees: ``ctx`` only."""
    return {"ctx": ctx}


def render_export(template: str, ctx: ExportContext) -> str:
    """Render one export template with ``ctx`` (:func:`template_namespace`)."""
    return render_template(template, template_namespace(ctx))
