"""Figures: the paper's panels for a scenario, and the sweep's region of attraction / robustness."""
import math

import numpy as np

__all__ = ["plot_scenario", "plot_sweep"]

_PANELS = {
    "theta": (r"$\theta$ [deg]", lambda r, gG: np.degrees(r.x[:, 0])),
    "theta_d": (r"$\dot\theta$ [deg/s]", lambda r, gG: np.degrees(r.x[:, 1])),
    "phi": (r"$\phi$ [rad]", lambda r, gG: r.x[:, 2]),
    "phi_d": (r"$\dot\phi$ [rad/s]", lambda r, gG: r.x[:, 3]),
}
_COLORS = ("tab:blue", "tab:red", "tab:green", "tab:purple")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _true_g_Gamma(model, run):
    f = model["reduced"]
    g, _, Gamma = f.map(len(run.t))(run.x[:, 0], run.x[:, 1], list(run.p_plant))
    return np.asarray(g, dtype=float).ravel(), np.asarray(Gamma, dtype=float).ravel()


def _run_label(run, by_controller):
    head = run.controller if by_controller else f"$\\theta(0)$ = {math.degrees(run.theta0):g} deg"
    if run.fell:
        head += f" ({run.reason} at {run.t_end:.3g} s)"
    return head


def plot_scenario(model, scenario, runs, path, subtitle="", converged=None):
    """Write the scenario's figure: one panel per state, plus g/ghat and Gamma/Gammahat for fig3/4."""
    plt = _pyplot()
    panels = scenario.panels
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 1.9 * len(panels) + 0.8), sharex=True)
    by_controller = len(scenario.controllers) > 1
    for j, run in enumerate(runs):
        color = _COLORS[j % len(_COLORS)]
        label = _run_label(run, by_controller)
        gG = _true_g_Gamma(model, run) if ("g" in panels) else None
        for ax, name in zip(axes, panels):
            if name in _PANELS:
                ax.plot(run.t, _PANELS[name][1](run, gG), color=color, lw=1.2, label=label)
            elif name == "g":
                ax.plot(run.t, gG[0], color=color, lw=1.0, label=f"g, {label}")
                ax.plot(run.t, run.s[:, 2], color=color, lw=1.6, ls="--", label=rf"$\hat g$, {label}")
            elif name == "Gamma":
                ax.plot(run.t, gG[1], color=color, lw=1.0, label=rf"$\Gamma$, {label}")
                ax.plot(run.t, run.s[:, 3], color=color, lw=1.6, ls="--", label=rf"$\hat\Gamma$, {label}")
    units = {"g": r"g, $\hat g$ [kg m/A]", "Gamma": r"$\Gamma$, $\hat\Gamma$ [rad/s$^2$]"}
    for ax, name in zip(axes, panels):
        ax.set_ylabel(_PANELS[name][0] if name in _PANELS else units[name])
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    axes[-1].set_xlabel("t [s]")
    axes[-1].set_xlim(0, max(r.duration for r in runs))
    fig.suptitle(f"{scenario.title}{subtitle}\npaper: {scenario.paper_claim}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_sweep(result, path):
    """Left: recovered (1) / not (0) per theta(0) and controller; right: robustness fractions."""
    plt = _pyplot()
    roa, rob = result["roa"], result["robustness"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.5))
    names = list(roa)
    for j, name in enumerate(names):
        ok = np.array(roa[name]["recovered"], dtype=float)
        a1.plot(roa[name]["theta0_deg"], ok * (1 - 0.06 * j) , drawstyle="steps-mid",
                label=f"{name}: ROA {roa[name]['largest_deg']} deg")
    a1.set_xlabel(r"$\theta(0)$ [deg]")
    a1.set_ylabel("recovered (1) / not (0)")
    a1.set_title("Region of attraction along theta(0) (sampled data)")
    a1.legend(fontsize=7)
    a1.grid(True, alpha=0.3)
    rnames = list(rob["controllers"])
    frac = [rob["controllers"][n]["fraction_recovered"] for n in rnames]
    a2.barh(rnames, frac, color="tab:blue")
    a2.set_xlim(0, 1)
    a2.set_xlabel("fraction of plants recovered")
    a2.set_title(f"Robustness: m, l, J_p x U({1 - rob['spread']:g}, {1 + rob['spread']:g}), "
                 f"{rob['samples']} plants, theta(0) = {rob['theta0_deg']:g} deg", fontsize=9)
    for k, n in enumerate(rnames):
        ws = rob["controllers"][n]["worst_settling_s"]
        a2.text(0.02, k, f"worst settling: {'-' if ws is None else f'{ws:.2f} s'}", va="center", fontsize=7,
                color="white" if frac[k] > 0.3 else "black")
    a2.grid(True, axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
