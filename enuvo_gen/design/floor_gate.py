r"""The real floor's gate of the lqg law with integral action: slopes, an offset centre of mass and the IMU's fusion.

Beyond the paper (issue 27 item 4; docs/floor.md, "Integral action"; docs/export.md, ``--integral``). Each
condition runs the law on the real-floor plant (``sim/floor_loop.py``: the generated ``floor_plant_ode`` with slope
:math:`\alpha` and centre-of-gravity offset :math:`\beta`, the accelerometer fused with the gyro as the law's tilt,
the supply's window) for :data:`~enuvo_gen.design.lqg.GATE_DURATION_S` from
:math:`\theta(0) =` :data:`~enuvo_gen.design.lqg.GATE_THETA0_DEG`, with the IMU's datasheet noise. The travel is the
axle's along the floor, :math:`s = r_t(\theta + \phi)` (derive/floor.py), from where the run started. A condition
**holds** when the robot did not fall and over the last :data:`WINDOW_S` seconds

* :math:`\max|s - s(0)| \le` :data:`TRAVEL_BOUND_M` (back where it started: a creep or a hunting cycle fails),
* :math:`\max|\theta - \bar\theta| \le` ``SETTLE_THETA_DEG`` about its mean :math:`\bar\theta` (the balance point is
  the statics' :math:`\theta^*`, not 0, on a slope or with an offset),
* :math:`\max|\dot\phi| \le` ``SETTLE_PHI_D``;

and the verdict is the same with the plant's substep halved (the gate's convergence check) and under the
fifth-order Dormand-Prince formula (``sim/floor_loop.py``'s second integrator). Coulomb friction is
not gated (the integral law does not cure its hunting, docs/floor.md): :func:`hunting` measures the cycle's
amplitude for the README. Results are kept in the design store, keyed by the law, the plant and this code.

The runs are made by a :class:`FloorRunner`: the Python :class:`~enuvo_gen.sim.floor_loop.FloorLoop` (the default,
the law's matrices in double), or export-c's ``export/floor_harness.CFloorLoop``, the same loop in C around the
exported law's own C (its ``identity``, the built program's bytes, joins the store key; its ``workers`` runs go
two at a time).
"""
import json
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Protocol, Sequence

import numpy as np

from ..sim.floor_loop import FloorConditions, FloorLoop, ImuModel, Supply, wheel_travel
from ..sim.hardware_loop import HwRun
from ..sim.loader import EmittedModel
from . import floor_findings
from .floor_findings import CYCLE_INTEGRATIONS, CYCLE_SMOOTHING, limit_cycle
from ..hardware import Hardware
from .lqg import GATE_DURATION_S, GATE_THETA0_DEG, plant_substeps
from ..sim.law import DiscreteLaw
from ..io.store import cached_json, sources
from .verdict import SETTLE_PHI_D, SETTLE_THETA_DEG

__all__ = ["FloorRunner", "TRAVEL_BOUND_M", "WINDOW_S", "FloorCondition", "FloorRow", "HuntRow", "floor_conditions",
           "floor_stats", "floor_verdict", "floor_gate", "hunting", "HUNT_COULOMB_FACTORS", "HUNT_INTEGRATIONS",
           "HUNT_WINDOW_S", "GATED_COULOMB_FACTORS", "integrations"]

#: The travel bound over the last window [m] (issue 27 item 4: back within 1 cm of where it started).
TRAVEL_BOUND_M = 0.01
#: The last window the verdict reads [s] (issue 27: "the wheel's travel over the last minute").
WINDOW_S = 60.0
#: The table's Coulomb friction (derive/floor_parameters.py: 0.015 A equivalent) times these: the hunting measured.
HUNT_COULOMB_FACTORS = (1.0, 2.0)
#: A compensated law's (``--coulomb AMPS``, design/friction.py) gated Coulomb rows: the declared friction times these
#: (issue 27 item 4: 0, 1x and 2x the declared value).
GATED_COULOMB_FACTORS = (0.0, 1.0, 2.0)
#: (method, substeps per period) of the hunting runs: floor_findings.CYCLE_INTEGRATIONS (RK4 at 8 and 16, DP5 at 8:
#: the friction's stiffness needs the small step), and the window [s] its peak-to-peak and period are measured over.
HUNT_INTEGRATIONS = CYCLE_INTEGRATIONS
HUNT_WINDOW_S = 300.0


class FloorRunner(Protocol):
    """What runs a condition: ``sim/floor_loop.FloorLoop`` (Python, the law's matrices) or
    ``export/floor_harness.CFloorLoop`` (the exported C); ``run`` takes FloorLoop.run's arguments."""

    def run(self, law: DiscreteLaw, x0: Sequence[float], duration: float, floor: FloorConditions,
            imu: ImuModel, supply: Supply | None, p_plant: Sequence[float] | None, quantum: float, method: str,
            substeps: int) -> HwRun: ...


def integrations(rate: float) -> tuple[tuple[str, int], ...]:
    """(method, substeps per period) of a condition's three runs at ``rate`` [Hz]: RK4 at the gate's plant substeps
    (design/lqg.plant_substeps), RK4 at the halved step, Dormand-Prince 5 at the base step."""
    base = plant_substeps(rate)
    return (("rk4", base), ("rk4", 2 * base), ("dp5", base))
#: The accelerometer's x bias tried [m/s^2] (50 mg, the MPU-6050's zero-g tolerance; docs/floor.md).
ACCEL_BIAS = 0.05 * 9.80665


@dataclass(frozen=True)
class FloorCondition:
    """One condition: its name, slope alpha and offset beta [deg], the IMU's biases (accelerometer x [m/s^2],
    gyro [rad/s]); Coulomb friction off (it is reported by :func:`hunting`, not gated)."""

    name: str
    slope_deg: float = 0.0
    cog_deg: float = 0.0
    accel_bias: float = 0.0
    gyro_bias: float = 0.0

    def floor(self) -> FloorConditions:
        return FloorConditions(slope=math.radians(self.slope_deg), cog_offset=math.radians(self.cog_deg),
                               coulomb_torque=0.0)

    def imu(self) -> ImuModel:
        return ImuModel(noise=True, accel_bias=(self.accel_bias, 0.0), gyro_bias=self.gyro_bias)


def floor_conditions(hw: Hardware) -> tuple[FloorCondition, ...]:
    """Slopes +-5 deg, offsets +-3 deg, both combined with the same sign, and the IMU's fusion with its biases of
    both signs (accelerometer 50 mg, the gyro's declared [hardware] gyro_bias) on a level floor."""
    g = math.radians(hw.gyro_bias)
    return (FloorCondition("slope +5 deg", slope_deg=5.0), FloorCondition("slope -5 deg", slope_deg=-5.0),
            FloorCondition("centre of mass +3 deg, level", cog_deg=3.0),
            FloorCondition("centre of mass -3 deg, level", cog_deg=-3.0),
            FloorCondition("slope +5 deg, centre of mass +3 deg", slope_deg=5.0, cog_deg=3.0),
            FloorCondition("slope -5 deg, centre of mass -3 deg", slope_deg=-5.0, cog_deg=-3.0),
            FloorCondition(f"IMU biases +50 mg, +{hw.gyro_bias:g} deg/s, level", accel_bias=ACCEL_BIAS, gyro_bias=g),
            FloorCondition(f"IMU biases -50 mg, -{hw.gyro_bias:g} deg/s, level", accel_bias=-ACCEL_BIAS,
                           gyro_bias=-g))


@dataclass(frozen=True)
class FloorRow:
    """A condition's verdict and numbers: the travel s - s(0) at the end and its largest |.| over the last window
    [m] (base run; ``halved_travel_m``, ``dp5_travel_m``: the end travel at the halved substep and by
    Dormand-Prince 5), the largest |theta - mean| [deg] and |phi'| [rad/s] there, the current held at the end [A];
    ``converged``: the three runs' verdicts agree."""

    name: str
    verdict: str
    converged: bool
    travel_m: float
    max_travel_m: float
    halved_travel_m: float
    dp5_travel_m: float
    theta_spread_deg: float
    max_phi_d: float
    current_a: float

    @property
    def passed(self) -> bool:
        return self.converged and self.verdict == "holds"


@dataclass(frozen=True)
class HuntRow:
    """The Coulomb hunting cycle of one friction: its equivalent current [A], the travel's peak to peak [m] and
    period [s] under each of :data:`HUNT_INTEGRATIONS`."""

    coulomb_a: float
    travel_pp_m: tuple[float, ...]
    period_s: tuple[float, ...]
    fell: bool
    verdicts: tuple[str, ...] = ()       # floor_verdict of each run over its last WINDOW_S (gated with --coulomb)
    max_travel_m: tuple[float, ...] = ()  # its largest |travel| there [m]

    @property
    def passed(self) -> bool:
        """Every run holds (the same verdict under the three integrations)."""
        return bool(self.verdicts) and set(self.verdicts) == {"holds"}

    @property
    def converged(self) -> bool:
        return len(set(self.verdicts)) == 1

    @property
    def name(self) -> str:
        return f"Coulomb friction {self.coulomb_a:g} A, level"

    @property
    def verdict(self) -> str:
        return next((v for v in self.verdicts if v != "holds"), "holds")


def floor_stats(run: HwRun, wheel_radius: float, window_s: float = WINDOW_S) -> dict[str, float]:
    """The verdict's numbers of ``run`` over its last ``window_s`` seconds (module doc)."""
    s = wheel_travel(run, wheel_radius)
    s = s - s[0]
    w = slice(max(0, len(run.t) - int(round(window_s / (run.t[1] - run.t[0])))), None)
    theta = run.x[w, 0]
    return {"travel_m": float(s[-1]), "max_travel_m": float(np.max(np.abs(s[w]))),
            "theta_spread_deg": float(math.degrees(np.max(np.abs(theta - np.mean(theta))))),
            "max_phi_d": float(np.max(np.abs(run.x[w, 3]))), "current_a": float(np.mean(run.u[w])),
            "fell": bool(run.fell or run.t[-1] < run.duration - 1e-9 * max(1.0, run.duration))}


def floor_verdict(stats: dict[str, float]) -> str:
    """"holds", or what failed (module doc)."""
    if stats["fell"]:
        return "fell"
    if not stats["max_travel_m"] <= TRAVEL_BOUND_M:
        return f"not held (|travel| {100 * stats['max_travel_m']:.3g} cm > {100 * TRAVEL_BOUND_M:g} cm)"
    if not stats["theta_spread_deg"] <= SETTLE_THETA_DEG:
        return f"not settled (|theta - mean| {stats['theta_spread_deg']:.3g} deg > {SETTLE_THETA_DEG:g} deg)"
    if not stats["max_phi_d"] <= SETTLE_PHI_D:
        return f"not settled (|phi'| {stats['max_phi_d']:.3g} rad/s > {SETTLE_PHI_D:g} rad/s)"
    return "holds"


def _named(model: EmittedModel, p: Sequence[float], name: str) -> float:
    return float(p[list(model.config["plant_parameter_names"]).index(name)])


def _key(model: EmittedModel, p: Sequence[float], law: DiscreteLaw, hw: Hardware, what: str,
         loop: "FloorRunner | None" = None) -> bytes:
    """What a stored gate or hunting depends on: the law, the plant, the hardware, this code and the runner (the
    Python loop's source, or a C runner's ``identity``: its built program's bytes)."""
    doc = {"law": [law.Ac, law.Bu, law.By, law.Cc, law.Dc, law.E, law.u_max, law.rate, law.delay], "p": list(p),
           "hw": hw.as_dict(), "what": what, "v": 1}
    if law.coulomb:         # the compensated law (design/friction.py); the key of a law without it is as it was
        doc["coulomb"] = [law.coulomb, law.Cv, law.Dv]
    runner = getattr(loop, "identity", None)
    parts = [json.dumps(doc).encode(), (Path(model.directory) / "manifest.json").read_bytes(),
             sources(__file__, floor_findings, FloorLoop.run.__code__.co_filename)]
    return b"\0".join(parts + ([b"runner", runner] if runner is not None else []))


def _parallel(loop: "FloorRunner", jobs: Sequence[Callable[[], Any]]) -> list[Any]:
    """Every job's result in order: two at a time for a runner that says it may (``workers``: the C runner's runs
    are processes), else one after the other."""
    workers = int(getattr(loop, "workers", 1))
    if workers <= 1:
        return [job() for job in jobs]
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(lambda job: job(), jobs))


def floor_gate(model: EmittedModel, p: Sequence[float], law: DiscreteLaw, hw: Hardware,
               loop: "FloorRunner | None" = None) -> list[FloorRow]:
    """Every condition of :func:`floor_conditions` for ``law`` on the plant ``p`` with the declared ``hw`` (encoder,
    clamp, supply) under the three :func:`integrations` (module doc), run by ``loop`` (default: the Python
    FloorLoop); from the design store when it has them."""
    def build() -> list[dict[str, object]]:
        floor_loop: FloorRunner = FloorLoop(model) if loop is None else loop
        supply = Supply(hw.supply_voltage, hw.resistance, hw.k_e)
        r_t = _named(model, p, "r_t")
        x0 = (math.radians(GATE_THETA0_DEG), 0.0, 0.0, 0.0)
        conditions = floor_conditions(hw)
        ways = integrations(hw.rate)

        def job(c: FloorCondition, method: str, n: int) -> Callable[[], dict[str, float]]:
            return lambda: floor_stats(floor_loop.run(law, x0, GATE_DURATION_S, c.floor(), c.imu(), supply, p,
                                                      hw.phi_quantum, method, n), r_t)

        done = iter(_parallel(floor_loop, [job(c, method, n) for c in conditions for method, n in ways]))
        return [_floor_row(c.name, [next(done) for _ in ways]) for c in conditions]

    return [FloorRow(**row) for row in cached_json("floor_gate", _key(model, p, law, hw, "gate", loop), build)]


def _hunt_torques(a: float, declared_a: float | None) -> list[float]:
    """The Coulomb torques [N m] :func:`hunting` runs: the table's times :data:`HUNT_COULOMB_FACTORS`, or the
    declared ``declared_a`` [A] times :data:`GATED_COULOMB_FACTORS` (``a``: the torque constant [N m/A])."""
    if declared_a is None:
        return [factor * FloorConditions().coulomb_torque for factor in HUNT_COULOMB_FACTORS]
    return [factor * declared_a * a for factor in GATED_COULOMB_FACTORS]


def _hunt_row(amps: float, runs: Sequence[tuple[Any, dict[str, float]]]) -> dict[str, object]:
    """One friction's stored row from its runs' (cycle, stats) under :data:`HUNT_INTEGRATIONS`."""
    return {"coulomb_a": amps, "travel_pp_m": [c.travel_pp for c, _ in runs], "period_s": [c.period for c, _ in runs],
            "fell": any(c.fell for c, _ in runs), "verdicts": [floor_verdict(st) for _, st in runs],
            "max_travel_m": [st["max_travel_m"] for _, st in runs]}


def _floor_row(name: str, stats: Sequence[dict[str, float]]) -> dict[str, object]:
    """A condition's stored row from its three runs' stats (base, halved substep, Dormand-Prince 5)."""
    verdicts = [floor_verdict(s) for s in stats]
    return {"name": name, "verdict": verdicts[0], "converged": len(set(verdicts)) == 1,
            "halved_travel_m": stats[1]["travel_m"], "dp5_travel_m": stats[2]["travel_m"],
            **{k: v for k, v in stats[0].items() if k != "fell"}}


def hunting(model: EmittedModel, p: Sequence[float], law: DiscreteLaw, hw: Hardware,
            loop: "FloorRunner | None" = None, declared_a: float | None = None) -> list[HuntRow]:
    """The Coulomb friction's hunting cycle: the table's friction times each of :data:`HUNT_COULOMB_FACTORS` (or,
    ``declared_a`` [A equivalent] given, that friction times each of :data:`GATED_COULOMB_FACTORS`, the gated
    rows of a compensated law) at the smoothing ``floor_findings.CYCLE_SMOOTHING``, level floor, from the gate's
    start with the IMU's noise, for the gate's duration, measured over the last :data:`HUNT_WINDOW_S` under each of
    :data:`HUNT_INTEGRATIONS`, with each run's :func:`floor_verdict`; from the design store when it has them."""
    a = _named(model, p, "a")
    torques = _hunt_torques(a, declared_a)

    def build() -> list[dict[str, object]]:
        floor_loop: FloorRunner = FloorLoop(model) if loop is None else loop
        supply = Supply(hw.supply_voltage, hw.resistance, hw.k_e)
        r_t = _named(model, p, "r_t")
        x0 = (math.radians(GATE_THETA0_DEG), 0.0, 0.0, 0.0)

        def job(torque: float, method: str, n: int) -> Callable[[], Any]:
            floor = FloorConditions(coulomb_torque=torque, coulomb_smoothing=CYCLE_SMOOTHING)

            def one() -> tuple[Any, dict[str, float]]:
                run = floor_loop.run(law, x0, GATE_DURATION_S, floor, ImuModel(noise=True), supply, p,
                                     hw.phi_quantum, method, n)
                return limit_cycle(run, r_t, HUNT_WINDOW_S), floor_stats(run, r_t)
            return one

        done = iter(_parallel(floor_loop, [job(t, method, n) for t in torques for method, n in HUNT_INTEGRATIONS]))
        return [_hunt_row(torque / a, [next(done) for _ in HUNT_INTEGRATIONS]) for torque in torques]

    what = "hunting" if declared_a is None else "hunting gated"
    return [HuntRow(r["coulomb_a"], tuple(r["travel_pp_m"]), tuple(r["period_s"]), r["fell"],
                    tuple(r.get("verdicts", ())), tuple(r.get("max_travel_m", ())))
            for r in cached_json("floor_hunting", _key(model, p, law, hw, what, loop), build)]
