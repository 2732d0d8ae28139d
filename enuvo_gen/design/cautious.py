r"""The cautious first controller: one lqg law for every corner of an uncertainty box, and its corners' verdicts.

Beyond the paper, our design (issue 32, item 2; docs/design.md, "A cautious first controller"). The law is the
default's structure (``design/observer.py``: steady-state Kalman filter, LQ on the delayed plant, the clamp); what
changes is how its numbers are chosen. A **robust LQG by search over the box's corners**:

* **Candidates**: the LQ weights :math:`(q_\theta, q_\phi, q_{\dot\phi})` on the grid :data:`CAUTIOUS_GRID`,
  each designed (filter and LQ) at two points: the parameter file's values, and the box's *weakest robot* (every
  inertia at its high end, the torque gain at its low end, the rest the file's: :func:`weakest_point`).
* **Linear screen** (every corner, cheap): the discrete closed loop of the candidate's law (filter, delay line,
  no clamp) with each corner's exact ZOH plant (``DiscreteLaw.loop_matrix``) must decay at every corner at
  least :data:`MIN_DECAY_PER_S` (spectral radius :math:`\rho \le e^{-\sigma_\min T}`).
* **Nonlinear score** (every corner, clamped): from each corner, the gate's start from 5 deg and its push
  :math:`\dot\theta(0) = 1` rad/s with the declared hardware (noise of the fixed seed, encoder, bias, delay, the
  clamp at the limit) for :data:`SCREEN_S`; the score is the number of these runs that do not fall, ties broken by
  the *gentler* law (the smaller LQ gain on the tilt: less current per degree, the clamp reached later), then the
  larger worst-corner decay rate, then the grid's order.

The winner is exported; the gate (:func:`corner_verdicts`) then runs every corner under every condition of the
gate that does not change the plant (both bias signs from 5 deg, the pushes, the impulse: :func:`corner_conditions`)
for 10 minutes, each verdict counted only when the first ``CONVERGENCE_S`` seconds give the same verdict at 1 and 2
RK4 substeps per period and under the Dormand-Prince 5 formula (a second integrator). The search is cached in the
design store per plant, hardware and box (it runs about a minute cold), each corner's verdict per law and corner.
"""
import dataclasses
import json
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from ..errors import UnstableError
from ..sim.hardware_loop import HardwareLoop, impairments
from ..sim.linear import zoh
from .box import UncertaintyBox
from ..hardware import Hardware
from .lqg import (CONVERGENCE_S, GATE_DURATION_S, Condition, LqgDesign, _simulation_key, _stats, cached_region,
                  gate_conditions, plant_substeps)
from .observer import lqg_law
from ..io.store import cached_json, sources
from ..sim.law import DiscreteLaw, LQWeights
from ..sim.metrics import settling_time
from .verdict import WindowStats, settled

if TYPE_CHECKING:
    from ..sim.loader import EmittedModel

__all__ = ["CAUTIOUS_GRID", "MIN_DECAY_PER_S", "SCREEN_S", "DESIGN_POINTS", "CornerResult", "weakest_point",
           "worst_decay", "corner_conditions", "cautious_design", "corner_verdicts", "INTEGRATIONS", "GIVE_UP_RUN_S",
           "WHEEL_REST_BAND", "gives_up"]

#: log10 of (q_theta, q_phi, q_phi_d) tried (q_theta_d = 0, R = 1): heavier wheel weights than the default's grid,
#: since the box's slow corners (x0.2 friction, heavy wheel) need the wheel's mode damped.
CAUTIOUS_GRID = ((-2.0, -1.0, 0.0), (-4.0, -3.0, -2.0), (-3.0, -2.0, -1.0, 0.0))
#: The slowest decay [1/s] the linear loop may have at any corner (a time constant of 100 s, a sixth of the
#: 10-minute condition).
MIN_DECAY_PER_S = 0.01
#: Length [s] of the nonlinear score's runs (a fall after a push happens within the first second).
SCREEN_S = 3.0
#: Where a candidate's filter and LQ are designed: the file's values, or the box's weakest robot.
DESIGN_POINTS = ("file", "weakest")
#: The integrations that must give the same verdict over the first CONVERGENCE_S s: (method, substep factor).
INTEGRATIONS = (("rk4", 1), ("rk4", 2), ("dp5", 1))
#: Inertias a box may widen: the weakest robot has them at their high ends.
_INERTIAS = ("m", "M", "J_p", "J_t", "J_m")


@dataclass(frozen=True)
class CornerResult:
    """One corner under one condition: the 10-minute run's stats and verdict, whether the three integrations of
    its first CONVERGENCE_S s agree, peak and rms current [A]."""

    corner: str
    condition: str
    stats: WindowStats
    verdict: str
    converged: bool
    peak_current: float
    rms_current: float

    @property
    def passed(self) -> bool:
        return self.verdict == "balanced" and self.converged


def weakest_point(box: UncertaintyBox, names: Sequence[str], p: Sequence[float]) -> tuple[float, ...]:
    """The box's weakest robot: every widened inertia at its high end, the torque gain ``a`` at its low end, the
    rest the file's values (the least torque per inertia the box allows)."""
    out = [float(v) for v in p]
    for key, low, high in box.widened:
        if key in _INERTIAS:
            out[list(names).index(key)] *= high
        elif key == "a":
            out[list(names).index(key)] *= low
    return tuple(out)


def worst_decay(model: "EmittedModel", law: DiscreteLaw, plants: Sequence[Sequence[float]],
                discretised: dict | None = None) -> tuple[float, int]:
    """(the slowest decay rate [1/s] of the law's linear loop over ``plants``, the index of that plant): -ln(rho)/T
    of each plant's ZOH loop (negative: unstable there). ``discretised``: a dict the caller keeps across calls,
    {(plant, T): (Ad, Bd)}: the search screens every candidate on the same corners, and their ZOH (a matrix
    exponential each) was a fifth of a cautious export's time."""
    rates = []
    for q in plants:
        key = (tuple(float(v) for v in q), law.dt)
        if discretised is None or key not in discretised:
            A, B = model.linearization(q)
            pair = zoh(A, B, law.dt)
            if discretised is not None:
                discretised[key] = pair
        else:
            pair = discretised[key]
        rho = float(np.max(np.abs(np.linalg.eigvals(law.loop_matrix(*pair)))))
        rates.append(-math.log(rho) * law.rate if rho > 0 else math.inf)
    j = int(np.argmin(rates))
    return rates[j], j


def corner_conditions(duration: float = GATE_DURATION_S) -> tuple[Condition, ...]:
    """The gate's conditions that leave the plant as it is (both bias signs from 5 deg, the pushes, the impulse):
    each corner of the box is run under these (the m, l, J_p +-20 % conditions are the nominal gate's own box)."""
    return tuple(c for c in gate_conditions(duration) if not c.factors)


def _screen_runs(loop: HardwareLoop, law: DiscreteLaw, hw: Hardware, plants: Sequence[Sequence[float]]) -> int:
    """How many of the nonlinear score's runs (module doc) do not fall."""
    conditions = [c for c in corner_conditions() if c.impulse is None and c.bias_sign > 0]
    held = 0
    for q in plants:
        for c in conditions:
            imp = impairments(hw, bias_sign=c.bias_sign, noise=c.noise)
            run = loop.run(law, c.x0, SCREEN_S, imp, q, substeps=plant_substeps(law.rate), keep_xi=False)
            held += not run.fell
    return held


def _search(model: "EmittedModel", loop: HardwareLoop, p: Sequence[float], hw: Hardware,
            box: UncertaintyBox) -> dict[str, Any]:
    """The search of the module doc as JSON data: the winner's weights and design point, its score and the count
    of candidates."""
    names = list(model.config["plant_parameter_names"])
    plants = [c.plant(names, p) for c in box.corners()]
    points = {"file": tuple(p), "weakest": weakest_point(box, names, p)}
    best: tuple | None = None
    tried = 0
    discretised: dict = {}          # the corners' ZOH plants, shared by every candidate's screen
    for point in DESIGN_POINTS:
        for a in CAUTIOUS_GRID[0]:
            for b in CAUTIOUS_GRID[1]:
                for c in CAUTIOUS_GRID[2]:
                    tried += 1
                    try:
                        law = lqg_law(model, points[point], hw, LQWeights(10 ** a, 0.0, 10 ** b, 10 ** c))
                    except UnstableError:        # a Riccati equation without a stabilising solution: not a candidate
                        continue
                    decay, _ = worst_decay(model, law, plants, discretised)
                    if not decay >= MIN_DECAY_PER_S:
                        continue
                    score = (_screen_runs(loop, law, hw, plants), -abs(law.K[0]), decay)
                    if best is None or score > best[0]:
                        best = (score, point, (a, b, c))
    if best is None:
        return {"found": False, "tried": tried}
    (held, _, decay), point, logs = best
    return {"found": True, "tried": tried, "point": point, "logs": list(logs), "held": held, "decay": decay,
            "runs": 2 * len(plants)}


def cautious_design(model: "EmittedModel", p: Sequence[float], hw: Hardware, box: UncertaintyBox,
                    loop: HardwareLoop | None = None) -> LqgDesign:
    """The robust lqg law for ``box`` (module doc) as an :class:`LqgDesign` (region at the limit and spectral radius
    at the file's values); ``extra["cautious"]`` holds the box, the design point, the worst corner's decay and the
    score. UnstableError (exit 3) when no candidate's linear loop decays at every corner."""
    loop = HardwareLoop(model) if loop is None else loop
    key = json.dumps({"p": list(p), "hw": hw.as_dict(), "box": box.as_list(), "grid": CAUTIOUS_GRID,
                      "min_decay": MIN_DECAY_PER_S, "screen_s": SCREEN_S, "v": 2}, sort_keys=True).encode()
    found = cached_json("cautious", key + b"\0" + _simulation_key(loop) + b"\0" + _own_source(),
                        lambda: _search(model, loop, p, hw, box))
    if not found["found"]:
        raise UnstableError(f"cautious design at {hw.rate:g} Hz: none of the {found['tried']} candidates' linear "
                            f"loops decays at every corner of the box ({box.text()}) by {MIN_DECAY_PER_S:g} /s",
                            "declare a narrower --box")
    names = list(model.config["plant_parameter_names"])
    point = tuple(p) if found["point"] == "file" else weakest_point(box, names, p)
    log_theta, log_phi, log_phi_d = found["logs"]
    weights = LQWeights(10 ** log_theta, 0.0, 10 ** log_phi, 10 ** log_phi_d)
    law = lqg_law(model, point, hw, weights)
    corners = box.corners()
    decay, worst = worst_decay(model, law, [c.plant(names, p) for c in corners])
    nominal_decay, _ = worst_decay(model, law, [p])
    roa, converged = cached_region(loop, law, hw, p)
    info = {"box": box.as_list(), "box_text": box.text(), "corners": len(corners), "design_point": found["point"],
            "worst_corner": corners[worst].label, "worst_corner_decay_per_s": decay,
            "nominal_decay_per_s": nominal_decay, "screen_held": f"{found['held']}/{found['runs']}",
            "candidates": found["tried"]}
    rho = math.exp(-nominal_decay / hw.rate)
    return LqgDesign(hardware=hw, law=law, weights=weights, candidates=found["tried"], roa_deg=roa,
                     roa_converged=converged, bound_deg=None, bound_note="not computed for a cautious design",
                     loop_spectral_radius=rho, extra={"cautious": info})


def _own_source() -> bytes:
    """This module's source: a changed search or corner run is a new store entry, never a stale hit."""
    return sources(__file__)


def _corner_result(loop: HardwareLoop, law: DiscreteLaw, hw: Hardware, q: Sequence[float],
                   c: Condition) -> dict[str, Any]:
    """One corner under one condition as JSON data (:class:`CornerResult`'s fields but the names)."""
    n = plant_substeps(law.rate)
    imp = impairments(hw, bias_sign=c.bias_sign, noise=c.noise, impulse=c.impulse)
    run = loop.run(law, c.x0, c.duration, imp, q, substeps=n, keep_xi=False)
    stats = _stats(run)
    short = min(CONVERGENCE_S, c.duration)
    verdicts = {settled(_stats(loop.run(law, c.x0, short, imp, q, substeps=n * f, keep_xi=False, method=m)))
                for m, f in INTEGRATIONS}
    return {"stats": dataclasses.asdict(stats), "verdict": settled(stats), "converged": len(verdicts) == 1,
            "peak": float(np.max(np.abs(run.u))), "rms": float(np.sqrt(np.mean(run.u ** 2)))}


def corner_verdicts(model: "EmittedModel", law: DiscreteLaw, hw: Hardware, p: Sequence[float], box: UncertaintyBox,
                    conditions: Sequence[Condition] | None = None, stop_at_failure: bool = True
                    ) -> list[CornerResult]:
    """Every corner of ``box`` under every one of ``conditions`` (default :func:`corner_conditions`) on the Python
    simulator with the law's matrices (module doc); each result cached in the design store by the law, the
    hardware, the corner's plant, the condition and the code. ``stop_at_failure``: return after the first corner
    that fails (the refusal needs one)."""
    loop = HardwareLoop(model)
    names = list(model.config["plant_parameter_names"])
    conditions = corner_conditions() if conditions is None else conditions
    base = json.dumps({"law": repr(law), "hw": hw.as_dict(), "short_s": CONVERGENCE_S, "integrations": INTEGRATIONS,
                       "v": 1}, sort_keys=True).encode() + b"\0" + _simulation_key(loop) + b"\0" + _own_source()
    out = []
    for corner in box.corners():
        q = corner.plant(names, p)
        for c in conditions:
            doc = cached_json("cautious-verdict", base + repr((q, c)).encode(),
                              lambda: _corner_result(loop, law, hw, q, c))
            out.append(CornerResult(corner.label, c.name, WindowStats(**doc["stats"]), doc["verdict"],
                                    doc["converged"], doc["peak"], doc["rms"]))
        if stop_at_failure and not all(r.passed for r in out[-len(conditions):]):
            break
    return out


#: The give-up comparison's run: noiseless from 5 deg at the file's values, this long [s].
GIVE_UP_RUN_S = 60.0
#: The wheel counts as at rest once |phi'| stays within this [rad/s] (the tilt: sim/metrics' 0.5 deg band).
WHEEL_REST_BAND = 0.1


def _settling(loop: HardwareLoop, law: DiscreteLaw, hw: Hardware, p: Sequence[float]) -> tuple[float | None, ...]:
    """(tilt settling time [s], wheel at rest [s], peak current [A]) of a noiseless clamped run from 5 deg."""
    imp = impairments(hw, bias_sign=0.0, noise=False)
    c = corner_conditions()[0]
    run = loop.run(law, c.x0, GIVE_UP_RUN_S, imp, p, substeps=plant_substeps(law.rate), keep_xi=False)
    if run.fell:
        return None, None, float(np.max(np.abs(run.u)))
    return (settling_time(run.t, run.x[:, 0]), settling_time(run.t, run.x[:, 3], WHEEL_REST_BAND),
            float(np.max(np.abs(run.u))))


def gives_up(model: "EmittedModel", p: Sequence[float], cautious: LqgDesign,
             default: LqgDesign) -> list[tuple[str, float | None, float | None]]:
    """What the cautious law gives up against the default lqg at the file's values, measured: (figure, cautious,
    default) for the region at the limit [deg], the slowest linear mode's time constant [s], the tilt's settling
    time and the wheel's time to rest from 5 deg [s] (None: not within GIVE_UP_RUN_S), the peak current from 5 deg
    [A] and the LQ gain on the tilt [A/rad]."""
    loop = HardwareLoop(model)
    hw = cautious.hardware
    figures = []
    for d in (cautious, default):
        decay, _ = worst_decay(model, d.law, [p])
        figures.append((d.roa_deg, 1.0 / decay if decay > 0 else None, *_settling(loop, d.law, hw, p), d.law.K[0]))
    names = ("region at the limit from rest [deg]", "slowest mode of the linear loop, time constant [s]",
             "tilt settling time from 5 deg (0.5 deg band) [s]",
             f"wheel at rest from 5 deg (abs phi' <= {WHEEL_REST_BAND:g} rad/s) [s]", "peak current from 5 deg [A]",
             "LQ gain on the tilt [A/rad]")
    return [(name, a, b) for name, a, b in zip(names, figures[0], figures[1])]
