r"""The sampled-data loop of a :class:`~enuvo_gen.sim.law.DiscreteLaw` on the real floor (beyond the paper).

Beyond the paper (issue 27; docs/floor.md, "Closed loop on the real floor"). The plant is the generated real-floor
ODE ``floor_plant_ode`` (derive/floor.py: slope :math:`\alpha`, centre-of-gravity offset :math:`\beta`, Coulomb
friction :math:`\tau_c\tanh(\dot\phi/\omega_c)` beside the viscous :math:`c`), the tilt the law sees comes from
the generated accelerometer ``floor_accelerometer`` (derive/floor_imu.py) fused with the gyro, and the current
the motor gets is cut to the supply's window (derive/floor_supply.py). Per control period :math:`k` of length
:math:`T` (the rule of ``sim/hardware_loop.py`` with the IMU in place of the tilt sensor):

1. IMU: the accelerations :math:`(\ddot\theta, \ddot\phi)` are the plant's at :math:`x_k` with the current held
   over the period; the accelerometer reads :math:`y_a = f_b(x_k, \ddot q) + b_a + \sigma_a n_k` and the gyro
   :math:`y_g = \dot\theta_k + b_g + \sigma_g n_k` (:math:`\sigma = n_d\sqrt{f_c}` from the datasheet's density
   and bandwidth); the firmware's complementary filter
   :math:`\hat\theta_k = \gamma(\hat\theta_{k-1} + T y_g) + (1-\gamma)\,\mathrm{atan2}(-y_{a,x}, y_{a,y})`,
   :math:`\gamma = \tau_f/(\tau_f + T)`, started at the accelerometer's tilt, is the law's tilt input;
2. encoder :math:`\phi_m = q\lfloor\phi/q + 1/2\rfloor`; the law :math:`u_k = \mathrm{clamp}(C_c\xi_k + D_cy_k,
   \pm u_\max)`, :math:`\xi_{k+1} = A_c\xi_k + B_uu_k + B_yy_k` with :math:`y = (\hat\theta_k, \phi_m, y_g)`;
3. the plant moves over the period by ``substeps`` steps of an explicit Runge-Kutta method (:data:`INTEGRATORS`:
   the classical RK4 of ``sim/plant.py`` or the fifth-order Dormand-Prince solution, a second integrator with
   another tableau and order) with the command of ``delay`` samples earlier held by a current driver: in every
   stage the motor's current is :math:`\mathrm{clip}(u, u_\mathrm{low}(\dot\phi), u_\mathrm{high}(\dot\phi))`, the
   generated ``motor_window`` at the true wheel speed (derive/floor_supply.py's current mode; the law's clamp is
   the driver's limit), or the ideal current source of the paper when :class:`Supply` is None.

The parameters of the floor, the IMU and the supply are arguments (:class:`FloorConditions`, :class:`ImuModel`,
:class:`Supply`); their defaults are derive/floor_parameters.py's table (tests/test_floor_loop.py compares them).
One CasADi step function per (sizes, method, substeps), rolled by ``mapaccum`` over :data:`CHUNK` periods and
compiled to C when a compiler is found (``io/compile.py``, cached by the function's serialisation), else run by
CasADi's VM.
"""
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Sequence

import casadi as ca
import numpy as np

from ..io.compile import compiled, find_compiler
from .errors import SimulationError
from .hardware_loop import HwRun, until_fall
from .plant import DP_TABLEAU, FALL_ANGLE, STEPS, dormand_prince5_step

if TYPE_CHECKING:
    from enuvo_gen.sim.law import DiscreteLaw

    from .loader import EmittedModel

__all__ = ["FloorConditions", "ImuModel", "Supply", "FrictionCompensation", "INTEGRATORS", "CHUNK", "FloorLoop", "wheel_travel",
           "dormand_prince5_step", "DP_TABLEAU"]

#: Periods per call of the rolled step function.
CHUNK = 1000
#: The plant's state size (theta, theta', phi, phi').
_NX = 4


@dataclass(frozen=True)
class FloorConditions:
    """The floor and the robot's imperfections: derive/floor_parameters.py's ``alpha``, ``beta``, ``tau_c``,
    ``omega_c`` (defaults: the table's), in the order of the generated plant's ``p_floor``."""

    slope: float = 0.0                    # alpha [rad], + when the floor rises towards +x
    cog_offset: float = 0.0               # beta [rad], + towards +x; a level floor balances at theta = -beta
    coulomb_torque: float = 0.0627 * 0.015   # tau_c [N m] (the table's 0.015 A equivalent at a = 0.0627 N m/A)
    coulomb_smoothing: float = 0.003      # omega_c [rad/s]

    def vector(self) -> tuple[float, float, float, float]:
        return (self.slope, self.cog_offset, self.coulomb_torque, self.coulomb_smoothing)


@dataclass(frozen=True)
class ImuModel:
    """The IMU and the firmware's fusion: mount point and biases (derive/floor_parameters.py's ``h_a``, ``e_a``,
    ``b_ax``, ``b_ay``, ``b_g``), noise as a datasheet gives it (density and bandwidth: ``n_a``, ``f_a``, ``n_g``,
    ``f_g``; off when ``noise`` is False) and the complementary filter's time constant. The defaults are the
    table's mount point and noise; the biases default to 0 (the table holds their bounds: pass them to try them)."""

    mount_along: float = 0.05             # h_a [m]
    mount_across: float = 0.0             # e_a [m]
    accel_bias: tuple[float, float] = (0.0, 0.0)   # b_ax, b_ay [m/s^2]
    gyro_bias: float = 0.0                # b_g [rad/s]
    accel_density: float = 400e-6 * 9.80665        # n_a [m/s^2/sqrt(Hz)] (MPU-6050 400 ug/sqrt(Hz))
    accel_bandwidth: float = 94.0                  # f_a [Hz]
    gyro_density: float = 0.005 * math.pi / 180.0  # n_g [rad/s/sqrt(Hz)] (MPU-6050 0.005 deg/s/sqrt(Hz))
    gyro_bandwidth: float = 98.0                   # f_g [Hz]
    noise: bool = True
    fusion_time_constant: float = 0.5     # tau_f [s]: the complementary filter (an assumed firmware choice)
    seed: int = 20270101

    def vector(self) -> tuple[float, float, float, float]:
        """The generated accelerometer's ``imu`` input (h_a, e_a, b_ax, b_ay)."""
        return (self.mount_along, self.mount_across, *self.accel_bias)

    def sigmas(self) -> tuple[float, float, float]:
        """Per-sample standard deviations (accelerometer x, y [m/s^2], gyro [rad/s]): density * sqrt(bandwidth)."""
        if not self.noise:
            return (0.0, 0.0, 0.0)
        sa = self.accel_density * math.sqrt(self.accel_bandwidth)
        return (sa, sa, self.gyro_density * math.sqrt(self.gyro_bandwidth))


@dataclass(frozen=True)
class Supply:
    """The H-bridge's supply and the motor's electrical constants ([hardware] ``supply_voltage``, ``resistance``,
    ``k_e``): the window (-+V_s - k_e i phi')/R the current driver can deliver at a wheel speed."""

    supply_voltage: float
    resistance: float
    k_e: float


@dataclass(frozen=True)
class FrictionCompensation:
    r"""Coulomb friction compensation added to a law's command (beyond the paper; design/friction.py designs it,
    docs/floor.md, "Coulomb friction compensation"): :math:`u = \mathrm{clamp}(u^\mathrm{cmd} + \hat c
    \tanh(\hat{\dot\phi}/w), \pm u_\max)` with the filter's wheel-rate estimate :math:`\hat{\dot\phi} = C_v\xi + D_vy`;
    the law's state update sees :math:`u - \hat c\tanh(\cdot)`, the current the friction-free model gets."""

    current: float          # c_hat [A]: the compensated friction as an equivalent current
    width: float            # w [rad/s]: the smooth sign's width
    Cv: tuple               # the wheel-rate estimate's row on xi
    Dv: tuple               # ... and on y


#: name -> one fixed step (f, x, h) -> x_next.
INTEGRATORS: dict[str, Callable[[Callable[[Any], Any], Any, Any], Any]] = STEPS   # (sim/plant.py's)


def wheel_travel(run: HwRun, wheel_radius: float) -> np.ndarray:
    """The axle's travel along the floor s = r_t (theta + phi) [m] of every sample of ``run`` (derive/floor.py)."""
    return wheel_radius * (run.x[:, 0] + run.x[:, 2])


def _load_floor_function(model: "EmittedModel", name: str) -> ca.Function:
    try:
        return model[name]
    except KeyError:
        raise SimulationError(f"{Path(model.directory)}: the model has no {name} (generated before the real-floor "
                              f"plant; run `enuvo-gen generate`)") from None


class FloorLoop:
    """Simulates a current-mode DiscreteLaw with a gyro on the real-floor plant (module doc)."""

    def __init__(self, model: "EmittedModel", backend: str = "auto", cache_dir: str | None = None) -> None:
        self.model = model
        self.backend = ("compiled" if find_compiler() else "vm") if backend == "auto" else backend
        self.cache_dir = cache_dir
        self.ode = _load_floor_function(model, "floor_plant_ode")
        self.accelerometer = _load_floor_function(model, "floor_accelerometer")
        self._chunks: dict[Any, ca.Function] = {}

    def _step(self, nxi: int, ny: int, delay: int, method: str, substeps: int,
              compensated: bool = False) -> ca.Function:
        n_p = self.model.conventions.sizes["plant_parameters"]
        w = ca.SX.sym("w", _NX + delay + nxi + 1)
        nz = ca.SX.sym("noise", 3)
        Ac, Bu, By = ca.SX.sym("Ac", nxi, nxi), ca.SX.sym("Bu", nxi), ca.SX.sym("By", nxi, ny)
        Cc, Dc = ca.SX.sym("Cc", 1, nxi), ca.SX.sym("Dc", 1, ny)
        prm = ca.SX.sym("prm", 5)
        p, pf, imu, drive = ca.SX.sym("p", n_p), ca.SX.sym("p_floor", 4), ca.SX.sym("imu", 4), ca.SX.sym("drive", 4)
        x, dl, xi, fused = w[:_NX], w[_NX:_NX + delay], w[_NX + delay:-1], w[-1]
        q, u_max, dt, gamma, b_g = (prm[j] for j in range(5))
        window = self.model["motor_window"]

        def motor_current(v: Any, command: Any) -> Any:
            low, high = window(v[3], drive)
            return ca.fmin(ca.fmax(command, low), high)

        def rhs(v: Any, command: Any) -> Any:
            return self.ode(v, motor_current(v, command), p, pf)

        applied = dl[delay - 1]          # the command of `delay` samples earlier, held over this period
        # 1. the IMU at x_k, its accelerations those of the current held over the period
        xdot = rhs(x, applied)
        y_a = self.accelerometer(x, ca.vertcat(xdot[1], xdot[3]), p, pf, imu) + nz[:2]
        y_g = x[1] + b_g + nz[2]
        tilt_acc = ca.atan2(-y_a[0], y_a[1])
        fused_next = gamma * (fused + dt * y_g) + (1 - gamma) * tilt_acc
        # 2. encoder and the law
        y = ca.vertcat(fused_next, q * ca.floor(x[2] / q + 0.5), y_g)
        comp = [ca.SX.sym("comp", 2), ca.SX.sym("Cv", 1, nxi), ca.SX.sym("Dv", 1, ny)] if compensated else []
        u_cmd = ca.mtimes(Cc, xi) + ca.mtimes(Dc, y)
        u, u_seen = _compensated(u_cmd, u_max, xi, y, comp)
        xi_next = ca.mtimes(Ac, xi) + Bu * u_seen + ca.mtimes(By, y)
        # 3. the plant over the period, the command of `delay` samples earlier held
        step, h = INTEGRATORS[method], dt / substeps
        x_next = x
        for _ in range(substeps):
            x_next = step(lambda v: rhs(v, applied), x_next, h)
        dl_next = ca.vertcat(u, *[dl[j] for j in range(delay - 1)])
        names = ["w", "noise", "Ac", "Bu", "By", "Cc", "Dc", "prm", "p", "p_floor", "imu", "drive"]
        names += ["comp", "Cv", "Dv"] if compensated else []
        return ca.Function("floorstep", [w, nz, Ac, Bu, By, Cc, Dc, prm, p, pf, imu, drive, *comp],
                           [ca.vertcat(x_next, dl_next, xi_next, fused_next), u], names, ["w_next", "u"])

    def chunk(self, nxi: int, ny: int, delay: int, method: str, substeps: int,
              compensated: bool = False) -> ca.Function:
        """CHUNK periods in one call: (w0, noise[3 x CHUNK], Ac, Bu, By, Cc, Dc, prm, p, p_floor, imu, drive[, comp,
        Cv, Dv]) -> (W, U); w = (x, delay line, xi, fused tilt); prm = (q, u_max, dt, gamma, b_g); ``compensated``:
        with :class:`FrictionCompensation`'s inputs (comp = (c_hat, w))."""
        key = (nxi, ny, delay, method, substeps, compensated)
        if key not in self._chunks:
            f = self._step(nxi, ny, delay, method, substeps, compensated)
            tag = "_comp" if compensated else ""
            acc = f.mapaccum(f"flooracc_{nxi}_{ny}_{delay}_{method}_{substeps}{tag}", CHUNK)
            self._chunks[key] = compiled(acc, self.cache_dir) if self.backend == "compiled" else acc
        return self._chunks[key]

    def imu_tilt(self, x: "Sequence[float] | np.ndarray", p: "Sequence[float] | np.ndarray", floor: FloorConditions,
                 imu: ImuModel) -> float:
        """The accelerometer's noiseless tilt atan2(-y_ax, y_ay) [rad] at ``x`` with no current (the filter's start)."""
        xdot = np.asarray(self.ode(x, 0.0, p, floor.vector())).ravel()
        y = np.asarray(self.accelerometer(x, [xdot[1], xdot[3]], p, floor.vector(), imu.vector())).ravel()
        return math.atan2(-y[0], y[1])

    def run(self, law: "DiscreteLaw", x0: Sequence[float], duration: float, floor: FloorConditions = FloorConditions(),
            imu: ImuModel = ImuModel(), supply: Supply | None = None, p_plant: Sequence[float] | None = None,
            quantum: float = 0.0, method: str = "rk4", substeps: int = 1, noise: np.ndarray | None = None,
            compensation: FrictionCompensation | None = None) -> HwRun:
        """One run of ``law`` from the plant state ``x0`` for ``duration`` seconds (module doc); ``quantum``: one
        encoder count [rad] (0: exact); ``p_plant``: the simulated plant (default: the model's nominal); ``noise``:
        the IMU's noise per period (periods x 3, accelerometer x, y [m/s^2], gyro [rad/s]) in place of ``imu``'s
        seeded draw (the C floor harness's, export/floor_harness.py, to reproduce its run); ``compensation``: Coulomb
        friction compensation on the law's command (:class:`FrictionCompensation`; None: the law's own, ``law.coulomb``
        with its Cv, Dv, when it has one, else the law alone)."""
        _check_floor_law(law, method, substeps)
        if compensation is None and law.coulomb:
            compensation = FrictionCompensation(law.coulomb[0], law.coulomb[1], tuple(law.Cv), tuple(law.Dv))
        dt = law.dt
        nsteps = _floor_periods(law, duration)
        p = np.asarray(self.model.plant_parameters if p_plant is None else p_plant, dtype=float)
        a = law.arrays()
        nxi = a["Ac"].shape[0]
        m = -(-nsteps // CHUNK)
        noise = _imu_noise(imu, m * CHUNK) if noise is None else _padded(noise, nsteps, m * CHUNK)
        start = np.asarray(x0, dtype=float)
        q = quantum if quantum > 0 else 1e-12
        tilt0 = self.imu_tilt(start, p, floor, imu)
        y0 = [tilt0, q * math.floor(start[2] / q + 0.5), start[1] + imu.gyro_bias]
        w0 = np.concatenate([start, np.zeros(law.delay), law.initial_state(y0), [tilt0]])
        tau = imu.fusion_time_constant
        prm = np.array([q, law.u_max, dt, tau / (tau + dt), imu.gyro_bias])
        drive = self._drive(p, supply)
        f = self.chunk(nxi, 3, law.delay, method, substeps, compensation is not None)
        held = [a["Ac"], a["Bu"], a["By"], a["Cc"].reshape(1, -1), a["Dc"].reshape(1, -1), prm, p, np.array(floor.vector()),
                np.array(imu.vector()), drive]
        if compensation is not None:
            held += [np.array([compensation.current, compensation.width]), np.array(compensation.Cv).reshape(1, -1),
                     np.array(compensation.Dv).reshape(1, -1)]
        W, U, done, fell = _roll_floor_chunks(f, w0, noise, held, m)
        traj, u, fell = until_fall(w0, W, U, min(done, nsteps), fell)  # (sim/hardware_loop.py's)
        return HwRun(t=np.arange(len(traj)) * dt, x=traj[:, :_NX].copy(), u=u, xi=np.empty((0, nxi)), fell=fell,
                     duration=nsteps * dt, extra={"method": method, "substeps": substeps,
                                                  "fused_tilt": traj[:, -1].copy()})

    def _drive(self, p: np.ndarray, supply: "Supply | None") -> np.ndarray:
        """The motor window's drive vector (gear, resistance, k_e, supply voltage); without a ``supply`` the paper's
        ideal current source, a window beyond any current."""
        if supply is None:   # the paper's ideal current source: a window beyond any current
            return np.array([1.0, 1.0, 0.0, 1e12])
        gear = p[list(self.model.config["plant_parameter_names"]).index("i")]
        return np.array([gear, supply.resistance, supply.k_e, supply.supply_voltage])


def _compensated(u_cmd: Any, u_max: Any, xi: Any, y: Any, comp: Sequence[Any]) -> tuple[Any, Any]:
    """(the clamped current, the current the law's update sees): the command alone without ``comp``, else with
    :class:`FrictionCompensation`'s smooth-sign term (comp = [(c_hat, w), Cv, Dv])."""
    if not comp:
        u = ca.fmin(ca.fmax(u_cmd, -u_max), u_max)
        return u, u
    (c_w, Cv, Dv) = comp
    term = c_w[0] * ca.tanh((ca.mtimes(Cv, xi) + ca.mtimes(Dv, y)) / c_w[1])
    u = ca.fmin(ca.fmax(u_cmd + term, -u_max), u_max)
    return u, u - term


def _check_floor_law(law: "DiscreteLaw", method: str, substeps: int) -> None:
    """SimulationError unless ``law`` is a current-mode law measuring (theta, phi, theta_d) with a delay of at least
    one sample, ``method`` one of :data:`INTEGRATORS` and ``substeps`` at least 1."""
    if law.voltage:
        raise SimulationError("the real-floor loop drives a current-mode law (a voltage-mode law: not yet)")
    if tuple(law.measurements) != ("theta", "phi", "theta_d"):
        raise SimulationError(f"the real-floor loop fuses the gyro into the tilt: the law must measure (theta, "
                              f"phi, theta_d), not {law.measurements}")
    if law.delay < 1:
        raise SimulationError("the real-floor loop needs a law with a delay of at least one sample (the IMU "
                              "reads the accelerations of the current held over the period)")
    if method not in INTEGRATORS:
        raise SimulationError(f"method must be one of {', '.join(INTEGRATORS)}, not {method!r}")
    if substeps < 1:
        raise SimulationError(f"substeps must be at least 1, got {substeps}")


def _floor_periods(law: "DiscreteLaw", duration: float) -> int:
    """The number of control periods of ``duration`` seconds; SimulationError outside one period .. 5e7 periods."""
    nsteps = int(round(duration * law.rate))
    if not (duration > 0 and math.isfinite(duration)) or nsteps < 1 or nsteps > 50_000_000:
        raise SimulationError(f"duration must be between one period and 5e7 periods, got {duration!r}")
    return nsteps


def _imu_noise(imu: ImuModel, total: int) -> np.ndarray:
    """The IMU's noise (total, 3: the accelerometer's two axes and the gyro), seeded; zeros when it has none."""
    sigmas = np.array(imu.sigmas())
    return np.random.default_rng(imu.seed).standard_normal((total, 3)) * sigmas if sigmas.any() else \
        np.zeros((total, 3))


def _padded(noise: np.ndarray, nsteps: int, total: int) -> np.ndarray:
    """A caller's noise (at least ``nsteps`` x 3) padded with zeros to the chunks' ``total`` periods."""
    noise = np.asarray(noise, dtype=float)
    if noise.ndim != 2 or noise.shape[1] != 3 or noise.shape[0] < nsteps:
        raise SimulationError(f"noise must be an array of at least {nsteps} x 3, got shape {noise.shape}")
    out = np.zeros((total, 3))
    out[:nsteps] = noise[:nsteps]
    return out


def _roll_floor_chunks(f: ca.Function, w0: np.ndarray, noise: np.ndarray, held: Sequence[np.ndarray],
                       m: int) -> tuple[np.ndarray, np.ndarray, int, bool]:
    """Call the chunk function ``f`` ``m`` times, each chunk from the last one's final state, stopping after the
    first chunk in which the robot falls or the state is not finite: the states, the currents, the periods done
    and whether it fell."""
    total = m * CHUNK
    W = np.empty((total, len(w0)))
    U = np.empty(total)
    w, done, fell = w0, 0, False
    for c in range(m):
        sl = slice(c * CHUNK, (c + 1) * CHUNK)
        with np.errstate(all="ignore"):
            wc, uc = f(w, noise[sl].T, *held)
        W[sl], U[sl] = np.asarray(wc).T, np.asarray(uc).ravel()
        w = W[sl.stop - 1]
        done = sl.stop
        if not (np.all(np.abs(W[sl, 0]) < FALL_ANGLE) and np.all(np.isfinite(W[sl]))):
            fell = True
            break
    return W, U, done, fell


