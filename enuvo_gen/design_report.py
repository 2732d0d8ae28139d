"""The evidence of docs/design.md: paper vs designed gains per mode at a rate (table), the figure, the bs search.

Run ``python -m enuvo_gen.design_report [--plot docs/design.png] [--search]`` from the checkout; it prints the
Markdown table (and, with ``--search``, the backstepping gain search) that docs/design.md quotes. It sits above
the export (its ``--hardware`` table runs the export's gate on two exports), so it is no module of design/.
"""
import argparse
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from .design.lqg import gate_conditions
from .design.lqr import Design, design, design_controller, loop_matrix, spectral_radius
from .design.verdict import SUBSTEPS, _simulator, summary
from .export.config import SOURCE_FILES, ExportConfig
from .export.gate import run_harness
from .export.pipeline import export_c, export_context
from .hardware import DEFAULT_CURRENT_LIMIT, DEFAULT_RATE, Hardware
from .params import load_parameters
from .sim.controllers import ControllerSpec, paper_controller
from .sim.loader import EmittedModel, load_model
from .sim.scenarios import initial_state

__all__ = ["controllers", "comparison_rows", "markdown_table", "plot_design", "backstepping_search",
           "lq_est_under_hardware", "hardware_table", "main"]


def controllers(model: EmittedModel, rate: float = DEFAULT_RATE) -> tuple[list[tuple[str, ControllerSpec]], Design]:
    """[(row label, ControllerSpec)]: the paper's three modes and the designed lq_est at ``rate``."""
    d = design(rate=rate, model=model)
    gains = list(design_controller(model, d.params).gains)
    conv = model.conventions
    for name, value in zip(conv.gain_groups["differentiator"] + conv.gain_groups["lq"], [d.k, d.gamma, *d.K]):
        gains[conv.gain_index(name)] = value
    return [(f"{m} (paper gains)", paper_controller(model, m)) for m in conv.modes] + \
        [("lq_est (designed)", design_controller(model, d.params, gains))], d


def comparison_rows(model: EmittedModel, rate: float = DEFAULT_RATE, u_limit: float = DEFAULT_CURRENT_LIMIT) -> list[Any]:
    """One dict per controller: summary() plus the loop's spectral radius."""
    rows = []
    specs, _ = controllers(model, rate)
    for label, spec in specs:
        F, _ = loop_matrix(model, spec, rate)
        rows.append({"label": label, "rho": spectral_radius(F), **summary(model, spec, rate, u_limit)})
    return rows


def _fmt(v: float | None, unit: str = "", fmt: str = "{:.3g}") -> str:
    return "—" if v is None else fmt.format(v) + unit


def markdown_table(rows: list[Any], rate: float = DEFAULT_RATE) -> str:
    head = (f"| controller at {rate:g} Hz | ρ (linear loop) | from 5°: | settling time | peak current | "
            f"ROA, no saturation | ROA at ±{rows[0]['u_limit_a']:g} A | ±20 % m, l, J_p (5°) |\n"
            "|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        verdict = "balances" if r["balanced_from_5deg"] else (
            f"falls at {r['fell_at_s']:.3f} s" if r["fell_at_s"] is not None else "does not settle")
        lines.append(f"| {r['label']} | {r['rho']:.6g} | {verdict} | {_fmt(r['settling_time_5deg_s'], ' s')} | "
                     f"{_fmt(r['peak_current_5deg_a'], ' A')} | {_fmt(r['roa_deg'] or None, '°', '{:g}')} | "
                     f"{_fmt(r['roa_saturated_deg'] or None, '°', '{:g}')} | "
                     f"{r['robust_balanced']}/{r['robust_total']} |")
    return "\n".join(lines)


def plot_design(model: EmittedModel, path: str | Path, rate: float = DEFAULT_RATE) -> None:
    """theta, phi' and u from 5 deg: the paper's lq_est and bs_est vs the designed lq_est (with and without
    the 1 A clamp) at ``rate``; one run per controller, 10 plant substeps per period."""
    import matplotlib      # heavy third-party: only the figure needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    specs, _ = controllers(model, rate)
    by_label = dict(specs)
    x0 = list(initial_state(5.0))
    cases = [("lq_est, paper gains", by_label["lq_est (paper gains)"], None, "tab:red"),
             ("bs_est, paper gains", by_label["bs_est (paper gains)"], None, "tab:orange"),
             ("lq_est, designed", by_label["lq_est (designed)"], None, "tab:blue"),
             (f"lq_est, designed, |u| <= {DEFAULT_CURRENT_LIMIT:g} A", by_label["lq_est (designed)"], DEFAULT_CURRENT_LIMIT,
              "tab:cyan")]
    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
    for label, spec, u_max, color in cases:
        run = _simulator(model, rate, SUBSTEPS, u_max).sampled_batch(spec, [x0], 4.0)[0]
        if run.fell:
            label += f" (falls at {run.t_end:.3f} s)"
        style = "--" if u_max else "-"
        axes[0].plot(run.t, np.degrees(run.plant("theta")), style, color=color, label=label)
        axes[1].plot(run.t, run.plant("phi_d"), style, color=color)
        axes[2].plot(run.t, run.u, style, color=color)
    axes[0].set_ylabel(r"body angle $\theta$ [deg]")
    axes[0].set_ylim(-8, 8)
    axes[1].set_ylabel(r"wheel rate $\dot\phi$ [rad/s]")
    axes[1].set_ylim(-20, 20)
    axes[2].set_ylabel("current u [A]")
    axes[2].set_ylim(-3, 3)
    axes[2].set_xlabel("time t [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.legend(*axes[0].get_legend_handles_labels(), loc="upper center", ncol=2, fontsize=8,
               bbox_to_anchor=(0.5, 0.955))
    fig.suptitle(f"From 5 deg at {rate:g} Hz (sampled data, derived model): paper gains vs enuvo-gen design",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.91))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def backstepping_search(model: EmittedModel, rate: float = DEFAULT_RATE, starts: int = 12,
                        seed: int = 0) -> tuple[float, dict[str, float]]:
    """Minimise, over (c1, c2, lambda1, gamma2 > 0; q1, q2, q3 any sign), the largest eigenvalue modulus of the
    linearised sampled loop of bs_sf other than the pair at z = 1 (Nelder-Mead from ``starts`` random points).
    The continuous loop has a double zero for every gain set (docs/design.md), so the sampled loop has two
    eigenvalues near z = 1 that no gain moves: both are removed, else the objective could never drop below the
    second of the pair. Returns (best value, best gains dict)."""
    from scipy.optimize import minimize      # heavy third-party: only the search needs it

    base = paper_controller(model, "bs_sf")
    names = model.gain_names

    def spec_of(v: np.ndarray) -> ControllerSpec:
        gains = list(base.gains)
        for name, value in zip(("c_1", "c_2", "lambda_1", "gamma_2"), np.exp(v[:4])):
            gains[names.index(name)] = value
        for name, value in zip(("q_1", "q_2", "q_3"), v[4:]):
            gains[names.index(name)] = value
        return replace(base, gains=tuple(gains))

    def rest(v: np.ndarray) -> float:
        ev = np.linalg.eigvals(loop_matrix(model, spec_of(v), rate)[0])
        return float(np.max(np.delete(np.abs(ev), np.argsort(np.abs(ev - 1.0))[:2])))

    rng = np.random.default_rng(seed)
    best: Any = None
    for _ in range(starts):
        v0 = np.concatenate([rng.uniform(0, 4, 4), rng.normal(0, 1, 3)])
        r = minimize(rest, v0, method="Nelder-Mead", options={"maxiter": 4000, "xatol": 1e-7, "fatol": 1e-10})
        if best is None or r.fun < best.fun:
            best = r
    gains = dict(zip(("c_1", "c_2", "lambda_1", "gamma_2"), np.exp(best.x[:4])))
    gains.update(zip(("q_1", "q_2", "q_3"), best.x[4:]))
    return float(best.fun), gains


def lq_est_under_hardware(folder: Path, hw: Any, conditions: Sequence[Any], work: Path) -> list[Any]:
    """export/gate.GateRow of a double, 1 kHz lq_est export (``folder``) under each gate condition with ``hw``:
    the export gate's own harness (export/gate.py, templates/export/hardware_gate.c.jinja), run in ``work``."""
    for name in SOURCE_FILES:
        shutil.copyfile(folder / name, work / name)
    context = export_context(ExportConfig(precision="double", rate=hw.rate, mode="lq_est"))
    return run_harness(work, context, hw, load_parameters().plant_vector(), hw.rate, conditions)


def hardware_table(work: Path) -> str:
    """docs/design.md's table: the former default (designed lq_est) vs lqg under every 10-minute condition."""
    hw = Hardware()
    old = export_c(work / "lq_est", precision="double", mode="lq_est", allow_unstable=True)
    new = export_c(work / "lqg", precision="double")
    rows = [ln for ln in (new / "README.md").read_text().splitlines()
            if ln.startswith("| ") and (" | balanced | " in ln or " | drifting" in ln or " | fell | " in ln)]
    lines = ["| condition (10 min, declared hardware) | former default: lq_est (designed, differentiator) | "
             "new default: lqg |", "|---|---|---|"]
    for c, got, row in zip(gate_conditions(), lq_est_under_hardware(old, hw, gate_conditions(), work), rows):
        v = got.verdict
        shown = "fell" if v == "fell" else f"{v.split(' (')[0]}; max abs theta {got.max_theta_deg:.2g} deg, " \
            f"max abs phi' {got.max_phi_d:.2g} rad/s"
        cells = row.split(" | ")
        lines.append(f"| {c.name} | {shown} | {cells[1]}; max abs theta {cells[3]} deg, max abs phi' {cells[4]} rad/s |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m enuvo_gen.design_report", description=__doc__)
    parser.add_argument("--rate", type=float, default=DEFAULT_RATE)
    parser.add_argument("--plot", default=None)
    parser.add_argument("--search", action="store_true")
    parser.add_argument("--hardware", action="store_true",
                        help="print the table of the former default (lq_est) vs lqg under every 10-minute condition")
    args = parser.parse_args(argv)
    if args.hardware:
        with tempfile.TemporaryDirectory() as tmp:
            print(hardware_table(Path(tmp)))
        return 0
    model = load_model()
    print(markdown_table(comparison_rows(model, args.rate), args.rate))
    if args.plot:
        plot_design(model, args.plot, args.rate)
    if args.search:
        value, gains = backstepping_search(model, args.rate)
        print(f"backstepping search: smallest largest |z| other than the pair at z = 1: {value:.7f} at "
              + ", ".join(f"{k} = {v:.4g}" for k, v in gains.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
