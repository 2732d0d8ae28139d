"""certify's report folder: certify.json, certify.md and certify.png, written atomically as one folder.

The folder is replaced whole (``atomic.replace_folder``, with its marker ``enuvo_certify.json`` listing the files),
so an interrupted run leaves the previous report or none, never half of one. Nothing in it depends on the number of
workers or the machine: the timing is printed, not written.
"""
import io
import json
import math
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .. import __version__
from ..io import atomic
from .runner import SampleResult, outcome_of
from .sampling import ParameterSpread
from .stats import Summary

__all__ = ["MARKER", "WHAT", "check_out", "JSON_FILE", "MARKDOWN_FILE", "PNG_FILE", "document", "markdown", "plot_png", "write_report"]

MARKER = "enuvo_certify.json"
#: What the folder is, in the one line that refuses another folder.
WHAT = "an enuvo-gen certify report"
JSON_FILE = "certify.json"
MARKDOWN_FILE = "certify.md"
PNG_FILE = "certify.png"


def _pct(x: float) -> str:
    return f"{100.0 * x:.1f} %"


def document(summary: Summary, results: Sequence[SampleResult], spreads: Sequence[ParameterSpread],
             settings: dict[str, Any], rerun: dict[int, str]) -> dict[str, Any]:
    """The JSON document: the settings, the summary, every sample (its factors and outcome per condition)."""
    names = [s.name for s in spreads]
    return {
        "generator": "enuvo-gen", "version": __version__, "settings": settings,
        "spread": [{"name": s.name, "distribution": s.distribution, "low": s.low, "high": s.high, "sd": s.sd,
                    "source": s.source} for s in spreads],
        "samples": summary.n, "held": summary.held, "fraction_held": summary.fraction,
        "lower_bound_95": summary.lower, "upper_bound_95": summary.upper,
        "conditions": [{"name": c.name, "held": c.held, "failed": c.failed, "unconverged": c.unconverged,
                        "fraction_held": c.fraction, "lower_bound_95": c.lower} for c in summary.conditions],
        "influence": [{"name": i.name, "score": i.score, "fails_at": i.side} for i in summary.influences],
        "worst": [{"index": k, "rerun": rerun[k]} for k in summary.worst],
        "results": [{"index": r.index, "held": r.held, "factors": dict(zip(names, r.factors)),
                     "outcomes": [outcome_of(row) for row in r.rows],
                     "verdicts": [row.verdict for row in r.rows],
                     "max_theta_deg": [row.max_theta_deg for row in r.rows]} for r in sorted(results, key=lambda r: r.index)],
    }


def _influence_lines(summary: Summary) -> list[str]:
    """certify.md's influence table: how strongly each parameter separates the failures from the holds."""
    if not summary.influences:
        return ["Not defined: " + ("every sample held." if summary.held == summary.n else "no sample held.")]
    failed = summary.n - summary.held
    rough = " With so few failures the ranking is rough: the extremes of a few samples." if failed < 10 else ""
    return ([f"Rank statistic |2A - 1| over {failed} failing and {summary.held} held samples (0: no dependence, "
             f"1: the parameter alone separates failures from holds; docs/certify.md).{rough}", "",
             "| parameter | influence | fails at |", "|---|---|---|"]
            + [f"| {i.name} | {i.score:.2f} | {i.side} values |" for i in summary.influences])


def _worst_lines(summary: Summary, by_index: dict[int, SampleResult], spreads: Sequence[ParameterSpread],
                 rerun: dict[int, str]) -> list[str]:
    """certify.md's worst samples: the conditions each did not hold, its factors and the command that reruns it."""
    if not summary.worst:
        return ["None: every sample held."]
    names = [s.name for s in spreads]
    lines = []
    for k in summary.worst:
        r = by_index[k]
        missed = [row.name + f" ({row.verdict if row.converged else 'unconverged'})" for row in r.rows
                  if not row.passed]
        varied = ", ".join(f"{n} x{f:.3f}" for n, f, s in zip(names, r.factors, spreads) if s.varied)
        shown = "; ".join(missed[:3]) + ("; ..." if len(missed) > 3 else "")
        lines += [f"- sample {k}: {len(missed)} of {len(r.rows)} conditions not held ({shown}). Factors: {varied}.",
                  f"  Rerun alone: `{rerun[k]}`"]
    return lines


def markdown(summary: Summary, results: Sequence[SampleResult], spreads: Sequence[ParameterSpread],
             settings: dict[str, Any], rerun: dict[int, str]) -> str:
    """certify.md: the answer first, then per condition, the influences, the worst samples and the spread."""
    by_index = {r.index: r for r in results}
    lines = [f"# enuvo-gen certify: {settings['controller']}", "",
             f"**{summary.held} of {summary.n} sampled robots held every condition ({_pct(summary.fraction)}); "
             f"with 95 % confidence (two-sided Clopper-Pearson) the fraction is at least {_pct(summary.lower)}.**",
             "", f"Each robot ran the export gate's {len(summary.conditions)} conditions of {settings['duration_s']:g} s "
                 f"in the exported C (seed {settings['seed']}); a verdict counts only when the first "
                 f"{settings['convergence_s']:g} s give the same verdict at 1x and 2x plant substeps "
                 f"(unconverged runs count as not held).", "",
             "| condition | held | failed | unconverged | fraction held | 95 % lower bound |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {c.name} | {c.held} | {c.failed} | {c.unconverged} | {_pct(c.fraction)} | {_pct(c.lower)} |"
              for c in summary.conditions]
    lines += ["", "## What the failures depend on", ""] + _influence_lines(summary)
    lines += ["", "## Worst samples", ""] + _worst_lines(summary, by_index, spreads, rerun)
    lines += ["", "## How the robots were drawn", ""] + [f"- {s.describe()}" for s in spreads]
    lines += ["- sensor biases: the condition's sign x U(0, 1) x the declared bounds; noise seed: U[0, 2^32) per "
              "run; pushes and impulse: the gate's", "", f"Plot: `{PNG_FILE}`; every sample: `{JSON_FILE}`.", ""]
    return "\n".join(lines)


def _plot_axes(summary: Summary, spreads: Sequence[ParameterSpread]) -> list[str]:
    """The two parameters the plot shows: the most influential, else the first varied ones, else the first two."""
    names = [s.name for s in spreads]
    axes = [i.name for i in summary.influences[:2]] or [s.name for s in spreads if s.varied][:2]
    while len(axes) < 2:
        axes.append(names[len(axes)])
    return axes


def plot_png(summary: Summary, results: Sequence[SampleResult], spreads: Sequence[ParameterSpread]) -> bytes:
    """The outcome of every sample over the two most influential parameters (the first two varied ones when the
    influence is undefined): held, failed, unconverged markers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [s.name for s in spreads]
    axes = _plot_axes(summary, spreads)
    jx, jy = names.index(axes[0]), names.index(axes[1])
    fig, ax = plt.subplots(figsize=(8, 7))
    styles = {"held": ("o", "tab:green", "held every condition"),
              "failed": ("x", "tab:red", "fell or drifted in some condition"),
              "unconverged": ("^", "tab:orange", "a verdict changed with the halved substep")}
    for outcome, (marker, color, legend) in styles.items():
        pick = [r for r in results if _sample_outcome(r) == outcome]
        if pick:
            ax.scatter([r.factors[jx] for r in pick], [r.factors[jy] for r in pick], marker=marker, color=color,
                       s=36 if marker != "x" else 50, label=f"{legend} ({len(pick)})", alpha=0.8)
    infl = {i.name: i.score for i in summary.influences}

    def label(name: str) -> str:
        return f"{name} / nominal" + (f"  (influence {infl[name]:.2f})" if name in infl else "")

    ax.set_xlabel(label(axes[0]), fontsize=13)
    ax.set_ylabel(label(axes[1]), fontsize=13)
    ax.tick_params(labelsize=11)
    ax.grid(True, alpha=0.3)
    ax.set_title(f"{summary.held}/{summary.n} robots held every condition ({_pct(summary.fraction)}),\n"
                 f"95 % lower bound {_pct(summary.lower)}", fontsize=14)
    ax.legend(fontsize=11, loc="upper center", bbox_to_anchor=(0.5, -0.11), ncol=2, frameon=False)  # off the points
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def _sample_outcome(r: SampleResult) -> str:
    outcomes = [outcome_of(row) for row in r.rows]
    if all(o == "held" for o in outcomes):
        return "held"
    return "failed" if "failed" in outcomes else "unconverged"


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(type(value).__name__)


def _finite(value: Any) -> Any:
    """JSON has no inf or NaN: they are written as strings."""
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value


def check_out(out: Path) -> None:
    """Refuse, before any run, an ``out`` that cannot take the report (a file, a folder that is not an earlier
    report: OutputError, exit 2), after the debris of an interrupted write is cleaned up."""
    out = Path(os.path.abspath(out))
    atomic.clean_debris(out, MARKER)
    atomic.check_folder(out, MARKER, WHAT)


def write_report(out: Path, doc: dict[str, Any], text: str, png: bytes) -> Path:
    """Replace the folder ``out`` with the report, whole or not at all (module doc)."""
    data = (json.dumps(_finite(doc), indent=1, sort_keys=True, default=_json_default) + "\n").encode("utf-8")

    def fill(writer: atomic.FolderWriter) -> None:
        writer.write(JSON_FILE, data)
        writer.write(MARKDOWN_FILE, text.encode("utf-8"))
        writer.write(PNG_FILE, png)
        marker = {"generator": "enuvo-gen", "version": __version__, "what": "enuvo-gen certify report",
                  "files": sorted(writer.names)}
        writer.write(MARKER, (json.dumps(marker, indent=2, sort_keys=True) + "\n").encode("utf-8"))

    return atomic.replace_folder(out, MARKER, fill, WHAT)
