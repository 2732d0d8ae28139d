"""The `params` command: print a commented parameter-file template, or check and list a parameter file."""
import argparse
import tomllib
from pathlib import Path

from .hardware import HARDWARE_KEYS
from .params import check_derived, check_float_build, default_parameter_file, load_parameters
from .params_toml import parameter_file_text

__all__ = ["parameter_template", "run_params"]

_SECTION_NOTES = {
    "plant": ["Plant (Section 2 symbols). theta: body angle from the vertical; phi: wheel angle relative to the body."],
    "controller.state_feedback": ["Gains of the state-feedback backstepping controller (Section 6, fig3)."],
    "controller.output_feedback": ["Gains of the controllers with the differentiator as velocity estimator "
                                   "(Section 6, fig4-fig6)."],
    "lq": ["LQ baseline (Section 6.3): u = K z with z = (theta, phi, theta', phi').",
           "The paper prints neither order nor sign; this is the one under which its K stabilises."],
    "hardware": ["The robot's hardware (beyond the paper): control rate, driver, its limit, sensors, delay. The defaults",
                 "are stated assumptions for the paper's robot. phi is the wheel angle relative to the body: a",
                 "motor-side encoder of N_m counts per motor turn gives encoder_counts = N_m * i (the gear ratio).",
                 "driver = \"voltage\": a PWM H-bridge on the supply (the package outputs the duty); resistance, k_e",
                 "and supply_voltage describe its motor and supply and are read in voltage mode only."],
}


def _sources(path: "Path") -> dict[str, str]:
    """{dotted key: source text} of the shipped file (its ``source`` fields)."""
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    out: dict[str, str] = {}
    for name in ("plant", "lq", "hardware"):
        for key, raw in data.get(name, {}).items():
            if isinstance(raw, dict) and "source" in raw:
                out[f"{name}.{key}"] = raw["source"]
    for gain_set, table in data.get("controller", {}).items():
        for key, raw in table.items():
            if isinstance(raw, dict) and "source" in raw:
                out[f"controller.{gain_set}.{key}"] = raw["source"]
    return out


def parameter_template() -> str:
    """A parameter file with the paper's values; every entry with its unit and source, commented with its
    range and meaning (:mod:`enuvo_gen.params_toml`).

    Loading it with :func:`enuvo_gen.params.load_parameters` gives exactly the paper's values (tested).
    """
    path = default_parameter_file()
    sources = _sources(path)
    header = [
        "enuvo-gen parameter file. Template with the paper's values (enuvo-gen params --template).",
        "Edit the values for your robot; keep every key. Each entry is { value = number, unit = \"...\" }:",
        "the unit must stay the SI unit shown (enuvo-gen checks it); a plain number (m = 0.5) works too.",
        "The comment above an entry gives its unit, its allowed range and what it is.",
        "Check the file with: enuvo-gen params --params FILE",
    ]
    # The driver's keys are optional and the shipped file leaves them out (its bytes, and so every generated
    # banner and the default export, stay as they were): their source is the table's stated assumption.
    for spec in HARDWARE_KEYS:
        sources.setdefault(f"hardware.{spec.key}", spec.assumption)
    return parameter_file_text(load_parameters(path), header, lambda key: sources.get(key, ""),
                               notes=_SECTION_NOTES)


def run_params(args: argparse.Namespace) -> int:
    """``params --template``: print the template; otherwise check ``--params`` and list its values."""
    if args.template:
        print(parameter_template(), end="")
        return 0
    params = load_parameters(args.params)
    # The same derived-number checks every other command makes (on the shipped model's CasADi functions):
    # "valid" here means generate, simulate, design and export-c accept the file too.
    from .sim.loader import load_model      # CasADi, NumPy: only a check loads the model (params --template not)

    functions = load_model().derived_functions()
    check_derived(params, functions)
    check_float_build(params, functions)
    units = params.table.units()
    print(f"{params.path}: valid (sha256 {params.sha256[:16]})")
    rows = [(f"plant.{key}", f"{value:.6g}", units[key]) for key, value in params.plant.items()]
    rows += [(f"controller.{gain_set}.{key}", f"{value:.6g}", units[key])
             for gain_set, gains in params.gains.items() for key, value in gains.items()]
    rows += [(f"hardware.{spec.key}", str(getattr(params.hardware, spec.key)), spec.unit) for spec in HARDWARE_KEYS]
    widths = [max(len(row[j]) for row in rows) for j in range(2)]   # aligned over the scalar rows
    rows.append(("lq.K", f"[{', '.join(f'{v:g}' for v in params.K)}]", f"({params.table.lq.unit})"))
    for name, value, unit in rows:
        print(f"  {name:<{widths[0]}}  {value:<{widths[1]}}  {unit}")
    return 0
