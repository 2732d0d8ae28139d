"""The supervisor's records and its Python twin: ``enuvo_supervisor.c`` sample by sample (design/supervisor.py's
module doc).

The records (:class:`SupervisorConfig`, :class:`ReferenceModel`, :class:`SupervisorDesign`) and the contract's
constants (the rate check's tolerance, the status codes, the step counter's limit, the re-zero's bound) are what
the twin and the C both run on; ``design/supervisor.py:design_supervisor`` computes them from an lqg design and
``export/supervisor.py`` prints them as C. They live here, below design/ (which imports sim/, never the reverse).
"""
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from ..c_names import STATUS_CODES
from .law import DiscreteLaw
from .loader import EmittedModel

__all__ = ["DT_TOLERANCE", "MAX_STEPS", "REFERENCE_INDEX", "DRIVE_SPEED_MS", "SUPERVISOR_STATUS", "PHI_REF_LIMIT_RAD",
           "phi_ref_allowed", "SupervisorConfig", "ReferenceModel", "SupervisorDesign", "Supervisor"]

#: Relative tolerance of the rate check: |dt - T| > DT_TOLERANCE * T gives BAD_DT (a 100 Hz timer by mistake
#: in a 1 kHz design is off by 900 %; a crystal's ppm and a timer's integer divider are far inside 5 %).
DT_TOLERANCE = 0.05
#: The step counter saturates here (uint32 in the C).
MAX_STEPS = 4_000_000_000
#: The entry of the reference state (theta, theta', phi, phi') each measurement is compared with.
REFERENCE_INDEX = {"theta": 0, "theta_d": 1, "phi": 2}
#: The drive speed [m/s] the reference model is designed for (the linear stop from it is minimised) and the
#: evidence drive of issue 16 runs at (``sim/supervised.py``).
DRIVE_SPEED_MS = 0.3
#: (suffix, value, meaning) of the supervisor's status codes: the controller's (same values; step passes the
#: lqg's status through) with BAD_DT redefined, and FALLEN.
SUPERVISOR_STATUS = tuple(
    (s, v, f"dt is not finite or off the designed period by more than {100 * DT_TOLERANCE:g} %" if s == "BAD_DT"
     else "u_max, fall tilt, soft start or acceleration not finite and positive, or a speed not finite"
     if s == "BAD_CONFIG" else m) for s, v, m in STATUS_CODES) + (
    ("FALLEN", len(STATUS_CODES), "the measured tilt passed the fall tilt: zero current until init"),)
#: The largest reference position [rad] a re-zero may leave (module doc, item 5): 2^24 rad, where one float step
#: of phi is 2 rad (the float reference can follow no drive) and far below where the law's error could overflow.
#: The same contract in double.
PHI_REF_LIMIT_RAD = float(2 ** 24)


def phi_ref_allowed(before: float, after: float) -> bool:
    """Whether ``shift_phi`` may move the reference position from ``before`` to ``after`` [rad]: ``after`` is
    finite and within :data:`PHI_REF_LIMIT_RAD`, or no farther from 0 than ``before`` (a re-zero towards 0 is
    always allowed). Otherwise the reference, then the law's error, would overflow: every later step would fail."""
    return math.isfinite(after) and (abs(after) <= PHI_REF_LIMIT_RAD or abs(after) <= abs(before))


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
class ReferenceModel:
    r"""The reference model of the module doc: the ZOH plant ``A`` (4 x 4), ``B`` (4) at the period ``dt`` [s],
    the delay ``delay`` [periods], and its speed loop :math:`u^\mathrm{ref} = K r + K_\ell\ell + k_v v`
    (``K`` on :math:`(\theta, \dot\theta, \phi, \dot\phi)`, 0 on :math:`\phi`; ``K_line`` on the delay line,
    newest first); ``speed_weight`` :math:`q_v` and the lag :math:`\tau_\mathrm{lag}` [s] it gives;
    ``current_per_speed`` :math:`u_{ss}` [A s/rad], the friction current of a steady speed."""

    A: tuple
    B: tuple
    K: tuple
    K_line: tuple
    k_speed: float
    delay: int
    dt: float
    speed_weight: float
    lag: float
    current_per_speed: float

    def output(self, r: np.ndarray, line: Sequence[float], v: float) -> float:
        """u_ref [A] at reference state ``r``, delay line ``line``, speed ``v`` [rad/s] (the C's order of sums)."""
        u = 0.0
        for i in range(4):
            u += self.K[i] * float(r[i])
        for j in range(self.delay):
            u += self.K_line[j] * float(line[j])
        return u + self.k_speed * v

    def advance(self, r: np.ndarray, line: list, u_ref: float) -> tuple[np.ndarray, list]:
        """(r_{k+1}, line_{k+1}) after the output ``u_ref`` (the plant is driven by u_ref d periods earlier)."""
        applied = line[self.delay - 1] if self.delay else u_ref
        nxt = np.array([sum(self.A[i][j] * float(r[j]) for j in range(4)) + self.B[i] * applied for i in range(4)])
        return nxt, ([u_ref] + line[:-1]) if self.delay else line

    def ramp_response(self, accel: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(wheel speed psi' [rad/s], current [A], tilt [rad]) over ``n`` periods of the rate limiter ramping at
        ``accel`` [rad/s^2] from rest (v_k = accel k T), in NumPy."""
        A, B, K = np.array(self.A), np.array(self.B), np.array(self.K)
        Kl, d = np.array(self.K_line), self.delay
        dt = self.dt
        r, line = np.zeros(4), np.zeros(max(d, 1))
        speed, current, tilt = np.empty(n), np.empty(n), np.empty(n)
        for k in range(n):
            u = float(K @ r + (Kl @ line[:d] if d else 0.0) + self.k_speed * accel * k * dt)
            speed[k], current[k], tilt[k] = r[1] + r[3], u, r[0]
            applied = line[d - 1] if d else u
            if d:
                line[1:] = line[:-1]
                line[0] = u
            r = A @ r + B * applied
        return speed, current, tilt


@dataclass(frozen=True)
class SupervisorDesign:
    """The supervisor's numbers for one lqg design: rate [Hz], u_max [A], the default config, G [A s^2/rad]
    (peak current per unit reference acceleration, module doc), the wheel radius r_t [m], the law's Bu, the
    reference model, the linear stopping distance [m] from the drive speed [m/s], the law's measurement names."""

    rate: float
    u_max: float
    default: SupervisorConfig
    current_per_accel: float
    wheel_radius: float
    phi_index: int
    theta_index: int
    bu: tuple
    reference: ReferenceModel
    stop_distance: float
    design_speed_ms: float
    measurements: tuple

    @property
    def dt(self) -> float:
        return 1.0 / self.rate

    def soft_steps(self, soft_start: float) -> int:
        return int(math.floor(soft_start * self.rate + 0.5))


class Supervisor:
    """The Python twin of ``enuvo_supervisor.c`` (design/supervisor.py's module doc): ``init``, ``set_speed``,
    ``step``.

    Statuses are the names of :data:`SUPERVISOR_STATUS` (``"OK"``, ``"BAD_DT"``, ``"FALLEN"``, ...).
    """

    def __init__(self, design: SupervisorDesign, law: DiscreteLaw, model: EmittedModel | None = None) -> None:
        if law.voltage and model is None:
            raise ValueError("a voltage-mode supervisor needs the model (its generated motor functions)")
        self.design = design
        self.law = law
        self.model = model
        self.initialised = False
        self.volts = self.last_duty = 0.0
        #: which reference-state entry each measurement is compared with (theta, phi, theta_d -> 0, 2, 1)
        self._ref_index = [REFERENCE_INDEX[m] for m in design.measurements]

    def init(self, y0: Sequence[float], config: SupervisorConfig | None = None) -> str:
        config = self.design.default if config is None else config
        if config.problem() is not None:
            return "BAD_CONFIG"
        if not all(math.isfinite(v) for v in y0):
            return "BAD_MEASUREMENT"
        self.config = config
        self.r = np.array([0.0, 0.0, float(y0[self.design.phi_index]), 0.0])
        self.line = [0.0] * self.design.reference.delay
        self.speed_cmd = self.speed_ref = 0.0
        self.steps = 0
        self.soft_steps = self.design.soft_steps(config.soft_start)
        self.fallen = False
        self.volts = self.last_duty = 0.0
        self.xi = self.law.initial_state(list(self._error(y0)))
        self.initialised = True
        return "OK"

    def _error(self, y: Sequence[float]) -> np.ndarray:
        return np.array([float(v) - float(self.r[i]) for v, i in zip(y, self._ref_index)])

    def set_speed(self, speed: float) -> str:
        """Wheel-speed command [rad/s of phi] (ground speed r_t x this in steady state)."""
        if not self.initialised:
            return "NOT_INITIALISED"
        if not math.isfinite(speed):
            return "BAD_CONFIG"
        self.speed_cmd = float(speed)
        return "OK"

    def shift_phi(self, shift: float) -> str:
        """The caller subtracted ``shift`` [rad] from its phi (e.g. whole wheel turns of encoder counts): the
        reference follows (module doc, "Position re-zero"); the law sees only phi - phi_ref. A shift that
        would take the reference out of :func:`phi_ref_allowed` is refused (BAD_CONFIG, nothing changes)."""
        if not self.initialised:
            return "NOT_INITIALISED"
        if not math.isfinite(shift):
            return "BAD_CONFIG"
        shifted = float(self.r[2]) - shift
        if not phi_ref_allowed(float(self.r[2]), shifted):
            return "BAD_CONFIG"
        self.r = self.r.copy()
        self.r[2] = shifted
        return "OK"

    def step(self, y: Sequence[float], dt: float) -> tuple[str, float]:
        """(status, current [A]) of one sample (module doc); the state advances only with OK."""
        refused = self._refusal(y, dt)
        if refused is not None:
            return refused, 0.0
        design = self.design
        xi, u_lqg, speed = self._law_step(list(self._error(y)))
        ref = design.reference
        u_ref = ref.output(self.r, self.line, self.speed_ref)
        total = u_lqg + u_ref
        u = self._clamped(total, self._current_limit(), speed)
        if u != total:
            xi = xi + np.asarray(design.bu) * (u - total)
        self.xi = xi
        if self.steps < MAX_STEPS:
            self.steps += 1
        self.r, self.line = ref.advance(self.r, self.line, u_ref)
        step = self.config.max_accel * design.dt
        self.speed_ref += min(max(self.speed_cmd - self.speed_ref, -step), step)
        return "OK", u

    def _refusal(self, y: Sequence[float], dt: float) -> str | None:
        """The status of a sample that is not stepped (not initialised, a period off the design's, fallen, a
        measurement that is not finite; a tilt past the fall angle sets fallen), or None."""
        design = self.design
        if not self.initialised:
            return "NOT_INITIALISED"
        if not (math.isfinite(dt) and abs(dt - design.dt) <= DT_TOLERANCE * design.dt):
            return "BAD_DT"
        if self.fallen:
            return "FALLEN"
        if not math.isfinite(y[design.theta_index]):   # before the fall test: an infinite tilt is no fall
            return "BAD_MEASUREMENT"
        if abs(y[design.theta_index]) > self.config.fall_tilt:
            self.fallen = True
            return "FALLEN"
        if not all(math.isfinite(v) for v in y):
            return "BAD_MEASUREMENT"
        return None

    def _law_step(self, e: list[float]) -> tuple[Any, float, float | None]:
        """The law's next state and current for the error ``e``, and (voltage mode) the estimated wheel speed."""
        law, model = self.law, self.model
        if law.voltage:
            assert model is not None
            # its filter estimates the speed error phi' - phi'_ref: the back-EMF needs the robot's phi' itself
            speed = law.speed_estimate(self.xi, e, float(self.r[3]))
            xi, u_lqg, _, _ = law.voltage_step(model, self.xi, e, speed_offset=float(self.r[3]))
            return xi, u_lqg, speed
        xi, u_lqg = law.step(self.xi, e)
        return xi, u_lqg, None

    def _current_limit(self) -> float:
        """The current limit, ramped up over the soft start's first steps."""
        design = self.design
        if self.steps < self.soft_steps:
            return design.u_max * (self.steps + 1) / self.soft_steps
        return design.u_max

    def _clamped(self, total: float, limit: float, speed: float | None) -> float:
        """``total`` clamped to +-``limit`` (voltage mode: to the supply's window at ``speed``, the drive's volts
        and duty recorded)."""
        law, model = self.law, self.model
        if law.voltage:
            assert model is not None and speed is not None
            low, high = law.window(model, speed, limit)     # the supply's window on the total current
            u = min(max(total, low), high)
            self.volts, self.last_duty = law.drive_of(model, u, speed)
            return u
        return min(max(total, -limit), limit)

    def duty(self) -> float:
        """Voltage mode: the PWM duty of the last OK step (the C's ``sup.lqg.duty``), in [-1, 1]."""
        return self.last_duty

    def reference(self) -> tuple[float, float, float]:
        """(phi_ref [rad], rate-limited speed reference v [rad/s], the reference model's wheel speed
        theta'_ref + phi'_ref [rad/s]) for the next step."""
        return float(self.r[2]), self.speed_ref, float(self.r[1] + self.r[3])
