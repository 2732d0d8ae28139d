"""One strategy per export mode: the only place a mode decides anything (options, design, templates, gate, parts).

The pipeline (``export/pipeline.py``) runs the same steps for every mode and asks the mode's strategy at each
one: :class:`PaperMode` for the paper-structure modes (lq_est, bs_est, bs_sf: the generated controller, designed
by ``design.lqr`` or the file's gains, the nominal 10 s gate then the hardware gate), :class:`LqgMode` for the
hardware-aware lqg (``design.lqg``, its own C, example and 10-minute gate, the supervisor and the integration
example). A new mode is a new strategy in :data:`MODES`.
"""
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping, Protocol

from ..conventions import packaged_conventions
from ..hardware import DEFAULT_CURRENT_LIMIT, DEFAULT_RATE, Hardware
from ..design.floor_gate import FloorRow, HuntRow, floor_gate, hunting
from ..design.cautious import cautious_design
from ..design.friction import check_coulomb, coulomb_design
from ..design.integral import integral_design
from ..design.lqg import GATE_DURATION_S, LqgDesign, design_lqg, lqg_toml
from ..design.verdict import DURATION_S, SUBSTEPS
from ..design.lqr import DesignLimits, design, design_json, design_toml, designed_parameters
from ..errors import UnstableError, UsageError
from ..params import Parameters
from ..sim.loader import EmittedModel, load_model
from .config import C_NAMES, DEFAULT_MODE, THETA0_DEG, ExportConfig, regenerate_command
from .context import (BuildAddition, ControllerPart, ExportContext, ExportFile, FloorTable, GatePart, HardwareTable,
                      render_export)
from .gate import GateRow, c_gate, gate, gate_sources, gate_table_rows, hardware_gate, has_c_compiler, python_gate
from .cautious import box_gate, box_table, request_box
from .integration import add_integration
from .floor_harness import CFloorLoop
from .lqg import (LQG_FILES, PYTHON_FLOOR_HOW, c_floor_how, floor_table, lqg_measured_names, lqg_part, motor_sources,
                  refusal_hint)
from .paper import evidence, paper_gains, refusal
from .supervisor import add_supervisor

__all__ = ["ExportRequest", "Designed", "GateOutcome", "ExportMode", "PaperMode", "LqgMode", "MODES",
           "resolve_mode"]

#: What export-c prints before a warning of an export written with --allow-unstable.
_WARNING = "enuvo-gen export-c: warning:"


@dataclass(frozen=True)
class ExportRequest:
    """What export-c was asked: the options as given (None: the mode's default)."""

    params_path: str | Path | None
    precision: str
    rate: float | None
    mode: str
    saturation: float | None
    gains: str
    allow_unstable: bool
    driver: str | None
    integral: bool = False          # lqg: --integral, the law with integral action (design/integral.py)
    cautious: bool = False          # lqg: --cautious, one law for every corner of the box (design/cautious.py)
    box: tuple[str, ...] = ()       # lqg --cautious: the --box items (NAME=LOW:HIGH) over the stated default
    coulomb: float = 0.0            # lqg --integral: --coulomb AMPS, the declared Coulomb friction (0: none)


@dataclass(frozen=True)
class PaperPlan:
    """A paper mode's design: ``design json`` of enuvo-gen design (None: the file's gains) and the current limit
    [A] of its evidence (the design's limit, or --saturation when given)."""

    info: dict[str, Any] | None
    u_limit: float


@dataclass(frozen=True)
class LqgPlan:
    """The lqg design, the declared hardware it is designed for (with --rate/--saturation/--driver), the model and
    the plant vector it was designed on."""

    law: LqgDesign
    hardware: Hardware
    model: EmittedModel
    p: tuple[float, ...]


@dataclass(frozen=True)
class Designed:
    """A mode's design: the parameters the gate and the evidence use (``params``), those the C is generated from
    (``rendered``; None: the shipped generated/ C), design.toml's text (None: no design.toml) and the mode's own
    design record (``plan``: :class:`PaperPlan` or :class:`LqgPlan`)."""

    params: Parameters
    rendered: Parameters | None
    text: str | None
    plan: PaperPlan | LqgPlan


@dataclass(frozen=True)
class GateOutcome:
    """What a mode's gate found: its README part (the sizes are added by the pipeline), whether everything held,
    the one line of the refusal (the first failure; "" when it passed) and the warnings an --allow-unstable export
    prints (one line each)."""

    part: GatePart
    passed: bool
    refusal: str
    warnings: tuple[str, ...]


class ExportMode(Protocol):
    """What the pipeline asks a mode, step by step (export/pipeline.py)."""

    #: the mode's example template (rendered to main.c before the gate)
    main_template: str

    def check(self, request: ExportRequest) -> None:
        """UsageError when an option does not apply to the mode."""

    def config(self, request: ExportRequest, params: Parameters) -> ExportConfig:
        """The export's settings: the request with the mode's defaults."""

    def design(self, config: ExportConfig, params: Parameters) -> Designed:
        """Design what is exported from the loaded ``params``."""

    def measured_names(self) -> Mapping[str, str]:
        """The C names of what the size measurement compiles: controller_c, controller_o, step."""

    def readme(self, controller: ControllerPart, config: ExportConfig) -> tuple[str, str, str, bool]:
        """The README's mode entry, RAM sentence, timing note, and whether the gains are designed for the period."""

    def sources(self, config: ExportConfig, designed: Designed,
                generated: dict[str, bytes] | None) -> dict[str, bytes]:
        """The mode's generated files beyond the controller and model C (``generated``: the generation of the
        export's parameter file, None: the shipped generated/)."""

    def parts(self, ctx: ExportContext, config: ExportConfig,
              designed: Designed) -> tuple[ExportContext, dict[str, bytes]]:
        """The context with the mode's parts the gated example needs, and the files they render."""

    def gate(self, work: Path, ctx: ExportContext, config: ExportConfig, designed: Designed) -> GateOutcome:
        """Run the gate in ``work`` (which holds every file rendered so far)."""

    def evidence(self, ctx: ExportContext, config: ExportConfig, designed: Designed
                 ) -> tuple[ExportContext, tuple[BuildAddition, ...], dict[str, bytes]]:
        """After the gate: the context with the mode's README evidence, its build additions beyond the parts'
        own, and the files they render."""

    def marker(self, config: ExportConfig, designed: Designed) -> dict[str, Any]:
        """The mode's own keys of enuvo_export.json."""


def _paper(designed: Designed) -> PaperPlan:
    assert isinstance(designed.plan, PaperPlan), designed.plan
    return designed.plan


def _lqg(designed: Designed) -> LqgPlan:
    assert isinstance(designed.plan, LqgPlan), designed.plan
    return designed.plan


def resolve_mode(mode: str | None, gains: str) -> str:
    """The mode of an export: ``mode``, or by default lqg for designed gains and lq_est for the file's (the
    file's LQ gains)."""
    if mode is not None:
        return mode
    return DEFAULT_MODE if gains == "design" else "lq_est"


class PaperMode:
    """The paper-structure modes (lq_est, bs_est, bs_sf): the generated controller of derive's mode ``name``, its
    gains designed by enuvo-gen design (lq_est only) or as written in the parameter file; the nominal 10 s gate,
    then the 10-minute conditions of the declared hardware."""

    main_template = "export/main.c.jinja"

    def __init__(self, name: str) -> None:
        self.name = name

    def check(self, request: ExportRequest) -> None:
        _check_coulomb(request)
        if request.integral:
            raise UsageError(f"--integral: integral action is designed for --mode lqg only (mode {self.name} is "
                             f"the paper's structure)")
        if request.cautious or request.box:
            raise UsageError(f"--{'cautious' if request.cautious else 'box'}: the cautious controller is designed "
                             f"for --mode lqg only (mode {self.name} is the paper's structure)")
        if request.driver is not None:
            raise UsageError(f"--driver {request.driver}: the driver is chosen for --mode lqg only (the paper's "
                             f"modes output the current)")
        if request.gains == "design" and self.name != "lq_est":
            raise UsageError(f"--mode {self.name}: enuvo-gen design designs lqg and lq_est only (backstepping "
                             f"is not designed, see docs/design.md); use --gains file for the paper's gains")

    def config(self, request: ExportRequest, params: Parameters) -> ExportConfig:
        return ExportConfig(precision=request.precision, rate=DEFAULT_RATE if request.rate is None else float(request.rate),
                            mode=self.name, saturation=None if request.saturation is None else float(request.saturation),
                            params_path=request.params_path, gains=request.gains,
                            allow_unstable=bool(request.allow_unstable))

    def design(self, config: ExportConfig, params: Parameters) -> Designed:
        """The file's gains (the shipped C without --params), or enuvo-gen design's at the rate: its parameters
        are built in memory from the loaded ones (never written and re-read)."""
        limit = DesignLimits().u_max if config.saturation is None else config.saturation
        if config.gains != "design":
            return Designed(params, params if config.params_path is not None else None, None, PaperPlan(None, limit))
        try:
            d = design(config.params_path, rate=config.rate, params=params)
        except UnstableError as exc:
            # export-c has no --u-max: name the two commands that give a slower design to export.
            flag = f" --params {config.params_path}" if config.params_path else ""
            raise UnstableError(
                f"not exported: {exc.finding}; export at a higher --rate, or design a slower loop "
                f"with `enuvo-gen design{flag} --rate {config.rate:g} --u-max A --out design.toml` (A below the "
                f"default {DEFAULT_CURRENT_LIMIT:g}) and export it with `--params design.toml --gains file`") from None
        text = design_toml(d)
        designed = designed_parameters(d, text)
        limit = d.limits.u_max if config.saturation is None else config.saturation
        return Designed(designed, designed, text, PaperPlan(design_json(d), limit))

    def measured_names(self) -> Mapping[str, str]:
        return C_NAMES

    def readme(self, controller: ControllerPart, config: ExportConfig) -> tuple[str, str, str, bool]:
        sizes = packaged_conventions().sizes
        ram = (f"`sizeof({C_NAMES['state_t']})` and `sizeof({C_NAMES['config_t']})` hold the whole RAM need\n"
               f"({sizes['controller_state']} + 1 and {sizes['gains']} + 1 reals).")
        timing_note = ("The figures were taken with the paper's parameters at 1 kHz; other parameter values change\n"
                       "constants, not the code's structure.")
        return f"`{controller.mode_enum}`", ram, timing_note, config.gains == "design"

    def sources(self, config: ExportConfig, designed: Designed,
                generated: dict[str, bytes] | None) -> dict[str, bytes]:
        return {}

    def parts(self, ctx: ExportContext, config: ExportConfig,
              designed: Designed) -> tuple[ExportContext, dict[str, bytes]]:
        return ctx, {}

    def gate(self, work: Path, ctx: ExportContext, config: ExportConfig, designed: Designed) -> GateOutcome:
        """The nominal gate (export/gate.gate); when it passes, the 10-minute conditions of the declared hardware
        (export/gate.hardware_gate, issue 15)."""
        result = gate(work, config, designed.params)
        hardware = hardware_gate(work, ctx, config, params=designed.params) if result.passed else None
        hardware_table = None if hardware is None else HardwareTable(
            hardware.how if hardware.passed else None, None if hardware.passed else hardware.failure,
            gate_table_rows(hardware.rows))
        part = GatePart(how=result.how, lqg_proof=None, nominal_hardware=hardware_table,
                        failure=None if result.passed else result.failure, memory=None, floor=None)
        if not result.passed:       # written anyway with --allow-unstable: stderr says what was not proved
            return GateOutcome(part, False, refusal(config, result), (
                f"{_WARNING} --allow-unstable: exported although mode {config.mode} at {config.rate:g} Hz "
                f"{result.failure} on the nominal plant: not proved to balance",))
        if hardware is not None and not hardware.passed:
            return GateOutcome(part, False, hardware.refusal, (
                f"{_WARNING} --allow-unstable: exported although {hardware.failure}: not proved under the "
                f"declared hardware",))
        return GateOutcome(part, True, "", ())

    def evidence(self, ctx: ExportContext, config: ExportConfig, designed: Designed
                 ) -> tuple[ExportContext, tuple[BuildAddition, ...], dict[str, bytes]]:
        """The README's gains part: where they come from, their rows, the Python simulator's evidence."""
        plan = _paper(designed)
        figures, gain_rows = evidence(config.mode, config.rate, designed.params, plan.u_limit)
        additions = () if designed.text is None else (BuildAddition(files=(ExportFile("design.toml", (
            "the designed gains (enuvo-gen design; a parameter file: `--params design.toml --gains file` exports them "
            "again)")),)),)
        return replace(ctx, gains=paper_gains(ctx, plan.info, gain_rows, figures, config)), additions, {}

    def marker(self, config: ExportConfig, designed: Designed) -> dict[str, Any]:
        return {"saturation_a": config.saturation, "substeps": SUBSTEPS, "duration_s": DURATION_S,
                "theta0_deg": THETA0_DEG}


class LqgMode:
    """The hardware-aware lqg (beyond the paper): designed for the declared [hardware] (--rate, --saturation and
    --driver override it), its own C law and example, every 10-minute condition proved in the exported C, the
    supervisor and the integration example."""

    main_template = "export/main_lqg.c.jinja"
    name = "lqg"

    def check(self, request: ExportRequest) -> None:
        if request.gains != "design":
            raise UsageError("--mode lqg is designed for the declared hardware: use --gains design (the default)")
        if request.box and not request.cautious:
            raise UsageError(f"--box {request.box[0]}: declares the uncertainty box of --cautious; add --cautious")
        _check_coulomb(request)
        if request.cautious and request.integral:
            raise UsageError("--cautious: the cautious law has no integral action yet; drop --integral (export the "
                             "cautious law first, identify, then export --integral from the identified file)")
        if request.cautious:
            request_box(request.box)        # each --box item checked before any design

    def config(self, request: ExportRequest, params: Parameters) -> ExportConfig:
        hw = params.hardware
        return ExportConfig(precision=request.precision, rate=hw.rate if request.rate is None else float(request.rate),
                            mode="lqg",
                            saturation=hw.current_limit if request.saturation is None else float(request.saturation),
                            params_path=request.params_path, gains="design",
                            allow_unstable=bool(request.allow_unstable), driver=request.driver,
                            integral=bool(request.integral), cautious=bool(request.cautious), box=tuple(request.box),
                            coulomb=float(request.coulomb))

    def design(self, config: ExportConfig, params: Parameters) -> Designed:
        hw = params.hardware.override(rate=config.rate, current_limit=config.saturation, driver=config.driver)
        model = load_model()
        p = params.plant_vector()
        if config.integral and hw.voltage:        # refused before any design
            raise UsageError("--integral: integral action is designed for the current driver only (the "
                             "voltage-mode law is not augmented yet); drop --integral or use --driver current")
        if config.cautious and hw.voltage:        # refused before any design
            raise UsageError("--cautious: the cautious law is designed for the current driver only (its corners' "
                             "gate simulates a current driver); drop --cautious or use --driver current")
        d = cautious_design(model, p, hw, request_box(config.box)) if config.cautious else design_lqg(model, p, hw)
        if config.integral:
            d = coulomb_design(integral_design(model, p, d), config.coulomb)
        return Designed(params, params if config.params_path is not None else None,
                        lqg_toml(params, d, regenerate_command(config)), LqgPlan(d, hw, model, p))

    def measured_names(self) -> Mapping[str, str]:
        return lqg_measured_names()

    def readme(self, controller: ControllerPart, config: ExportConfig) -> tuple[str, str, str, bool]:
        # the law of enuvo_lqg.c: no enum of the paper controller; its RAM: see parts(). It is designed at the
        # rate too, but the README's sample-time section speaks of the paper controller (enuvo_controller.c)
        timing_note = ("The figures were taken with the default `[hardware]` at 1 kHz (gyro, one sample of delay); "
                       "another delay\nor sensor set changes the law's size, other values only its constants.")
        if config.integral:     # the timing table (data/step_timing.json) holds the default law's step only
            timing_note += ("\n`--integral` adds one state to the law (the integral of the encoder's angle): "
                            "the figures above are\nthe default law's, not measured with it.")
        if config.coulomb:
            timing_note += (" `--coulomb` adds the friction compensation's speed estimate and one\n"
                            "tanh per step (enuvo-gen's docs/export.md gives its measured Cortex-M4F cost).")
        return f"`{self.measured_names()['step']}`, beyond the paper", "", timing_note, False

    def sources(self, config: ExportConfig, designed: Designed,
                generated: dict[str, bytes] | None) -> dict[str, bytes]:
        """A voltage-mode driver's generated motor conversions ({} for a current-mode one)."""
        plan = _lqg(designed)
        return motor_sources(plan.hardware, config.precision, regenerate_command(config), generated)

    def parts(self, ctx: ExportContext, config: ExportConfig,
              designed: Designed) -> tuple[ExportContext, dict[str, bytes]]:
        """The lqg part (the law's C records, the README's design figures) and the law's C."""
        plan = _lqg(designed)
        lqg = lqg_part(plan.law, plan.hardware, plan.model, plan.p, config)
        ram = (f"`sizeof({lqg.law.state_t})` holds the whole RAM need of the law ({lqg.law.n_state} + 1 reals and a "
               f"magic word).")
        ctx = replace(ctx, lqg=lqg, readme=replace(ctx.readme, ram=ram))
        return ctx, {name: render_export(template, ctx).encode("utf-8")
                     for name, template in ((LQG_FILES[0], "export/lqg.c.jinja"), (LQG_FILES[1], "export/lqg.h.jinja"))}

    def gate(self, work: Path, ctx: ExportContext, config: ExportConfig, designed: Designed) -> GateOutcome:
        """Every 10-minute condition in the exported C example (the Python simulator without a C compiler)."""
        plan = _lqg(designed)
        hw = plan.hardware
        if has_c_compiler():
            how = f"the exported {config.precision} C example, host cc"
            rows = c_gate(work, gate_sources(hw, C_NAMES["model_c"]), hw.rate)
        else:
            how = "enuvo-gen's Python simulator (double; no C compiler found)"
            rows = python_gate(plan.model, plan.law, plan.p)
        bad: "GateRow | FloorRow | HuntRow | None" = next((r for r in rows if not r.passed), None)
        if bad is None and config.cautious:     # --cautious: every corner of the box (export/cautious.py)
            return self._box_gate(how, rows, config, plan)
        floor = None
        if bad is None and config.integral:     # --integral: the real floor's conditions too (design/floor_gate.py)
            floor_rows, floor, hunts = _floor_gate(work, ctx, config, plan)
            judged: "list[FloorRow | HuntRow]" = [*floor_rows, *(hunts if config.coulomb else [])]
            bad = next((r for r in judged if not r.passed), None)
        if bad is None:
            return GateOutcome(GatePart(how=how, lqg_proof=gate_table_rows(rows), nominal_hardware=None, failure=None,
                                        memory=None, floor=floor), True, "", ())
        failure = (f"{bad.name}: {bad.verdict}" if bad.converged else
                   f"{bad.name}: the verdict changes with a halved plant substep")
        return GateOutcome(
            GatePart(how=how, lqg_proof=None, nominal_hardware=None, failure=failure, memory=None, floor=None), False,
            f"not exported: mode lqg at {hw.rate:g} Hz ({config.precision}) fails the 10-minute condition "
            f"'{failure}'; {refusal_hint(hw, config.params_path)}",
            (f"{_WARNING} exported although the gate failed ({failure}): --allow-unstable",))

    def _box_gate(self, how: str, rows: "list[GateRow]", config: ExportConfig, plan: LqgPlan) -> GateOutcome:
        """A cautious export whose nominal conditions held: every corner of its box (export/cautious.py); the
        README gets the corners' table and what the cautious law gives up."""
        box = request_box(config.box)
        result = box_gate(plan.model, plan.law, plan.p, box, config.allow_unstable)
        table = box_table(plan.model, plan.law, plan.p, result)
        if result.passed:
            return GateOutcome(GatePart(how=how, lqg_proof=gate_table_rows(rows), nominal_hardware=None, failure=None,
                                        memory=None, floor=None, box=table), True, "", ())
        hw = plan.hardware
        return GateOutcome(
            GatePart(how=how, lqg_proof=gate_table_rows(rows), nominal_hardware=None, failure=None, memory=None,
                     floor=None, box=table), False,
            f"not exported: mode lqg --cautious at {hw.rate:g} Hz ({config.precision}) fails at {result.failure}; "
            f"declare a narrower --box, a larger current limit (--saturation) or pass --allow-unstable",
            (f"{_WARNING} exported although the box's gate failed ({result.failure}): --allow-unstable",))

    def evidence(self, ctx: ExportContext, config: ExportConfig, designed: Designed
                 ) -> tuple[ExportContext, tuple[BuildAddition, ...], dict[str, bytes]]:
        """The supervisor around the lqg step (issue 16) and the integration example, with their files."""
        plan = _lqg(designed)
        supervisor, supervisor_files = add_supervisor(ctx, plan.model, plan.p, plan.law, config.precision)
        ctx = replace(ctx, supervisor=supervisor)
        integration, integration_files = add_integration(ctx, config.rate, config.precision)
        return replace(ctx, integration=integration), (), {**supervisor_files, **integration_files}

    def marker(self, config: ExportConfig, designed: Designed) -> dict[str, Any]:
        plan = _lqg(designed)
        # --integral adds its key (a default export's marker is unchanged)
        return {"saturation_a": plan.hardware.current_limit, "hardware": plan.hardware.as_dict(),
                "duration_s": DURATION_S, "gate_duration_s": GATE_DURATION_S,
                **({"integral": True} if config.integral else {}),
                **({"coulomb_a": config.coulomb} if config.coulomb else {}),
                **({"cautious": True, "box": request_box(config.box).as_list()} if config.cautious else {})}


def _floor_gate(work: Path, ctx: ExportContext, config: ExportConfig,
                plan: LqgPlan) -> tuple[list[FloorRow], FloorTable, list[HuntRow]]:
    """The real floor's conditions and the hunting of an ``--integral`` law (with ``--coulomb``: its gated Coulomb
    rows at 0, 1x, 2x the declared friction): in the exported C against the generated real-floor plant's C
    (export/floor_harness.py) with a C compiler, else in the Python floor loop."""
    hw = plan.hardware
    loop = None
    how = PYTHON_FLOOR_HOW
    if has_c_compiler():
        loop = CFloorLoop(work, ctx, LQG_FILES[0], plan.model.config["plant_parameter_names"], hw.rate)
        how = c_floor_how(config.precision)
    rows = floor_gate(plan.model, plan.p, plan.law.law, hw, loop)
    hunts = hunting(plan.model, plan.p, plan.law.law, hw, loop, config.coulomb or None)
    return rows, floor_table(rows, hunts, how, config.coulomb), hunts


def _check_coulomb(request: ExportRequest) -> None:
    """``--coulomb AMPS`` in range (design/friction.py), and only with lqg's ``--integral`` (UsageError, exit 2)."""
    if request.coulomb == 0.0:
        return
    check_coulomb(request.coulomb)
    if not request.integral or request.mode != "lqg":
        raise UsageError(f"--coulomb {request.coulomb:g}: Coulomb friction compensation is designed for the lqg law "
                         f"with integral action; add --integral (mode lqg, current driver)")


#: mode -> its strategy: derive's paper modes, then lqg.
MODES: dict[str, ExportMode] = {**{name: PaperMode(name) for name in packaged_conventions().modes}, "lqg": LqgMode()}
