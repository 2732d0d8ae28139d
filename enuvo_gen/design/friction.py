r"""Coulomb friction compensation on the lqg law with integral action (our own design, beyond the paper).

Beyond the paper and beyond issue 27's text (docs/floor.md, "Coulomb friction compensation"). Why the integral
law hunts: the gearbox's Coulomb friction :math:`\tau_c\tanh(\dot\phi/\omega_c)` acts between body and wheel like
viscous friction whose coefficient grows without bound as the wheel's speed falls (its describing function is
:math:`4\tau_c/(\pi A\omega)` on :math:`\dot\phi`), and the linear loop of the integral law is stable only up to
:math:`16\times` the paper's viscous :math:`c` (spectral radius 1 at 16.6x); at small amplitude the friction is
beyond that, so the rest grows into the cycle whose amplitude brings the friction's equivalent damping back to
the margin -- amplitude proportional to :math:`\tau_c`, as measured. The loop tolerates *negative* viscous
friction far better (stable down to :math:`-30\times c`), so the cure is to cancel the friction from the command,
and to err on the side of over-compensation:

.. math::
    u_k = \mathrm{clamp}\bigl(u^\mathrm{cmd}_k + \hat c\,\tanh(\hat{\dot\phi}_{k|k}/w),\ \pm u_\max\bigr),

:math:`\hat{\dot\phi}_{k|k}` the filter's wheel-rate estimate (row :math:`\dot\phi` of
:math:`(I - LC)\eta + Ly`), :math:`w` = :data:`SIGN_WIDTH` (wide against the estimate's noise at rest, narrow
against the friction's sign change), and :math:`\hat c` = :data:`COMPENSATED_FACTOR` times the declared Coulomb
friction (derive/floor_parameters.py's ``tau_c``, 0.015 A equivalent): the top of the range issue 27's gate tries
(0, 1x, 2x), so that the friction is never under-compensated there. The filter's update is fed
:math:`u_k - \hat c\tanh(\cdot)`: the current its friction-free model sees once the friction is cancelled; the
anti-windup sees the same (zero unless the clamp cuts). The term is not linear in :math:`(\xi, y)`, so the law is
not a :class:`~enuvo_gen.sim.law.DiscreteLaw`; it is simulated by ``sim/floor_loop.py``
(:class:`~enuvo_gen.sim.floor_loop.FrictionCompensation`), and :func:`coulomb_design` puts it into the law record
(``DiscreteLaw.coulomb``, with ``Cv``/``Dv`` the wheel-rate estimate's rows) that ``export-c --integral --coulomb
AMPS`` prints into ``enuvo_lqg.c`` (docs/export.md, "Coulomb friction compensation").

``python -m enuvo_gen.design.friction`` measures the travel's peak to peak over the last :data:`WINDOW_S` of
:data:`DURATION_S` from the gate's 5 deg start with the IMU noise at Coulomb 0, 1x, 2x the declared value and
0.01 / 0.02 / 0.05 A, under RK4 at 8 and 16 and Dormand-Prince 5 at 8 substeps (floor_findings.CYCLE_INTEGRATIONS).
"""
import argparse
import dataclasses
import json
import math
from typing import Sequence

import numpy as np

from ..params import load_parameters
from ..sim.floor_loop import FloorConditions, FloorLoop, FrictionCompensation, ImuModel, Supply, wheel_travel
from ..sim.loader import load_model
from .floor_findings import CYCLE_INTEGRATIONS, CYCLE_SMOOTHING
from .floor_gate import TRAVEL_BOUND_M
from .integral import integral_law
from .lqg import GATE_THETA0_DEG, LqgDesign, design_lqg
from ..errors import UsageError
from ..sim.law import DiscreteLaw, measurement_matrix

__all__ = ["DECLARED_COULOMB_A", "COMPENSATED_FACTOR", "SIGN_WIDTH", "DURATION_S", "WINDOW_S", "COULOMB_RANGE_A",
           "compensation", "check_coulomb", "coulomb_design", "travel_pp", "measure", "main"]

#: The declared Coulomb friction [A equivalent] (derive/floor_parameters.py's tau_c default: 0.015 A x a).
DECLARED_COULOMB_A = 0.015
#: The compensated friction is this times the declared: the top of the range the gate tries (0, 1x, 2x).
COMPENSATED_FACTOR = 2.0
#: The smooth sign's width [rad/s] (docs/floor.md: 0.02 against 0.1 rad/s, measured).
SIGN_WIDTH = 0.02
#: Each run [s] and the window at its end its travel is judged over [s] (issue 27: the last minute).
DURATION_S = 300.0
WINDOW_S = 60.0
#: The Coulomb frictions measured [A equivalent]: 0, 1x, 2x the declared value, then issue 27's 0.01 / 0.02 / 0.05.
FRICTIONS_A = (0.0, DECLARED_COULOMB_A, 2 * DECLARED_COULOMB_A, 0.01, 0.02, 0.05)
#: ``--coulomb AMPS``'s range [A equivalent] (0: off): up to 0.1 A, where c_hat = 0.2 A is a fifth of the shipped
#: robot's 1 A limit; issue 27 names 0.01-0.05 A. Inside it the export's gate still decides (0, 1x, 2x gated).
COULOMB_RANGE_A = (0.0, 0.1)


def check_coulomb(amps: float) -> float:
    """``amps`` [A] when it is a finite number in :data:`COULOMB_RANGE_A`, else UsageError naming ``--coulomb``."""
    low, high = COULOMB_RANGE_A
    if not (isinstance(amps, (int, float)) and math.isfinite(amps) and low <= amps <= high):
        raise UsageError(f"--coulomb {amps}: the declared Coulomb friction must be a number of A (equivalent "
                         f"current) in [{low:g}, {high:g}] (0: no compensation)")
    return float(amps)


def coulomb_design(d: LqgDesign, declared_a: float) -> LqgDesign:
    """The integral design ``d`` with Coulomb friction compensation of :data:`COMPENSATED_FACTOR` x ``declared_a``
    [A] in its law (``DiscreteLaw.coulomb`` = (c_hat, :data:`SIGN_WIDTH`), ``Cv``/``Dv`` of :func:`compensation`);
    ``extra["coulomb"]`` says what was declared and compensated. ``declared_a`` 0: ``d`` unchanged."""
    if declared_a == 0.0:
        return d
    comp = compensation(d.law, d.law.sensor_set, COMPENSATED_FACTOR * declared_a)
    law = dataclasses.replace(d.law, coulomb=(comp.current, comp.width), Cv=comp.Cv, Dv=comp.Dv)
    return dataclasses.replace(d, law=law, extra={**d.extra, "coulomb": {
        "declared_a": declared_a, "factor": COMPENSATED_FACTOR, "c_hat_a": comp.current, "width": comp.width}})


def compensation(law: DiscreteLaw, sensor_set: str, current: float = COMPENSATED_FACTOR * DECLARED_COULOMB_A,
                 width: float = SIGN_WIDTH) -> FrictionCompensation:
    """The compensation of ``current`` [A] for ``law`` (its filter's gain L and measurements ``sensor_set``): the
    wheel-rate estimate's rows, row phi' of (I - L C) on the filter's state and of L on y, zero on the rest of xi
    (the delay line, the integral)."""
    L = np.array(law.L)
    ne = L.shape[0]
    row = (np.eye(ne) - L @ measurement_matrix(sensor_set))[3]
    Cv = np.concatenate([row, np.zeros(len(law.states) - ne)])
    return FrictionCompensation(current, width, tuple(float(v) for v in Cv), tuple(float(v) for v in L[3]))


def travel_pp(x: np.ndarray, wheel_radius: float, rate: float, window_s: float = WINDOW_S) -> float:
    """The axle's travel peak to peak [m] over the last ``window_s`` of the states ``x`` (n x 4)."""
    s = wheel_radius * (x[:, 0] + x[:, 2])
    return float(np.ptp(s[-int(round(window_s * rate)):]))


def measure(loop: FloorLoop, law: DiscreteLaw, comp: FrictionCompensation | None, p: Sequence[float], supply: Supply,
            quantum: float, wheel_radius: float, torque_constant: float,
            frictions: Sequence[float] = FRICTIONS_A) -> list[dict[str, object]]:
    """One row per friction [A]: the travel's peak to peak over the last window [m] under each integration,
    whether any run fell and whether all three are within the issue's 1 cm (the verdict, which must agree)."""
    rows = []
    x0 = (math.radians(GATE_THETA0_DEG), 0.0, 0.0, 0.0)
    for amps in frictions:
        floor = FloorConditions(coulomb_torque=torque_constant * amps, coulomb_smoothing=CYCLE_SMOOTHING)
        runs = [loop.run(law, x0, DURATION_S, floor, ImuModel(noise=True), supply, p_plant=p, quantum=quantum,
                         method=method, substeps=n, compensation=comp) for method, n in CYCLE_INTEGRATIONS]
        pp = [travel_pp(r.x, wheel_radius, law.rate) for r in runs]
        fell = any(r.fell for r in runs)
        verdicts = [not fell and v <= TRAVEL_BOUND_M for v in pp]
        rows.append({"coulomb_a": amps, "travel_pp_m": pp, "fell": fell, "within_1cm": verdicts[0],
                     "agree": len(set(verdicts)) == 1,
                     "max_abs_travel_m": [float(np.max(np.abs(wheel_travel(r, wheel_radius)[-int(WINDOW_S * law.rate):]
                                                               - wheel_travel(r, wheel_radius)[0]))) for r in runs]})
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m enuvo_gen.design.friction [--without]``: the --integral law as export-c designs it, with the
    compensation (``--without``: the law alone, the baseline), measured by :func:`measure`, printed as JSON."""
    parser = argparse.ArgumentParser(prog="python -m enuvo_gen.design.friction")
    parser.add_argument("--without", action="store_true", help="the integral law without the compensation")
    parser.add_argument("--factor", type=float, default=COMPENSATED_FACTOR, help="c_hat / the declared friction")
    args = parser.parse_args(argv)
    params = load_parameters()
    model, p, hw = load_model(), params.plant_vector(), params.hardware
    law = integral_law(model, p, hw, design_lqg(model, p, hw, bound=False).weights)
    comp = None if args.without else compensation(law, hw.sensor_set, args.factor * DECLARED_COULOMB_A)
    names = list(model.config["plant_parameter_names"])
    rows = measure(FloorLoop(model), law, comp, p, Supply(hw.supply_voltage, hw.resistance, hw.k_e), hw.phi_quantum,
                   p[names.index("r_t")], p[names.index("a")])
    print(json.dumps({"compensation": None if comp is None else {"current_a": comp.current, "width": comp.width},
                      "integrations": CYCLE_INTEGRATIONS, "duration_s": DURATION_S, "window_s": WINDOW_S,
                      "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
