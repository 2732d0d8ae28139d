r"""The supervised lqg controller in closed loop with the derived plant and the declared hardware impairments.

Beyond the paper (docs/design.md, "Supervisor"). Per period :math:`k` the same rule as
``sim/hardware_loop.py`` (and an export's example): the sensors read the plant (tilt + bias + noise,
encoder quantised, gyro + bias + noise; noise from ``sim/noise.py``), the supervisor's ``step`` returns
the current, and the plant ``plant_ode`` is integrated over the period by RK4 (``substeps``) with the
current from ``delay`` periods earlier held. With a voltage-mode law (``drive`` given) the driver holds the
controller's duty of ``delay`` periods earlier and the motor's current is that of the terminal voltage
clamp(d, +-1) V_s at the true speed in every RK4 stage (``hardware_loop.voltage_rk4``, as
``sim/hardware_loop.py`` does). The speed command follows a schedule of
(time [s], speed [rad/s]) pairs. The controller is anything with ``init``/``set_speed``/``step`` of
:class:`enuvo_gen.sim.supervisor.Supervisor` (the Python twin, or the exported C through ctypes in the tests).
:func:`drive_run` is the evidence drive of issue 16 on the twin (``design/supervisor.py:drive_plot``: docs/drive.png).
"""
import functools
import math
from dataclasses import dataclass
from typing import Any, Protocol, Sequence

import casadi as ca
import numpy as np

from ..hardware import Hardware
from ..io.quoting import shown_name
from .hardware_loop import Impairments, impairments, voltage_rk4
from .law import DiscreteLaw
from .loader import EmittedModel
from .noise import GYRO, TILT, normals
from .plant import FALL_ANGLE, BufferedFunction, rk4
from .supervisor import DRIVE_SPEED_MS, Supervisor, SupervisorDesign

__all__ = ["SupervisedController", "SupervisedRun", "run_supervised", "period_function", "drive_schedule",
           "DRIVE_SPEED_MS", "DRIVE_START_S", "DRIVE_LENGTH_S", "DRIVE_TOTAL_S", "plot_drive",
           "voltage_period_function", "PeriodStep", "drive_run"]

#: The drive test of issue 16: DRIVE_SPEED_MS (0.3 m/s, the speed the reference model is designed for) for 5 s
#: from t = 1 s, then stop and hold until 15 s.
DRIVE_START_S = 1.0
DRIVE_LENGTH_S = 5.0
DRIVE_TOTAL_S = 15.0


class SupervisedController(Protocol):
    def init(self, y0: Sequence[float], config: Any = None) -> str: ...

    def set_speed(self, speed: float) -> str: ...

    def step(self, y: Sequence[float], dt: float) -> tuple[str, float]: ...

    def reference(self) -> tuple[float, float, float]: ...

    def duty(self) -> float: ...


@dataclass(frozen=True)
class SupervisedRun:
    """t (n), x (n x 4), u (n, commanded at t[k]), status (n names), command (n) [rad/s], the supervisor's
    rate-limited speed reference and its reference model's wheel speed theta'_ref + phi'_ref after each step
    (n each) [rad/s], the measurements given to step (n x ny); ``fell``: the plant reached 90 deg (the arrays
    end there); ``motor`` (n): the current [A] in the motor over the period from t[k] (the delayed command in
    current mode; in voltage mode that of the held voltage at phi'(t[k]))."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    status: tuple
    command: np.ndarray
    speed_ref: np.ndarray
    trajectory_speed: np.ndarray
    y: np.ndarray
    fell: bool
    motor: np.ndarray


def drive_schedule(wheel_radius: float) -> tuple[tuple[float, float], ...]:
    """The issue's drive: (t, speed [rad/s of phi]) = 0 until DRIVE_START_S, 0.3 m/s / r_t for 5 s, then 0."""
    return ((0.0, 0.0), (DRIVE_START_S, DRIVE_SPEED_MS / wheel_radius), (DRIVE_START_S + DRIVE_LENGTH_S, 0.0))


@functools.cache
def period_function(model: EmittedModel, dt: float, substeps: int) -> ca.Function:
    """(x, u, p) -> x after one period of RK4 with u held (memoised per model, dt and substeps): the one
    per-period plant of the Python loops (this module, the tests' SIL loops)."""
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u")
    p = ca.SX.sym("p", model.conventions.sizes["plant_parameters"])
    return ca.Function("period", [x, u, p], [rk4(model["plant_ode"], x, u, p, dt / substeps, substeps)])


@functools.cache
def voltage_period_function(model: EmittedModel, dt: float, substeps: int) -> ca.Function:
    """(x, duty, p, drive) -> x after one period of the plant driven by the held duty (memoised per model, dt
    and substeps)."""
    x, duty, drive = ca.SX.sym("x", 4), ca.SX.sym("duty"), ca.SX.sym("drive", 4)
    p = ca.SX.sym("p", model.conventions.sizes["plant_parameters"])
    return ca.Function("voltage_period", [x, duty, p, drive], [voltage_rk4(model, x, duty, p, drive, dt, substeps)])


class PeriodStep(BufferedFunction):
    """``step(x, u)`` -> x after one period: a period function (above) with its trailing inputs (p, and drive
    in voltage mode) held, one buffered CasADi call per period (``sim/plant.py``; the same numbers as
    ``f(x, u, p[, drive])``)."""

    def __call__(self, x: "Sequence[float] | np.ndarray", u: float) -> np.ndarray:      # type: ignore[override]
        return super().__call__(x, u)[0]


def _period_step(model: EmittedModel, dt: float, substeps: int, p: Sequence[float],
                 drive: Sequence[float] | None) -> "PeriodStep":
    """One period of the plant under the held current, or (``drive``) under the held duty of a voltage driver."""
    if drive is not None:
        return PeriodStep(voltage_period_function(model, dt, substeps), p, drive)
    return PeriodStep(period_function(model, dt, substeps), p)


def _sensor_noise(imp: Impairments, n: int) -> tuple[Any, Any]:
    """The tilt's and the gyro's noise at the n samples (zeros where the sensor has none)."""
    tilt = imp.tilt_sigma * normals(imp.seed, TILT, n) if imp.tilt_sigma else np.zeros(n)
    gyro = imp.gyro_sigma * normals(imp.seed, GYRO, n) if imp.gyro_sigma else np.zeros(n)
    return tilt, gyro


def _due(events: Sequence[tuple[float, float]], t: float, dt: float) -> list[float]:
    """The speed commands of the schedule due at the sample at ``t`` (within half a period), in order."""
    return [speed for when, speed in events if abs(when - t) < 0.5 * dt]


def _measured(x: Any, imp: Impairments, quantum: float, tilt_noise: float, gyro_noise: float | None) -> list[float]:
    """What the supervisor reads at a sample: the biased, noisy tilt, the encoder's phi rounded to its count, and
    the gyro's rate when there is one (``gyro_noise`` None: no gyro)."""
    y = [x[0] + imp.tilt_bias + tilt_noise, quantum * math.floor(x[2] / quantum + 0.5)]
    if gyro_noise is not None:
        y.append(x[1] + imp.gyro_bias + gyro_noise)
    return y


def _motor_currents(model: EmittedModel, duties: Any, states: Any, drive: Sequence[float]) -> Any:
    """Voltage mode: the motor's current of each held duty at phi'(t[k]), all periods in one call."""
    volts = np.clip(duties, -1.0, 1.0) * drive[3]
    speeds = states[:, 3]
    return np.asarray(model["motor_current"].map(len(duties))(volts[None, :], speeds[None, :], list(drive)),
                      dtype=float).ravel()


def run_supervised(model: EmittedModel, controller: SupervisedController, rate: float, delay: int, gyro: bool,
                   p: Sequence[float], imp: Impairments, schedule: Sequence[tuple[float, float]], duration: float,
                   x0: Sequence[float] = (0.0, 0.0, 0.0, 0.0), substeps: int = 2,
                   dt_of: Any = None, drive: Sequence[float] | None = None) -> SupervisedRun:
    """One run (module doc). ``dt_of(k)``: the dt passed to step at sample k (default the period); ``drive``
    (i, R_m, k_e, V_s): a voltage-mode driver (the controller's ``duty()`` drives the plant)."""
    dt = 1.0 / rate
    n = int(round(duration * rate))
    voltage = drive is not None
    step = _period_step(model, dt, substeps, p, drive)
    noise_t, noise_g = _sensor_noise(imp, n)
    q = imp.quantum if imp.quantum > 0 else 1e-12
    x = np.asarray(x0, dtype=float).copy()
    line = [0.0] * max(delay, 1)
    events = sorted(schedule)
    ts, xs, us, ss, cs, rs, ws, ys, ms = [], [], [], [], [], [], [], [], []
    command, fell = 0.0, False
    for k in range(n):
        t = k * dt
        if not (abs(x[0]) < FALL_ANGLE and np.all(np.isfinite(x))):
            fell = True
            break
        y = _measured(x, imp, q, noise_t[k], noise_g[k] if gyro else None)
        if k == 0:
            controller.init(y)
        for speed in _due(events, t, dt):
            command = speed
            controller.set_speed(speed)
        status, u = controller.step(y, dt if dt_of is None else dt_of(k))
        ts.append(t)
        xs.append(x.copy())
        us.append(u)
        ss.append(status)
        cs.append(command)
        _, v_ref, w_ref = controller.reference()
        rs.append(v_ref)
        ws.append(w_ref)
        ys.append(y)
        out = (controller.duty() if status == "OK" else 0.0) if voltage else u    # what the driver is given
        applied = line[delay - 1] if delay else out
        if delay:
            line = [out] + line[:-1]
        ms.append(applied)      # voltage mode: the held duty, turned into the motor's current below
        x = step(x, applied)
    motor = np.array(ms) if drive is None or not ms else _motor_currents(model, np.array(ms), np.array(xs), drive)
    return SupervisedRun(np.array(ts), np.array(xs), np.array(us), tuple(ss), np.array(cs), np.array(rs),
                         np.array(ws), np.array(ys), fell, motor)


def plot_drive(run: SupervisedRun, wheel_radius: float, u_max: float, path: str, title: str,
               voltage: bool = False) -> None:
    """The drive run as a PNG: speed (command, rate-limited reference, the reference model's trajectory and the
    robot), tilt, current with the limit (``voltage``: also the motor's current), position; the start and stop
    of the command marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    t = run.t
    ground = wheel_radius * (run.x[:, 1] + run.x[:, 3])
    ax[0].plot(t, wheel_radius * run.command, "k--", lw=1.2, label="command (set_speed)")
    ax[0].plot(t, wheel_radius * run.speed_ref, color="tab:green", lw=1, label="rate-limited command (a_max)")
    ax[0].plot(t, wheel_radius * run.trajectory_speed, color="tab:orange", lw=3, alpha=0.6,
               label="reference trajectory (reference model)")
    ax[0].plot(t, ground, color="tab:blue", lw=1, label=r"robot: $r_t(\dot\theta+\dot\phi)$")
    ax[0].set_ylabel("wheel speed [m/s]")
    ax[0].legend(loc="upper right", fontsize=8)
    ax[1].plot(t, np.degrees(run.x[:, 0]), lw=1)
    ax[1].axhline(0.0, color="0.6", lw=0.6)
    ax[1].set_ylabel("body tilt θ [deg]\n(> 0 leans forward)")
    ax[2].plot(t, run.u, lw=0.6, label="commanded current")
    if voltage:
        ax[2].plot(t, run.motor, lw=0.6, color="tab:purple", alpha=0.7,
                   label="motor current (held duty × supply, back-EMF at the true speed)")
    ax[2].axhline(u_max, color="r", ls=":", lw=1, label=f"driver limit ±{u_max:g} A")
    ax[2].axhline(-u_max, color="r", ls=":", lw=1)
    ax[2].set_ylabel("current u [A]")
    ax[2].legend(loc="upper right", fontsize=8)
    ax[3].plot(t, wheel_radius * (run.x[:, 0] + run.x[:, 2]), lw=1)
    ax[3].set_ylabel(r"position $r_t(\theta+\phi)$ [m]")
    ax[3].set_xlabel("time t [s]")
    changes = t[1:][np.diff(run.command) != 0]
    for a in ax:
        a.grid(alpha=0.3)
        for when in changes:          # where the command changes: start and stop
            a.axvline(when, color="0.5", ls=":", lw=1)
    for when, label in zip(changes, ("drive commanded", "stop commanded")):
        ax[3].annotate(label, (when, ax[3].get_ylim()[1]), xytext=(4, -14), textcoords="offset points",
                       fontsize=8, color="0.3")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)


def drive_run(model: EmittedModel, p: Sequence[float], law: DiscreteLaw, hw: Hardware, sd: SupervisorDesign,
              path: str, source: str) -> dict[str, float]:
    """The issue's drive (0.3 m/s for 5 s, stop, hold) of ``law`` with the impairments ``hw`` declares on the
    Python twin, plotted to ``path`` (PNG; its title names the parameters, ``source``); returns the run's figures (max tilt [deg], peak current [A],
    overshoot of the wheel speed over the command anywhere and while it is held [%], distance after the stop
    command [m], speed at the end [m/s])."""
    r, voltage = sd.wheel_radius, law.voltage
    run = run_supervised(model, Supervisor(sd, law, model), hw.rate, hw.delay, hw.gyro, p, impairments(hw),
                         drive_schedule(r), DRIVE_TOTAL_S, drive=law.drive if voltage else None)
    position = r * (run.x[:, 0] + run.x[:, 2])
    speed = r * (run.x[:, 1] + run.x[:, 3])
    stop = int(round((DRIVE_START_S + DRIVE_LENGTH_S) * hw.rate))
    held = slice(int(round(DRIVE_START_S * hw.rate)), stop)
    figures = {"max_tilt_deg": float(np.degrees(np.max(np.abs(run.x[:, 0])))),
               "peak_current_a": float(np.max(np.abs(run.motor if voltage else run.u))),
               "overshoot_percent": float(100 * (np.max(speed) / DRIVE_SPEED_MS - 1)),
               "held_overshoot_percent": math.nan if run.fell else float(100 * (np.max(speed[held]) / DRIVE_SPEED_MS - 1)),
               "distance_after_stop_m": math.nan if run.fell else float(position[-1] - position[stop]),
               "final_speed_ms": float(speed[-1]), "fell": float(run.fell)}
    driver = (f", {hw.supply_voltage:g} V / {hw.resistance:g} Ω voltage driver" if voltage else "")
    plot_drive(run, r, hw.current_limit, path,
               f"Supervised lqg ({hw.rate:g} Hz, declared noise, encoder, biases, delay, clamp{driver}): "
               f"{DRIVE_SPEED_MS:g} m/s for {DRIVE_LENGTH_S:g} s, stop, hold\nparameters: {shown_name(source)}\n"
               f"max |θ| {figures['max_tilt_deg']:.1f}°, peak {'motor current' if voltage else '|u|'} "
               f"{figures['peak_current_a']:.2f} A of "
               f"{hw.current_limit:g} A, speed {figures['held_overshoot_percent']:+.1f} % over the command while held, "
               f"{figures['overshoot_percent']:+.1f} % at the stop\n(the wheel speeds up to tilt the body back), "
               f"{100 * figures['distance_after_stop_m']:.1f} cm after the stop command "
               f"(reference model {100 * sd.stop_distance:.1f} cm); "
               f"a_max {sd.default.max_accel:.1f} rad/s² ({sd.default.max_accel * r:.2f} m/s²)", voltage)
    return figures
