r"""Predict, before a closed-loop run, how well its grey-box estimate will determine each parameter (issue 28 item 2).

Beyond the paper (docs/identify.md, "Planning the closed-loop experiment"). The experiment is the robot balancing
under a linear law (a :class:`~enuvo_gen.sim.law.DiscreteLaw`: design/lqg.py's ``design_lqg(...).law`` for a
parameter file, or any other) with a multisine **current dither** added to the law's command (the speed command is
not driven in this version). The prediction is the Fisher information of the estimator's own criterion
(identify/greybox.py's :func:`~enuvo_gen.identify.greybox.segment_fit`: segments of ``segment_s``, each segment's
four initial states eliminated by its Schur complement, the channels weighted by their declared noise) at the
truth, on the noise-free simulated run of the experiment:

.. math::

   \mathcal I = \sum_j \tilde B_j^T\tilde B_j,\quad \tilde B_j = (1 - Q_jQ_j^T)B_j,\quad
   \operatorname{cov}\hat z \approx \mathcal I^{-1}

(:math:`B_j` the weighted sensitivity of segment j's outputs to the relative parameter changes and the tilt bias,
:math:`Q_j` an orthonormal basis of its state block). :math:`\mathcal I` is a sum over segments, so for a
stationary (periodic) excitation it grows linearly with their number: the standard deviations fall as
:math:`1/\sqrt{T}` and the duration for a target half width :math:`w` is :math:`T (w_T / w)^2`.
The encoder's error is not white: it is the quantisation of a slowly moving angle, correlated within a segment,
so by default the covariance is the sandwich :math:`\mathcal I^{-1}M\mathcal I^{-1}` with that error's
expected score outer product :math:`M` (:func:`_quantised_meat`); with a white declared noise it is
:math:`\mathcal I^{-1}`, which on issue 32's robot is too narrow by two (docs/identify.md). What the prediction
leaves out: the excitation that measurement noise adds through the law (the real run has it, the noise-free one
does not), the quantisation error fed back through the law, and the estimator's own bias.
"""
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import stats

from .errors import IdentificationError
from ..sim.plant import rk4
from .greybox import segment_fit

__all__ = ["Multisine", "ExperimentPlan", "simulate_experiment", "plan_experiment"]

_LEVEL = 0.95
_MEASURED_STATE = {"theta": 0, "theta_d": 1, "phi": 2, "phi_d": 3}


@dataclass(frozen=True)
class Multisine:
    r"""A multisine current dither :math:`d(t) = \mathrm{rms}\sqrt{2/n}\sum_k \sin(2\pi f_k t + \varphi_k)` [A]:
    ``rms`` its root mean square [A], ``frequencies`` [Hz] and ``phases`` [rad] of its ``n`` tones."""

    rms: float
    frequencies: tuple[float, ...]
    phases: tuple[float, ...]

    @classmethod
    def in_band(cls, rms: float, low: float, high: float, tones: int = 6, seed: int = 0) -> "Multisine":
        """``tones`` log-spaced tones from ``low`` to ``high`` [Hz], rounded to multiples of 0.1 Hz (the signal
        repeats every 10 s), seeded random phases."""
        if not 0 < low < high:
            raise IdentificationError(f"dither band {low:g}-{high:g} Hz: need 0 < low < high")
        freqs = np.unique(np.maximum(np.round(np.geomspace(low, high, tones), 1), 0.1))
        phases = np.random.default_rng(seed).uniform(0, 2 * np.pi, freqs.size)
        return cls(float(rms), tuple(freqs.tolist()), tuple(phases.tolist()))

    def __call__(self, t: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        f = np.asarray(self.frequencies)[:, None]
        phi = np.asarray(self.phases)[:, None]
        return self.rms * np.sum(np.sin(2 * np.pi * f * t + phi), axis=0) / math.sqrt(f.size / 2)


@dataclass(frozen=True)
class ExperimentPlan:
    """The prediction: ``names`` (free plant keys, then ``b_theta``), ``sd`` (relative for a plant key, rad for
    ``b_theta``) and ``half_width`` (95 %, Student t with segments - 1 degrees of freedom, as the estimator's) for
    ``duration`` [s] of ``segments``; the Fisher ``information`` (of the relative changes) and the noise-free run's
    ``peak_tilt`` [rad] and ``peak_current`` [A]."""

    names: tuple[str, ...]
    sd: npt.NDArray[np.float64]
    half_width: npt.NDArray[np.float64]
    duration: float
    segments: int
    segment_s: float
    information: npt.NDArray[np.float64]
    peak_tilt: float
    peak_current: float

    def duration_for(self, target: float) -> npt.NDArray[np.float64]:
        """The duration [s] per parameter for a 95 % half width of ``target`` (relative; in rad for ``b_theta``):
        the information grows with the number of segments, so it is ``duration (half_width / target)^2`` rounded up
        to whole segments."""
        segments = np.ceil(self.segments * (self.half_width / target) ** 2)
        return np.maximum(segments, 4) * self.segment_s

    def table(self, target: float | None = None) -> str:
        """The plan as text: one row per parameter (sd, 95 % half width, and the duration for ``target``)."""
        head = f"{'parameter':<10} {'sd':>10} {'95% half width':>15}"
        lines = [f"predicted for {self.duration:g} s ({self.segments} segments of {self.segment_s:g} s); "
                 f"noise-free run: peak tilt {math.degrees(self.peak_tilt):.3g} deg, peak current "
                 f"{self.peak_current:.3g} A",
                 head + (f" {'duration for ' + format(100 * target, 'g') + ' %':>18}" if target else "")]
        durations = self.duration_for(target) if target else None
        for j, name in enumerate(self.names):
            unit, scale = (" rad", 1.0) if name == "b_theta" else (" %", 100.0)
            row = f"{name:<10} {scale * self.sd[j]:>8.3g}{unit:<4} {scale * self.half_width[j]:>11.3g}{unit:<4}"
            if durations is not None:   # the target is relative: a bias in rad has none
                row += f" {'-':>18}" if name == "b_theta" else f" {durations[j]:>16.4g} s"
            lines.append(row)
        return "\n".join(lines)


def simulate_experiment(plant_ode: Any, p: Sequence[float], law: Any, dither: Multisine, duration: float,
                        rate: float, substeps: int = 2, initial: Sequence[float] = (0.0, 0.0, 0.0, 0.0)
                        ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    r"""The noise-free closed-loop run from the state ``initial`` (default: rest upright; the law's state
    :math:`\xi_0 = Ey_0`): the states (4, n) at each sample and the current applied
    over each period. The law (a :class:`~enuvo_gen.sim.law.DiscreteLaw`'s matrices and ``measurements``) reads the
    exact state; the dither is added to its command, :math:`u_k = C_c\xi_k + D_cy_k + d_k`,
    :math:`\xi_{k+1} = A_c\xi_k + B_uu_k + B_yy_k`, and reaches the motor ``delay`` samples later; no clamp (the
    caller checks the peak). RK4 with ``substeps`` per period, the whole run one CasADi ``mapaccum``."""
    import casadi as ca

    m = law.arrays()
    rows = [_MEASURED_STATE[name] for name in law.measurements]
    C = np.zeros((len(rows), 4))
    C[np.arange(len(rows)), rows] = 1.0
    nxi, delay = m["Ac"].shape[0], int(law.delay)
    z = ca.SX.sym("z", 4 + nxi + delay)     # the plant's state, the law's, the currents on their way
    d = ca.SX.sym("d")
    x, xi, line = z[:4], z[4:4 + nxi], z[4 + nxi:]
    y = ca.DM(C) @ x
    u = ca.DM(m["Cc"]).T @ xi + ca.DM(m["Dc"]).T @ y + d
    applied = line[0] if delay else u
    nxt = ca.vertcat(rk4(plant_ode, x, applied, ca.DM(list(p)), 1.0 / rate / substeps, substeps),
                     ca.DM(m["Ac"]) @ xi + ca.DM(m["Bu"]) * u + ca.DM(m["By"]) @ y,
                     *([line[j] for j in range(1, delay)] + [u] if delay else []))
    step = ca.Function("experiment_step", [z, d], [nxt, ca.vertcat(x, applied)])
    n = round(duration * rate)
    x0 = np.asarray(initial, dtype=float)
    z0 = np.concatenate([x0, law.initial_state(C @ x0), np.zeros(delay)])
    _, out = step.mapaccum(n)(z0, dither(np.arange(n) / rate)[None, :])
    out = np.array(out)
    return out[:4], out[4]


#: Encoder offsets (fractions of a count) the quantisation error is averaged over.
_OFFSETS = 32


def _quantised_meat(fit: Any, jac: Any, phi: npt.NDArray[np.float64], quantum: float) -> npt.NDArray[np.float64]:
    r"""The expected outer product of the segments' scores :math:`\sum_j \tilde B_j^T e_j e_j^T \tilde B_j` with the
    tilt's error white of its declared variance and the wheel angle's the encoder's quantisation of the noise-free
    run's ``phi``, :math:`q\lfloor\phi/q + o\rfloor - \phi`, averaged over :data:`_OFFSETS` offsets ``o`` of
    the encoder (the sandwich's meat: the estimator's covariance is :math:`\mathcal I^{-1} M\mathcal I^{-1}`)."""
    n = fit.n
    idx = fit.starts[:, None] + np.arange(n)[None, :]
    meat = np.zeros((fit.k + fit.bias,) * 2)
    projected = []
    for j in range(fit.starts.size):
        _, Bt = fit.projected(*fit.blocks(jac, j))
        meat += Bt[:n].T @ Bt[:n]
        projected.append(Bt[n:])
    for offset in (np.arange(_OFFSETS) + 0.5) / _OFFSETS:
        error = (quantum * np.floor(phi[idx] / quantum + offset) - phi[idx]) / fit.sigma[None, n:]
        scores = np.stack([Bt.T @ e for Bt, e in zip(projected, error)])
        meat += scores.T @ scores / _OFFSETS
    return meat


def plan_experiment(plant_ode: Any, plant: Mapping[str, float], keys: Sequence[str], free: Sequence[str], law: Any,
                    dither: Multisine, duration: float, *, rate: float, tilt_noise: float, phi_quantum: float,
                    current_limit: float, segment_s: float = 0.5, bias: bool = True, quantisation: bool = True,
                    compile_c: bool = True) -> ExperimentPlan:
    """The predicted accuracy of the grey-box estimate of ``free`` (and the tilt bias with ``bias``) from ``duration``
    [s] of the experiment (module doc). ``plant``: the robot's values (the truth the prediction is made at);
    ``tilt_noise`` [rad] and ``phi_quantum`` [rad] the declared noise; IdentificationError (one line) when the
    noise-free run's peak current exceeds ``current_limit`` [A] or the duration is under four segments.
    ``quantisation``: the encoder's error taken as what it is, the quantisation of the run's wheel angle (a pattern
    correlated within a segment, :func:`_quantised_meat`), not white noise of the declared variance (False: the
    covariance is the inverse information)."""
    unknown = [k for k in free if k not in keys]
    if unknown:
        raise IdentificationError(f"experiment plan: {', '.join(unknown)} are not plant keys")
    p0 = np.array([plant[k] for k in keys], dtype=np.float64)
    X, U = simulate_experiment(plant_ode, [float(v) for v in p0], law, dither, duration, rate)
    peak_current, peak_tilt = float(np.max(np.abs(U))), float(np.max(np.abs(X[0])))
    if peak_current > current_limit:
        raise IdentificationError(f"experiment plan: the dither of {dither.rms:g} A rms drives a peak current of "
                                  f"{peak_current:.3g} A, above the current limit {current_limit:g} A")
    n = max(20, round(segment_s * rate))
    starts = np.arange(0, X.shape[1] - n + 1, n, dtype=np.int64)
    if starts.size < 4:
        raise IdentificationError(f"experiment plan: {duration:g} s is {starts.size} segments of {segment_s:g} s; "
                                  "at least 4 are needed")
    free_index = [list(keys).index(k) for k in free]
    fit, _ = segment_fit(plant_ode, p0, free_index, X[0], X[2], U, starts, n, 1.0 / rate, bias=bias,
                         tilt_noise=tilt_noise, phi_quantum=phi_quantum, compile_c=compile_c)
    names = tuple(free) + (("b_theta",) if bias else ())
    r, jac, _ = fit.evaluate(X[:, starts], np.zeros(len(names)))
    information = fit.reduced(r, jac, len(names))[0]
    bread = np.linalg.inv(information)
    covariance = bread if not quantisation else bread @ _quantised_meat(fit, jac, X[2], phi_quantum) @ bread
    sd = np.sqrt(np.diag(covariance))
    q = float(stats.t.ppf(0.5 + _LEVEL / 2, starts.size - 1))
    return ExperimentPlan(names, sd, q * sd, starts.size * n / rate, int(starts.size), n / rate, information,
                          peak_tilt, peak_current)
