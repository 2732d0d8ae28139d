"""The README parts of the paper-structure modes (lq_est, bs_est, bs_sf): gains, evidence, the refusal line."""
import functools
from typing import Any, Sequence

from ..conventions import packaged_conventions
from ..params import Parameters
from ..design.verdict import SUBSTEPS, summary
from .config import ExportConfig
from .context import ControllerPart, DesignText, EvidenceTable, ExportContext, PaperGainsPart
from .gate import GateResult, python_controller

__all__ = ["evidence", "paper_gains", "refusal"]


@functools.lru_cache(maxsize=16)
def evidence(mode: str, rate: float, params: Parameters, u_limit: float | None) -> Any:
    """design.verdict.summary of what is exported (Python sampled-data simulator, converged in the substep) and
    the README's gain rows; memoised per process for the same controller, rate and limit (it does not depend
    on the precision; the loaded parameters hash by content)."""
    model, spec = python_controller(mode, params)
    used = model.conventions.gains_used[mode]          # README table: the gains the law reads
    parameters = model.conventions.parameter_table
    described = {row.key: (row.unit, row.meaning) for row in parameters.controller}
    # K_1..K_4: the entries of the lq row, whose unit lists one unit per entry of z
    lq_units = [u.strip() for u in parameters.lq.unit.split(",")]
    described.update({f"{parameters.lq.key}_{j}": (unit, f"entry {j} of {parameters.lq.meaning}")
                      for j, unit in enumerate(lq_units, start=1)})
    rows = [(name, repr(value), *described[name]) for name, value in zip(model.gain_names, spec.gains) if name in used]
    return summary(model, spec, rate, u_limit), rows


def refusal(config: ExportConfig, result: GateResult) -> str:
    """The one line export-c prints when the gate fails: what failed, where, and the design command to run."""
    params = f" --params {config.params_path}" if config.params_path else ""
    if config.gains == "design":
        fix = (f"inspect the design with `enuvo-gen design{params} --rate {config.rate:g} --json` and try a smaller "
               f"--u-max or a higher --rate (then export with --params FILE --gains file)")
    else:
        fix = (f"run `enuvo-gen design{params} --rate {config.rate:g} --out design.toml` and export it with "
               f"`--params design.toml --gains file --mode lq_est`")
    return (f"not exported: mode {config.mode} at {config.rate:g} Hz ({config.precision}, gains {config.gains}) "
            f"{result.failure} on the nominal plant; {fix}, or pass --allow-unstable")


def paper_gains(ctx: ExportContext, design_info: dict[str, Any] | None, rows: Sequence[tuple[str, str, str, str]],
                figures: dict[str, Any], config: ExportConfig) -> PaperGainsPart:
    """The README's gains part of a paper-structure mode: where the gains come from, their rows, what the law
    measures (derive's Mode record) and the Python simulator's evidence rows (``figures``: :func:`evidence`'s
    summary)."""
    c = ctx.controller
    design_text = None if design_info is None else DesignText(
        f"{design_info['limits']['theta_max_deg']:g}", f"{design_info['limits']['phi_max_rad']:.4g}",
        f"{design_info['limits']['phi_d_max_rad_s']:g}", f"{design_info['limits']['u_max_a']:g}",
        f"{design_info['estimator_bandwidth_rad_s']:.4g}", f"{design_info['loop_spectral_radius']:.6f}")
    from_file = None if design_info is not None else (
        f"The gains written in the parameter file ({c.params_text})"
        + (": the paper's Section 6 gains\n(a paper variant, not designed for this rate)" if config.params_path is None
           else "") + ".")
    if packaged_conventions().mode(config.mode).reads_measured_rates:
        measurements = (f"`{c.mode}` reads theta, phi and both rates (a gyro gives theta', an encoder gives phi;\n"
                        f"phi' must be differentiated or measured).")
    else:
        measurements = (f"`{c.mode}` reads theta and phi only (an encoder gives phi; theta from\nthe tilt sensor's "
                        f"fusion); it estimates both rates with the differentiator (14)-(15). A gyro's theta' is not "
                        f"used.")
    return PaperGainsPart(design=design_text, from_file=from_file, rows=tuple(rows),
                          measurements=measurements, evidence=_evidence_table(c, figures))


def _evidence_table(c: ControllerPart, e: dict[str, Any]) -> EvidenceTable:
    """The README's rows of design.verdict.summary (each result as the sentence it reads)."""
    balanced = "yes" if e["balanced_from_5deg"] else "no"
    if e["fell_at_s"] is not None:
        balanced += f" (falls at t = {e['fell_at_s']:.3f} s)"
    settling = "never" if e["settling_time_5deg_s"] is None else f"{e['settling_time_5deg_s']:.3f} s"
    roa = f"every start up to {e['roa_deg']:g} deg" if e["roa_deg"] > 0 else "none (not even 1 deg)"
    saturated = f"{e['roa_saturated_deg']:g} deg" if e["roa_saturated_deg"] > 0 else "none"
    rows = (("balanced from 5 deg", balanced),
            (f"settling time from 5 deg (theta stays within +-{c.settle_band_deg} deg, as `enuvo-gen simulate` "
             f"reports it)", settling),
            ("peak current from 5 deg, no saturation", f"{e['peak_current_5deg_a']:.3g} A"),
            (f"region of attraction at {c.rate} Hz, no saturation", roa),
            (f"largest start recovered with the current clamped at ±{e['u_limit_a']:g} A", saturated),
            ("±20 % in m, l and J_p (all 8 combinations), from 5 deg",
             f"{e['robust_balanced']} of {e['robust_total']} balance"))
    return EvidenceTable(f"{SUBSTEPS} and {2 * SUBSTEPS}", rows)
