"""Figures: the paper's panels for a scenario, and the sweep's region of attraction / robustness.

Every figure is written through :func:`enuvo_gen.io.atomic.replace_file` (staged, renamed, never a partial file)
and carries :data:`PLOT_SIGNATURE` in its metadata (PNG tEXt ``Software``, SVG/PDF ``Creator``), so that an
existing file is replaced only when it is a plot enuvo-gen wrote (:func:`is_enuvo_plot`), never a user's picture.
"""
import io
import math
from dataclasses import dataclass
from pathlib import Path

from typing import TYPE_CHECKING, Any

import numpy as np

from ..io.atomic import replace_file
from .metrics import SETTLE_BAND, SETTLE_DWELL, max_abs_u, ranges_text, recovered, settling_time
from .plant import FALL_ANGLE

if TYPE_CHECKING:
    from collections.abc import Sequence

    from .loader import EmittedModel
    from .scenarios import Scenario
    from .simulate import Run

__all__ = ["plot_scenario", "plot_sweep", "PLOT_SIGNATURE", "is_enuvo_plot", "save_figure"]

#: Put into every figure's metadata; an existing --plot file is replaced only if it carries it.
PLOT_SIGNATURE = "enuvo-gen plot"
#: File headers of the formats --plot writes (PNG, SVG, PDF).
_MAGIC = (b"\x89PNG\r\n\x1a\n", b"<?xml", b"%PDF-")


def is_enuvo_plot(head: bytes) -> bool:
    """True for a PNG/SVG/PDF whose metadata carries :data:`PLOT_SIGNATURE` (a figure enuvo-gen wrote)."""
    return head.startswith(_MAGIC) and PLOT_SIGNATURE.encode() in head


def save_figure(fig: Any, path: "str | Path", option: str = "--plot") -> None:
    """Render ``fig`` in memory with our signature and write it atomically (never over a user's file)."""
    fmt = Path(path).suffix.lower().lstrip(".")
    key = "Software" if fmt == "png" else "Creator"
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=110, metadata={key: PLOT_SIGNATURE})
    replace_file(Path(path), buf.getvalue(), ours=is_enuvo_plot, option=option)

_PANELS = {
    "theta": (r"$\theta$ [deg]", lambda r, gG: np.degrees(r.plant("theta"))),
    "theta_d": (r"$\dot\theta$ [deg/s]", lambda r, gG: np.degrees(r.plant("theta_d"))),
    "phi": (r"$\phi$ [rad]", lambda r, gG: r.plant("phi")),
    "phi_d": (r"$\dot\phi$ [rad/s]", lambda r, gG: r.plant("phi_d")),
    "u": (r"$u$ [A]", lambda r, gG: r.u),
}
#: Drawn under the paper's panels in every scenario figure: the current the controller asks for.
_EXTRA_PANELS = ("u",)
_COLORS = ("tab:blue", "tab:red", "tab:green", "tab:purple")


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _true_g_Gamma(model: "EmittedModel", run: "Run") -> tuple[np.ndarray, np.ndarray]:
    f = model["reduced"]
    g, _, Gamma = f.map(len(run.t))(run.plant("theta"), run.plant("theta_d"), list(run.p_plant))
    return np.asarray(g, dtype=float).ravel(), np.asarray(Gamma, dtype=float).ravel()


def outcome(run: "Run") -> str:
    """What the controller did in ``run``, in words: fell / diverged at t, balanced (settled at t), or up
    but not settled. (Whether the numbers behind it converged is a different question: see the title.)"""
    if run.fell and _fall_fraction(run) is not None:
        return f"fell (|theta| = 90 deg) at t = {_times(run)[-1]:.3g} s (next sample {run.t_end:.3g} s)"
    if run.fell:
        return f"{run.reason} at t = {run.t_end:.3g} s"
    if recovered(run):
        ts = settling_time(run.t, run.plant("theta"))
        return f"balanced: inside {math.degrees(SETTLE_BAND):g} deg from t = {ts:.3g} s"
    return (f"up, not balanced: not inside {math.degrees(SETTLE_BAND):g} deg for the last "
            f"{SETTLE_DWELL:g} s")


def _run_label(run: "Run", by_controller: bool, converged: bool = True) -> str:
    head = run.controller if by_controller else f"$\\theta(0)$ = {math.degrees(run.theta0):g} deg"
    head += f": {outcome(run)}"
    if not converged:
        head += " [UNCONVERGED: not a finding]"
    return head


def _fall_fraction(run: "Run") -> float | None:
    """Where between the last two samples |theta| crossed the fall angle (0..1, linear in time), or None
    when the run did not fall by angle (balanced, or the last sample is the last finite one)."""
    if not (run.fell and run.reason == "fell" and len(run.t) > 1):
        return None
    a, b = run.plant("theta")[-2:]
    edge = math.copysign(FALL_ANGLE, b)           # the side it fell to
    return float(np.clip((edge - a) / (b - a), 0.0, 1.0)) if b != a else 1.0


def _times(run: "Run") -> np.ndarray:
    """The sample times of a run's curves: a fall's last sample is replaced by the moment of the fall."""
    f = _fall_fraction(run)
    if f is None:
        return run.t
    return np.concatenate([run.t[:-1], [run.t[-2] + f * (run.t[-1] - run.t[-2])]])


def _to_fall(run: "Run", v: np.ndarray, held: bool = False) -> np.ndarray:
    """``v`` on :func:`_times`: every sample while up, and the value at the fall, interpolated between the
    last two samples (``held``: the input held since the sample before, as the zero-order hold does). The
    sample after the fall is not drawn: it lies past 90 deg, where the model no longer means a robot."""
    f = _fall_fraction(run)
    if f is None:
        return v
    last = v[-2] if held else v[-2] + f * (v[-1] - v[-2])
    return np.concatenate([v[:-1], [last]])


def _curves(model: "EmittedModel", run: "Run", name: str) -> list[tuple[np.ndarray, dict[str, Any]]]:
    """[(values, style)] of panel ``name`` for one run on :func:`_times`: every sample while up, and the
    fall where it happened."""
    if name in _PANELS:
        style: dict[str, Any] = {"lw": 1.2}
        if name == "u" and not run.continuous:
            style["drawstyle"] = "steps-post"      # u[k] is held from t[k] on
        return [(_to_fall(run, _PANELS[name][1](run, None), held=name == "u"), style)]
    g, Gamma = _true_g_Gamma(model, run)
    if name == "g":
        return [(_to_fall(run, g), {"lw": 1.0}), (_to_fall(run, run.controller_state("ghat")), {"lw": 1.6, "ls": "--"})]
    return [(_to_fall(run, Gamma), {"lw": 1.0}),
            (_to_fall(run, run.controller_state("Gammahat")), {"lw": 1.6, "ls": "--"})]


def _symlog_threshold(peaks: "Sequence[float]") -> float | None:
    """Symlog when one curve's peak exceeds the tamest by more than 30x: linear up to the tamest
    peak (but at least 1/1000 of the largest, so the axis spans at most three decades per sign)."""
    peaks = [p for p in peaks if p > 0 and math.isfinite(p)]
    if len(peaks) < 2 or max(peaks) / min(peaks) <= 30:
        return None
    return max(min(peaks), max(peaks) / 1e3)


def _symlog_ticks(ax: Any, thresh: float) -> None:
    """Ticks of a symlog axis at 0 and at the powers of ten beyond the linear range only, so no two
    labels crowd each other near 0 (matplotlib's default also ticks inside the linear range)."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator

    lo, hi = ax.get_ylim()
    top = max(abs(lo), abs(hi))
    edge = float(f"{thresh:.0e}")               # the linear range's edge, one significant digit
    first = math.ceil(math.log10(thresh))
    if 10.0 ** first <= 5 * edge:               # the first decade must be clear of the edge's label
        first += 1
    decades = [10.0 ** k for k in range(first, math.floor(math.log10(top)) + 1)] if top > 0 else []
    step = math.ceil(len(decades) / 3) or 1       # at most 3 labels per sign on a panel 1.75 in high
    decades = decades[::-1][::step][::-1]         # keep the largest
    ticks = sorted({0.0} | {d for d in decades + [edge] if d <= hi} | {-d for d in decades + [edge] if -d >= lo})
    ax.yaxis.set_major_locator(FixedLocator(ticks))
    ax.yaxis.set_minor_locator(NullLocator())
    ax.yaxis.set_major_formatter(FuncFormatter(_tick_text))


def _tick_text(value: float, _pos: Any = None) -> str:
    """``0``, the edge of the linear range as a plain number (``20``), a power of ten as ``$-10^{3}$``."""
    if value == 0:
        return "0"
    k = math.log10(abs(value))
    if abs(k - round(k)) < 1e-9 and abs(value) >= 100:
        return f"${'-' if value < 0 else ''}10^{{{round(k)}}}$"
    return f"{value:g}"


_UNITS = {"g": r"g, $\hat g$ [A s$^2$/rad]", "Gamma": r"$\Gamma$, $\hat\Gamma$ [rad/s$^2$]"}


@dataclass(frozen=True)
class _Layout:
    """The scenario figure's time axes: the full ``horizon`` [s] and, when some (not all) runs fall early, the
    right-hand ``zoom`` column's span [s] (None: one column)."""
    horizon: float
    zoom: float | None

    @property
    def columns(self) -> int:
        return 2 if self.zoom else 1


def _layout(runs: "Sequence[Run]") -> _Layout:
    """A run that falls within the first 20 % of the horizon gets a zoomed column over its first milliseconds;
    when every run fell early the zoom is the whole story (one column over it)."""
    horizon = max(r.duration for r in runs)
    early = [r.t_end for r in runs if r.fell and r.t_end < 0.2 * horizon]
    zoom = 1.15 * max(early) if early else None
    if zoom and len(early) == len(runs):
        return _Layout(zoom, None)
    return _Layout(horizon, zoom)


def _fell_early(run: "Run", layout: _Layout) -> bool:
    return run.fell and run.t_end < 0.2 * layout.horizon


def _draw_panel(ax: Any, curves: "list[tuple[int, tuple[Any, dict[str, Any]]]]", runs: "Sequence[Run]",
                labels: list[str], thresh: float | None, clip: bool, layout: _Layout) -> list[Any]:
    """One panel's traces (a fall marked x), its axis scale, and its clipping to the runs still up (``clip``:
    the full-horizon column beside a zoom); returns the solid lines (the legend's handles)."""
    solid = []
    for j, (v, style) in curves:
        run = runs[j]
        t = _times(run)
        line, = ax.plot(t, v, color=_COLORS[j % len(_COLORS)], label=labels[j], **style)
        if run.fell:                         # where the fall happened
            ax.plot(t[-1:], v[-1:], marker="x", ms=7, mew=1.6, color=_COLORS[j % len(_COLORS)])
        if style.get("ls") is None:
            solid.append(line)
    if thresh is not None:
        ax.set_yscale("symlog", linthresh=thresh)
        _symlog_ticks(ax, thresh)
    elif clip:
        kept = [v for j, (v, _) in curves if not _fell_early(runs[j], layout)]
        lo = min(float(np.nanmin(v)) for v in kept)
        hi = max(float(np.nanmax(v)) for v in kept)
        pad = 0.08 * (hi - lo) if hi > lo else 1.0
        ax.set_ylim(lo - pad, hi + pad)
    ax.grid(True, alpha=0.3)
    return solid


def _peak_note(ax: Any, runs: "Sequence[Run]", by_controller: bool) -> None:
    """The peak current the table reports, which may fall between output samples, in the u panel's corner."""
    peaks = ", ".join((run.controller if by_controller else f"{math.degrees(run.theta0):g} deg")
                      + f" {max_abs_u(run):.3g} A" for run in runs)
    ax.text(0.99, 0.95, f"peak |u|: {peaks}" + (" (over every solver step)" if any(
        run.continuous for run in runs) else ""), transform=ax.transAxes, ha="right", va="top",
        fontsize=7, bbox={"facecolor": "white", "alpha": 0.8, "lw": 0})


def _column_titles(axes: Any, runs: "Sequence[Run]", layout: _Layout) -> None:
    """The x axes' spans, and what each column shows."""
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 0].set_xlim(0, layout.horizon)
    full = max(r.duration for r in runs)
    if layout.zoom:
        axes[0, 1].set_title(f"first {1e3 * layout.zoom:.3g} ms (zoom)", fontsize=8)
        axes[0, 0].set_title(f"0-{layout.horizon:g} s (linear axes clipped to the runs that did not fall early)",
                             fontsize=8)
        axes[-1, 1].set_xlabel("t [s]")
    elif layout.horizon < full:
        axes[0, 0].set_title(f"every run fell: the first {1e3 * layout.horizon:.3g} ms of the "
                             f"{full:g} s horizon", fontsize=8)


#: Legend characters at 8 pt that fit one inch of figure width, with the entry's line and padding.
_LEGEND_CHARS_PER_INCH = 11.0


def _heading(fig: Any, handles: list[Any], extra: "list[tuple[Any, str]]", title: str) -> float:
    """The title and the legend above the panels; returns the height they take [inches]."""
    n_title = title.count("\n") + 1
    fig.text(0.5, 1 - 0.08 / fig.get_figheight(), title, ha="center", va="top", fontsize=9)
    every = handles + [h for h, _ in extra]
    labels = [h.get_label() for h in handles] + [text for _, text in extra]
    # Two entries a row where they fit the figure's width (about 11 characters an inch at 8 pt), else one:
    # a fall's entry ("fell (|theta| = 90 deg) at t = ... (next sample ...)") was cut at the right edge.
    ncol = 2 if 2 * max(map(len, labels), default=0) <= _LEGEND_CHARS_PER_INCH * fig.get_figwidth() else 1
    fig.legend(handles=every, labels=labels, loc="upper center",
               bbox_to_anchor=(0.5, 1 - (0.12 + 0.16 * n_title) / fig.get_figheight()), ncol=ncol, fontsize=8,
               frameon=False)
    return 0.17 + 0.16 * n_title + 0.19 * math.ceil(len(every) / ncol)


def _scenario_title(scenario: "Scenario", subtitle: str, parameters: str, runs: "Sequence[Run]") -> str:
    import textwrap

    title = textwrap.fill(f"{scenario.title}{subtitle}", 90) + "\n" + textwrap.fill(
        f"paper: {scenario.paper_claim}", 110)
    if parameters:
        fall = ("; x marks a fall (|theta| = 90 deg, interpolated between the last two samples)"
                if any(run.fell for run in runs) else "")
        title += "\n" + textwrap.fill(f"parameters: {parameters}{fall}", 110)
    return title


def _estimate_keys() -> "list[tuple[Any, str]]":
    """The legend's key to the g and Gamma panels: solid the plant's, dashed the estimates."""
    from matplotlib.lines import Line2D

    return [(Line2D([], [], color="gray", lw=1.0), "solid: true g, $\\Gamma$ of the plant"),
            (Line2D([], [], color="gray", lw=1.6, ls="--"), "dashed: estimates $\\hat g$, $\\hat\\Gamma$")]


def _panel_curves(model: "EmittedModel", runs: "Sequence[Run]", name: str) -> "tuple[list[Any], float | None]":
    """Every run's curves of panel ``name`` as (run index, curve) and the panel's symmetric-log threshold (None:
    linear)."""
    curves = [(j, c) for j, run in enumerate(runs) for c in _curves(model, run, name)]
    thresh = _symlog_threshold([float(np.nanmax(np.abs(v))) if len(v) else 0.0 for _, (v, _) in curves])
    return curves, thresh


def _draw_row(row_axes: Any, name: str, model: "EmittedModel", runs: "Sequence[Run]", labels: list[str],
              layout: _Layout, by_controller: bool) -> Any:
    """Draw panel ``name`` in each column of its row (the zoom column limited to the zoom span), the peak-current
    note in the current's panel and the row's y label; the first column's solid handles (the legend's)."""
    curves, thresh = _panel_curves(model, runs, name)
    handles = None
    for col in range(layout.columns):
        solid = _draw_panel(row_axes[col], curves, runs, labels, thresh, col == 0 and bool(layout.zoom), layout)
        if col == 1:
            row_axes[col].set_xlim(0, layout.zoom)
        if col == 0:
            handles = solid
    if name == "u":
        _peak_note(row_axes[0], runs, by_controller)
    label = _PANELS[name][0] if name in _PANELS else _UNITS[name]
    row_axes[0].set_ylabel(label + ("\n(symlog)" if thresh is not None else ""), fontsize=8)
    return handles


def plot_scenario(model: "EmittedModel", scenario: "Scenario", runs: "Sequence[Run]", path: "str | Path", subtitle: str = "",
                  converged: "Sequence[bool] | None" = None, parameters: str = "") -> None:
    """Write the scenario's figure: one row per state (plus g/ghat and Gamma/Gammahat for fig3/4), then
    the current u.

    Each run's legend entry says what the controller did (:func:`outcome`); ``subtitle`` says how it
    was simulated and whether the numbers converged; ``parameters`` names the parameter file. A run
    that falls early gets a zoomed right-hand column over its first milliseconds, and the
    full-horizon column's linear axes are clipped to the runs still up (said in its title); a
    panel in which one trace exceeds another by more than 30x is drawn on a symmetric-log axis
    (linear up to the tamest trace's peak), said in its y label. Traces end at the fall, with its
    first sample past 90 deg drawn and marked x.
    """
    plt = _pyplot()
    panels = tuple(scenario.panels) + _EXTRA_PANELS
    converged = [True] * len(runs) if converged is None else list(converged)
    layout = _layout(runs)
    fig, axes = plt.subplots(len(panels), layout.columns,
                             figsize=(11 if layout.zoom else 8, 1.75 * len(panels) + 1.4), sharex="col",
                             squeeze=False, gridspec_kw={"width_ratios": [3, 2][:layout.columns]})
    by_controller = len(scenario.controllers) > 1
    labels = [_run_label(run, by_controller, converged[j]) for j, run in enumerate(runs)]
    handles = []
    for i, name in enumerate(panels):
        solid = _draw_row(axes[i], name, model, runs, labels, layout, by_controller)
        if i == 0:
            handles = solid
    _column_titles(axes, runs, layout)
    extra = _estimate_keys() if "g" in panels else []
    header = _heading(fig, handles, extra, _scenario_title(scenario, subtitle, parameters, runs))
    fig.tight_layout(rect=(0, 0, 1, 1 - header / fig.get_figheight()))
    try:
        save_figure(fig, path)
    finally:
        plt.close(fig)


def plot_sweep(result: dict[str, Any], path: "str | Path", parameters: str = "") -> None:
    """Left: per controller (rows) and theta(0) (columns): recovered / not / unconverged;
    right: robustness fractions; ``parameters`` (named in the figure's title) says which parameter file."""
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    plt = _pyplot()
    roa, rob = result["roa"], result["robustness"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(13, 4.8), gridspec_kw={"width_ratios": [3, 2]})
    names = list(roa)
    angles = roa[names[0]]["theta0_deg"]
    grid = np.array([[2 if not c else (1 if ok else 0) for ok, c in zip(roa[n]["recovered"], roa[n]["converged"])]
                     for n in names])
    colors = ("#f2c4c4", "tab:green", "0.6")
    a1.imshow(grid, aspect="auto", interpolation="nearest", cmap=ListedColormap(colors), vmin=0, vmax=2,
              extent=(angles[0] - 0.5, angles[-1] + 0.5, len(names) - 0.5, -0.5))
    a1.set_yticks(range(len(names)))
    a1.set_yticklabels([f"{n}\nrecovers at: " + (f"{ranges_text(roa[n]['any_recovered_deg'])} deg"
                                                  if roa[n]["any_recovered_deg"] else "no angle") for n in names],
                       fontsize=7)
    a1.set_xlabel(r"$\theta(0)$ [deg]")
    a1.set_title(f"Recovered from $\\theta(0)$ (sampled data, {result['rate_hz']:g} Hz, 10 s; "
                 "verdicts checked at half the plant substep)", fontsize=8)
    band = f"recovered: up, inside {math.degrees(SETTLE_BAND):g} deg for the last {SETTLE_DWELL:g} s"
    a1.legend(handles=[Patch(color=colors[1], label=band), Patch(color=colors[0], label="not recovered"),
                       Patch(color=colors[2], label="unconverged (numbers differ at half the step)")], fontsize=7, loc="upper right",
              bbox_to_anchor=(1.0, -0.13), ncol=3, frameon=False)
    rnames = list(rob["controllers"])
    frac = [rob["controllers"][n]["fraction_recovered"] for n in rnames]
    a2.barh(rnames, frac, color="tab:blue")
    a2.set_xlim(0, 1)
    a2.invert_yaxis()                     # same order as the left panel
    a2.set_xlabel("fraction of plants recovered")
    a2.set_title(f"Robustness: m, l, J_p x U({1 - rob['spread']:g}, {1 + rob['spread']:g}), "
                 f"{rob['samples']} plants, $\\theta(0)$ = {rob['theta0_deg']:g} deg", fontsize=8)
    for k, n in enumerate(rnames):
        ws = rob["controllers"][n]["worst_settling_s"]
        nb = rob["controllers"][n].get("unconverged", 0)
        a2.text(0.02, k, f"{100 * frac[k]:.0f} %, worst settling: {'-' if ws is None else f'{ws:.2f} s'}"
                + (f", {nb} unconverged" if nb else ""), va="center", fontsize=7,
                color="white" if frac[k] > 0.3 else "black")
    a2.grid(True, axis="x", alpha=0.3)
    if parameters:
        fig.suptitle(f"parameters: {parameters}", fontsize=8)
    fig.tight_layout()
    try:
        save_figure(fig, path)
    finally:
        plt.close(fig)
