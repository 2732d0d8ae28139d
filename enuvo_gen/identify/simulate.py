r"""Bench logs of a simulated robot: the wheel in the air, the clamped-wheel pendulum and the IMU at rest, in the log format.

Beyond the paper (docs/identify.md, "Simulated bench logs"). What a user would record on the desk, for a robot
whose numbers are known (a test, a rehearsal of the "Your own robot" steps): each bench's equation
(derive/bench.py) integrated by fixed-step RK4 with ``substeps`` steps per period (CasADi ``mapaccum``), the
current held over each period, Coulomb friction smoothed as :math:`\tau_c\tanh(\dot q/\omega_c)`:

* wheel (routines ``wheel_steps`` then ``wheel_chirp``): :math:`J_w\ddot\phi = a u - c\dot\phi -
  \tau_c\,\mathrm{sign}\,\dot\phi`, :math:`J_w = J_t + i^2 J_m`; square waves of current of several amplitudes
  and half periods, then a chirp 0.3-3 Hz; the driver's current is off the command by ``driver_noise`` rms, the
  current sensor reads it with ``current_noise`` rms;
* pendulum (``pendulum_wheel_held``): :math:`J_{piv}\ddot\psi = -m g l\sin\psi - c\dot\psi -
  \tau_c\,\mathrm{sign}\,\dot\psi`, :math:`J_{piv} = J_p + m l^2 + (i-1)^2 J_m`, released at rest from
  ``release_deg``; the encoder reads :math:`\phi = \phi_0 - \psi`;
* IMU (``imu_rest``): at rest in each of ``poses_deg``, :math:`a_x = -g k\sin(\theta+\mu) + b_x`,
  :math:`a_z = g k\cos(\theta+\mu) + b_z` (:func:`enuvo_gen.identify.imu.accelerometer_reading`), the gyro
  :math:`b_\omega`, each with white noise.

The encoder counts ``counts_per_rev`` per turn of :math:`\phi` from a random offset. Noise from one NumPy
``default_rng(seed)`` per log: the same seed gives the same bytes.
"""
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..sim.plant import rk4_step
from .imu import accelerometer_reading
from .log import write_log

__all__ = ["BenchTruth", "truth_of", "simulate_wheel", "simulate_pendulum", "simulate_imu", "simulate_bench",
           "write_bench_logs", "wheel_current_program", "BENCH_FILES", "OMEGA_C"]

#: The smooth Coulomb friction's rate scale [rad/s], far below the estimators' smallest rate (0.15 rad/s).
OMEGA_C = 0.01
#: The file of each bench in a folder of simulated logs.
BENCH_FILES = {"wheel": "wheel.csv", "pendulum": "pendulum.csv", "imu": "imu.csv"}


@dataclass(frozen=True)
class BenchTruth:
    """The simulated robot and its sensors. ``plant``: [plant] values (m, l, g, J_p, J_t, J_m, i, a, c at least);
    ``tau_c`` [N m] Coulomb friction; the IMU's ``mount`` [rad], accelerometer ``acc_scale``, ``acc_bias``
    (x, z) [m/s^2], ``gyro_bias`` [rad/s]; noise: ``current_noise``, ``driver_noise`` [A], ``acc_noise`` [m/s^2],
    ``gyro_noise`` [rad/s] per sample; ``counts_per_rev``; ``rate`` [Hz]."""

    plant: Mapping[str, float]
    tau_c: float = 0.0
    mount: float = 0.0
    acc_scale: float = 1.0
    acc_bias: tuple[float, float] = (0.0, 0.0)
    gyro_bias: float = 0.0
    current_noise: float = 0.005
    driver_noise: float = 0.003
    acc_noise: float = 0.03
    gyro_noise: float = math.radians(0.2)
    counts_per_rev: int = 1000
    rate: float = 1000.0
    release_deg: float = 8.0
    pendulum_s: float = 15.0
    imu_s: float = 5.0
    poses_deg: tuple[float, ...] = (0.0, 90.0, -90.0)

    @property
    def J_w(self) -> float:
        p = self.plant
        return p["J_t"] + p["i"] ** 2 * p["J_m"]

    @property
    def J_piv(self) -> float:
        p = self.plant
        return p["J_p"] + p["m"] * p["l"] ** 2 + (p["i"] - 1) ** 2 * p["J_m"]


def truth_of(params: Any, coulomb_A: float = 0.02) -> BenchTruth:
    """The robot ``--simulate-bench`` logs: the parameter file's [plant] (a :class:`enuvo_gen.params.Parameters`),
    Coulomb friction ``coulomb_A`` times ``a``, the IMU mounted at [hardware] ``tilt_bias`` with its ``gyro_bias``
    and accelerometer biases 0.02, -0.03 m/s^2, noise from [hardware] (``g sin(tilt_noise)`` on each accelerometer,
    ``gyro_noise``), its ``encoder_counts`` and ``rate``."""
    hw, plant = params.hardware, dict(params.plant)
    return BenchTruth(plant, tau_c=coulomb_A * plant["a"], mount=math.radians(hw.tilt_bias), acc_bias=(0.02, -0.03),
                      gyro_bias=math.radians(hw.gyro_bias),
                      acc_noise=plant["g"] * math.sin(math.radians(max(hw.tilt_noise, 1e-3))),
                      gyro_noise=math.radians(max(hw.gyro_noise, 1e-3)), counts_per_rev=int(hw.encoder_counts),
                      rate=float(hw.rate))


def _rk4_run(acceleration: Any, x0: tuple[float, float], inputs: npt.NDArray[np.float64], rate: float,
             substeps: int) -> npt.NDArray[np.float64]:
    """States (2, n) at every period start of :math:`\\ddot x = f(x, \\dot x, u)`, ``inputs[k]`` held over period k."""
    import casadi as ca

    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")

    def f(y: Any) -> Any:
        return ca.vertcat(y[1], acceleration(y[0], y[1], u, ca))
    h = 1.0 / rate / substeps
    y = x
    for _ in range(substeps):
        y = rk4_step(f, y, h)
    steps = np.array(ca.Function("step", [x, u], [y]).mapaccum(inputs.size)(ca.DM(list(x0)), inputs[None, :]))
    return np.hstack([np.reshape(np.asarray(x0, dtype=np.float64), (2, 1)), steps[:, :-1]])


def wheel_current_program(rate: float) -> tuple[npt.NDArray[np.float64], int]:
    """The wheel routine's commanded current [A]: square waves (0.1-0.6 A, half periods 0.3-0.8 s), then an 8 s
    chirp 0.3-3 Hz of 0.4 A; and the row where the chirp starts."""
    parts = []
    for amplitude, half in [(0.1, 0.3), (0.2, 0.5), (0.3, 0.3), (0.45, 0.5), (0.6, 0.3), (0.6, 0.8), (0.3, 0.8)]:
        n = round(half * rate)
        parts += [np.full(n, amplitude), np.full(n, -amplitude)] * 3
    steps = int(sum(p.size for p in parts))
    t = np.arange(round(8 * rate)) / rate
    frequency = 0.3 + (3.0 - 0.3) * t / t[-1]
    parts.append(0.4 * np.sin(2 * np.pi * np.cumsum(frequency) / rate))
    return np.concatenate(parts), steps


def _counts(angle: npt.NDArray[np.float64], cpr: int, rng: np.random.Generator) -> npt.NDArray[np.int64]:
    return np.floor(angle / (2 * math.pi / cpr) + rng.uniform()).astype(np.int64)


def simulate_wheel(truth: BenchTruth, seed: int = 0, substeps: int = 10) -> dict[str, Any]:
    """The wheel bench's log columns (``t_s``, ``encoder_counts``, ``u_cmd_A``, ``u_meas_A``) and ``experiment``
    (one routine name per row), and the true ``phi`` [rad] (not a log column)."""
    p, rng = truth.plant, np.random.default_rng([seed, 1])
    command, chirp = wheel_current_program(truth.rate)
    actual = command + rng.normal(0, truth.driver_noise, command.size)
    J_w, a, c, tau_c = truth.J_w, p["a"], p["c"], truth.tau_c
    phi = _rk4_run(lambda q, rate, u, ca: (a * u - c * rate - tau_c * ca.tanh(rate / OMEGA_C)) / J_w,
                   (0.0, 0.0), actual, truth.rate, substeps)[0]
    measured = actual + rng.normal(0, truth.current_noise, actual.size)
    experiment = ["wheel_steps"] * chirp + ["wheel_chirp"] * (command.size - chirp)
    return {"t_s": np.arange(command.size) / truth.rate, "encoder_counts": _counts(phi, truth.counts_per_rev, rng),
            "u_cmd_A": command, "u_meas_A": measured, "experiment": experiment, "phi": phi}


def simulate_pendulum(truth: BenchTruth, seed: int = 0, substeps: int = 10) -> dict[str, Any]:
    """The clamped-wheel pendulum's log columns (``t_s``, ``encoder_counts``) and the true ``psi`` [rad]."""
    p, rng = truth.plant, np.random.default_rng([seed, 2])
    n = round(truth.pendulum_s * truth.rate)
    mgl, c, tau_c, J = p["m"] * p["g"] * p["l"], p["c"], truth.tau_c, truth.J_piv
    psi = _rk4_run(lambda q, rate, u, ca: (-mgl * ca.sin(q) - c * rate - tau_c * ca.tanh(rate / OMEGA_C)) / J,
                   (math.radians(truth.release_deg), 0.0), np.zeros(n), truth.rate, substeps)[0]
    phi_0 = rng.uniform(-math.pi, math.pi)   # an encoder that is not zeroed; the clamp holds theta + phi
    return {"t_s": np.arange(n) / truth.rate, "encoder_counts": _counts(phi_0 - psi, truth.counts_per_rev, rng),
            "experiment": "pendulum_wheel_held", "psi": psi}


def simulate_imu(truth: BenchTruth, seed: int = 0) -> dict[str, Any]:
    """The IMU bench's log columns (``t_s``, ``pose_rad``, ``acc_x_mps2``, ``acc_z_mps2``, ``gyro_radps``): at
    rest ``imu_s`` in each pose."""
    rng = np.random.default_rng([seed, 3])
    per = round(truth.imu_s * truth.rate)
    pose = np.repeat(np.radians(np.asarray(truth.poses_deg, dtype=np.float64)), per)
    ax, az = accelerometer_reading(pose, truth.mount, truth.acc_scale, *truth.acc_bias, g=truth.plant["g"])
    return {"t_s": np.arange(pose.size) / truth.rate, "pose_rad": pose,
            "acc_x_mps2": ax + rng.normal(0, truth.acc_noise, pose.size),
            "acc_z_mps2": az + rng.normal(0, truth.acc_noise, pose.size),
            "gyro_radps": truth.gyro_bias + rng.normal(0, truth.gyro_noise, pose.size), "experiment": "imu_rest"}


def simulate_bench(truth: BenchTruth, seed: int = 0, substeps: int = 10) -> dict[str, dict[str, Any]]:
    """The three benches' columns, by bench name (:data:`BENCH_FILES`' keys)."""
    return {"wheel": simulate_wheel(truth, seed, substeps), "pendulum": simulate_pendulum(truth, seed, substeps),
            "imu": simulate_imu(truth, seed)}


def write_bench_logs(folder: Path | str, truth: BenchTruth, seed: int = 0, source: str | None = None) -> list[Path]:
    """Write the three bench logs into ``folder`` (:data:`BENCH_FILES`; a log there that enuvo-gen did not write
    is never replaced); returns their paths in the order wheel, pendulum, imu."""
    folder = Path(folder)
    written = []
    for bench, columns in simulate_bench(truth, seed).items():
        data = {k: v for k, v in columns.items() if k not in ("experiment", "phi", "psi")}
        counts = truth.counts_per_rev if "encoder_counts" in data else None
        written.append(write_log(folder / BENCH_FILES[bench], data, rate_hz=truth.rate,
                                 experiment=columns["experiment"], counts_per_rev=counts,
                                 source=source or f"enuvo-gen simulated {bench} bench, seed {seed}"))
    return written
