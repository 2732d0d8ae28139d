r"""Closed-loop evidence for a controller at a rate: balances or falls, region of attraction, peak current, robustness.

**The one verdict "balanced"** (:func:`settled`, used by ``design``, ``rates``, the export gate and the
exported C example, which prints the same :class:`WindowStats`): a run *balances* when it did not fall
(|theta| < 90 deg, finite) and, over its last window (``max(SETTLE_WINDOW_S, SETTLE_WINDOW_FRACTION *
duration)``: 1 s of a 10 s run, 60 s of a 10 minute run), |theta| <= ``SETTLE_THETA_DEG``, |phi'| <=
``SETTLE_PHI_D`` and the wheel does not drift: |phi(end) - phi(window start)| / window <=
``SETTLE_PHI_DRIFT``. Under sensor noise theta and phi' jitter; the bands hold a real robot's jitter
(measured ~0.45 deg and ~1 rad/s under the declared noise, docs/design.md) and the drift bound says the
robot stands still on average (0.05 rad/s is 1.2 mm/s on the 2.485 cm wheel). Otherwise the run
*drifts* (did not fall, outside a band) or *fell*. A different thing by a different word: the **settling
time** of a :class:`Verdict` is the one of ``simulate`` (:func:`enuvo_gen.sim.metrics.settling_time`: the last
entry of |theta| into the ``SETTLE_BAND_DEG`` = 0.5 deg band), and ``simulate``'s own verdict is called
*recovered* (no fall, in that band for the last 2 s of a noiseless run).

Every verdict of the paper-structure controllers is taken twice, with the plant integrated by ``SUBSTEPS``
and by ``2 * SUBSTEPS`` RK4 steps per period (the sampled-data rule of the generated C: u_k from s_k held,
s_{k+1} = s_k + dt sdot_k), and counts only where the two agree (:func:`converged_runs`); an angle where
they disagree ends the region. By the model's symmetry (theta, phi, u) -> (-theta, -phi, -u), positive
initial angles suffice for the region of attraction.
"""
import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..io import compile as compile_module
from ..io.compile import find_compiler
from ..io.store import cached_json, sources
from ..sim.metrics import max_abs_u, settling_time
from ..sim.scenarios import initial_state
from ..sim.simulate import SimOptions, Simulator

if TYPE_CHECKING:
    from collections.abc import Mapping, Sequence

    from ..sim.controllers import ControllerSpec
    from ..sim.loader import EmittedModel
    from ..sim.simulate import Run, Simulator

__all__ = ["SUBSTEPS", "DURATION_S", "SETTLE_THETA_DEG", "SETTLE_PHI_D", "SETTLE_PHI_DRIFT", "SETTLE_WINDOW_S",
           "SETTLE_WINDOW_FRACTION", "settle_window", "WindowStats", "window_stats", "settled", "ROA_GRID_DEG",
           "ROBUST_FACTORS", "Verdict", "balanced", "converged_runs", "region_of_attraction",
           "robustness", "summary"]

#: RK4 substeps of the plant per control period (u held over the period), for the verdicts, the export's gate
#: and its C example (each also at ``2 * SUBSTEPS``); the one definition (tests/test_owners.py).
SUBSTEPS = 10
#: Length of a verdict's run, the gate's and the C example's closed-loop run [s]; the one definition.
DURATION_S = 10.0
#: The bands of "settled" (module doc): |theta| [deg], |phi'| [rad/s] over the last window, drift of phi [rad/s].
SETTLE_THETA_DEG = 1.0
SETTLE_PHI_D = 2.0
SETTLE_PHI_DRIFT = 0.05
#: The last window: at least SETTLE_WINDOW_S [s], else this fraction of the run.
SETTLE_WINDOW_S = 1.0
SETTLE_WINDOW_FRACTION = 0.1
#: Region of attraction: coarse grid of initial angles [deg], refined in 1 deg steps below the first failure.
ROA_GRID_DEG = tuple(float(a) for a in range(5, 90, 5))
#: Plant parameters perturbed for robustness and by how much (every sign combination, 8 plants).
ROBUST_FACTORS = {"m": 0.2, "l": 0.2, "J_p": 0.2}


@dataclass(frozen=True)
class Verdict:
    """One converged run: ``balanced`` or not, the time of a fall (None), settling time (the 0.5 deg band of
    :func:`enuvo_gen.sim.metrics.settling_time`), peak |u|."""

    theta0_deg: float
    balanced: bool
    fell_at: float | None
    settling_time: float | None
    peak_current: float
    converged: bool


def settle_window(duration: float) -> float:
    """Length [s] of the last window of a run of ``duration`` seconds (module doc)."""
    return max(SETTLE_WINDOW_S, SETTLE_WINDOW_FRACTION * duration)


@dataclass(frozen=True)
class WindowStats:
    """What :func:`settled` judges: the run's end (fell, t_end) and, over its last window, max |theta| [rad],
    max |phi'| [rad/s], phi at the window's start and end [rad]. The exported C example prints the same."""

    fell: bool
    t_end: float
    duration: float
    max_theta: float
    max_phi_d: float
    phi_start: float
    phi_end: float

    @property
    def drift(self) -> float:
        """|phi(end) - phi(window start)| / window [rad/s]."""
        return abs(self.phi_end - self.phi_start) / settle_window(self.duration)


def window_stats(t: np.ndarray, theta: np.ndarray, phi: np.ndarray, phi_d: np.ndarray, duration: float,
                 fell: bool) -> WindowStats:
    """:class:`WindowStats` of a sampled run (arrays over t; ``fell`` as the simulator found it)."""
    tail = t >= duration - settle_window(duration) - 1e-9
    if fell or not tail.any():
        return WindowStats(True, float(t[-1]), duration, math.inf, math.inf, 0.0, 0.0)
    return WindowStats(False, float(t[-1]), duration, float(np.max(np.abs(theta[tail]))),
                       float(np.max(np.abs(phi_d[tail]))), float(phi[tail][0]), float(phi[tail][-1]))


def settled(stats: WindowStats) -> str:
    """The verdict: "balanced", "drifting" (named band exceeded) or "fell" (module doc)."""
    if stats.fell or not stats.t_end >= stats.duration - 1e-6 * max(1.0, stats.duration):
        return "fell"
    if not stats.max_theta <= math.radians(SETTLE_THETA_DEG):
        return f"drifting (|theta| {math.degrees(stats.max_theta):.3g} deg > {SETTLE_THETA_DEG:g} deg)"
    if not stats.max_phi_d <= SETTLE_PHI_D:
        return f"drifting (|phi'| {stats.max_phi_d:.3g} rad/s > {SETTLE_PHI_D:g} rad/s)"
    if not stats.drift <= SETTLE_PHI_DRIFT:
        return f"drifting (phi drifts {stats.drift:.3g} rad/s > {SETTLE_PHI_DRIFT:g} rad/s)"
    return "balanced"


def balanced(run: "Run") -> bool:
    """:func:`settled` of a simulator run is "balanced"."""
    if run.t_end < run.duration - 1e-9:
        return False
    stats = window_stats(run.t, run.plant("theta"), run.plant("phi"), run.plant("phi_d"), run.duration, run.fell)
    return settled(stats) == "balanced"


@functools.cache
def _simulator(model: "EmittedModel", rate: float, substeps: int, u_max: float | None) -> "Simulator":
    """One Simulator per (model, rate, substeps, u_max) per process: its compiled step functions are reused
    (the loaded model hashes by identity)."""
    return Simulator(model, SimOptions(rate=rate, max_substep=1.0 / (rate * substeps) * (1 + 1e-9), u_max=u_max))


def converged_runs(model: "EmittedModel", spec: "ControllerSpec", rate: float, angles_deg: "Sequence[float]",
                   u_max: float | None = None, p_plants: "Sequence[Sequence[float]] | None" = None,
                   duration: float = DURATION_S) -> list[Any]:
    """[Verdict] per initial angle, from runs at SUBSTEPS and 2*SUBSTEPS (converged = same verdict)."""
    x0s = [list(initial_state(a)) for a in angles_deg]
    coarse = _simulator(model, rate, SUBSTEPS, u_max).sampled_batch(spec, x0s, duration, p_plants)
    fine = _simulator(model, rate, 2 * SUBSTEPS, u_max).sampled_batch(spec, x0s, duration, p_plants)
    out = []
    for a, r1, r2 in zip(angles_deg, coarse, fine):
        b1, b2 = balanced(r1), balanced(r2)
        out.append(Verdict(theta0_deg=float(a), balanced=b1 and b2, fell_at=r1.t_end if r1.fell else None,
                           settling_time=None if r1.fell else settling_time(r1.t, r1.plant("theta")),
                           peak_current=max_abs_u(r1), converged=b1 == b2))
    return out


def region_of_attraction(model: "EmittedModel", spec: "ControllerSpec", rate: float, u_max: float | None = None,
                         grid: "Sequence[float]" = ROA_GRID_DEG) -> float:
    """Largest whole-degree angle A such that the starts tried up to A balance (converged); 0 if none.

    Tries the coarse ``grid`` in order up to its first failure, then every whole degree between the
    last coarse success and that failure (starts between coarse points that pass are assumed to pass).
    """
    last_ok, first_bad = 0.0, None
    for a in grid:
        v = converged_runs(model, spec, rate, [a], u_max)[0]
        if not (v.balanced and v.converged):
            first_bad = a
            break
        last_ok = a
    if first_bad is None:
        return last_ok
    for a in np.arange(last_ok + 1.0, first_bad):
        v = converged_runs(model, spec, rate, [float(a)], u_max)[0]
        if not (v.balanced and v.converged):
            break
        last_ok = float(a)
    return last_ok


def robustness(model: "EmittedModel", spec: "ControllerSpec", rate: float, theta0_deg: float = 5.0,
               factors: "Mapping[str, float]" = ROBUST_FACTORS) -> tuple[int, int, list[Any]]:
    """(balanced count, total, worst description) over every +-factor combination of the named parameters."""
    names = list(model.config["plant_parameter_names"])
    plants, labels = [], []
    for mask in range(2 ** len(factors)):
        p = list(spec.nominal)
        label = []
        for j, (key, f) in enumerate(sorted(factors.items())):
            sign = 1.0 if mask >> j & 1 else -1.0
            p[names.index(key)] *= 1.0 + sign * f
            label.append(f"{key} {'+' if sign > 0 else '-'}{f:.0%}")
        plants.append(tuple(p))
        labels.append(", ".join(label))
    verdicts = converged_runs(model, spec, rate, [theta0_deg] * len(plants), p_plants=plants)
    ok = [v.balanced and v.converged for v in verdicts]
    failed = [lab for lab, good in zip(labels, ok) if not good]
    return sum(ok), len(ok), failed


def summary(model: "EmittedModel", spec: "ControllerSpec", rate: float, u_limit: float | None) -> dict[str, Any]:
    """The numbers an exported README and docs/design.md state for ``spec`` at ``rate``.

    About 90 simulated runs (two substeps each): the result is kept in the design store (``io/store.py``)
    by everything the runs read (:func:`_summary_key`), so an export or ``design`` of the same controller at the
    same rate and limit does not run them again."""
    return cached_json("summary", _summary_key(model, spec, rate, u_limit), lambda: _summary(model, spec, rate, u_limit))


def _summary_key(model: "EmittedModel", spec: "ControllerSpec", rate: float, u_limit: float | None) -> bytes:
    """The controller (mode, gains, nominal plant), the rate and limit, the generated model (its manifest's
    hashes), CasADi and the simulator's backend, and the sources that simulate and judge (sim/, this module)."""
    import json
    from pathlib import Path

    import casadi

    head = json.dumps({"spec": repr(spec), "rate": rate, "u_limit": u_limit, "casadi": casadi.CasadiMeta.version(),
                       "compiled": find_compiler() is not None}, sort_keys=True).encode()
    sim = sorted((Path(__file__).resolve().parent.parent / "sim").glob("*.py"))
    return b"\0".join([head, (Path(model.directory) / "manifest.json").read_bytes(), sources(__file__, compile_module, *sim)])


def _summary(model: "EmittedModel", spec: "ControllerSpec", rate: float, u_limit: float | None) -> dict[str, Any]:
    five = converged_runs(model, spec, rate, [5.0])[0]
    five_sat = converged_runs(model, spec, rate, [5.0], u_max=u_limit)[0]
    n_ok, n_all, failed = robustness(model, spec, rate)
    return {
        "balanced_from_5deg": five.balanced,
        "fell_at_s": five.fell_at,
        "settling_time_5deg_s": five.settling_time,
        "peak_current_5deg_a": five.peak_current,
        "peak_current_5deg_saturated_a": five_sat.peak_current,
        "roa_deg": region_of_attraction(model, spec, rate),
        "roa_saturated_deg": region_of_attraction(model, spec, rate, u_max=u_limit),
        "u_limit_a": u_limit,
        "robust_balanced": n_ok,
        "robust_total": n_all,
        "robust_failed": failed,
    }
