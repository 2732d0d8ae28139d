"""The real-floor model's own parameter table (beyond the paper): unit, range, meaning, default and its source.

Beyond the paper (issue 27, docs/floor.md). Plain Python like :mod:`derive.parameters`, and deliberately
*not* part of :data:`derive.parameters.PLANT_TABLE`: the plant vector ``p`` of the ideal model (and so
``generated/``) stays what it is; the real-floor model takes these numbers as a second vector ``p_floor``
in the order of :data:`FLOOR_TABLE`. The supply window's numbers (``R_m``, ``k_e``, ``V_s``, the current
limit) are the ``[hardware]`` keys ``resistance``, ``k_e``, ``supply_voltage`` and ``current_limit``
(enuvo_gen/design/hardware.py) and are not repeated here.

The defaults are for the e-nuvo-wheel (``enuvo_gen/data/paper.toml``); the paper gives none of them, so
each states where it comes from. MPU-6050 figures are from InvenSense's *MPU-6000 and MPU-6050 Product
Specification*, Rev. 3.4 (2013), Sections 6.1-6.2 and the DLPF_CFG table of its register map.
"""
from dataclasses import dataclass

from .parameters import ParameterEntry

__all__ = ["FloorEntry", "FLOOR_TABLE", "FLOOR_DEFAULTS", "MPU6050"]

#: Datasheet figures of the MPU-6050 the defaults use (SI units where converted; the print's in the comment).
MPU6050 = {
    "accel_density_ug": 400.0,     # accelerometer noise power spectral density, 400 ug/sqrt(Hz) (Sect. 6.2)
    "accel_offset_mg": 50.0,       # accelerometer initial calibration tolerance X, Y: +-50 mg (Sect. 6.2)
    "gyro_density_dps": 0.005,     # gyro rate noise spectral density, 0.005 deg/s/sqrt(Hz) (Sect. 6.1)
    "gyro_zro_dps": 20.0,          # gyro initial zero-rate-output tolerance, +-20 deg/s (Sect. 6.1)
    "accel_bandwidth_hz": 94.0,    # DLPF_CFG = 2: accelerometer 94 Hz (register 26)
    "gyro_bandwidth_hz": 98.0,     # DLPF_CFG = 2: gyro 98 Hz (register 26)
}

_G0 = 9.80665   # standard gravity [m/s^2], to convert the datasheet's g units
_DEG = 3.141592653589793 / 180.0


@dataclass(frozen=True)
class FloorEntry(ParameterEntry):
    """One number of the real-floor model: a :class:`~derive.parameters.ParameterEntry` plus the
    e-nuvo-wheel's ``default`` (SI, in ``unit``) and the ``source`` of that default."""

    default: float
    source: str


#: In the order of the real-floor parameter vector ``p_floor`` (derive/floor.py:FLOOR_PARAMETERS).
FLOOR_TABLE = (
    FloorEntry("alpha", "rad", "any",
               "ground slope, positive when the floor rises towards +x (a disturbance input, not a robot parameter)",
               0.0, "the paper's level floor; issue 27's gate tries +-5 deg (+-0.0873 rad)"),
    FloorEntry("beta", "rad", "any",
               "angle from the body axis (theta's reference line, where the IMU sits) to the axle-to-centre-of-"
               "gravity line, positive towards +x; the balance point on a level floor is theta = -beta",
               0.0, "the paper's centred body; issue 27 measures the effect of +-3 deg (+-0.0524 rad)"),
    FloorEntry("tau_c", "N m", "nonnegative",
               "Coulomb friction of motor and gearbox referred to the wheel, acting between body and wheel "
               "against phi' as tau_c tanh(phi'/omega_c)",
               0.0627 * 0.015,
               "assumed: an equivalent current of 0.015 A (the middle of the 0.01-0.02 A of a small spur "
               "gearmotor's no-load current that issue 27 names) times the paper's a = 0.0627 N m/A"),
    FloorEntry("omega_c", "rad/s", "positive",
               "smoothing rate of the Coulomb friction: tanh(phi'/omega_c) reaches 76 % of tau_c at phi' = omega_c",
               0.003,
               "measured (docs/floor.md, 'Closed loop on the real floor'): the default lqg law's Coulomb limit "
               "cycle changes by < 1 % in amplitude and < 3.5 % in period from 0.003 to 0.0003 rad/s (at the "
               "earlier 0.05 rad/s its period was 33-42 % short); the friction's stiffness tau_c/omega_c over the "
               "wheel's inertia then acts in ~2 ms, within RK4's reach at a 1 ms step"),
    FloorEntry("h_a", "m", "any",
               "accelerometer mount point: distance from the axle along the body axis",
               0.05, "assumed: an IMU board between the axle and the centre of gravity (l = 0.1073 m); "
                     "the paper gives no mount point"),
    FloorEntry("e_a", "m", "any",
               "accelerometer mount point: offset across the body axis, positive towards body +x",
               0.0, "assumed: the IMU on the body axis"),
    FloorEntry("b_ax", "m/s^2", "any", "accelerometer bias on the body x axis (across the body axis)",
               MPU6050["accel_offset_mg"] * 1e-3 * _G0,
               "MPU-6050 accelerometer initial calibration tolerance X, Y: +-50 mg (a bound; the gate "
               "tries both signs)"),
    FloorEntry("b_ay", "m/s^2", "any", "accelerometer bias on the body y axis (along the body axis)",
               MPU6050["accel_offset_mg"] * 1e-3 * _G0,
               "MPU-6050 accelerometer initial calibration tolerance X, Y: +-50 mg (a bound)"),
    FloorEntry("b_g", "rad/s", "any", "gyro bias (the gyro reads theta' + b_g)",
               1.0 * _DEG,
               "1 deg/s after a start-up calibration, as [hardware] gyro_bias assumes (the MPU-6050's "
               "uncalibrated zero-rate tolerance is +-20 deg/s)"),
    FloorEntry("n_a", "m/s^2/sqrt(Hz)", "nonnegative",
               "accelerometer white-noise density per axis (the noise itself is the simulator's)",
               MPU6050["accel_density_ug"] * 1e-6 * _G0,
               "MPU-6050 accelerometer noise power spectral density 400 ug/sqrt(Hz)"),
    FloorEntry("f_a", "Hz", "positive", "accelerometer noise bandwidth (its low-pass filter)",
               MPU6050["accel_bandwidth_hz"], "MPU-6050 DLPF_CFG = 2: accelerometer bandwidth 94 Hz"),
    FloorEntry("n_g", "rad/s/sqrt(Hz)", "nonnegative",
               "gyro white-noise density (the noise itself is the simulator's)",
               MPU6050["gyro_density_dps"] * _DEG,
               "MPU-6050 gyro rate noise spectral density 0.005 deg/s/sqrt(Hz)"),
    FloorEntry("f_g", "Hz", "positive", "gyro noise bandwidth (its low-pass filter)",
               MPU6050["gyro_bandwidth_hz"], "MPU-6050 DLPF_CFG = 2: gyro bandwidth 98 Hz"),
)

#: key -> default value (SI).
FLOOR_DEFAULTS = {entry.key: entry.default for entry in FLOOR_TABLE}
