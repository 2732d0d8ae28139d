"""Beyond the paper: region of attraction along theta(0), and robustness to plant-parameter errors.

The runs of each controller (all angles, or all plants, and their checks at half the substep) go through
:class:`~enuvo_gen.sim.batch.BatchRunner`: one compiled loop over the starts, on every usable CPU.
"""
import sys

import numpy as np

from .batch import BatchRunner
from .controllers import CONTROLLER_NAMES, controller
from .convergence import VERDICT
from .metrics import recovered
from .scenarios import initial_state
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from collections.abc import Sequence

    from enuvo_gen.params import Parameters

    from .controllers import ControllerSpec
    from .loader import EmittedModel
    from .simulate import Simulator

__all__ = ["ROA_ANGLES", "ROBUST_KEYS", "recovered", "region_of_attraction", "robustness", "sweep"]

#: theta(0) grid of the region of attraction [deg]: 1 deg resolution up to 89 deg.
ROA_ANGLES = tuple(float(d) for d in range(1, 90))
#: Plant parameters perturbed in the robustness study (names in the plant vector).
ROBUST_KEYS = ("m", "l", "J_p")


def _progress(total: int, desc: str, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, file=sys.stderr, disable=not enabled, leave=False)


def region_of_attraction(sim: "Simulator", specs: "Sequence[ControllerSpec]", duration: float = 10.0,
                         progress: bool = True, jobs: int | None = None) -> dict[str, Any]:
    """Per controller: recovered and converged flags per theta(0) in :data:`ROA_ANGLES` (each run
    repeated with the plant substep halved: verdict and settling time, ``convergence.VERDICT``);
    ``largest_deg`` is the largest angle up to which every angle from 1 deg is recovered and
    converged (0 if 1 deg is not);
    ``any_recovered_deg`` lists every angle recovered with a converged verdict."""
    out = {}
    runner = BatchRunner(sim, jobs)
    with _progress(len(specs) * len(ROA_ANGLES), "region of attraction", progress) as bar:
        for spec in specs:
            flags, conv = [], []
            for run, record in runner.checked(spec, [initial_state(d) for d in ROA_ANGLES], duration,
                                              criterion=VERDICT):
                flags.append(run.recovered)
                conv.append(record["converged"])
                bar.update(1)
            largest = 0
            for deg, ok, c in zip(ROA_ANGLES, flags, conv):
                if not (ok and c):
                    break
                largest = int(deg)
            out[spec.name] = {"label": spec.label, "theta0_deg": list(ROA_ANGLES), "recovered": flags,
                              "converged": conv, "largest_deg": largest,
                              "any_recovered_deg": [int(d) for d, ok, c in zip(ROA_ANGLES, flags, conv) if ok and c],
                              "unconverged_deg": [int(d) for d, c in zip(ROA_ANGLES, conv) if not c]}
    return out


def robustness(sim: "Simulator", model: "EmittedModel", specs: "Sequence[ControllerSpec]", samples: int = 200,
               seed: int = 1, spread: float = 0.2, theta0_deg: float = 5.0, duration: float = 10.0,
               progress: bool = True, jobs: int | None = None) -> dict[str, Any]:
    """Monte-Carlo: m, l, J_p of the plant each scaled by U(1 - spread, 1 + spread) (seeded),
    against every controller's unchanged nominal model. Fraction recovered (with a converged verdict:
    the run repeated with the plant substep halved agrees), number unconverged, worst settling time."""
    names = model.config["plant_parameter_names"]
    idx = [names.index(k) for k in ROBUST_KEYS]
    rng = np.random.default_rng(seed)
    runner = BatchRunner(sim, jobs)
    factors = rng.uniform(1 - spread, 1 + spread, size=(samples, len(idx)))
    result: dict[str, Any] = {"samples": samples, "seed": seed, "spread": spread, "theta0_deg": theta0_deg,
              "perturbed": list(ROBUST_KEYS), "duration_s": duration, "controllers": {}}
    with _progress(len(specs) * samples, "robustness", progress) as bar:
        for spec in specs:
            n_ok, n_bad, worst = 0, 0, None
            plants = []
            for f in factors:
                p = np.array(spec.nominal, dtype=float)
                p[idx] *= f
                plants.append(tuple(p))
            x0s = [initial_state(theta0_deg)] * samples
            for run, record in runner.checked(spec, x0s, duration, plants, criterion=VERDICT):
                if not record["converged"]:
                    n_bad += 1
                elif run.recovered:
                    n_ok += 1
                    ts = run.settling_time_s
                    worst = ts if worst is None or ts is None else max(worst, ts)
                bar.update(1)
            result["controllers"][spec.name] = {"label": spec.label, "fraction_recovered": n_ok / samples,
                                                "unconverged": n_bad, "worst_settling_s": worst}
    return result


def sweep(sim: "Simulator", model: "EmittedModel", params: "Parameters | None" = None,
          names: "Sequence[str]" = CONTROLLER_NAMES, samples: int = 200, seed: int = 1,
          progress: bool = True, jobs: int | None = None) -> dict[str, Any]:
    """Both studies for the controllers ``names`` (paper's and labelled variants); the runs of each controller
    go through one compiled loop (``batch.py``) on ``jobs`` threads (default: every CPU this process may use)."""
    specs = [controller(model, n, params) for n in names]
    return {"rate_hz": sim.options.rate,
            "roa": region_of_attraction(sim, specs, progress=progress, jobs=jobs),
            "robustness": robustness(sim, model, specs, samples=samples, seed=seed, progress=progress, jobs=jobs)}
