"""The supervisor's Python twin: ``enuvo_supervisor.c`` sample by sample (design/supervisor.py's module doc)."""
import math
from typing import Any, Sequence

import numpy as np

from ..design.observer import DiscreteLaw
from ..design.supervisor import (DT_TOLERANCE, MAX_STEPS, REFERENCE_INDEX, SupervisorConfig, SupervisorDesign,
                                 phi_ref_allowed)
from .loader import EmittedModel

__all__ = ["Supervisor"]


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
