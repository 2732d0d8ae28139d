"""The export's Cortex-M4 integration example (``integration/``) and the examples' one-line verdict header.

Beyond the paper (docs/export.md, "Integration example"). ``templates/export/integration/*.jinja`` render
a SysTick skeleton (``app.c``: reads the sensors through the stubs of ``board.h``, runs the supervisor, handles
every status), and ``board_qemu.c``, stubs that simulate the plant and the declared hardware as the export's
``main.c`` does, so ``make run-integration`` runs the skeleton under ``qemu-system-arm -M mps2-an386``;
``templates/export/verdict.h.jinja`` prints the verdict line (balanced / fell at t / not settled).
"""
import math
from dataclasses import replace
from typing import Any

from ..c_names import c_literal_text, c_name
from ..design.verdict import SETTLE_PHI_D, SETTLE_PHI_DRIFT, SETTLE_THETA_DEG, SETTLE_WINDOW_FRACTION, SETTLE_WINDOW_S
from .context import BuildAddition, ExportContext, ExportFile, IntegrationPart, VerdictPart, render_export

__all__ = ["INTEGRATION_TEMPLATES", "VERDICT_H", "CORE_HZ", "INTEGRATION_DURATION_S", "INTEGRATION_SUBSTEPS",
           "integration_context", "add_integration", "verdict_names", "add_verdict"]

#: The verdict header (host and qemu examples; stdio, not for the firmware).
VERDICT_H = c_name("file", "verdict", "h")
#: template -> file of the integration example.
INTEGRATION_TEMPLATES = {"export/integration/app.c.jinja": "integration/app.c",
                         "export/integration/board.h.jinja": "integration/board.h",
                         "export/integration/board_qemu.c.jinja": "integration/board_qemu.c"}
#: SysTick's core clock on qemu's mps2-an386 [Hz].
CORE_HZ = 25_000_000
#: Length of the qemu run [s] and RK4 substeps per period of its simulated plant (those of the example main.c).
INTEGRATION_DURATION_S = 10.0
INTEGRATION_SUBSTEPS = 2


def integration_context(rate: float, precision: str) -> dict[str, Any] | None:
    """The integration templates' names, the SysTick numbers and the run's length (the fields of
    ``context.IntegrationPart`` but its additions); None when SysTick cannot divide the 25 MHz clock to
    ``rate``."""
    window = max(SETTLE_WINDOW_S, SETTLE_WINDOW_FRACTION * INTEGRATION_DURATION_S)
    counts, gear = c_name("constant", "board", "encoder", "counts"), c_name("constant", "board", "encoder", "gear")
    if not (rate == round(rate) and CORE_HZ % int(round(rate)) == 0):
        return None
    return {"app_c": "app.c", "board_h": "board.h", "board_qemu_c": "board_qemu.c", "board_guard": c_name("guard", "board"), "core_hz_macro": c_name("constant", "board", "core", "hz"),
            "core_hz": str(CORE_HZ), "counts_macro": counts, "gear_macro": gear,
            "board_init": c_name("function", "board", "init"), "board_ticks": c_name("function", "board", "ticks"),
            "board_encoder": c_name("function", "board", "encoder"), "board_imu": c_name("function", "board", "imu"),
            "board_speed": c_name("function", "board", "speed_command"),
            "board_current": c_name("function", "board", "write_current"),
            "board_status": c_name("function", "board", "status"), "board_done": c_name("function", "board", "done"),
            "board_finish": c_name("function", "board", "finish"), "systick_handler": "SysTick_Handler",
            "syst_csr": c_name("constant", "syst", "csr"), "syst_rvr": c_name("constant", "syst", "rvr"),
            "syst_cvr": c_name("constant", "syst", "cvr"), "rate_int": str(int(round(rate))),
            "phi_per_count": f"({c_literal_text(2.0 * math.pi, precision)} / (({precision}){counts} * ({precision}){gear}))",
            "theta_d0_macro": c_name("constant", "integration", "theta", "d0"),
            "n_steps": str(int(round(INTEGRATION_DURATION_S * rate))), "substeps": str(INTEGRATION_SUBSTEPS),
            "window_steps": str(int(round(window * rate))), "window_s": c_literal_text(window, "double"),
            "elf": c_name("file", "integration", "elf"),
            **{f"index_{n}": c_name("index", "lqg", "meas", n) for n in ("theta", "phi", "theta_d")},
            "board_duty": c_name("function", "board", "write_duty"),     # the stub of a voltage-mode driver
            "board_coast": c_name("function", "board", "coast")}         # the driver disabled: no current, no brake


def verdict_names() -> dict[str, str]:
    """The fields of ``verdict.h.jinja``'s part (``context.VerdictPart`` but its additions): the header, its guard, the function and the bands it states."""
    return {"verdict_h": VERDICT_H, "verdict_guard": c_name("guard", "verdict"), "verdict": c_name("function", "verdict"),
            "settle_theta_deg": repr(SETTLE_THETA_DEG), "settle_phi_d": repr(SETTLE_PHI_D),
            "settle_drift": repr(SETTLE_PHI_DRIFT)}


def add_verdict(ctx: ExportContext) -> tuple[VerdictPart, dict[str, bytes]]:
    """The verdict hook: the verdict part (the header's names and the bands it states) and ``enuvo_verdict.h``
    rendered. Every mode's export takes it before the gate builds ``main.c`` (every example includes the header)."""
    part = VerdictPart(**verdict_names(), adds=BuildAddition(files=(ExportFile(
        VERDICT_H, "the examples' one-line verdict (balanced / fell at t / not settled)"),)))
    return part, {VERDICT_H: render_export("export/verdict.h.jinja", replace(ctx, verdict=part)).encode("utf-8")}


def add_integration(ctx: ExportContext, rate: float, precision: str
                    ) -> tuple[IntegrationPart | None, dict[str, bytes]]:
    """The integration hook: the integration part and the example's files rendered (``ctx`` holds the lqg,
    supervisor and verdict parts); None and no file when SysTick cannot divide the 25 MHz clock to ``rate``."""
    if ctx.lqg is None or ctx.verdict is None:
        raise ValueError("add_integration needs the lqg and the verdict parts (add_verdict) in the context")
    fields = integration_context(rate, precision)
    if fields is None:          # SysTick cannot divide the 25 MHz clock to this rate: no example
        return None, {}
    part = IntegrationPart(**fields, adds=BuildAddition(files=tuple(ExportFile(name, _DESCRIPTIONS[name])
                                                                    for name in INTEGRATION_TEMPLATES.values())))
    with_part = replace(ctx, integration=part)
    return part, {name: render_export(template, with_part).encode("utf-8")
                  for template, name in sorted(INTEGRATION_TEMPLATES.items())}


#: The README's line for each file of the integration example.
_DESCRIPTIONS = {
    "integration/app.c": "Cortex-M4 skeleton: SysTick at the designed rate, stubs, supervisor, statuses",
    "integration/board.h": "the board stubs to implement for a robot (encoder, IMU, driver, timer)",
    "integration/board_qemu.c": "the stubs for qemu mps2-an386: they simulate the plant (make run-integration)"}
