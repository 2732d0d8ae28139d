"""The `params` command: print a commented parameter-file template, or check and list a parameter file."""
import argparse
import tomllib
from pathlib import Path
from collections.abc import Mapping, Sequence
from typing import Any

from .params import GAIN_KEYS, GAIN_SETS, K_UNIT, PLANT_KEYS, default_parameter_file, load_parameters

__all__ = ["parameter_template", "run_params"]

_RULES = {"positive": "> 0", "nonnegative": ">= 0"}
_SECTION_NOTES = {
    "plant": "Plant (Section 2 symbols). theta: body angle from the vertical; phi: wheel angle relative to the body.",
    "controller.state_feedback": "Gains of the state-feedback backstepping controller (Section 6, fig3).",
    "controller.output_feedback": "Gains of the controllers with the differentiator as velocity estimator "
                                  "(Section 6, fig4-fig6).",
}


def _number(value: float) -> str:
    """TOML text of a float that reads back as the same float."""
    text = repr(float(value))
    return text if any(ch in text for ch in ".einf") else text + ".0"


def _string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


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
    """A parameter file with the paper's values; every entry commented with its unit, rule and source.

    Loading it with :func:`enuvo_gen.params.load_parameters` gives exactly the paper's values (tested).
    """
    path = default_parameter_file()
    params = load_parameters(path)
    sources = _sources(path)
    lines = [
        "# enuvo-gen parameter file. Template with the paper's values (enuvo-gen params --template).",
        "# Edit the values for your robot; keep every key. Each entry is { value = number, unit = \"...\" }:",
        "# the unit must stay the SI unit shown (enuvo-gen checks it); a plain number (m = 0.5) works too.",
        "# The comment after an entry gives the allowed range and where the paper's value comes from.",
        "# Check the file with: enuvo-gen params --params FILE",
        "",
    ]

    def section(name: str, keys: Sequence[tuple[str, str, str]], values: Mapping[str, float]) -> None:
        lines.append(f"# {_SECTION_NOTES[name]}")
        lines.append(f"[{name}]")
        width = max(len(k) for k, _, _ in keys)
        for key, unit, rule in keys:
            entry = f"{key:<{width}} = {{ value = {_number(values[key])}, unit = {_string(unit)} }}"
            source = sources.get(f"{name}.{key}", "")
            lines.append(f"{entry:<58} # [{unit}] {_RULES[rule]}" + (f"; source: {source}" if source else ""))
        lines.append("")

    section("plant", PLANT_KEYS, params.plant)
    for gain_set in GAIN_SETS:
        section(f"controller.{gain_set}", GAIN_KEYS, params.gains[gain_set])
    lines.append("# LQ baseline (Section 6.3): u = K z with z = (theta, phi, theta', phi') "
                 "[A/rad, A/rad, A s/rad, A s/rad].")
    lines.append("# The paper prints neither order nor sign; this is the one under which its K stabilises.")
    lines.append("[lq]")
    source = sources.get("lq.K", "")
    lines.append(f"K = [{', '.join(_number(v) for v in params.K)}]" + (f"   # source: {source}" if source else ""))
    lines += [""] + _hardware_section(params.hardware, sources)
    return "\n".join(lines) + "\n"


def _hardware_section(hardware: Any, sources: Mapping[str, str]) -> list[str]:
    """The [hardware] table of the template (design/hardware.py: units, ranges, the stated assumptions)."""
    from .design.hardware import HARDWARE_KEYS

    lines = ["# The robot's hardware (beyond the paper): control rate, driver limit, sensors, delay. The defaults",
             "# are stated assumptions for the paper's robot. phi is the wheel angle relative to the body: a",
             "# motor-side encoder of N_m counts per motor turn gives encoder_counts = N_m * i (the gear ratio).",
             "[hardware]"]
    width = max(len(k.key) for k in HARDWARE_KEYS)
    for spec in HARDWARE_KEYS:
        value = getattr(hardware, spec.key)
        text = ("true" if value else "false") if spec.kind == "boolean" else (
            str(int(value)) if spec.kind == "integer" else _number(value))
        rule = "true or false" if spec.kind == "boolean" else (
            f"{'whole number ' if spec.kind == 'integer' else ''}in [{spec.low:g}, {spec.high:g}]")
        entry = f"{spec.key:<{width}} = {{ value = {text}, unit = {_string(spec.unit)} }}"
        source = sources.get(f"hardware.{spec.key}", spec.assumption)
        lines.append(f"{entry:<58} # [{spec.unit}] {rule}; source: {source}")
    return lines


def run_params(args: argparse.Namespace) -> int:
    """``params --template``: print the template; otherwise check ``--params`` and list its values."""
    if args.template:
        print(parameter_template(), end="")
        return 0
    params = load_parameters(args.params)
    # The same derived-number checks every other command makes (on the shipped model's CasADi functions):
    # "valid" here means generate, simulate, design and export-c accept the file too.
    from .params import check_derived, check_float_build
    from .sim.loader import load_model

    functions = load_model().derived_functions()
    check_derived(params, functions)
    check_float_build(params, functions)
    units = {key: unit for key, unit, _ in PLANT_KEYS}
    units.update({key: unit for key, unit, _ in GAIN_KEYS})
    print(f"{params.path}: valid (sha256 {params.sha256[:16]})")
    from .design.hardware import HARDWARE_KEYS

    rows = [(f"plant.{key}", f"{value:.6g}", units[key]) for key, value in params.plant.items()]
    rows += [(f"controller.{gain_set}.{key}", f"{value:.6g}", units[key])
             for gain_set, gains in params.gains.items() for key, value in gains.items()]
    rows += [(f"hardware.{spec.key}", str(getattr(params.hardware, spec.key)), spec.unit) for spec in HARDWARE_KEYS]
    widths = [max(len(row[j]) for row in rows) for j in range(2)]   # aligned over the scalar rows
    rows.append(("lq.K", f"[{', '.join(f'{v:g}' for v in params.K)}]", f"({K_UNIT})"))
    for name, value, unit in rows:
        print(f"  {name:<{widths[0]}}  {value:<{widths[1]}}  {unit}")
    return 0
