r"""The IMU bench: the robot at rest in two or more known poses, for the gyro's and accelerometers' biases and the mount angle.

Beyond the paper (docs/identify.md, "IMU bench"). At rest with the body tilted by the known pose :math:`\theta`
(``pose_rad``) the accelerometers measure the reaction to gravity in the sensor's axes, turned by the mount
angle :math:`\mu` (the IMU's forward axis pitched by :math:`\mu` from the body's) and scaled by a common factor
:math:`k` (the accelerometers' sensitivity), plus their biases; the gyro measures its bias:

.. math::

    a_x = -g k\sin(\theta + \mu) + b_x, \qquad a_z = g k\cos(\theta + \mu) + b_z, \qquad \omega = b_\omega .

With :math:`C = k\cos\mu`, :math:`S = k\sin\mu` both accelerometer equations are linear in :math:`(C, S, b_x,
b_z)`: :math:`a_x = -g\sin\theta\,C - g\cos\theta\,S + b_x`, :math:`a_z = g\cos\theta\,C - g\sin\theta\,S + b_z`.
One pose gives two equations for four unknowns; two poses that are not the same determine them (the regression
refuses a log with one). Rows of the regression are the means of disjoint blocks of ``block_s`` (the noise of one
block independent of the next, its correlation over a few samples, a low-pass filter's, inside a block), least
squares with the HC3 covariance (:func:`enuvo_gen.identify.regression.fit_linear`); :math:`\mu = \mathrm{atan2}(S,
C)` and :math:`k = \sqrt{C^2 + S^2}` by the delta method.

What a balancing law sees is the tilt the IMU reports at the upright: ``tilt_rad - pose_rad`` when the log has the
IMU's own tilt estimate, else the accelerometers' tilt :math:`\mathrm{atan2}(-a_x, a_z)` at :math:`\theta = 0`,
:math:`\mathrm{atan2}(gS - b_x, gC + b_z)`: the ``tilt_offset``. It does not identify: the accelerometers' separate
scale factors and cross-axis terms (one common :math:`k`), the gyro's scale factor (it needs a known rate, a
turntable), the Earth's rate (7e-5 rad/s, inside the gyro's bias), an error of the fixture's poses (taken exact:
a pose off by :math:`\epsilon` moves :math:`\mu` by :math:`\epsilon` and is not in the interval).
"""
import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from .errors import IdentificationError
from .log import Log, check_duration
from .regression import Estimate, derived_estimate, fit_linear

__all__ = ["IMU_ROUTINE", "ImuEstimate", "estimate_imu", "imu_regressors", "accelerometer_reading",
           "MIN_IMU_SECONDS", "G"]

IMU_ROUTINE = "imu_rest"
#: The shortest rest per pose a log must have.
MIN_IMU_SECONDS = 1.0
#: Standard gravity [m/s^2], the accelerometers' reference (the parameter file's g may differ: pass it).
G = 9.81


def accelerometer_reading(pose: npt.ArrayLike, mount: float, scale: float, bias_x: float, bias_z: float,
                          g: float = G) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    r""":math:`(a_x, a_z)` at rest in ``pose`` (the module's equation): the model the estimator fits."""
    q = np.asarray(pose, dtype=np.float64) + mount
    return -g * scale * np.sin(q) + bias_x, g * scale * np.cos(q) + bias_z


@dataclass(frozen=True)
class ImuEstimate:
    """The IMU bench's result: ``estimates`` (gyro_bias, and with the accelerometers acc_x_bias, acc_z_bias,
    mount, acc_scale; tilt_offset always), ``tilt_offset`` (what the law sees at the upright), ``poses`` (the
    distinct poses [rad]), ``blocks`` used; ``how`` each was found; what it identifies and not."""

    estimates: tuple[Estimate, ...]
    tilt_offset: Estimate
    poses: tuple[float, ...]
    blocks: int
    identifies: str
    not_identified: str
    how: dict[str, str] = field(default_factory=dict)

    def get(self, name: str) -> Estimate:
        for e in self.estimates:
            if e.name == name:
                return e
        raise KeyError(name)


def _blocks(log: Log, block_s: float) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Disjoint blocks of ``block_s`` of consecutive rows with one pose: (first row, one past the last row)."""
    samples = max(2, round(block_s * log.rate_hz))
    pose = log.columns["pose_rad"]
    breaks = np.flatnonzero((np.diff(log.lines) != 1) | (np.diff(pose) != 0)) + 1
    edges = np.concatenate(([0], breaks, [len(log)]))
    starts = [s for b, e in zip(edges[:-1].tolist(), edges[1:].tolist()) for s in range(b, e - samples + 1, samples)]
    first = np.asarray(starts, dtype=np.int64)
    return first, first + samples


def _means(values: npt.NDArray[np.float64], first: npt.NDArray[np.int64], stop: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    sums = np.concatenate(([0.0], np.cumsum(values, dtype=np.float64)))
    return np.asarray((sums[stop] - sums[first]) / (stop - first), dtype=np.float64)


def imu_regressors(pose: npt.NDArray[np.float64], acc_x: npt.NDArray[np.float64], acc_z: npt.NDArray[np.float64],
                   g: float = G) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    r"""``(X, y)`` of the accelerometer equations per block, unknowns :math:`(C, S, b_x, b_z)`: the x rows
    :math:`-g\sin\theta\,C - g\cos\theta\,S + b_x`, then the z rows :math:`g\cos\theta\,C - g\sin\theta\,S + b_z`."""
    s, c = np.sin(pose), np.cos(pose)
    one, zero = np.ones_like(pose), np.zeros_like(pose)
    X = np.vstack([np.column_stack([-g * s, -g * c, one, zero]), np.column_stack([g * c, -g * s, zero, one])])
    return X, np.concatenate([acc_x, acc_z])


def _mean_estimate(name: str, unit: str, values: npt.NDArray[np.float64], what: str) -> Estimate:
    fit = fit_linear(np.ones((values.size, 1)), values, (name,), (unit,), what)
    return fit.estimate(name)


def estimate_imu(log: Log, block_s: float = 0.1, g: float = G) -> ImuEstimate:
    r"""Identify the IMU from the rows of routine :data:`IMU_ROUTINE` (each with its ``pose_rad``): the gyro's bias
    (``gyro_radps``), with ``acc_x_mps2`` and ``acc_z_mps2`` the accelerometers' biases, mount angle and common
    scale (two distinct poses or more), and the tilt offset the law sees at the upright (from ``tilt_rad`` when
    the log has it). ``block_s``: the averaging block [s]; ``g``: the local gravity [m/s^2]. Raises LogError for
    missing columns or a rest too short, IdentificationError for a single pose."""
    what = "the IMU bench estimate"
    rows = log.rows_of(IMU_ROUTINE)
    if not rows.any():
        raise IdentificationError(f"{log.path}: column experiment: no rows of {IMU_ROUTINE}; {what} needs a log "
                                  "of that routine")
    bench = log.select(rows)
    check_duration(bench, MIN_IMU_SECONDS, what)
    bench.channel("pose_rad")
    first, stop = _blocks(bench, block_s)
    pose = bench.columns["pose_rad"][first]
    poses = tuple(sorted({float(p) for p in pose.tolist()}))
    estimates: list[Estimate] = []
    how: dict[str, str] = {}
    where = f"{log.path}: {what}"
    if bench.has("gyro_radps"):
        estimates.append(_mean_estimate("gyro_bias", "rad/s", _means(bench.columns["gyro_radps"], first, stop), where))
        how["gyro_bias"] = "the gyro's mean at rest (the Earth's rate, 7e-5 rad/s, included)"
    tilt_offset: Estimate | None = None
    if bench.has("acc_x_mps2") or bench.has("acc_z_mps2"):
        bench.channel("acc_x_mps2")
        bench.channel("acc_z_mps2")
        if len(poses) < 2:
            raise IdentificationError(f"{where}: column pose_rad: one pose ({poses[0]:.6g} rad) only; the mount "
                                      "and the accelerometers' biases need two poses or more (upright, on its "
                                      "front, on its back)")
        X, y = imu_regressors(pose, _means(bench.columns["acc_x_mps2"], first, stop),
                              _means(bench.columns["acc_z_mps2"], first, stop), g)
        fit = fit_linear(X, y, ("C", "S", "acc_x_bias", "acc_z_bias"), ("1", "1", "m/s^2", "m/s^2"), where)
        C, S, bx, bz = (float(v) for v in fit.values)
        k2 = C * C + S * S
        k = math.sqrt(k2)
        estimates += [fit.estimate("acc_x_bias"), fit.estimate("acc_z_bias"),
                      derived_estimate("mount", "rad", math.atan2(S, C), np.array([-S / k2, C / k2, 0, 0]),
                                       fit.covariance, fit.dof),
                      derived_estimate("acc_scale", "1", k, np.array([C / k, S / k, 0, 0]), fit.covariance, fit.dof)]
        how.update(acc_x_bias="the accelerometer fit over the poses", acc_z_bias="the accelerometer fit over the poses",
                   mount="atan2(S, C) of the accelerometer fit", acc_scale="hypot(C, S) of the accelerometer fit")
        Y, Xu = g * S - bx, g * C + bz
        r2 = Xu * Xu + Y * Y
        gradient = np.array([-Y / r2 * g, Xu / r2 * g, -Xu / r2, -Y / r2])   # d atan2(Y, Xu) / d(C, S, b_x, b_z)
        tilt_offset = derived_estimate("tilt_offset", "rad", math.atan2(Y, Xu), gradient, fit.covariance, fit.dof)
        how["tilt_offset"] = "atan2(-acc_x, acc_z) at the upright: atan2(g S - b_x, g C + b_z)"
    if bench.has("tilt_rad"):
        tilt_offset = _mean_estimate("tilt_offset", "rad",
                                     _means(bench.columns["tilt_rad"] - bench.columns["pose_rad"], first, stop), where)
        how["tilt_offset"] = "the mean of tilt_rad - pose_rad at rest (the IMU's own tilt estimate)"
    if tilt_offset is None and not estimates:
        bench.channel("gyro_radps", "acc_x_mps2", "tilt_rad")   # raises, naming what is missing
    if tilt_offset is not None:
        estimates.append(tilt_offset)
    return ImuEstimate(
        tuple(estimates), tilt_offset if tilt_offset is not None else Estimate("tilt_offset", 0.0, 0.0, 0.0, 0.0, "rad"),
        poses, int(first.size),
        identifies="the gyro's bias; with two poses or more the accelerometers' biases, mount angle and common "
                   "scale; the tilt offset at the upright",
        not_identified="the accelerometers' separate scales and cross-axis terms, the gyro's scale (a known rate "
                       "is needed), the fixture's pose errors (taken exact)",
        how=how)
