"""export-c's hardware gate of the paper-structure modes (lq_est, bs_est, bs_sf): the 10-minute conditions of
the declared hardware, run in the exported C and precision at the export's rate, judged by ``verdict.settled``.

Beyond the paper (docs/export.md, "The gate"). The nominal 10 s gate of ``export.py`` proves an ideal robot;
this one renders ``templates/export/hardware_gate.c.jinja`` (the generated controller and plant C, the same
sensor model and noise as the lqg example: tilt + bias + noise, encoder quantisation, the rates a
state-feedback mode reads from the gyro or a backward difference, the driver's clamp at
``[hardware].current_limit``, ``[hardware].delay`` samples of delay) and runs ``design.lqg.gate_conditions``
in it through ``export_lqg.c_gate`` (cached; the first minute of each repeated at twice the plant substeps).
The base condition "declared hardware" runs first and alone, so that a controller that drifts is refused in
one 10-minute run. Under noise the paper's differentiator (lq_est, bs_est) winds up: its bound estimate
eps_hat' = |xhat - x| integrates the noise (docs/design.md, "Hardware-aware design").
"""
import dataclasses
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

from .c_names import c_literal_text
from .conventions import packaged_conventions
from .codegen.jinja_env import render_template
from .design.lqg import gate_conditions

if TYPE_CHECKING:
    from .design.hardware import Hardware
    from .design.lqg import Condition
    from .export import ExportConfig
    from .export_context import ExportContext
    from .export_lqg import GateRow
    from .params import Parameters

__all__ = ["HARNESS_FILE", "HARNESS_TEMPLATE", "HardwareGate", "hardware_of", "harness_context",
           "render_harness", "run_harness", "hardware_gate", "is_ideal"]

#: The harness file (written into the gate's temporary folder, never into the export) and its template.
HARNESS_FILE = "hardware_gate.c"
HARNESS_TEMPLATE = "export/hardware_gate.c.jinja"


@dataclass(frozen=True)
class HardwareGate:
    """The hardware gate's rows (``export_lqg.GateRow``, in condition order; the run stops after the base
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


def _loaded(config: "ExportConfig", params: "Parameters | None") -> "Parameters":
    """The export's parameters as loaded by export-c (read here only when called on its own)."""
    from .params import load_parameters

    return params if params is not None else load_parameters(config.params_path)


def hardware_of(config: "ExportConfig", params: "Parameters | None" = None) -> "Hardware":
    """The declared ``[hardware]`` of the export's parameters, at the export's rate."""
    return _loaded(config, params).hardware.override(rate=config.rate)


def is_ideal(hw: "Hardware") -> bool:
    """True when the hardware declares ideal sensors (no noise, no bias, no delay): then nothing feeds the
    differentiator's bound estimate but the encoder's (fine or coarse) quantisation."""
    return hw.tilt_noise == 0 and hw.tilt_bias == 0 and hw.delay == 0 and (
        not hw.gyro or (hw.gyro_noise == 0 and hw.gyro_bias == 0))


def harness_context(ctx: "ExportContext", hw: "Hardware", p: Sequence[float]) -> dict[str, Any]:
    """The names the harness template sees: ``ctx`` with its harness part (``export_context.HarnessPart``: the
    declared hardware as for the lqg example, the driver's clamp as a C literal of the export's precision, the
    delay), as ``export_context.template_namespace`` gives them."""
    from .export_context import HarnessPart, template_namespace
    from .export_lqg import delay_line, hardware_context, plant_with_parameters
    from .sim.loader import load_model

    precision = ctx.controller.precision
    harness = HarnessPart(hardware_context(load_model(), p, hw, precision, gate_conditions()[0].duration),
                          u_limit=c_literal_text(hw.current_limit, precision), current_limit=repr(hw.current_limit),
                          delay=hw.delay, delay_line=delay_line(hw.delay),
                          plant_call=plant_with_parameters())
    return template_namespace(dataclasses.replace(ctx, harness=harness))


def render_harness(ctx: "ExportContext", hw: "Hardware", p: Sequence[float]) -> str:
    """The C text of the harness for the export's context."""
    return render_template(HARNESS_TEMPLATE, harness_context(ctx, hw, p))


def run_harness(folder: Path, ctx: "ExportContext", hw: "Hardware", p: Sequence[float], rate: float,
                conditions: "Sequence[Condition]") -> "list[GateRow]":
    """Write the harness into ``folder`` (which holds the export's C) and run ``conditions`` in it."""
    from .export_lqg import c_gate

    (folder / HARNESS_FILE).write_text(render_harness(ctx, hw, p), encoding="utf-8")
    c = ctx.controller.c
    return c_gate(folder, [HARNESS_FILE, c.controller_c, c.model_c], rate, conditions)


def _describe(hw: "Hardware") -> str:
    gyro = f", gyro noise {hw.gyro_noise:g} deg/s, bias {hw.gyro_bias:g} deg/s" if hw.gyro else ", no gyro"
    return (f"tilt noise {hw.tilt_noise:g} deg, bias {hw.tilt_bias:g} deg{gyro}, {hw.encoder_counts} encoder counts, "
            f"delay {hw.delay}, limit {hw.current_limit:g} A")


def hardware_gate(folder: Path, ctx: "ExportContext", config: "ExportConfig",
                  conditions: "Sequence[Condition] | None" = None, params: "Parameters | None" = None) -> HardwareGate:
    """Run the export in ``folder`` under the declared hardware (module doc); the failure line names the
    condition and the reason. No C compiler: not proved (a failure), since the Python simulator does not run
    the paper's controllers under the hardware."""
    params = _loaded(config, params)
    hw = hardware_of(config, params)
    head = f"mode {config.mode} at {config.rate:g} Hz ({config.precision}, gains {config.gains})"
    if not (shutil.which("cc") or shutil.which("gcc")):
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

