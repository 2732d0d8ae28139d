r"""The hardware-aware design: LQ weights for the largest region of attraction at the current limit, the
gate's conditions, and their verdicts (beyond the paper; docs/design.md, "Hardware-aware design").

* **Weights** (:func:`search_weights`): the LQ weights :math:`(q_\theta, q_\phi, q_{\dot\phi})`
  (:math:`q_{\dot\theta} = 0`, :math:`R = 1`) are chosen on a log grid (:data:`WEIGHT_GRID`, then
  a refinement of half a decade around the best) for the largest region of attraction at the limit,
  each candidate evaluated by clamped simulations of the full law (observer, delay, encoder) from rest
  (:func:`region_at_limit`). The result is cached on disk per plant and hardware (the search takes a
  few seconds; an export with a warm cache does not repeat it).
* **Region of attraction at the limit** (:func:`region_at_limit`): bisection on theta(0) (from rest)
  to :data:`ROA_RESOLUTION_DEG`; a start counts when its 10 s run is settled (``verdict.settled``) with
  the clamp, the delay and the encoder (noise and bias off: the 10 minute conditions test those). The
  boundary is re-checked with the plant substep halved: the start below must still balance and the start
  above must still not.
* **The conditions** (:func:`gate_conditions`): the declared hardware together, both bias signs,
  m, l, J_p at +-20 % (all 8 sign combinations), a push theta'(0) = +-1 rad/s and an impulse mid-run,
  each for ``GATE_DURATION_S``; :func:`python_verdicts` runs them on the Python simulator, the export
  runs the same conditions in C (``export.py``), and both judge with ``verdict.settled``.
"""
import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import casadi
import numpy as np

from .. import __version__
from ..errors import UnstableError, UsageError
from ..hardware import Hardware
from ..params import load_parameters
from ..params_toml import parameter_file_text
from ..io import compile as compile_module
from ..sim import hardware_loop, noise, plant
from ..sim import law as law_module
from ..sim.hardware_loop import HardwareLoop, HwRun, impairments
from ..sim.law import DiscreteLaw, LQWeights
from ..sim.linear import zoh
from ..sim.loader import EmittedModel, load_model
from ..sim.scenarios import initial_state
from . import bound as bound_module
from . import observer, verdict
from .bound import BoundError, recoverable_tilt_bound
from .observer import lqg_law
from ..io.store import cached_json, sources
from .verdict import WindowStats, settled, window_stats

__all__ = ["Condition", "ConditionResult", "LqgDesign", "WEIGHT_GRID", "ROA_RESOLUTION_DEG", "ROA_DURATION_S",
           "GATE_DURATION_S", "GATE_THETA0_DEG", "CONVERGENCE_S", "IMPULSE", "MAX_PLANT_STEP_S", "plant_substeps", "PUSH", "ROBUST_FACTORS", "gate_conditions", "region_at_limit",
           "search_weights", "design_lqg", "cached_region", "python_verdicts", "run_condition", "design_report",
           "run_design_lqg", "lqg_toml"]

#: log10 of (q_theta, q_phi, q_phi_d) tried by the search (q_theta_d = 0, R = 1).
WEIGHT_GRID = ((-2.0, -1.0, 0.0), (-5.0, -4.0, -3.0), (-5.0, -4.0, -3.0))
ROA_RESOLUTION_DEG = 0.1
ROA_DURATION_S = 10.0
#: Length of every gate condition [s] (10 minutes).
GATE_DURATION_S = 600.0
#: Start of the conditions without a push [deg] (all other states 0).
GATE_THETA0_DEG = 5.0
#: The push theta'(0) [rad/s] (both signs) and the impulse: (time [s], change of theta' [rad/s]).
PUSH = 1.0
IMPULSE = (300.0, 1.0)
ROBUST_FACTORS = {"m": 0.2, "l": 0.2, "J_p": 0.2}
#: Largest RK4 step of the simulated plant [s]: the base runs use ceil(dt / this) substeps per period (1 from
#: 20 Hz up), the halved-substep repeat twice as many; that repeat, not this step, is what proves a verdict.
#: (A 1 ms step changed no verdict of `rates --hardware` but took 20 times as long: one compiled loop per
#: substep count.)
MAX_PLANT_STEP_S = 0.05


def plant_substeps(rate: float) -> int:
    """RK4 substeps per period of the base runs at ``rate`` [Hz] (plant step <= MAX_PLANT_STEP_S)."""
    return max(1, math.ceil(1.0 / (rate * MAX_PLANT_STEP_S) - 1e-9))


@dataclass(frozen=True)
class Condition:
    """One gate condition: start x0 (theta, theta', phi, phi'), the hardware's bias sign, noise on/off,
    plant factors {name: factor}, an impulse (time, dtheta') or None, duration [s]."""

    name: str
    x0: tuple
    bias_sign: float = 1.0
    noise: bool = True
    factors: tuple = ()
    impulse: tuple | None = None
    duration: float = GATE_DURATION_S

    def plant(self, model: EmittedModel, p: Sequence[float]) -> tuple[float, ...]:
        names = list(model.config["plant_parameter_names"])
        out = list(p)
        for key, factor in self.factors:
            out[names.index(key)] *= factor
        return tuple(out)


@dataclass(frozen=True)
class ConditionResult:
    condition: Condition
    stats: WindowStats
    verdict: str
    converged: bool
    peak_current: float
    rms_current: float


def gate_conditions(duration: float = GATE_DURATION_S) -> tuple[Condition, ...]:
    """The gate's conditions (module doc), each with the declared hardware unless it says otherwise."""
    th = math.radians(GATE_THETA0_DEG)
    out = [Condition("declared hardware (noise, encoder, bias +, delay, clamp)", (th, 0.0, 0.0, 0.0), 1.0,
                     duration=duration),
           Condition("declared hardware, bias -", (-th, 0.0, 0.0, 0.0), -1.0, duration=duration)]
    keys = sorted(ROBUST_FACTORS)
    for mask in range(2 ** len(keys)):
        factors = tuple((k, 1.0 + (1 if mask >> j & 1 else -1) * ROBUST_FACTORS[k]) for j, k in enumerate(keys))
        label = ", ".join(f"{k} {'+' if f > 1 else '-'}{ROBUST_FACTORS[k]:.0%}" for k, f in factors)
        out.append(Condition(label, (th, 0.0, 0.0, 0.0), 1.0, factors=factors, duration=duration))
    out += [Condition(f"push theta'(0) = {s * PUSH:+g} rad/s", (0.0, s * PUSH, 0.0, 0.0), s, duration=duration)
            for s in (1.0, -1.0)]
    out.append(Condition(f"impulse theta' += {IMPULSE[1]:g} rad/s at t = {min(IMPULSE[0], duration / 2):g} s",
                         (th, 0.0, 0.0, 0.0), 1.0, impulse=(min(IMPULSE[0], duration / 2), IMPULSE[1]),
                         duration=duration))
    return tuple(out)


def _stats(run: HwRun) -> WindowStats:
    return window_stats(run.t, run.x[:, 0], run.x[:, 2], run.x[:, 3], run.duration, run.fell)


def run_condition(loop: HardwareLoop, law: DiscreteLaw, hw: Hardware, p: Sequence[float], c: Condition,
                  substeps: int | None = None, duration: float | None = None) -> HwRun:
    substeps = plant_substeps(law.rate) if substeps is None else substeps
    imp = impairments(hw, bias_sign=c.bias_sign, noise=c.noise, impulse=c.impulse)
    return loop.run(law, c.x0, c.duration if duration is None else duration, imp, c.plant(loop.model, p),
                    substeps=substeps, keep_xi=False)


#: The halved-substep check runs the first CONVERGENCE_S seconds of a condition at 1 and 2 RK4 substeps.
CONVERGENCE_S = 60.0


def _agree(a: HwRun, b: HwRun) -> bool:
    """Same verdict at 1 and 2 substeps. (Trajectories cannot be compared: a 1e-9 rad difference moves an
    encoder count by one sample now and then, and the runs then differ by 1e-5 rad, both correct.)"""
    return settled(_stats(a)) == settled(_stats(b))


def python_verdicts(loop: HardwareLoop, law: DiscreteLaw, hw: Hardware, p: Sequence[float],
                    conditions: Sequence[Condition], short_s: float = CONVERGENCE_S) -> list[ConditionResult]:
    """Every condition on the Python simulator (:func:`plant_substeps` per period), its verdict, and whether the
    verdict is converged (the first ``short_s`` seconds at 1 and 2 substeps give the same verdict).

    Each condition's result is cached on disk (``io/store.py``) by everything its three runs read
    (:func:`_verdict_key`): ``design``, ``rates --hardware``, a compiler-less gate and the tests that judge
    the same law under the same condition run its 10 minutes once."""
    base = _verdict_key(loop, law, hw, p, short_s)
    out = []
    for c in conditions:
        doc = cached_json("verdict", base + repr(c).encode(), lambda: _condition_result(loop, law, hw, p, c, short_s))
        out.append(ConditionResult(c, WindowStats(**doc["stats"]), doc["verdict"], doc["converged"], doc["peak"],
                                   doc["rms"]))
    return out


def _condition_result(loop: HardwareLoop, law: DiscreteLaw, hw: Hardware, p: Sequence[float], c: Condition,
                      short_s: float) -> dict[str, Any]:
    """One condition of :func:`python_verdicts` as JSON data: the full run's stats and verdict, the convergence
    check, peak and rms current."""
    run = run_condition(loop, law, hw, p, c)
    stats = _stats(run)
    short = min(short_s, c.duration)
    n = plant_substeps(law.rate)
    a = run_condition(loop, law, hw, p, c, n, short)
    b = run_condition(loop, law, hw, p, c, 2 * n, short)
    return {"stats": dataclasses.asdict(stats), "verdict": settled(stats), "converged": _agree(a, b),
            "peak": float(np.max(np.abs(run.u))), "rms": float(np.sqrt(np.mean(run.u ** 2)))}


def _verdict_key(loop: HardwareLoop, law: DiscreteLaw, hw: Hardware, p: Sequence[float], short_s: float) -> bytes:
    """What a condition's runs read besides the condition: the law's numbers, the hardware keys in effect, the
    plant and :func:`_simulation_key`."""
    head = json.dumps({"law": repr(law), "hw": hw.as_dict(), "p": list(p), "short_s": short_s, "v": 1},
                      sort_keys=True).encode()
    return head + b"\0" + _simulation_key(loop)


def _simulation_key(loop: HardwareLoop) -> bytes:
    """What every stored result of this module reads besides its numbers: the simulator's backend and CasADi, the
    generated model (its manifest's hashes) and the sources that design, simulate and judge (a changed search,
    simulator or verdict is a new entry, never a stale hit)."""
    head = json.dumps({"backend": loop.backend, "casadi": casadi.CasadiMeta.version()}, sort_keys=True).encode()
    return b"\0".join([head, (Path(loop.model.directory) / "manifest.json").read_bytes(),
                       sources(hardware_loop, noise, plant, compile_module, verdict, observer, law_module, __file__)])


def _roa_ok(loop: HardwareLoop, law: DiscreteLaw, hw: Hardware, p: Sequence[float], deg: float,
            substeps: int) -> bool:
    substeps *= plant_substeps(law.rate)
    imp = impairments(hw, bias_sign=0.0, noise=False)
    run = loop.run(law, list(initial_state(deg)), ROA_DURATION_S, imp, substeps=substeps,
                   keep_xi=False, p_plant=p)
    return settled(_stats(run)) == "balanced"


def region_at_limit(loop: HardwareLoop, law: DiscreteLaw, hw: Hardware, p: Sequence[float],
                    low: float = 1.0, high: float = 89.0, check: bool = True) -> tuple[float, bool]:
    """(largest theta(0) [deg] from rest that balances, to ROA_RESOLUTION_DEG; converged in the substep)."""
    if not _roa_ok(loop, law, hw, p, low, 1):
        return 0.0, True
    if _roa_ok(loop, law, hw, p, high, 1):
        return high, True
    while high - low > ROA_RESOLUTION_DEG:
        mid = 0.5 * (low + high)
        if _roa_ok(loop, law, hw, p, mid, 1):
            low = mid
        else:
            high = mid
    converged = not check or (_roa_ok(loop, law, hw, p, low, 2) and not _roa_ok(loop, law, hw, p, high, 2))
    return low, converged


def search_weights(loop: HardwareLoop, p: Sequence[float], hw: Hardware,
                   progress: Callable[[str], None] | None = None) -> tuple[LQWeights, float, int]:
    """(best weights, their region at the limit [deg], candidates tried): the grid of WEIGHT_GRID, then
    half a decade around the best in each weight (module doc). Cached on disk per plant and hardware."""
    key = json.dumps({"p": list(p), "hw": hw.as_dict(), "grid": WEIGHT_GRID, "v": 1,
                      "model": loop.model.config.get("plant_parameter_names")}, sort_keys=True).encode()
    doc = cached_json("weights", key + b"\0" + _simulation_key(loop), lambda: _search(loop, p, hw))
    return LQWeights(**doc["weights"]), float(doc["roa_deg"]), int(doc["tried"])


def _search(loop: HardwareLoop, p: Sequence[float], hw: Hardware) -> dict[str, Any]:
    tried: dict[tuple, float] = {}

    def score(logs: tuple) -> float:
        if logs not in tried:
            w = LQWeights(10 ** logs[0], 0.0, 10 ** logs[1], 10 ** logs[2])
            try:
                tried[logs] = region_at_limit(loop, lqg_law(loop.model, p, hw, w), hw, p, check=False)[0]
            except Exception:          # a Riccati equation without a stabilising solution scores 0
                tried[logs] = 0.0
        return tried[logs]

    for a in WEIGHT_GRID[0]:
        for b in WEIGHT_GRID[1]:
            for c in WEIGHT_GRID[2]:
                score((a, b, c))
    best = max(tried, key=lambda k: (tried[k], k))
    for j in range(3):
        for delta in (-0.5, 0.5):
            cand = list(best)
            cand[j] += delta
            score(tuple(cand))
    best = max(tried, key=lambda k: (tried[k], k))
    weights = LQWeights(10 ** best[0], 0.0, 10 ** best[1], 10 ** best[2])
    return {"weights": weights.__dict__, "roa_deg": tried[best], "tried": len(tried)}


def cached_region(loop: HardwareLoop, law: DiscreteLaw, hw: Hardware, p: Sequence[float]) -> tuple[float, bool]:
    """region_at_limit of the law, cached on disk by the law's numbers and the code that runs it (deterministic: same
    law, same code, same runs)."""
    key = json.dumps({"law": [law.Ac, law.Bu, law.By, law.Cc, law.Dc, law.E, law.u_max, law.rate, law.delay],
                      "p": list(p), "hw": hw.as_dict(), "v": 1}).encode()
    roa, converged = cached_json("roa", key + b"\0" + _simulation_key(loop),
                                 lambda: list(region_at_limit(loop, law, hw, p)))
    return roa, converged


@dataclass(frozen=True)
class LqgDesign:
    """The hardware-aware design: the law, its weights, the region at the limit, the bound and the ratio."""

    hardware: Hardware
    law: DiscreteLaw
    weights: LQWeights
    candidates: int
    roa_deg: float
    roa_converged: bool
    bound_deg: float | None
    bound_note: str
    loop_spectral_radius: float
    extra: dict = field(default_factory=dict)

    @property
    def ratio(self) -> float | None:
        return None if not self.bound_deg else self.roa_deg / self.bound_deg


def design_lqg(model: EmittedModel, p: Sequence[float], hw: Hardware, loop: HardwareLoop | None = None,
               bound: bool = True) -> LqgDesign:
    """Search the weights, build the law, measure its region at the limit and (``bound``) the CasADi bound."""
    loop = HardwareLoop(model) if loop is None else loop
    weights, _, tried = search_weights(loop, p, hw)
    law = lqg_law(model, p, hw, weights)
    A, B = model.linearization(p)
    rho = float(np.max(np.abs(np.linalg.eigvals(law.loop_matrix(*zoh(A, B, hw.dt))))))
    if not rho < 1.0:
        raise UnstableError(f"design at {hw.rate:g} Hz: the linearised loop of the observer-based law has spectral "
                            f"radius {rho:.6f} >= 1 (unstable)", "try a higher rate")
    roa, converged = cached_region(loop, law, hw, p)
    bound_deg, note = None, "not computed"
    if bound:
        bound_deg, note = _bound(model, p, hw.current_limit)
    return LqgDesign(hardware=hw, law=law, weights=weights, candidates=tried, roa_deg=roa, roa_converged=converged,
                     bound_deg=bound_deg, bound_note=note, loop_spectral_radius=rho)


def _bound(model: EmittedModel, p: Sequence[float], u_max: float) -> tuple[float | None, str]:
    """The lead's CasADi optimal-control bound (design/bound.py), cached on disk; (None, why) if unavailable."""
    def build() -> list[Any]:
        try:
            result = recoverable_tilt_bound(model, p, u_max)
        except BoundError as exc:
            return [None, f"the bound could not be computed: {exc}"]
        return [float(result.theta_max_deg), f"CasADi/IPOPT, horizon {result.horizon_s:g} s, converged "
                                              f"{result.converged}; {result.solver_note}"]

    # the generated model's manifest: the bound's optimal control problem integrates its plant_ode
    key = b"\0".join([json.dumps({"p": list(p), "u": u_max}).encode(),
                      (Path(model.directory) / "manifest.json").read_bytes(), sources(bound_module)])
    value, note = cached_json("bound", key, build)
    return value, str(note)


def design_report(d: LqgDesign, results: Sequence[ConditionResult]) -> dict[str, Any]:
    """The JSON of ``design --mode lqg``: the hardware, the law, the region and the bound, every condition."""
    law = d.law
    return {
        "mode": "lqg", "beyond_the_paper": True, "hardware": d.hardware.as_dict(), "sensor_set": law.sensor_set,
        "weights": d.weights.__dict__, "candidates_tried": d.candidates, "K": list(law.K),
        "kalman_gain": [list(r) for r in law.L], "loop_spectral_radius": d.loop_spectral_radius,
        "roa_at_limit_deg": d.roa_deg, "roa_converged": d.roa_converged, "bound_deg": d.bound_deg,
        "bound_note": d.bound_note, "roa_over_bound": d.ratio,
        "conditions": [{"name": r.condition.name, "duration_s": r.condition.duration, "verdict": r.verdict,
                        "converged": r.converged, "max_abs_theta_deg": math.degrees(r.stats.max_theta),
                        "max_abs_phi_d": r.stats.max_phi_d, "drift_rad_s": r.stats.drift,
                        "peak_current_a": r.peak_current, "rms_current_a": r.rms_current} for r in results],
        "balanced": all(r.verdict == "balanced" and r.converged for r in results),
    }


def run_design_lqg(args: Any) -> int:
    """``enuvo-gen design --mode lqg``: design for [hardware] (``--rate``/``--u-max`` override it), run every
    condition for 10 minutes (Python simulator), print a table (or ``--json``); exit 3 when one fails."""
    if args.out:
        raise UsageError("--out: design --mode lqg prints its report; export-c writes the lqg controller")
    params = load_parameters(args.params)
    hw = params.hardware.override(rate=args.rate, current_limit=args.u_max)
    model = load_model()
    p = params.plant_vector()
    loop = HardwareLoop(model)
    d = design_lqg(model, p, hw, loop)
    results = python_verdicts(loop, d.law, hw, p, gate_conditions())
    report = design_report(d, results)
    if args.json:
        print(json.dumps(report, indent=2, sort_keys=True))
    else:
        ratio = "no bound (design/bound.py missing)" if d.ratio is None else f"{100 * d.ratio:.1f} % of the bound " \
            f"{d.bound_deg:.2f} deg"
        driver = (f", voltage driver ({hw.supply_voltage:g} V supply, {hw.resistance:g} ohm, k_e {hw.k_e:g} V s/rad)"
                  if hw.voltage else "")
        print(f"lqg at {hw.rate:g} Hz ({law_text(d)}), limit +-{hw.current_limit:g} A{driver}: region at the limit "
              f"{d.roa_deg:.1f} deg ({ratio}); loop spectral radius {d.loop_spectral_radius:.6f}")
        print(f"| condition ({GATE_DURATION_S / 60:g} min) | verdict | halved substep agrees | peak current [A] |")
        print("|---|---|---|---|")
        for r in results:
            print(f"| {r.condition.name} | {r.verdict} | {'yes' if r.converged else 'no'} | {r.peak_current:.3g} |")
    bad = next((r for r in results if r.verdict != "balanced" or not r.converged), None)
    if bad is not None:
        raise UnstableError(f"design --mode lqg at {hw.rate:g} Hz: condition '{bad.condition.name}' "
                            f"{bad.verdict if bad.converged else 'changes its verdict with a halved substep'}")
    return 0


def law_text(d: LqgDesign) -> str:
    return f"{d.law.sensor_set}, delay {d.law.delay}, K = " + ", ".join(f"{v:.4g}" for v in d.law.K)


def lqg_toml(params: Any, d: LqgDesign, regenerate: str) -> str:
    """A parameter file (the schema every ``--params`` command reads) for an lqg export: the plant and gains of
    ``params``, the [hardware] the design used (options applied) and a [design] table of provenance (recorded,
    never evaluated: exporting the file again redoes the same deterministic design)."""
    src = Path(params.path).name
    header = [f"Written by enuvo-gen {__version__} export-c (mode lqg, beyond the paper; docs/design.md).",
              f"Reproduce with: {regenerate}"]
    info = {"mode": "lqg", "rate_hz": d.hardware.rate, "sensor_set": d.law.sensor_set,
            "K": list(d.law.K), "weights_theta_phi_phi_d": [d.weights.theta, d.weights.phi, d.weights.phi_d],
            "roa_at_limit_deg": d.roa_deg, "loop_spectral_radius": d.loop_spectral_radius,
            "source_parameter_sha256": params.sha256}
    if d.bound_deg is not None:
        info["bound_deg"] = d.bound_deg
    if "integral" in d.extra:          # --integral (design/integral.py): q_z and the anti-windup's time constant
        info.update(d.extra["integral"])
    if "cautious" in d.extra:          # --cautious (design/cautious.py): the box, the design point, the worst corner
        info.update({f"cautious_{k}": v for k, v in d.extra["cautious"].items()})

    def source(key: str) -> str:
        if key.startswith("hardware."):
            return f"from {src}, export-c's options applied (what the design used)"
        return f"from {src}" + ("" if key.startswith("plant.") else " (not used by lqg)")

    return parameter_file_text(dataclasses.replace(params, hardware=d.hardware), header, source,
                               tables={"design": info}, every_hardware_key=False)
