r"""The IMU on the body (beyond the paper): a 2-axis accelerometer's specific force and the gyro, from the derived kinematics.

Beyond the paper (issue 27, docs/floor.md). Body axes: :math:`\hat e_y = (\sin\theta, \cos\theta)` along
the body axis (up when upright) and :math:`\hat e_x = (\cos\theta, -\sin\theta)` across it (towards
:math:`+x` when upright), in the inertial frame of derive/floor.py (:math:`x` horizontal, :math:`y` up).
The accelerometer sits at :math:`h_a` along the body axis and :math:`e_a` across it from the axle:

.. math::
    p_a = s\hat t + h_a\hat e_y + e_a\hat e_x,\qquad
    f = \ddot p_a - (0, -g),\qquad
    y_a = (f\cdot\hat e_x + b_{ax},\ f\cdot\hat e_y + b_{ay}),\qquad
    y_g = \dot\theta + b_g

(the *specific force* :math:`f`: what a proof mass feels, acceleration minus gravity, so at rest it reads
:math:`g` pointing up: :math:`(-g\sin\theta, g\cos\theta)` in body axes). :math:`\ddot p_a` is the second time
derivative of the mount point along the motion, so the readings depend on :math:`\ddot\theta, \ddot\phi`;
a simulator substitutes the plant's accelerations (derive/floor.py). The noise is the simulator's: a
datasheet gives a white-noise density :math:`n` and a bandwidth :math:`f_c`, whose sample standard deviation
is :math:`\sigma = n\sqrt{f_c}` (:func:`noise_rms`; MPU-6050 gyro: 0.005 deg/s/sqrt(Hz) at 100 Hz is
0.05 deg/s, the datasheet's own total RMS figure).
"""
import math
from dataclasses import dataclass
from functools import cached_property

import sympy as sp

from .floor import FLOOR_SYMBOLS, FloorEnergies
from .symbols import g, t, theta_d, theta_t, to_plain

__all__ = ["IMU_PARAMETERS", "h_a", "e_a", "b_ax", "b_ay", "b_g", "Imu", "noise_rms"]

h_a, e_a, b_ax, b_ay, b_g = (FLOOR_SYMBOLS[k] for k in ("h_a", "e_a", "b_ax", "b_ay", "b_g"))
#: The parameters the noiseless readings depend on (the noise densities and bandwidths are the simulator's).
IMU_PARAMETERS = (h_a, e_a, b_ax, b_ay, b_g)


def noise_rms(density: float, bandwidth: float) -> float:
    r""":math:`\sigma = n\sqrt{f_c}`: the standard deviation of white noise of density :math:`n` (per
    :math:`\sqrt{\mathrm{Hz}}`) seen through a bandwidth :math:`f_c` [Hz] (its noise-equivalent bandwidth)."""
    return density * math.sqrt(bandwidth)


@dataclass(frozen=True)
class Imu:
    r"""The noiseless IMU readings (module doc), in plain symbols of :math:`(q, \dot q, \ddot q)`.

    ``specific_force`` is the 2-vector :math:`(f\cdot\hat e_x, f\cdot\hat e_y)` [m/s^2],
    ``accelerometer`` adds the biases, ``gyro`` is :math:`\dot\theta + b_g` [rad/s].
    """

    energies: FloorEnergies = FloorEnergies()

    @property
    def body_axes(self) -> tuple[sp.Matrix, sp.Matrix]:
        r"""(:math:`\hat e_x`, :math:`\hat e_y`) as functions of time."""
        return (sp.Matrix([sp.cos(theta_t), -sp.sin(theta_t)]), sp.Matrix([sp.sin(theta_t), sp.cos(theta_t)]))

    @property
    def mount_point(self) -> sp.Matrix:
        r""":math:`p_a = s\hat t + h_a\hat e_y + e_a\hat e_x` [m] (functions of time)."""
        across, along = self.body_axes
        return self.energies.axle_point + h_a * along + e_a * across

    @cached_property
    def specific_force(self) -> sp.Matrix:
        r""":math:`(f\cdot\hat e_x, f\cdot\hat e_y)` with :math:`f = \ddot p_a + (0, g)` [m/s^2]."""
        f = self.mount_point.diff(t, 2) + sp.Matrix([0, g])
        across, along = self.body_axes
        # Fu's method applies sin^2 + cos^2 = 1 and the angle sums in a third of simplify's time
        return sp.Matrix([sp.trigsimp(sp.expand(to_plain((f.T * axis)[0, 0])), method="fu") for axis in (across, along)])

    @property
    def accelerometer(self) -> sp.Matrix:
        r""":math:`y_a = f_b + (b_{ax}, b_{ay})` [m/s^2]."""
        return self.specific_force + sp.Matrix([b_ax, b_ay])

    @property
    def gyro(self) -> sp.Expr:
        r""":math:`y_g = \dot\theta + b_g` [rad/s]: the body's rate in space is :math:`\dot\theta`."""
        return theta_d + b_g

    @property
    def accelerometer_tilt(self) -> sp.Expr:
        r""":math:`\mathrm{atan2}(-y_{a,x}, y_{a,y})` [rad]: the tilt a firmware reads off the accelerometer;
        :math:`\theta` at rest without bias, off by the robot's own acceleration in motion."""
        y = self.accelerometer
        return sp.atan2(-y[0], y[1])
