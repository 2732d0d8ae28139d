r"""The robot's hardware: control rate, driver current limit, encoder, tilt/gyro noise and bias, delay.

Beyond the paper (the paper simulates ideal sensors and an unlimited driver). One frozen
:class:`Hardware` holds what the parameter file's ``[hardware]`` table declares
(``enuvo_gen/params.py`` reads it; ``design``, ``rates``, ``export-c`` and the gate use it; their
command-line options override single fields through :meth:`Hardware.override`). The measurement
model every simulation of the hardware uses (the Python one in ``sim/hardware_loop.py`` and the C
example of an export) is, per sample :math:`k`:

.. math::

   \theta_m = \theta + b_\theta + \sigma_\theta n_{\theta,k},\quad
   \dot\theta_m = \dot\theta + b_g + \sigma_g n_{g,k}\ \text{(gyro present)},\quad
   \phi_m = q\,\mathrm{round}(\phi / q),\ q = 2\pi / N

with :math:`n` unit normal white noise at the control rate, :math:`b` constant biases within the
declared bounds and :math:`N` the encoder counts per revolution of :math:`\phi` (the wheel angle
relative to the body: a motor-side encoder of :math:`N_m` counts per motor turn gives
:math:`N = N_m\,i`, :math:`i` the gear ratio). The current the law computes from sample :math:`k`
reaches the motor ``delay`` samples later, clamped to :math:`\pm` ``current_limit``.
"""
import math
from dataclasses import dataclass, fields, replace
from typing import Any

from ..errors import UsageError

__all__ = ["HARDWARE_KEYS", "HardwareKey", "Hardware", "hardware_problem", "SENSOR_SETS"]

#: The two sensor sets an observer is built for (docs/design.md): with and without a rate gyro.
SENSOR_SETS = ("tilt+encoder", "tilt+gyro+encoder")


@dataclass(frozen=True)
class HardwareKey:
    """One key of ``[hardware]``: unit, kind (``number``, ``integer``, ``boolean``), allowed range, default
    (the stated assumption for the paper's robot) and why that default."""

    key: str
    unit: str
    kind: str
    low: float
    high: float
    default: Any
    assumption: str


#: The keys of ``[hardware]`` in file order (one table: the template, the loader and the dataclass read it).
HARDWARE_KEYS = (
    HardwareKey("rate", "Hz", "number", 10.0, 100_000.0, 1000.0,
                "assumed: a 1 kHz control loop, usual for a small balancing robot"),
    HardwareKey("current_limit", "A", "number", 0.001, 100.0, 1.0,
                "assumed: a 1 A class motor driver (the paper states no limit)"),
    HardwareKey("encoder_counts", "1", "integer", 4, 10_000_000, 1000,
                "assumed: counts per revolution of phi (wheel relative to body) = motor-side counts per motor "
                "turn x i; e.g. 33 counts per motor turn x i = 30 = 990, rounded to 1000"),
    HardwareKey("tilt_noise", "deg", "number", 0.0, 10.0, 0.2,
                "assumed: standard deviation per sample of a MEMS IMU's tilt estimate"),
    HardwareKey("tilt_bias", "deg", "number", 0.0, 10.0, 0.5,
                "assumed: bound on the tilt offset (mounting, accelerometer offset); the gate tries both signs"),
    HardwareKey("gyro", "1", "boolean", 0, 1, True,
                "assumed: the MEMS IMU has a rate gyro (nearly every balancing robot's does)"),
    HardwareKey("gyro_noise", "deg/s", "number", 0.0, 100.0, 0.2,
                "assumed: standard deviation per sample of the gyro's theta' (MEMS, about 0.005 deg/s/sqrt(Hz) "
                "over a few hundred Hz of bandwidth, doubled)"),
    HardwareKey("gyro_bias", "deg/s", "number", 0.0, 100.0, 1.0,
                "assumed: bound on the gyro's offset after start-up (the observer estimates it)"),
    HardwareKey("delay", "samples", "integer", 0, 10, 1,
                "assumed: the current computed from sample k is written to the driver at sample k + 1"),
)
_BY_KEY = {k.key: k for k in HARDWARE_KEYS}


def hardware_problem(key: str, value: Any) -> str | None:
    """Why ``value`` cannot be ``[hardware].key`` (unit, kind and range of :data:`HARDWARE_KEYS`), or None."""
    spec = _BY_KEY[key]
    if spec.kind == "boolean":
        return None if isinstance(value, bool) else "must be true or false"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return "must be a number"
    if not math.isfinite(value):
        return f"must be finite, got {value!r}"
    if spec.kind == "integer" and value != int(value):
        return f"must be a whole number, got {value!r}"
    if not spec.low <= value <= spec.high:
        return f"must be in [{spec.low:g}, {spec.high:g}] {spec.unit}, got {value!r}"
    return None


@dataclass(frozen=True)
class Hardware:
    """The declared hardware (units of :data:`HARDWARE_KEYS`; defaults: the stated assumptions)."""

    rate: float = 1000.0
    current_limit: float = 1.0
    encoder_counts: int = 1000
    tilt_noise: float = 0.2
    tilt_bias: float = 0.5
    gyro: bool = True
    gyro_noise: float = 0.2
    gyro_bias: float = 1.0
    delay: int = 1

    def __post_init__(self) -> None:
        for f in fields(self):
            problem = hardware_problem(f.name, getattr(self, f.name))
            if problem:
                raise UsageError(f"hardware {f.name}: {problem}")
        object.__setattr__(self, "encoder_counts", int(self.encoder_counts))
        object.__setattr__(self, "delay", int(self.delay))
        object.__setattr__(self, "rate", float(self.rate))

    def override(self, **options: Any) -> "Hardware":
        """A copy with the given fields replaced (None: keep); a bad value raises UsageError naming the option."""
        given = {k: v for k, v in options.items() if v is not None}
        for key, value in given.items():
            problem = hardware_problem(key, value)
            if problem:
                raise UsageError(f"--{key.replace('_', '-')}: {problem}")
        return replace(self, **given)

    @property
    def dt(self) -> float:
        return 1.0 / self.rate

    @property
    def phi_quantum(self) -> float:
        """One encoder count in phi [rad]."""
        return 2.0 * math.pi / self.encoder_counts

    @property
    def sensor_set(self) -> str:
        """The sensor set the observer uses (:data:`SENSOR_SETS`)."""
        return SENSOR_SETS[1] if self.gyro else SENSOR_SETS[0]

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}
