r"""The sampled-data loop of a :class:`~enuvo_gen.sim.law.DiscreteLaw` with the declared hardware.

Beyond the paper. Per control period k (the same rule as an export's C example, ``main.c``):

1. measure: :math:`\theta_m = \theta + b_\theta + \sigma_\theta n_{\theta,k}`, :math:`\phi_m =
   q\lfloor\phi/q + 1/2\rfloor`, with a gyro :math:`\dot\theta_m = \dot\theta + b_g + \sigma_g n_{g,k}`
   (noise from ``sim/noise.py``, the same numbers as the C);
2. the law: :math:`u_k = \mathrm{clamp}(C_c\xi_k + D_cy_k)`, :math:`\xi_{k+1} = A_c\xi_k + B_uu_k + B_yy_k`;
3. the plant is integrated over the period by RK4 (``substeps`` steps; ``method="dp5"``: the fixed-step
   Dormand-Prince 5 formula, a second integrator for the gates' verdicts, current mode) with the current commanded
   ``delay`` samples earlier held (zero-order hold), optionally plus an impulse of tilt rate.

With a voltage-mode law (``law.voltage``; docs/design.md, "Voltage-mode driver") step 2 clamps into the
window the supply allows at the estimated speed and outputs the duty :math:`d_k` (``DiscreteLaw``), and
in step 3 the driver holds the voltage :math:`V = \mathrm{clamp}(d, \pm 1) V_s` of ``delay`` samples earlier:
the motor's current is :math:`u = (V - k_e i\dot\phi)/R` at the true speed in every RK4 stage (the
generated ``motor_current``, derive/motor.py).

One CasADi step function per (sizes, substeps), rolled by ``mapaccum`` over chunks and compiled to C
when a compiler is found (``io/compile.py``); the law's matrices are arguments, so a weight search
reuses one compiled function.
"""
import functools
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Sequence

import casadi as ca
import numpy as np

from ..io.compile import compiled, find_compiler
from ..params import load_parameters
from .errors import SimulationError
from .noise import DEFAULT_SEED, GYRO, TILT, normals
from .controllers import plant_substep
from .plant import FALL_ANGLE, STEPS, rk4_function, rk4_step, substepped_function

if TYPE_CHECKING:
    from enuvo_gen.hardware import Hardware
    from enuvo_gen.sim.law import DiscreteLaw

    from .loader import EmittedModel

__all__ = ["Impairments", "HwRun", "HardwareLoop", "CHUNK", "impairments", "voltage_rk4", "until_fall"]

#: Periods per compiled call.
CHUNK = 1000


@dataclass(frozen=True)
class Impairments:
    """What the plant's sensors and actuator do (units SI: rad, rad/s, A). ``impulse``: (time [s], change of
    theta' [rad/s]) applied once at the start of the period that contains the time, or None."""

    tilt_sigma: float = 0.0
    tilt_bias: float = 0.0
    gyro_sigma: float = 0.0
    gyro_bias: float = 0.0
    quantum: float = 0.0
    delay: int | None = None        # None: the law's own
    seed: int = DEFAULT_SEED
    impulse: tuple[float, float] | None = None


def impairments(hw: "Hardware", bias_sign: float = 1.0, seed: int = DEFAULT_SEED, noise: bool = True,
                impulse: "tuple[float, float] | None" = None) -> Impairments:
    """The declared hardware as impairments: noise (or none), both biases at ``bias_sign`` times their bound."""
    return Impairments(tilt_sigma=math.radians(hw.tilt_noise) if noise else 0.0,
                       tilt_bias=bias_sign * math.radians(hw.tilt_bias),
                       gyro_sigma=math.radians(hw.gyro_noise) if noise and hw.gyro else 0.0,
                       gyro_bias=bias_sign * math.radians(hw.gyro_bias) if hw.gyro else 0.0,
                       quantum=hw.phi_quantum, delay=hw.delay, seed=seed, impulse=impulse)


@dataclass(frozen=True)
class HwRun:
    """One run: t (n), x (n x 4: theta, theta', phi, phi'), u (n: the law's current from t[k] on), xi (n x nxi),
    ``fell`` (|theta| >= 90 deg or non-finite; the arrays end there), duration [s]."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    xi: np.ndarray
    fell: bool
    duration: float
    extra: dict = field(default_factory=dict)

    @property
    def t_end(self) -> float:
        return float(self.t[-1])


def voltage_rk4(model: "EmittedModel", x: Any, duty: Any, p: Any, drive: Any, dt: Any, substeps: int) -> Any:
    """x after one period ``dt`` of RK4 (``substeps`` steps) of the plant driven by the terminal voltage
    clamp(duty, +-1) V_s held, the motor's current ``motor_current(V, phi')`` at the true speed in every stage
    (module doc; ``drive`` = (i, R_m, k_e, V_s)); CasADi or NumPy values."""
    volts = _terminal_voltage(duty, drive)
    rhs = _voltage_rhs(model)
    for _ in range(substeps):
        x = rk4_step(lambda v: rhs(v, volts, p, drive), x, dt / substeps)
    return x


def _terminal_voltage(duty: Any, drive: Any) -> Any:
    """The driver's voltage clamp(duty, +-1) V_s (``drive`` = (i, R_m, k_e, V_s))."""
    return ca.fmin(ca.fmax(duty, -1.0), 1.0) * drive[3]


def _voltage_rhs(model: "EmittedModel") -> Callable[[Any, Any, Any, Any], Any]:
    """xdot(x, V, p, drive) of the plant driven by the terminal voltage V: the current ``motor_current(V, phi')``
    at the state's own speed."""
    motor, ode = model["motor_current"], model["plant_ode"]
    return lambda v, volts, p, drive: ode(v, motor(volts, v[3], drive), p)


@functools.cache
def _voltage_substep(model: "EmittedModel") -> ca.Function:
    """One RK4 step of the voltage-driven plant: ``rk4_voltage(x[4], h, V, p[11], drive[4]) -> x_next``."""
    return rk4_function("rk4_voltage", _voltage_rhs(model), 4,
                        [("V", 1), ("p", model.conventions.sizes["plant_parameters"]), ("drive", 4)])


class HardwareLoop:
    """Simulates DiscreteLaws on the model's ``plant_ode`` with :class:`Impairments`."""

    def __init__(self, model: "EmittedModel", backend: str = "auto", cache_dir: str | None = None) -> None:
        self.model = model
        self.backend = ("compiled" if find_compiler() else "vm") if backend == "auto" else backend
        self.cache_dir = cache_dir
        self._chunks: dict[Any, Any] = {}

    def chunk(self, nxi: int, ny: int, delay: int, substeps: int, voltage: bool = False,
              method: str = "rk4") -> ca.Function:
        """CHUNK periods in one call: (w0, noise[2 x CHUNK], kick[1 x CHUNK], Ac, Bu, By, Cc, Dc, prm, p
        [, drive, Cv, Dv]) -> (w_last, W, U); w = (x, delay line, xi); prm = (b_theta, b_gyro, q, u_max, dt);
        the voltage-mode arguments drive = (i, R_m, k_e, V_s) and the speed estimate's rows Cv, Dv."""
        key = (nxi, ny, delay, substeps, voltage, method)
        if key not in self._chunks:
            f = self._step(nxi, ny, delay, substeps, voltage, method)
            if self.backend == "vm":     # CasADi's VM runs the substeps inlined faster than as calls
                f = f.expand()
            tag = f"{nxi}_{ny}_{delay}_{substeps}" + ("_v" if voltage else "") + ("" if method == "rk4" else f"_{method}")
            acc = f.mapaccum(f"hwacc_{tag}", CHUNK)
            # noise and kick are per period (2 x CHUNK, 1 x CHUNK); the rest is held
            args = [ca.MX.sym(n, *(acc.size_in(j) if n in ("noise", "kick") else f.size_in(j)))
                    for j, n in enumerate(f.name_in())]
            W, U = acc(*args)
            g = ca.Function(f"hwchunk_{tag}_{CHUNK}", args, [W[:, -1], W, U])
            if self.backend == "compiled":
                g = compiled(g, self.cache_dir)
            self._chunks[key] = g
        return self._chunks[key]

    def _step(self, nxi: int, ny: int, delay: int, substeps: int, voltage: bool = False,
              method: str = "rk4") -> ca.Function:
        if method not in STEPS or (voltage and method != "rk4"):
            raise SimulationError(f"method must be one of {', '.join(STEPS)} (a voltage-mode law: rk4), not {method!r}")
        n = 4
        w = ca.SX.sym("w", n + delay + nxi)
        nz = ca.SX.sym("noise", 2)
        kick = ca.SX.sym("kick")
        Ac, Bu, By = ca.SX.sym("Ac", nxi, nxi), ca.SX.sym("Bu", nxi), ca.SX.sym("By", nxi, ny)
        Cc, Dc = ca.SX.sym("Cc", 1, nxi), ca.SX.sym("Dc", 1, ny)
        prm = ca.SX.sym("prm", 5)
        p = ca.SX.sym("p", self.model.conventions.sizes["plant_parameters"])
        x, dl, xi = w[:n], w[n:n + delay], w[n + delay:]
        b_t, b_g, q, u_max, dt = (prm[j] for j in range(5))
        y = [x[0] + b_t + nz[TILT], q * ca.floor(x[2] / q + 0.5)]
        if ny == 3:
            y.append(x[1] + b_g + nz[GYRO])
        yv = ca.vertcat(*y)
        u_cmd = ca.mtimes(Cc, xi) + ca.mtimes(Dc, yv)
        x_kicked = ca.vertcat(x[0], x[1] + kick, x[2], x[3])
        names = ["w", "noise", "kick", "Ac", "Bu", "By", "Cc", "Dc", "prm", "p"]
        inputs = [w, nz, kick, Ac, Bu, By, Cc, Dc, prm, p]
        if voltage:
            drive, Cv, Dv = ca.SX.sym("drive", 4), ca.SX.sym("Cv", 1, nxi), ca.SX.sym("Dv", 1, ny)
            speed = ca.mtimes(Cv, xi) + ca.mtimes(Dv, yv)
            low, high = self.model["motor_window"](speed, drive)
            u = ca.fmin(ca.fmax(u_cmd, ca.fmax(low, -u_max)), ca.fmin(high, u_max))
            duty = ca.fmin(ca.fmax(self.model["motor_voltage"](u, speed, drive)[1], -1.0), 1.0)
            held = dl[delay - 1] if delay else duty           # the driver holds the duty of `delay` samples ago
            substep, held_args = _voltage_substep(self.model), [_terminal_voltage(held, drive), p, drive]
            command = duty
            names += ["drive", "Cv", "Dv"]
            inputs += [drive, Cv, Dv]
        else:
            u = ca.fmin(ca.fmax(u_cmd, -u_max), u_max)
            applied = dl[delay - 1] if delay else u
            substep, held_args = plant_substep(self.model, method), [applied, p]
            command = u
        dl_next = ca.vertcat(command, *[dl[j] for j in range(delay - 1)]) if delay else ca.SX(0, 1)
        xi_next = ca.mtimes(Ac, xi) + Bu * u + ca.mtimes(By, yv)
        return substepped_function("hwstep", inputs, names, ["w_next", "u"], x_kicked, dt / substeps, held_args,
                                   [dl_next, xi_next, u], substep, substeps,
                                   lambda x_next, dl_k, xi_k, u_k: [ca.vertcat(x_next, dl_k, xi_k), u_k])

    def run(self, law: "DiscreteLaw", x0: Sequence[float], duration: float, imp: Impairments = Impairments(),
            p_plant: Sequence[float] | None = None, substeps: int = 2, keep_xi: bool = True,
            method: str = "rk4") -> HwRun:
        """One run of ``law`` from plant state ``x0`` for ``duration`` seconds (module doc; ``method``: the plant's
        integrator, rk4 or dp5)."""
        dt = law.dt
        nsteps = _periods(law, duration, imp)
        a = law.arrays()
        nxi, ny = a["Ac"].shape[0], len(law.measurements)
        p = np.asarray(self.model_nominal() if p_plant is None else p_plant, dtype=float)
        m = -(-nsteps // CHUNK)
        total = m * CHUNK
        noise, kick = _disturbances(imp, law.rate, total)
        x0 = np.asarray(x0, dtype=float)  # type: ignore[assignment]
        q = imp.quantum if imp.quantum > 0 else 1e-12
        w0 = _initial_loop_state(law, imp, x0, noise, q, ny)
        f = self.chunk(nxi, ny, law.delay, substeps, law.voltage, method)
        fixed = _fixed_arguments(law, a, imp, q, p)
        W, U, done, fell = _roll_chunks(f, w0, fixed, noise, kick, m)
        traj, u, fell = until_fall(w0, W, U, min(done, nsteps), fell)
        t = np.arange(len(traj)) * dt
        xi = traj[:, 4 + law.delay:] if keep_xi else np.empty((0, nxi))
        # the run's length is a whole number of periods (10 s at 23.71 Hz is 237 periods, 9.9958 s)
        return HwRun(t=t, x=traj[:, :4].copy(), u=u, xi=xi, fell=fell, duration=nsteps * dt,
                     extra={"substeps": substeps, "method": method})

    def model_nominal(self) -> tuple[float, ...]:
        return load_parameters().plant_vector()


def _periods(law: "DiscreteLaw", duration: float, imp: Impairments) -> int:
    """The number of control periods of a run of ``duration`` seconds; SimulationError for a duration outside one
    period .. 5e7 periods or a hardware delay other than the law's."""
    nsteps = int(round(duration * law.rate))
    if not (duration > 0 and math.isfinite(duration)) or nsteps < 1 or nsteps > 50_000_000:
        raise SimulationError(f"duration must be between one period and 5e7 periods, got {duration!r}")
    if imp.delay is not None and imp.delay != law.delay:
        raise SimulationError(f"the law assumes a delay of {law.delay} samples, the hardware {imp.delay}")
    return nsteps


def _disturbances(imp: Impairments, rate: float, total: int) -> tuple[np.ndarray, np.ndarray]:
    """The measurement noise (total, 2: tilt, gyro; sim/noise.py's numbers) and the tilt-rate kick of each of
    ``total`` periods (the impulse in the period it falls in, the last one at most)."""
    noise = np.zeros((total, 2))
    if imp.tilt_sigma:
        noise[:, TILT] = imp.tilt_sigma * normals(imp.seed, TILT, total)
    if imp.gyro_sigma:
        noise[:, GYRO] = imp.gyro_sigma * normals(imp.seed, GYRO, total)
    kick = np.zeros(total)
    if imp.impulse is not None:
        kick[min(int(imp.impulse[0] * rate), total - 1)] = imp.impulse[1]
    return noise, kick


def _initial_loop_state(law: "DiscreteLaw", imp: Impairments, x0: Sequence[float], noise: np.ndarray, q: float,
                        ny: int) -> np.ndarray:
    """The loop's first state: the plant's ``x0``, an empty delay line and the law's state started from the first
    measurement (tilt with bias and noise, the wheel angle quantised by ``q``, the gyro when measured)."""
    y0 = [x0[0] + imp.tilt_bias + noise[0, TILT], q * math.floor(x0[2] / q + 0.5)]
    if ny == 3:
        y0.append(x0[1] + imp.gyro_bias + noise[0, GYRO])
    return np.concatenate([x0, np.zeros(law.delay), law.initial_state(y0)])


def _fixed_arguments(law: "DiscreteLaw", a: Any, imp: Impairments, q: float, p: np.ndarray) -> list[np.ndarray]:
    """The step's arguments that hold over a run, column-major: the law's matrices, the measurement's biases, the
    quantum, the current limit and the period, the plant vector (and the driver's with a voltage-mode law)."""
    prm = np.array([imp.tilt_bias, imp.gyro_bias, q, law.u_max, law.dt])
    held = (a["Ac"].T.ravel(), a["Bu"], a["By"].T.ravel(), a["Cc"], a["Dc"], prm, p) + \
        ((np.array(law.drive), np.array(law.Cv), np.array(law.Dv)) if law.voltage else ())
    return [np.ascontiguousarray(v, dtype=float) for v in held]   # column-major


def _roll_chunks(f: ca.Function, w0: np.ndarray, fixed: Sequence[np.ndarray], noise: np.ndarray, kick: np.ndarray,
                 m: int) -> tuple[np.ndarray, np.ndarray, int, bool]:
    """Call the chunk function ``f`` ``m`` times through its buffer, each chunk from the last one's final state,
    stopping after the first chunk in which the robot falls or the state is not finite: the states (total, len w0),
    the currents, the periods done and whether it fell."""
    total = m * CHUNK
    W = np.empty((total, len(w0)))
    U = np.empty(total)
    noise_cols = np.ascontiguousarray(noise)            # column-major 2 x CHUNK = row-major CHUNK x 2
    buffer: Any = f.buffer()
    buf, call = buffer
    w = w0.copy()
    last = np.empty(len(w0))
    buf.set_arg(0, w.data)
    for j, v in enumerate(fixed):
        buf.set_arg(3 + j, v.data)
    buf.set_res(0, last.data)
    done, fell = 0, False
    for c in range(m):
        sl = slice(c * CHUNK, (c + 1) * CHUNK)
        nz = noise_cols[sl].copy()
        kc = kick[sl].copy()
        buf.set_arg(1, nz.data)
        buf.set_arg(2, kc.data)
        wc = W[sl]
        buf.set_res(1, wc.reshape(-1).data)
        buf.set_res(2, U[sl].data)
        with np.errstate(all="ignore"):
            call()
        w[:] = last
        done = (c + 1) * CHUNK
        th = wc[:, 0]
        if not np.all(np.abs(th) < FALL_ANGLE) or not np.all(np.isfinite(wc)):
            fell = True
            break
    return W, U, done, fell


def until_fall(w0: np.ndarray, W: np.ndarray, U: np.ndarray, kept: int,
                fell: bool) -> tuple[np.ndarray, np.ndarray, bool]:
    """The trajectory (the first state, then the ``kept`` periods' states) and the current (the last one repeated),
    cut after the first state that has fallen or is not finite."""
    traj = np.vstack([w0, W[:kept]])
    u = np.append(U[:kept], U[kept - 1])
    bad = (np.abs(traj[:, 0]) >= FALL_ANGLE) | ~np.isfinite(traj).all(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        traj, u, fell = traj[:k + 1], u[:k + 1], True
    return traj, u, fell
