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

With ``driver = "voltage"`` (beyond the paper; docs/design.md, "Voltage-mode driver") the law outputs the
duty :math:`d` of a PWM H-bridge on the supply :math:`V_s`, and the motor's current is
:math:`u = (d V_s - k_e i\dot\phi)/R` (derive/motor.py): the keys ``resistance``, ``k_e`` and
``supply_voltage`` describe that motor and supply.
"""
import math
from dataclasses import dataclass, fields, replace
from typing import Any

from .errors import FieldError

__all__ = ["RATE_MAX_HZ", "DEFAULT_RATE", "RATE_RANGE", "DEFAULT_CURRENT_LIMIT", "CURRENT_LIMIT_RANGE", "HARDWARE_KEYS", "HardwareKey", "Hardware", "hardware_problem", "SENSOR_SETS", "MEASURED", "GYRO_MEASUREMENT", "DRIVERS"]

#: The two sensor sets an observer is built for (docs/design.md): with and without a rate gyro.
SENSOR_SETS = ("tilt+encoder", "tilt+gyro+encoder")
#: What each sensor set measures, in the order of the lqg law's measurement vector y (derive's plant state
#: names; the gyro's theta' carries its bias, which the observer estimates).
MEASURED = {SENSOR_SETS[0]: ("theta", "phi"), SENSOR_SETS[1]: ("theta", "phi", "theta_d")}
#: The measurement that carries the gyro's bias.
GYRO_MEASUREMENT = "theta_d"


#: The driver kinds of ``[hardware] driver`` (docs/design.md, "Voltage-mode driver").
DRIVERS = ("current", "voltage")


@dataclass(frozen=True)
class HardwareKey:
    """One key of ``[hardware]``: unit, kind (``number``, ``integer``, ``boolean``, ``choice``), allowed range
    (``choices`` for a choice), default (the stated assumption for the paper's robot) and why that default.
    ``optional``: a file's table may leave the key out (it then has its default); ``voltage_only``: the key
    applies to a voltage-mode driver only (a current-mode design neither reads nor records it)."""

    key: str
    unit: str
    kind: str
    low: float
    high: float
    default: Any
    assumption: str
    choices: tuple = ()
    optional: bool = False
    voltage_only: bool = False


def _key(key: str, unit: str, kind: str, low: float, high: float, default: Any, assumption: str,
         **flags: Any) -> HardwareKey:
    """One row of :data:`HARDWARE_KEYS` (positional: key, unit, kind, range, default, assumption)."""
    return HardwareKey(key, unit, kind, low, high, default, assumption, **flags)


def _voltage_key(key: str, unit: str, low: float, high: float, default: float, assumption: str) -> HardwareKey:
    """A number of the voltage-mode driver (optional, read in voltage mode only)."""
    return _key(key, unit, "number", low, high, default, assumption, optional=True, voltage_only=True)


#: The top of ``[hardware] rate`` [Hz]: what the design does in well under a minute (issue 31, item 4). The
#: design runs its 13 conditions for 10 minutes each at the rate (with the halved-substep repeat, 10^4 s of
#: simulated time: 2*10^7 periods at 2 kHz), so its cost grows with the rate: design --mode lqg took 16 s at
#: 1 kHz, 26 s of CPU at 2 kHz (49 s on the shared 2-core VM under load 8), 92 s at 5 kHz; at the former top,
#: 100 kHz, it ran 547 s and failed. ``export-c`` at 2 kHz: 25 s of CPU.
RATE_MAX_HZ = 2000.0

#: The keys of ``[hardware]`` in file order (one table: the template, the loader and the dataclass read it).
HARDWARE_KEYS = (
    _key("rate", "Hz", "number", 10.0, RATE_MAX_HZ, 1000.0,
         "assumed: a 1 kHz control loop, usual for a small balancing robot"),
    _key("current_limit", "A", "number", 0.001, 100.0, 1.0,
         "assumed: a 1 A class motor driver (the paper states no limit)"),
    _key("encoder_counts", "1", "integer", 4, 10_000_000, 1000,
         "assumed: counts per revolution of phi (wheel relative to body) = motor-side counts per motor "
         "turn x i; e.g. 33 counts per motor turn x i = 30 = 990, rounded to 1000"),
    _key("tilt_noise", "deg", "number", 0.0, 10.0, 0.2,
         "assumed: standard deviation per sample of a MEMS IMU's tilt estimate"),
    _key("tilt_bias", "deg", "number", 0.0, 10.0, 0.5,
         "assumed: bound on the tilt offset (mounting, accelerometer offset); the gate tries both signs"),
    _key("gyro", "1", "boolean", 0, 1, True,
         "assumed: the MEMS IMU has a rate gyro (nearly every balancing robot's does)"),
    _key("gyro_noise", "deg/s", "number", 0.0, 100.0, 0.2,
         "assumed: standard deviation per sample of the gyro's theta' (MEMS, about 0.005 deg/s/sqrt(Hz) "
         "over a few hundred Hz of bandwidth, doubled)"),
    _key("gyro_bias", "deg/s", "number", 0.0, 100.0, 1.0,
         "assumed: bound on the gyro's offset after start-up (the observer estimates it)"),
    _key("delay", "samples", "integer", 0, 10, 1,
         "assumed: the current computed from sample k is written to the driver at sample k + 1"),
    _key("driver", "1", "choice", 0, 0, "current",
         "assumed: a current-mode driver (the paper's input is the current); \"voltage\": a PWM H-bridge on "
         "the supply, the package then outputs the duty (beyond the paper)", choices=DRIVERS, optional=True),
    _voltage_key("resistance", "ohm", 0.01, 1000.0, 4.0,
                 "assumed: terminal resistance of a small geared DC motor of this torque class (a few ohm)"),
    _voltage_key("k_e", "V s/rad", 1e-6, 10.0, 0.00209,
                 "from the paper's torque gain: in SI a motor's back-EMF constant equals its torque constant, "
                 "a / i = 0.0627 / 30 = 0.00209 (motor side)"),
    _voltage_key("supply_voltage", "V", 0.1, 100.0, 6.0,
                 "assumed: a 6 V supply (four NiMH cells or a regulated 2S LiPo), the largest terminal voltage"),
)
_BY_KEY = {k.key: k for k in HARDWARE_KEYS}

#: The owners of the control rate [Hz] and of the driver's current limit [A] (docs/architecture.md, "One place
#: per decision"): their defaults and ranges are these rows of the table; every other module reads them here
#: (``design``'s 1 kHz and Bryson's 1 A, export-c's --rate and --saturation, simulate's --saturation), and
#: tests/test_owners.py fails on a second definition.
DEFAULT_RATE: float = _BY_KEY["rate"].default
RATE_RANGE: tuple[float, float] = (_BY_KEY["rate"].low, _BY_KEY["rate"].high)
DEFAULT_CURRENT_LIMIT: float = _BY_KEY["current_limit"].default
CURRENT_LIMIT_RANGE: tuple[float, float] = (_BY_KEY["current_limit"].low, _BY_KEY["current_limit"].high)


def hardware_problem(key: str, value: Any) -> str | None:
    """Why ``value`` cannot be ``[hardware].key`` (unit, kind and range of :data:`HARDWARE_KEYS`), or None."""
    spec = _BY_KEY[key]
    if spec.kind == "boolean":
        return None if isinstance(value, bool) else "must be true or false"
    if spec.kind == "choice":
        if value in spec.choices:
            return None
        return f"must be one of {', '.join(repr(c) for c in spec.choices)}, got {value!r}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return "must be a number"
    if not math.isfinite(value):
        return f"must be finite, got {value!r}"
    if spec.kind == "integer" and value != int(value):
        return f"must be a whole number, got {value!r}"
    if not spec.low <= value <= spec.high:
        return f"must be in [{spec.low:g}, {spec.high:g}] {spec.unit}, got {value!r}"
    return None


#: The Python type a key of each kind is held as (a file may write 1000 for 1000.0).
_KIND_TYPES: dict[str, type] = {"number": float, "integer": int, "boolean": bool, "choice": str}
#: Each key's default, from :data:`HARDWARE_KEYS` (the dataclass below names the fields for the type checker;
#: a test holds the two in step, and every default and conversion is read from the table).
_DEFAULT = {k.key: k.default for k in HARDWARE_KEYS}


@dataclass(frozen=True)
class Hardware:
    """The declared hardware (units of :data:`HARDWARE_KEYS`; defaults: the stated assumptions)."""

    rate: float = _DEFAULT["rate"]
    current_limit: float = _DEFAULT["current_limit"]
    encoder_counts: int = _DEFAULT["encoder_counts"]
    tilt_noise: float = _DEFAULT["tilt_noise"]
    tilt_bias: float = _DEFAULT["tilt_bias"]
    gyro: bool = _DEFAULT["gyro"]
    gyro_noise: float = _DEFAULT["gyro_noise"]
    gyro_bias: float = _DEFAULT["gyro_bias"]
    delay: int = _DEFAULT["delay"]
    driver: str = _DEFAULT["driver"]
    resistance: float = _DEFAULT["resistance"]
    k_e: float = _DEFAULT["k_e"]
    supply_voltage: float = _DEFAULT["supply_voltage"]

    def __post_init__(self) -> None:
        for f in fields(self):
            problem = hardware_problem(f.name, getattr(self, f.name))
            if problem:
                raise FieldError(f"hardware.{f.name}", problem)
            object.__setattr__(self, f.name, _KIND_TYPES[_BY_KEY[f.name].kind](getattr(self, f.name)))

    def override(self, **options: Any) -> "Hardware":
        """A copy with the given fields replaced (None: keep); a bad value raises FieldError naming the field
        (``hardware.current_limit``: the command line names its option for it)."""
        given = {k: v for k, v in options.items() if v is not None}
        for key, value in given.items():
            problem = hardware_problem(key, value)
            if problem:
                raise FieldError(f"hardware.{key}", problem)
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

    @property
    def voltage(self) -> bool:
        """A voltage-mode driver (the package outputs a duty; docs/design.md, "Voltage-mode driver")."""
        return self.driver == "voltage"

    def keys_in_effect(self) -> tuple[str, ...]:
        """The keys this hardware's design reads: a current-mode design neither reads nor records ``driver``
        and the voltage-only keys (so its records, caches and exports are those of a table without them)."""
        return tuple(k.key for k in HARDWARE_KEYS if self.voltage or not (k.voltage_only or k.key == "driver"))

    def as_dict(self) -> dict[str, Any]:
        """{key: value} of :meth:`keys_in_effect` (the record of a design and the key of its caches)."""
        return {key: getattr(self, key) for key in self.keys_in_effect()}

    def drive_vector(self, gear_ratio: float) -> tuple[float, float, float, float]:
        """The ``drive`` input (i, R_m, k_e, V_s) of the generated motor functions (derive/motor.py)."""
        return (float(gear_ratio), self.resistance, self.k_e, self.supply_voltage)
