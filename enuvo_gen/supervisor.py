r"""The supervisor around the exported lqg controller: speed command, fall cut-off, soft start, rate check.

Beyond the paper (docs/design.md, "Supervisor"; docs/export.md). One record, :class:`SupervisorDesign`,
is derived from the lqg design; the Python twin :class:`Supervisor` and the C module
``enuvo_supervisor.c/.h`` (``templates/export/supervisor.{c,h}.jinja``, numbers printed here by
``c_names.c_literal_text``) both follow it, sample by sample, as follows. At every step :math:`k`
(period :math:`T = 1/f` of the design):

1. **Rate check.** :math:`|dt - T| > \epsilon T` (:data:`DT_TOLERANCE`), or :math:`dt` not finite:
   ``BAD_DT``, zero current, nothing changes (the gains hold for :math:`T` only).
2. **Fall cut-off.** Once the measured tilt :math:`|\theta_m| > \theta_\mathrm{fall}` (default: the
   design's region of attraction at the current limit, from rest), the status is ``FALLEN`` and the
   current 0 at this and every later step until ``init``.
3. **Speed reference.** The controller is fed :math:`y` with :math:`\phi_m - \phi^\mathrm{ref}_k`
   (the lqg has no measured :math:`\dot\phi`: its filter estimates the rate error itself), so the LQ
   regulates the error to the moving reference with the body balanced. After the step
   :math:`v^\mathrm{ref}_{k+1} = v^\mathrm{ref}_k + \mathrm{clamp}(v^\mathrm{cmd} - v^\mathrm{ref}_k,
   \pm a_\max T)` and :math:`\phi^\mathrm{ref}_{k+1} = \phi^\mathrm{ref}_k + T v^\mathrm{ref}_{k+1}`.
   :math:`\phi^\mathrm{ref}_0 = \phi_m(0)`: the robot holds where it was switched on, and when the
   command returns to 0 it holds where it stopped (the origin is not restored).
4. **Soft start.** The current is clamped to :math:`u_\max\min(1, (k+1)/N_s)`,
   :math:`N_s = \lfloor t_s f + 1/2\rfloor`; when this clamp acts, the filter's state is corrected by
   :math:`B_u(u - u^\mathrm{lqg})` (its update is linear in :math:`u`), so the filter sees the current
   actually commanded, as the lqg's own clamp guarantees.

**The largest reference acceleration** :math:`a_\max` (:func:`max_acceleration`): on the linear
sampled-data loop (ZOH plant, the law with its delay line, clamp off) the current is linear in the
reference acceleration. For a unit acceleration starting at :math:`t = 0` it is :math:`g(t)`; any step
command makes a pulse of acceleration :math:`\pm a` of some length :math:`\tau`, whose current is
:math:`a(g(t) - g(t - \tau))`, so its peak over every :math:`\tau` and :math:`t` is
:math:`a\,G`, :math:`G = \max(\max g, 0) - \min(\min g, 0)`. Then
:math:`a_\max = \beta u_\max / G`, :math:`\beta` = :data:`CURRENT_FRACTION` of the limit (the rest is
left for noise, the nonlinearity and pushes). A speed command therefore never needs the clamp on the
linear loop, whatever its size.
"""
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from .c_names import STATUS_CODES, c_literal_text, c_name

if TYPE_CHECKING:
    from .design.lqg import LqgDesign
    from .design.observer import DiscreteLaw
    from .export_context import ExportContext, TablePart
    from .sim.loader import EmittedModel

__all__ = ["DT_TOLERANCE", "CURRENT_FRACTION", "SOFT_START_S", "SUPERVISOR_FILES", "SUPERVISOR_STATUS",
           "SupervisorConfig", "SupervisorDesign", "Supervisor", "max_acceleration", "design_supervisor",
           "supervisor_names", "supervisor_context", "reference_response", "SUPERVISOR_TEMPLATES",
           "render_supervisor", "add_supervisor", "drive_plot", "drive_run",
           "drive_evidence", "DRIVE_PNG"]

#: Relative tolerance of the rate check: |dt - T| > DT_TOLERANCE * T gives BAD_DT (a 100 Hz timer by mistake
#: in a 1 kHz design is off by 900 %; a crystal's ppm and a timer's integer divider are far inside 5 %).
DT_TOLERANCE = 0.05
#: Fraction of the current limit a speed command may use on the linear loop (module doc, a_max).
CURRENT_FRACTION = 0.5
#: Default soft-start time [s]: the current limit ramps from 0 to u_max over it after init.
SOFT_START_S = 0.05
#: Smallest default fall tilt [deg] (a design without a region at the limit, exported with --allow-unstable, still
#: gets a valid configuration).
MIN_FALL_TILT_DEG = 1.0
#: The step counter saturates here (uint32 in the C).
MAX_STEPS = 4_000_000_000
#: Length of the linear response over which G is taken [s] (the loop settles within about 2 s).
RESPONSE_S = 10.0

#: The two files of the supervisor.
SUPERVISOR_FILES = (c_name("file", "supervisor", "c"), c_name("file", "supervisor", "h"))

#: (suffix, value, meaning) of the supervisor's status codes: the controller's (same values; step passes the
#: lqg's status through) with BAD_DT redefined, and FALLEN.
SUPERVISOR_STATUS = tuple(
    (s, v, f"dt is not finite or off the designed period by more than {100 * DT_TOLERANCE:g} %" if s == "BAD_DT"
     else "u_max, fall tilt, soft start or acceleration not finite and positive, or a speed not finite"
     if s == "BAD_CONFIG" else m) for s, v, m in STATUS_CODES) + (
    ("FALLEN", len(STATUS_CODES), "the measured tilt passed the fall tilt: zero current until init"),)
_STATUS = {s: v for s, v, _ in SUPERVISOR_STATUS}


@dataclass(frozen=True)
class SupervisorConfig:
    """What ``init`` is given: fall tilt [rad] (of the measured tilt), soft-start time [s] (0: none), largest
    reference acceleration [rad/s^2 of phi]."""

    fall_tilt: float
    soft_start: float
    max_accel: float

    def problem(self) -> str | None:
        if not (math.isfinite(self.fall_tilt) and 0.0 < self.fall_tilt < math.pi):
            return f"fall tilt must be in (0, pi) rad, got {self.fall_tilt!r}"
        if not (math.isfinite(self.soft_start) and 0.0 <= self.soft_start <= 60.0):
            return f"soft start must be in [0, 60] s, got {self.soft_start!r}"
        if not (math.isfinite(self.max_accel) and self.max_accel > 0.0):
            return f"max acceleration must be finite and > 0 rad/s^2, got {self.max_accel!r}"
        return None


@dataclass(frozen=True)
class SupervisorDesign:
    """The supervisor's numbers for one lqg design: rate [Hz], u_max [A], the default config, G [A s^2/rad]
    (peak current per unit reference acceleration, module doc), the wheel radius r_t [m], the law's Bu."""

    rate: float
    u_max: float
    default: SupervisorConfig
    current_per_accel: float
    wheel_radius: float
    phi_index: int
    theta_index: int
    bu: tuple

    @property
    def dt(self) -> float:
        return 1.0 / self.rate

    def soft_steps(self, soft_start: float) -> int:
        return int(math.floor(soft_start * self.rate + 0.5))


def reference_response(law: "DiscreteLaw", Ad: np.ndarray, Bd: np.ndarray, accel: float,
                       n: int) -> np.ndarray:
    """Current [A] of the linear sampled-data loop (clamp off) for ``n`` samples of a reference acceleration
    ``accel`` [rad/s^2] from rest, with the supervisor's reference update (module doc)."""
    a = law.arrays()
    dt, d = law.dt, law.delay
    names = law.measurements
    x = np.zeros(4)
    xi = np.zeros(a["Ac"].shape[0])
    line = np.zeros(max(d, 1))
    v_ref = phi_ref = 0.0
    out = np.empty(n)
    for k in range(n):
        y = np.array([{"theta": x[0], "phi": x[2] - phi_ref, "theta_d": x[1]}[m] for m in names])
        u = float(a["Cc"] @ xi + a["Dc"] @ y)
        xi = a["Ac"] @ xi + a["Bu"] * u + a["By"] @ y
        applied = line[d - 1] if d else u
        if d:
            line[1:] = line[:-1]
            line[0] = u
        x = Ad @ x + Bd[:, 0] * applied
        out[k] = u
        v_ref += accel * dt
        phi_ref += dt * v_ref
    return out


def max_acceleration(model: "EmittedModel", p: Sequence[float], law: "DiscreteLaw") -> tuple[float, float]:
    """(a_max [rad/s^2], G [A s^2/rad]) of the module doc, on the derived linearisation at the law's rate."""
    from .sim.linear import zoh

    A, B = model.linearization(p)
    Ad, Bd = zoh(A, B, law.dt)
    g = reference_response(law, Ad, Bd, 1.0, int(round(RESPONSE_S * law.rate)))
    G = max(float(g.max()), 0.0) - min(float(g.min()), 0.0)
    return CURRENT_FRACTION * law.u_max / G, G


def design_supervisor(model: "EmittedModel", p: Sequence[float], d: "LqgDesign") -> SupervisorDesign:
    """The supervisor of the lqg design ``d``: a_max from the linear loop, the fall tilt from its region."""
    a_max, G = max_acceleration(model, p, d.law)
    names = list(model.config["plant_parameter_names"])
    return SupervisorDesign(rate=d.law.rate, u_max=d.law.u_max,
                            default=SupervisorConfig(math.radians(max(d.roa_deg, MIN_FALL_TILT_DEG)), SOFT_START_S,
                                                     a_max),
                            current_per_accel=G, wheel_radius=float(p[names.index("r_t")]),
                            phi_index=d.law.measurements.index("phi"),
                            theta_index=d.law.measurements.index("theta"), bu=d.law.Bu)


class Supervisor:
    """The Python twin of ``enuvo_supervisor.c`` (module doc): ``init``, ``set_speed``, ``step``.

    Statuses are the names of :data:`SUPERVISOR_STATUS` (``"OK"``, ``"BAD_DT"``, ``"FALLEN"``, ...).
    """

    def __init__(self, design: SupervisorDesign, law: "DiscreteLaw") -> None:
        self.design = design
        self.law = law
        self.initialised = False

    def init(self, y0: Sequence[float], config: SupervisorConfig | None = None) -> str:
        config = self.design.default if config is None else config
        if config.problem() is not None:
            return "BAD_CONFIG"
        if not all(math.isfinite(v) for v in y0):
            return "BAD_MEASUREMENT"
        self.config = config
        self.phi_ref = float(y0[self.design.phi_index])
        self.speed_cmd = self.speed_ref = 0.0
        self.steps = 0
        self.soft_steps = self.design.soft_steps(config.soft_start)
        self.fallen = False
        self.xi = self.law.initial_state(list(self._error(y0)))
        self.initialised = True
        return "OK"

    def _error(self, y: Sequence[float]) -> np.ndarray:
        e = np.array(y, dtype=float)
        e[self.design.phi_index] -= self.phi_ref
        return e

    def set_speed(self, speed: float) -> str:
        """Wheel-speed command [rad/s of phi] (ground speed r_t x this in steady state)."""
        if not self.initialised:
            return "NOT_INITIALISED"
        if not math.isfinite(speed):
            return "BAD_CONFIG"
        self.speed_cmd = float(speed)
        return "OK"

    def step(self, y: Sequence[float], dt: float) -> tuple[str, float]:
        """(status, current [A]) of one sample (module doc); the state advances only with OK."""
        design = self.design
        if not self.initialised:
            return "NOT_INITIALISED", 0.0
        if not (math.isfinite(dt) and abs(dt - design.dt) <= DT_TOLERANCE * design.dt):
            return "BAD_DT", 0.0
        if self.fallen:
            return "FALLEN", 0.0
        if abs(y[design.theta_index]) > self.config.fall_tilt:
            self.fallen = True
            return "FALLEN", 0.0
        if not all(math.isfinite(v) for v in y):
            return "BAD_MEASUREMENT", 0.0
        e = self._error(y)
        xi, u_lqg = self.law.step(self.xi, list(e))
        limit = design.u_max
        if self.steps < self.soft_steps:
            limit = design.u_max * (self.steps + 1) / self.soft_steps
        u = min(max(u_lqg, -limit), limit)
        if u != u_lqg:
            xi = xi + np.asarray(design.bu) * (u - u_lqg)
        self.xi = xi
        if self.steps < MAX_STEPS:
            self.steps += 1
        step = self.config.max_accel * design.dt
        self.speed_ref += min(max(self.speed_cmd - self.speed_ref, -step), step)
        self.phi_ref += design.dt * self.speed_ref
        return "OK", u

    def reference(self) -> tuple[float, float]:
        """(phi_ref [rad], rate-limited speed reference [rad/s]) for the next step."""
        return self.phi_ref, self.speed_ref


def supervisor_names() -> dict[str, Any]:
    """The C names of the supervisor (one place; the templates print them)."""
    s = "supervisor"
    return {"source": SUPERVISOR_FILES[0], "header": SUPERVISOR_FILES[1], "guard": c_name("guard", s),
            "t": c_name("type", s), "config_t": c_name("type", s, "config"), "status_t": c_name("type", s, "status"),
            "init": c_name("function", s, "init"), "step": c_name("function", s, "step"),
            "set_speed": c_name("function", s, "set_speed"), "default_config": c_name("function", s, "default_config"),
            "verdict": c_name("function", s, "verdict"),
            "rate_macro": c_name("constant", s, "rate", "hz"), "dt_macro": c_name("constant", s, "dt"),
            "tolerance_macro": c_name("constant", s, "dt", "tolerance"),
            "magic_macro": c_name("constant", s, "magic"),
            "status": [(c_name("constant", s, suffix), value, meaning) for suffix, value, meaning in SUPERVISOR_STATUS],
            **{f"status_{suffix.lower()}": c_name("constant", s, suffix) for suffix, _, _ in SUPERVISOR_STATUS}}


def supervisor_context(design: SupervisorDesign, precision: str) -> dict[str, Any]:
    """The ``s`` table of the supervisor templates: names and every number as a C literal."""
    def lit(v: float) -> str:
        return c_literal_text(float(v), precision)

    cfg = design.default
    return {**supervisor_names(), "rate": lit(design.rate), "dt": lit(design.dt), "tolerance": lit(DT_TOLERANCE),
            "tolerance_percent": f"{100 * DT_TOLERANCE:g}", "u_max": lit(design.u_max),
            "fall_tilt": lit(cfg.fall_tilt), "fall_tilt_deg": f"{math.degrees(cfg.fall_tilt):.2f}",
            "soft_start": lit(cfg.soft_start), "soft_start_text": f"{cfg.soft_start:g}",
            "max_accel": lit(cfg.max_accel), "max_accel_text": f"{cfg.max_accel:.4g}",
            "max_accel_ms2": f"{cfg.max_accel * design.wheel_radius:.3g}",
            "fraction_percent": f"{100 * CURRENT_FRACTION:g}", "wheel_radius": f"{design.wheel_radius:g}",
            "bu": [lit(v) for v in design.bu], "phi_index": str(design.phi_index),
            "theta_index": str(design.theta_index), "max_steps": f"{MAX_STEPS}u",
            "zero": lit(0.0), "pi": lit(math.pi), "soft_max": lit(60.0),
            "fabs": "fabsf" if precision == "float" else "fabs"}


#: The drive plot in the export folder (its README shows it).
DRIVE_PNG = "drive.png"
#: template -> file of the supervisor's C.
SUPERVISOR_TEMPLATES = {"export/supervisor.c.jinja": SUPERVISOR_FILES[0], "export/supervisor.h.jinja": SUPERVISOR_FILES[1]}


def render_supervisor(context: dict[str, Any]) -> dict[str, str]:
    """{file: text} of the supervisor's C for an export context holding ``l`` (lqg) and ``s`` (this module)."""
    from .codegen.jinja_env import render_template

    return {name: render_template(template, context) for template, name in sorted(SUPERVISOR_TEMPLATES.items())}


def add_supervisor(ctx: "ExportContext", model: "EmittedModel", p: Sequence[float], d: "LqgDesign",
                   precision: str) -> "tuple[TablePart, dict[str, bytes]]":
    """The export hook: design the supervisor of ``d`` (``ctx`` holds the lqg part); its part (the ``s`` table
    with the drive's figures, its additions to the library and the files) and its files (C, the drive plot)."""
    from dataclasses import replace

    from .export_context import BuildAddition, DriveFigures, ExportFile, TablePart, frozen_table, template_namespace

    sd = design_supervisor(model, p, d)
    figures, png = drive_evidence(model, p, d, sd)
    drive = DriveFigures(png=DRIVE_PNG, max_tilt=f"{figures['max_tilt_deg']:.1f}",
                         peak=f"{figures['peak_current_a']:.2f}",
                         stop_cm=f"{100 * figures['distance_after_stop_m']:.1f}",
                         final_speed=f"{figures['final_speed_ms']:.2g}", fell=bool(figures["fell"]))
    adds = BuildAddition(files=(
        ExportFile(SUPERVISOR_FILES[0], "the supervisor: speed command, fall cut-off, soft start, rate check (wraps "
                                        "the lqg step)"),
        ExportFile(SUPERVISOR_FILES[1], "its API, every measurement's unit, sign and zero"),
        ExportFile(DRIVE_PNG, "the drive 0.3 m/s - stop - hold of this design (Python twin, declared hardware)")),
        library_sources=(SUPERVISOR_FILES[0],), headers=(SUPERVISOR_FILES[1],))
    part = TablePart(frozen_table({**supervisor_context(sd, precision), "drive": drive}), adds)
    files = {name: text.encode("utf-8")
             for name, text in render_supervisor(template_namespace(replace(ctx, supervisor=part))).items()}
    return part, {**files, DRIVE_PNG: png}


def drive_run(model: "EmittedModel", p: Sequence[float], d: "LqgDesign", sd: SupervisorDesign, path: str) -> dict[str, float]:
    """The issue's drive (0.3 m/s for 5 s, stop, hold) of ``d`` with its declared hardware impairments on the
    Python twin, plotted to ``path`` (PNG); returns the run's figures (max tilt [deg], peak current [A],
    distance after the stop command [m], speed at the end [m/s])."""
    from .sim.hardware_loop import impairments
    from .sim.supervised import (DRIVE_LENGTH_S, DRIVE_SPEED_MS, DRIVE_START_S, DRIVE_TOTAL_S, drive_schedule,
                                 plot_drive, run_supervised)

    hw, r = d.hardware, sd.wheel_radius
    run = run_supervised(model, Supervisor(sd, d.law), hw.rate, hw.delay, hw.gyro, p, impairments(hw),
                         drive_schedule(r), DRIVE_TOTAL_S)
    position = r * (run.x[:, 0] + run.x[:, 2])
    stop = int(round((DRIVE_START_S + DRIVE_LENGTH_S) * hw.rate))
    figures = {"max_tilt_deg": float(np.degrees(np.max(np.abs(run.x[:, 0])))),
               "peak_current_a": float(np.max(np.abs(run.u))),
               "distance_after_stop_m": math.nan if run.fell else float(position[-1] - position[stop]),
               "final_speed_ms": float(r * (run.x[-1, 1] + run.x[-1, 3])), "fell": float(run.fell)}
    plot_drive(run, r, hw.current_limit, path,
               f"Supervised lqg ({hw.rate:g} Hz, declared noise, encoder, biases, delay, clamp): "
               f"{DRIVE_SPEED_MS:g} m/s for {DRIVE_LENGTH_S:g} s, stop, hold\n"
               f"max |θ| {figures['max_tilt_deg']:.1f}°, peak |u| {figures['peak_current_a']:.2f} A of "
               f"{hw.current_limit:g} A, {100 * figures['distance_after_stop_m']:.1f} cm after the stop command; "
               f"a_max {sd.default.max_accel:.1f} rad/s² ({sd.default.max_accel * r:.2f} m/s²)")
    return figures


def drive_evidence(model: "EmittedModel", p: Sequence[float], d: "LqgDesign",
                   sd: SupervisorDesign) -> tuple[dict[str, float], bytes]:
    """(figures, PNG bytes) of :func:`drive_run`, cached on disk by everything they depend on (the law, the
    supervisor design, the plant, the hardware, the simulating sources, matplotlib's version)."""
    import hashlib
    import json
    import os
    import tempfile
    from pathlib import Path

    import matplotlib

    from .cache import user_cache_dir
    from .sim import supervised

    h = hashlib.sha256(repr((d.law, sd, tuple(p), d.hardware, matplotlib.__version__)).encode())
    for module in (__file__, supervised.__file__):
        h.update(Path(module).read_bytes())
    folder = user_cache_dir() / "supervisor"
    png, doc = folder / f"drive_{h.hexdigest()[:20]}.png", folder / f"drive_{h.hexdigest()[:20]}.json"
    try:
        return json.loads(doc.read_text(encoding="utf-8")), png.read_bytes()
    except (OSError, ValueError):
        pass
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "drive.png"
        figures = drive_run(model, p, d, sd, str(path))
        blob = path.read_bytes()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for target, data in ((png, blob), (doc, json.dumps(figures).encode())):
            part = target.with_suffix(f".{os.getpid()}.tmp")
            part.write_bytes(data)
            os.replace(part, target)
    except OSError:
        pass                                   # a read-only cache only costs the run next time
    return figures, blob


def drive_plot(path: str) -> dict[str, float]:
    """docs/drive.png: :func:`drive_run` of the default design (the shipped parameter file)."""
    from .design.lqg import design_lqg
    from .params import load_parameters
    from .sim.loader import load_model

    params = load_parameters()
    model, p = load_model(), params.plant_vector()
    d = design_lqg(model, p, params.hardware)
    return drive_run(model, p, d, design_supervisor(model, p, d), path)
