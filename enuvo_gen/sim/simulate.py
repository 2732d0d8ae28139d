r"""Run one closed loop: sampled-data (the generated C's rule) or continuous-time, ending at a fall.

Sampled data: one CasADi step function per (mode, RK4 substeps) — controller law, forward-Euler
controller update, ZOH plant integration by fixed-step RK4 (its substeps calls of one RK4 step,
``plant.substepped_function``) — compiled once to C (``io/compile.py``: cached in the user cache folder;
CasADi's VM, on the step expanded, if no compiler) and rolled over the horizon in chunks of
``Function.mapaccum``; falls are found on the returned trajectory. Continuous time: the joint
plant + controller ODE with local error control (LSODA, or Radau as the independent second
integrator; ``continuous.py`` says why), ending at the fall event. Whether a verdict depends on
the integration is checked in ``convergence.py``.
"""
import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..hardware import DEFAULT_RATE
from ..io.compile import compiled, find_compiler
from .continuous import (DEFAULT_ATOL, DEFAULT_RTOL, DEFAULT_SGN_WIDTH, INTEGRATORS, CallBudget, integrate,
                         regularised_rhs)
from .controllers import continuous_step_function, step_function
from enuvo_gen.conventions import packaged_conventions

from .errors import SimulationError
from .plant import FALL_ANGLE
from typing import TYPE_CHECKING, Any, Sequence

if TYPE_CHECKING:
    from .controllers import ControllerSpec
    from .loader import EmittedModel

_CONVENTIONS = packaged_conventions()
_THETA = _CONVENTIONS.plant_state_names.index("theta")
#: Loop state w = (s, x): the controller states first, then the plant states.
_NS = _CONVENTIONS.sizes["controller_state"]

__all__ = ["SimOptions", "Run", "Simulator", "CHUNK"]

#: Sampling intervals per compiled call; the horizon is rounded up to whole chunks and trimmed.
CHUNK = 250


@dataclass(frozen=True)
class SimOptions:
    """How to simulate.

    rate: controller sampling rate [Hz]; continuous: use the continuous-time law instead;
    max_substep: largest RK4 step of the plant inside one hold interval [s];
    u_max: saturation of the applied current [A] (None: none); backend: "compiled", "vm" or
    "auto" (compiled when a C compiler is found); output_rate: sample rate of the continuous-time
    output [Hz]; integrator: "lsoda" (default), "radau" (the independent second integrator) or
    "rk4" (the former fixed step ``continuous_step`` [s]; it shows the artefact, never a verdict);
    rtol, atol: local error tolerances of radau/lsoda; sgn_width: width w of the regularised
    sgn(e) ~ tanh(e/w) of the differentiator in continuous time [rad].
    """

    rate: float = DEFAULT_RATE
    continuous: bool = False
    max_substep: float = 1e-3
    u_max: float | None = None
    backend: str = "auto"
    cache_dir: str | None = None
    output_rate: float = 1000.0
    continuous_step: float = 1e-5
    integrator: str = "lsoda"
    rtol: float = DEFAULT_RTOL
    atol: float = DEFAULT_ATOL
    sgn_width: float = DEFAULT_SGN_WIDTH

    def __post_init__(self) -> None:
        if not (self.rate > 0 and math.isfinite(self.rate)):
            raise SimulationError(f"rate must be a positive number of Hz, got {self.rate!r}")
        if self.u_max is not None and not self.u_max > 0:
            raise SimulationError(f"u_max must be positive, got {self.u_max!r}")
        if self.backend not in ("auto", "compiled", "vm"):
            raise SimulationError(f"backend must be auto, compiled or vm, got {self.backend!r}")
        if self.integrator not in INTEGRATORS:
            raise SimulationError(f"integrator must be one of {', '.join(INTEGRATORS)}, got {self.integrator!r}")
        for name in ("rtol", "atol", "sgn_width", "max_substep", "continuous_step"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise SimulationError(f"{name} must be a positive number, got {v!r}")

    @property
    def dt(self) -> float:
        return 1.0 / self.rate

    @property
    def substeps(self) -> int:
        return max(1, math.ceil(self.dt / self.max_substep - 1e-9))

    @property
    def substep(self) -> float:
        """The RK4 step of the plant inside one hold interval [s] (dt / substeps)."""
        return self.dt / self.substeps


@dataclass(frozen=True)
class Run:
    """One simulated run. ``t`` (n), ``x`` (n x 4: theta, theta', phi, phi'), ``s`` (n x 10),
    ``u`` (n: the current applied from t[k] on). A fall truncates the arrays at the first sample
    with |theta| >= 90 deg (``reason`` "fell") or a non-finite state (``reason`` "diverged"); a
    continuous-time integration that fails ends with ``reason`` "failed" (never a verdict).
    ``extra``: how it was integrated (integrator, rtol, atol, sgn_width or substep_s, and for
    continuous time max_abs_u over every accepted solver step)."""

    controller: str
    label: str
    theta0: float
    t: np.ndarray
    x: np.ndarray
    s: np.ndarray
    u: np.ndarray
    fell: bool
    reason: str
    duration: float
    p_plant: tuple
    continuous: bool
    rate: float | None
    extra: dict = field(default_factory=dict)

    @property
    def t_end(self) -> float:
        return float(self.t[-1])

    def plant(self, name: str) -> np.ndarray:
        """The plant state ``name`` (of ``plant_state_names``: theta, theta_d, phi, phi_d) over time."""
        return self.x[:, _CONVENTIONS.plant_state_names.index(name)]

    def controller_state(self, name: str) -> np.ndarray:
        """The controller state ``name`` (of ``controller_state_names``, e.g. ghat) over time."""
        return self.s[:, _CONVENTIONS.controller_state_names.index(name)]


def _truncate(t: np.ndarray, x: np.ndarray, s: np.ndarray, u: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool, str]:
    """Cut the trajectory at the first fall or non-finite state; (t, x, s, u, fell, reason)."""
    bad_theta = np.abs(x[:, _THETA]) >= FALL_ANGLE
    finite = np.isfinite(x).all(axis=1) & np.isfinite(s).all(axis=1)
    bad = bad_theta | ~finite
    if not bad.any():
        return t, x, s, u, False, "none"
    k = int(np.argmax(bad))
    if not finite[k]:
        k = max(k - 1, 0)
        reason = "diverged"
    else:
        reason = "fell"
    return t[: k + 1], x[: k + 1], s[: k + 1], u[: k + 1], True, reason


class Simulator:
    """Simulates controllers (:class:`~enuvo_gen.sim.controllers.ControllerSpec`) on the model."""

    def __init__(self, model: "EmittedModel", options: SimOptions = SimOptions(),
                 budget: CallBudget | None = None) -> None:
        self.model = model
        self.options = options
        #: continuous-time runs' right-hand-side calls, shared with every with_options() copy (None: per run only)
        self.budget = budget
        self._steps: dict[Any, Any] = {}
        self._rolls: dict[Any, Any] = {}
        self._joint: dict[Any, Any] = {}
        backend = options.backend
        if backend == "auto":
            backend = "compiled" if find_compiler() else "vm"
        self.backend = backend

    def with_options(self, options: SimOptions) -> "Simulator":
        """A simulator with other options that shares this one's compiled functions and its call budget."""
        other = Simulator(self.model, options, self.budget)
        other._steps, other._rolls, other._joint = self._steps, self._rolls, self._joint
        return other

    # -- sampled data ---------------------------------------------------------------------
    def step(self, mode: str) -> ca.Function:
        """The step function of ``mode`` at this rate's substep count (uncompiled SX)."""
        key = (mode, self.options.substeps)
        if key not in self._steps:
            self._steps[key] = step_function(self.model, mode, self.options.substeps)
        return self._steps[key]

    def chunk(self, mode: str) -> ca.Function:
        """``CHUNK`` steps in one (compiled) call: ``(w0, ...) -> (w_last, W[loop state x CHUNK], U[1 x CHUNK])``."""
        key = (mode, self.options.substeps, "chunk")
        if key not in self._steps:
            step = self.step(mode)
            if self.backend == "vm":     # CasADi's VM runs the substeps inlined 12 % faster than as calls
                step = step.expand()
            inner = step.mapaccum(f"acc_{mode}", CHUNK)
            args = [ca.MX.sym(n, *step.size_in(j)) for j, n in enumerate(step.name_in())]
            W, U = inner(*args)
            f = ca.Function(f"chunk_{mode}_{self.options.substeps}_{CHUNK}", args, [W[:, -1], W, U])
            if self.backend == "compiled":
                f = compiled(f, self.options.cache_dir)
            self._steps[key] = f
        return self._steps[key]

    def _horizon(self, duration: float) -> int:
        if not (duration > 0 and math.isfinite(duration)):
            raise SimulationError(f"duration must be a positive number of seconds, got {duration!r}")
        n = int(round(duration * self.options.rate))
        if n < 1:
            raise SimulationError(f"duration {duration} s is shorter than one sample at {self.options.rate} Hz")
        if n > 20_000_000:
            raise SimulationError(f"{n} samples is too many (duration x rate > 2e7)")
        return n

    def _rollout(self, spec: "ControllerSpec", w0: np.ndarray, p_plant: Sequence[float],
                 n: int) -> tuple[np.ndarray, np.ndarray]:
        """n steps from w0 by repeated chunk calls through NumPy buffers; stops after a fall."""
        f = self.chunk(spec.mode)
        m = -(-n // CHUNK)
        W = np.empty((m * CHUNK, _CONVENTIONS.loop_state_size))
        U = np.empty(m * CHUNK)
        u_max = self.options.u_max if self.options.u_max is not None else np.inf
        args = [np.array(w0, dtype=float), np.asarray(spec.gains, dtype=float),
                np.asarray(spec.nominal, dtype=float), np.asarray(p_plant, dtype=float),
                np.array([self.options.dt]), np.array([u_max])]
        last = np.empty(_CONVENTIONS.loop_state_size)
        buffer: Any = f.buffer()
        buf, run = buffer
        for j, a in enumerate(args):
            buf.set_arg(j, a.data)
        buf.set_res(0, last.data)
        done = 0
        for c in range(m):
            wc = W[c * CHUNK:(c + 1) * CHUNK]
            uc = U[c * CHUNK:(c + 1) * CHUNK]
            buf.set_res(1, wc.reshape(-1).data)
            buf.set_res(2, uc.data)
            run()
            args[0][:] = last
            done = (c + 1) * CHUNK
            th = wc[:, _NS + _THETA]
            if not np.all(np.abs(th) < FALL_ANGLE):     # fell or non-finite: the run ends here
                break
        return W[:min(done, n)], U[:min(done, n)]

    def sampled_batch(self, spec: "ControllerSpec", x0s: Sequence[Sequence[float]], duration: float,
                      p_plants: Sequence[Sequence[float]] | None = None) -> list[Run]:
        """Sampled-data runs of ``spec`` from each initial plant state in ``x0s``.

        ``p_plants``: one plant vector per run (default: the controller's nominal model).
        """
        x0s = [np.asarray(x0, dtype=float) for x0 in x0s]  # type: ignore[misc]
        if p_plants is None:
            p_plants = [spec.nominal] * len(x0s)
        if len(p_plants) != len(x0s):
            raise SimulationError("need one plant parameter vector per initial state")
        n = self._horizon(duration)
        dt = self.options.dt
        runs = []
        for x0, pp in zip(x0s, p_plants):
            w0 = np.concatenate([spec.initial_state(self.model, x0), x0])
            with np.errstate(all="ignore"):
                W, U = self._rollout(spec, w0, pp, n)
            traj = np.vstack([w0, W])
            u = np.append(U, U[-1])
            t = np.arange(len(traj)) * dt
            tt, x, s, uu, fell, reason = _truncate(t, traj[:, _NS:], traj[:, :_NS], u)
            runs.append(Run(spec.name, spec.label, float(x0[0]), tt, x, s, uu, fell, reason,
                            duration, tuple(pp), False, self.options.rate,
                            {"integrator": "rk4-zoh", "substep_s": self.options.substep}))
        return runs

    # -- continuous time ------------------------------------------------------------------
    def _macro(self, mode: str) -> Any:
        opts = self.options
        n_inner = max(1, int(round(1.0 / (opts.output_rate * opts.continuous_step))))
        key = (mode, opts.continuous_step, n_inner)
        if key not in self._joint:
            f = continuous_step_function(self.model, mode, 1.0 / (opts.output_rate * n_inner), n_inner)
            if self.backend == "compiled":
                f = compiled(f, opts.cache_dir)
            self._joint[key] = f
        return self._joint[key]

    def continuous_batch(self, spec: "ControllerSpec", x0s: Sequence[Sequence[float]], duration: float,
                         p_plants: Sequence[Sequence[float]] | None = None) -> list[Run]:
        """Continuous-time runs, one per initial plant state, by ``options.integrator``."""
        if self.options.integrator == "rk4":
            return self._rk4_batch(spec, x0s, duration, p_plants)
        x0s = [np.asarray(x0, dtype=float) for x0 in x0s]  # type: ignore[misc]
        if p_plants is None:
            p_plants = [spec.nominal] * len(x0s)
        if len(p_plants) != len(x0s):
            raise SimulationError("need one plant parameter vector per initial state")
        if not (duration > 0 and math.isfinite(duration)):
            raise SimulationError(f"duration must be a positive number of seconds, got {duration!r}")
        opts = self.options
        key = ("regularised", spec.mode)
        if key not in self._joint:
            rhs, jac = regularised_rhs(self.model, spec.mode)
            if self.backend == "compiled":
                rhs, jac = compiled(rhs, opts.cache_dir), compiled(jac, opts.cache_dir)
            self._joint[key] = (rhs, jac)
        runs = []
        for x0, pp in zip(x0s, p_plants):
            w0 = np.concatenate([spec.initial_state(self.model, x0), x0])
            res = integrate(self._joint[key], w0, (spec.gains, spec.nominal, pp, [opts.sgn_width]),
                            duration, opts.output_rate, opts.integrator, opts.rtol, opts.atol, self.budget)
            tt, x, s, uu, fell, reason = _truncate(res.t, res.w[:, _NS:], res.w[:, :_NS], res.u)
            if res.status == "fell":            # the event stops at |theta| = 90 deg to root tolerance
                fell, reason = True, "fell"
            elif res.status == "failed" and not fell:
                reason = "failed"
            extra = {"integrator": opts.integrator, "rtol": opts.rtol, "atol": opts.atol,
                     "sgn_width": opts.sgn_width, "max_abs_u": res.max_abs_u, "nfev": res.nfev,
                     "message": res.message}
            runs.append(Run(spec.name, spec.label, float(x0[0]), tt, x, s, uu, fell, reason,
                            duration, tuple(pp), True, None, extra))
        return runs

    def _rk4_batch(self, spec: "ControllerSpec", x0s: Sequence[Sequence[float]], duration: float,
                   p_plants: Sequence[Sequence[float]] | None = None) -> list[Run]:
        """The former continuous-time scheme: fixed-step RK4 (step ``continuous_step``), no error
        control. Kept to show that its verdicts flip with the step (tests); never used for a finding."""
        x0s = [np.asarray(x0, dtype=float) for x0 in x0s]  # type: ignore[misc]
        if p_plants is None:
            p_plants = [spec.nominal] * len(x0s)
        if not (duration > 0 and math.isfinite(duration)):
            raise SimulationError(f"duration must be a positive number of seconds, got {duration!r}")
        n = max(1, int(round(duration * self.options.output_rate)))
        batch = len(x0s)
        roll = self._macro(spec.mode).mapaccum(f"croll_{spec.mode}", n)
        if batch > 1:
            roll = roll.map(batch, "serial")
        w0 = np.column_stack([np.concatenate([spec.initial_state(self.model, x0), x0]) for x0 in x0s])
        pp = np.column_stack([np.asarray(p, dtype=float) for p in p_plants])
        with np.errstate(all="ignore"):
            W, U = roll(w0, list(spec.gains), list(spec.nominal), pp)
        W = np.asarray(W, dtype=float).reshape(_CONVENTIONS.loop_state_size, batch, n)
        U = np.asarray(U, dtype=float).reshape(batch, n)
        t = np.arange(n + 1) / self.options.output_rate
        runs = []
        for j in range(batch):
            traj = np.concatenate([w0[:, j:j + 1], W[:, j, :]], axis=1).T
            u = np.append(U[j], U[j, -1])
            tt, x, s, uu, fell, reason = _truncate(t, traj[:, _NS:], traj[:, :_NS], u)
            runs.append(Run(spec.name, spec.label, float(x0s[j][0]), tt, x, s, uu, fell, reason,
                            duration, tuple(p_plants[j]), True, None,
                            {"integrator": "rk4", "step_s": self.options.continuous_step}))
        return runs

    def continuous(self, spec: "ControllerSpec", x0: Sequence[float], duration: float,
                   p_plant: Sequence[float] | None = None) -> Run:
        return self.continuous_batch(spec, [x0], duration, None if p_plant is None else [p_plant])[0]

    def run(self, spec: "ControllerSpec", x0: Sequence[float], duration: float,
            p_plant: Sequence[float] | None = None) -> Run:
        """One run, sampled-data or continuous-time per the options."""
        if self.options.continuous:
            return self.continuous(spec, x0, duration, p_plant)
        return self.sampled_batch(spec, [x0], duration, None if p_plant is None else [p_plant])[0]
