r"""Closed-loop grey-box estimation: output error of the derived model (generated/'s plant_ode) on short segments of a balancing log.

Beyond the paper (docs/identify.md, "Closed-loop grey-box estimation", issue 28 item 3; a first version). The
model is the derived one, (1)-(2) of Section 2 as ``plant_ode(x, u, p)`` (:math:`x = (\theta, \dot\theta, \phi,
\dot\phi)`), integrated by fixed-step RK4 with the logged current held over each period. The criterion is the
**output error on the measured input**: the simulated tilt (plus a constant tilt bias :math:`b_\theta`) and wheel
angle against the logged ones, weighted by each channel's declared noise. In closed loop the input depends on past
measurement noise, but the simulation uses the applied input itself, so with white output noise the residual is
independent of the gradient (no feedback bias, unlike an equation error or a prediction error whose noise model
is wrong). The robot is unstable open loop (a time constant of about 0.1 s), so a simulation from one initial
state diverges from the log within a second: the log is cut into disjoint segments of ``segment_s`` and each
segment's initial state is a nuisance parameter estimated with the others (multiple shooting without the
continuity constraints: the segments are independent given their states).

Gauss-Newton with the exact Jacobian (CasADi's forward sensitivity of the RK4 map over a segment, one
``mapaccum`` per segment, all segments mapped at once); each segment's four initial states are eliminated by
its Schur complement, so a step solves a system of the size of the free parameters. Step halving keeps the cost
decreasing. The covariance is the cluster-robust sandwich over segments
:math:`H^{-1}\big(\sum_j g_j g_j^T\big)H^{-1}` (:math:`g_j` a segment's score after its states are eliminated):
it stays valid when the residuals within a segment are correlated (an encoder's quantisation, a driver's
current error), not across segments. **Identifiability is reported**: the singular values of the
parameter-scaled reduced Hessian; a condition number above :data:`MAX_CONDITION` names the combination the log
does not determine, and no value is given. The derived dynamics are invariant under one common scaling of the
inertias, the :math:`m l` terms, the torque gain and the friction, so with every plant key free the problem is
singular by construction: fix one absolute quantity.
"""
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import stats

from ..io.compile import compiled, find_compiler
from ..sim.plant import rk4
from .errors import IdentificationError
from .log import Log, check_duration
from .regression import Estimate

__all__ = ["BALANCE_ROUTINES", "GreyboxEstimate", "estimate_greybox", "segment_model", "segment_fit",
           "MAX_CONDITION", "PHI_FLOOR_RAD"]

BALANCE_ROUTINES = ("balance", "balance_experiment")
#: Largest condition number of the parameter-scaled reduced Hessian's square root the estimate accepts.
MAX_CONDITION = 1e6
_LEVEL = 0.95
#: The wheel angle's noise floor [rad] and the multiples of it the continuation starts from (the last, 1: the
#: declared noise, or this floor when the encoder is finer).
PHI_FLOOR_RAD = 1e-4
PHI_WEIGHT_STAGES = (100.0, 10.0, 1.0)


@dataclass(frozen=True)
class GreyboxEstimate:
    """The result: ``estimates`` of the free plant keys (and ``b_theta`` when estimated), their ``correlation``,
    the ``singular_values`` of the scaled reduced Hessian's square root (identifiability), ``segments``,
    ``iterations``, the weighted ``residual_rms`` per channel (1 = the declared noise) and ``nrmse`` per
    channel of the fit."""

    estimates: tuple[Estimate, ...]
    correlation: npt.NDArray[np.float64]
    singular_values: npt.NDArray[np.float64]
    segments: int
    iterations: int
    residual_rms: Mapping[str, float]
    nrmse: Mapping[str, float]

    def get(self, name: str) -> Estimate:
        for e in self.estimates:
            if e.name == name:
                return e
        raise KeyError(name)


def segment_model(plant_ode: Any, samples: int, period: float, free: Sequence[int], n_p: int,
                  substeps: int = 2, compile_c: bool = True) -> tuple[Any, Any]:
    """Two CasADi functions of one segment of ``samples`` periods, ``(x0[4], s[k], p[n_p], u[samples])``:
    ``simulate -> y[2 samples]``, the tilt and wheel angle at each sample simulated from ``x0`` (RK4,
    ``substeps`` per period, ``u[j]`` held over period j) with the plant vector ``p`` whose entries ``free`` are
    ``p[free] * (1 + s)``; and ``sensitivity -> (y, J[2 samples, 4 + k])`` with the Jacobian of ``y`` with respect
    to ``(x0, s)``, propagated with the state (forward sensitivities :math:`S_{j+1} = F_x S_j + F_s`).
    ``compile_c``: the one-period steps compiled to C when a compiler is found (else CasADi's VM)."""
    import casadi as ca

    k = len(free)
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u")
    p0 = ca.SX.sym("p0", n_p)
    s = ca.SX.sym("s", k)
    scale = ca.SX.ones(n_p)
    for j, index in enumerate(free):
        scale[index] = 1 + s[j]
    p = p0 * scale
    y = rk4(plant_ode, x, u, p, period / substeps, substeps)
    S = ca.SX.sym("S", 4, 4 + k)
    S_next = ca.jacobian(y, x) @ S + ca.horzcat(ca.SX.zeros(4, 4), ca.jacobian(y, s))
    plain = ca.Function("greybox_step", [x, u, p0, s], [y])
    augmented = ca.Function("greybox_step_s", [ca.vertcat(x, ca.vec(S)), u, p0, s], [ca.vertcat(y, ca.vec(S_next))])
    if compile_c:   # the steps as C (io/compile.py, cached by content): ten times the CasADi VM's speed
        if find_compiler() is not None:
            plain, augmented = compiled(plain), compiled(augmented)

    x0 = ca.MX.sym("x0", 4)
    sm = ca.MX.sym("s", k)
    pm = ca.MX.sym("p0", n_p)
    us = ca.MX.sym("u", samples)
    reps = (ca.repmat(pm, 1, samples), ca.repmat(sm, 1, samples))
    states = ca.horzcat(x0, plain.mapaccum(samples)(x0, us.T, *reps)[:, :-1])
    simulate = ca.Function("simulate", [x0, sm, pm, us], [ca.vertcat(states[0, :].T, states[2, :].T)])
    start = ca.vertcat(x0, ca.vec(ca.horzcat(ca.DM.eye(4), ca.DM.zeros(4, k))))
    aug = ca.horzcat(start, augmented.mapaccum(samples)(start, us.T, *reps)[:, :-1])
    # rows 4 + 4 c + i of the augmented state hold S[i, c]: theta is i = 0, phi is i = 2
    J_theta = ca.vertcat(*[aug[4 + 4 * c, :] for c in range(4 + k)]).T
    J_phi = ca.vertcat(*[aug[4 + 4 * c + 2, :] for c in range(4 + k)]).T
    sensitivity = ca.Function("sensitivity", [x0, sm, pm, us],
                              [ca.vertcat(aug[0, :].T, aug[2, :].T), ca.vertcat(J_theta, J_phi)])
    return simulate, sensitivity


def _initial_states(theta: npt.NDArray[np.float64], phi: npt.NDArray[np.float64], gyro: npt.NDArray[np.float64] | None,
                    period: float, starts: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    """A first guess of each segment's state: the measured angles, the rates from a 10-sample difference (the gyro's
    for the tilt when logged)."""
    span = 10
    x0 = np.empty((4, starts.size))
    for j, k in enumerate(starts.tolist()):
        x0[0, j], x0[2, j] = theta[k], phi[k]
        x0[1, j] = gyro[k] if gyro is not None else (theta[k + span] - theta[k]) / (span * period)
        x0[3, j] = (phi[k + span] - phi[k]) / (span * period)
    return x0


def _balancing_rows(log: Log, what: str) -> Log:
    """The rows of ``log`` of the balancing routines (:data:`BALANCE_ROUTINES`); IdentificationError without any."""
    mask = np.zeros(len(log), dtype=bool)
    for name in BALANCE_ROUTINES:
        mask |= log.rows_of(name)
    if not mask.any():
        raise IdentificationError(f"{log.path}: column experiment: no rows of {' or '.join(BALANCE_ROUTINES)}; "
                                  f"{what} needs a balancing log")
    return log.select(mask)


def _segment_starts(lines: npt.NDArray[Any], samples: int, n: int) -> npt.NDArray[np.int64]:
    """The first row of each disjoint segment of ``n`` rows; a segment never spans a break in the log's line
    numbers ``lines`` (a gap between runs)."""
    breaks = np.flatnonzero(np.diff(lines) != 1) + 1
    edges = np.concatenate(([0], breaks, [samples]))
    return np.asarray([s for b, e in zip(edges[:-1].tolist(), edges[1:].tolist()) for s in range(b, e - n + 1, n)],
                      dtype=np.int64)


def _free_indices(keys: Sequence[str], free: Sequence[str], what: str) -> list[int]:
    """The positions of the ``free`` keys in the plant vector's order ``keys``; IdentificationError naming those that
    are not plant keys."""
    unknown = [k for k in free if k not in keys]
    if unknown:
        raise IdentificationError(f"{what}: {', '.join(unknown)} are not plant keys")
    return [list(keys).index(k) for k in free]


@dataclass
class _SegmentFit:
    """The output-error problem over all segments: the mapped segment functions, the measured ``Y`` (2n, segments)
    against the held input ``U`` (n, segments), the plant vector ``p0`` with ``k`` free entries, whether the tilt
    bias is estimated, and ``sigma`` (2n), the current weights of the residual (changed by the continuation)."""

    simulate: Any
    sensitivity: Any
    starts: npt.NDArray[np.int64]
    n: int
    k: int
    p0: npt.NDArray[np.float64]
    U: npt.NDArray[np.float64]
    Y: npt.NDArray[np.float64]
    bias: bool
    sigma: npt.NDArray[np.float64]

    def evaluate(self, X0: npt.NDArray[np.float64], z: npt.NDArray[np.float64],
                 jacobian: bool = True) -> tuple[Any, Any, float]:
        """The weighted residual at the segment states ``X0`` and parameters ``z``, its Jacobian (with
        ``jacobian``) and the cost (inf when the simulation diverges)."""
        segments = self.starts.size
        args = (X0, np.tile(z[:self.k, None], (1, segments)), np.tile(self.p0[:, None], (1, segments)), self.U)
        out, jac = self.sensitivity(*args) if jacobian else (self.simulate(*args), None)
        sim = np.array(out)
        if self.bias:
            sim[:self.n] += z[self.k]
        with np.errstate(over="ignore", invalid="ignore"):   # a trial step that diverges costs inf and is refused
            r = (self.Y - sim) / self.sigma[:, None]
            cost = float(np.sum(r * r))
        return r, (np.array(jac) if jacobian else None), cost if math.isfinite(cost) else math.inf

    def blocks(self, jac: Any, j: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Segment ``j``'s weighted Jacobian split into its state block A (2n, 4) and its parameter block B (the
        bias's column appended when estimated)."""
        k, n, sigma = self.k, self.n, self.sigma
        J = jac[:, j * (4 + k):(j + 1) * (4 + k)] / sigma[:, None]
        B = J[:, 4:]
        if self.bias:
            B = np.hstack([B, np.concatenate([np.ones(n), np.zeros(n)])[:, None] / sigma[:, None]])
        return J[:, :4], B

    @staticmethod
    def projected(A: npt.NDArray[np.float64], B: npt.NDArray[np.float64]) -> tuple[Any, npt.NDArray[np.float64]]:
        """An orthonormal basis Q of a segment's state block ``A`` and its parameter block ``B`` with the states
        projected out, ``B - Q Q^T B`` (the Schur complement's factor: the reduced Hessian is its Gram matrix)."""
        Q, _ = np.linalg.qr(A)
        return Q, B - Q @ (Q.T @ B)

    def reduced(self, r: Any, jac: Any, m: int) -> tuple[Any, Any, list[Any], list[npt.NDArray[np.float64]]]:
        """The reduced Gauss-Newton system ``H dz = g`` of the ``m`` parameters (each segment's states eliminated by
        its Schur complement), each segment's blocks and each segment's score."""
        H = np.zeros((m, m))
        g = np.zeros(m)
        parts, scores = [], []
        for j in range(self.starts.size):
            A, B = self.blocks(jac, j)
            Q, Bt = self.projected(A, B)
            rt = r[:, j] - Q @ (Q.T @ r[:, j])
            H += Bt.T @ Bt
            g += Bt.T @ rt
            scores.append(Bt.T @ rt)
            parts.append((A, B))
        return H, g, parts, scores


def _scaled_singular_values(H: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The singular values of ``H`` scaled by its diagonal (each parameter to unit curvature)."""
    scale = np.sqrt(np.maximum(np.diag(H), 1e-300))
    return np.linalg.svd(H / np.outer(scale, scale), compute_uv=False)


def _check_identifiable(H: npt.NDArray[np.float64], names: Sequence[str], path: Any, what: str) -> None:
    """IdentificationError naming the two parameters of the weakest combination when the scaled ``H`` is singular or
    its square root's condition number exceeds :data:`MAX_CONDITION`."""
    singular = _scaled_singular_values(H)
    if singular[-1] <= 0 or math.sqrt(singular[0] / singular[-1]) > MAX_CONDITION:
        scale = np.sqrt(np.maximum(np.diag(H), 1e-300))
        _, _, vt = np.linalg.svd(H / np.outer(scale, scale))
        weak = [names[int(i)] for i in np.argsort(-np.abs(vt[-1]))[:2]]
        raise IdentificationError(f"{path}: {what}: {' and '.join(weak)} are not separable in this log "
                                  f"(condition {math.sqrt(singular[0] / max(singular[-1], 1e-300)):.3g}); fix "
                                  "one of them or excite the robot differently")


def _state_steps(parts: list[Any], r: Any, dz: npt.NDArray[np.float64], X0: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Each segment's state step given the parameter step ``dz`` (back-substitution of the eliminated states)."""
    dX = np.empty_like(X0)
    for j, (A, B) in enumerate(parts):
        dX[:, j] = np.linalg.lstsq(A, r[:, j] - B @ dz, rcond=None)[0]
    return dX


def _halved_step(fit: _SegmentFit, X0: npt.NDArray[np.float64], z: npt.NDArray[np.float64], dX: npt.NDArray[np.float64],
                 dz: npt.NDArray[np.float64], cost: float) -> tuple[tuple[Any, Any], float, float]:
    """Step halving along ``(dX, dz)`` from 1 until the cost does not rise (or the step is below 1e-4): the
    candidate point, its cost and the step."""
    step = 1.0
    while True:
        candidate = (X0 + step * dX, z + step * dz)
        _, _, cost_new = fit.evaluate(*candidate, jacobian=False)
        if cost_new <= cost or step < 1e-4:
            return candidate, cost_new, step
        step /= 2


def _gauss_newton(fit: _SegmentFit, X0: npt.NDArray[np.float64], z: npt.NDArray[np.float64], names: Sequence[str],
                  max_iterations: int, path: Any, what: str) -> tuple[Any, Any, Any, Any, int]:
    """At most ``max_iterations`` Gauss-Newton steps from ``(X0, z)`` at the fit's current weights, stopping when no
    halved step lowers the cost or the step or the improvement is negligible: the final ``X0, z``, their residual,
    Jacobian and the number of iterations."""
    m = len(names)
    r, jac, cost = fit.evaluate(X0, z)
    iterations = 0
    for _ in range(max_iterations):
        iterations += 1
        H, g, parts, _ = fit.reduced(r, jac, m)
        _check_identifiable(H, names, path, what)
        dz = np.linalg.solve(H, g)
        dX = _state_steps(parts, r, dz, X0)
        candidate, cost_new, step = _halved_step(fit, X0, z, dX, dz, cost)
        if not cost_new <= cost:   # no step along Gauss-Newton's direction lowers the cost: a minimum, or stuck
            break
        X0, z = candidate
        improvement = (cost - cost_new) / max(cost, 1e-300)
        r, jac, cost = fit.evaluate(X0, z)
        if np.max(np.abs(step * dz)) < 1e-10 or improvement < 1e-12:
            break
    return X0, z, r, jac, iterations


def _estimate_records(names: Sequence[str], z: npt.NDArray[np.float64], covariance: npt.NDArray[np.float64],
                      fit: _SegmentFit, free_index: Sequence[int], q: float) -> list[Estimate]:
    """One Estimate per parameter: a free plant key's value and standard deviation scaled back from its relative
    change, the tilt bias's in rad; the interval ``value +- q sd``."""
    estimates = []
    for j, name in enumerate(names):
        if j < fit.k:
            base = fit.p0[free_index[j]]
            value, sd, unit = base * (1 + z[j]), abs(base) * math.sqrt(covariance[j, j]), ""
        else:
            value, sd, unit = z[j], math.sqrt(covariance[j, j]), "rad"
        estimates.append(Estimate(name, float(value), float(sd), float(value - q * sd), float(value + q * sd), unit))
    return estimates


def _fit_quality(fit: _SegmentFit, r: Any) -> tuple[dict[str, float], dict[str, float]]:
    """The weighted residual's rms per channel (1 = the declared noise) and each channel's nrmse."""
    n, Y = fit.n, fit.Y
    residual = r * fit.sigma[:, None]
    nrmse = {name: float(np.linalg.norm(residual[rows]) / max(float(np.linalg.norm(Y[rows] - Y[rows].mean())), 1e-300))
             for name, rows in (("tilt_rad", slice(0, n)), ("phi", slice(n, 2 * n)))}
    rms = {"tilt_rad": float(np.sqrt(np.mean(r[:n] ** 2))), "phi": float(np.sqrt(np.mean(r[n:] ** 2)))}
    return rms, nrmse


def _greybox_result(fit: _SegmentFit, r: Any, jac: Any, z: npt.NDArray[np.float64], names: Sequence[str],
                    free_index: Sequence[int], iterations: int) -> GreyboxEstimate:
    """The estimate at the converged point: the cluster-robust sandwich covariance over segments, the intervals
    from Student's t with segments - 1 degrees of freedom, the identifiability and the fit's quality."""
    H, g, _, scores = fit.reduced(r, jac, len(names))
    bread = np.linalg.inv(H)
    meat = sum(np.outer(s, s) for s in scores)
    clusters = fit.starts.size
    covariance = bread @ meat @ bread * clusters / (clusters - 1)
    singular = np.sqrt(_scaled_singular_values(H))
    q = float(stats.t.ppf(0.5 + _LEVEL / 2, clusters - 1))
    estimates = _estimate_records(names, z, covariance, fit, free_index, q)
    sd = np.sqrt(np.diag(covariance))
    rms, nrmse = _fit_quality(fit, r)
    return GreyboxEstimate(tuple(estimates), covariance / np.outer(sd, sd), singular, int(clusters), iterations,
                           rms, nrmse)


def segment_fit(plant_ode: Any, p0: npt.NDArray[np.float64], free_index: Sequence[int], theta: npt.NDArray[np.float64],
                phi: npt.NDArray[np.float64], u: npt.NDArray[np.float64], starts: npt.NDArray[np.int64], n: int,
                period: float, *, bias: bool, tilt_noise: float, phi_quantum: float, substeps: int = 2,
                compile_c: bool = True) -> tuple[_SegmentFit, npt.NDArray[np.float64]]:
    """The output-error problem of :func:`estimate_greybox` on the segments of ``n`` samples from ``starts`` of
    the tilt ``theta``, wheel angle ``phi`` and held current ``u``, and the channels' declared noise (2n: the tilt's
    ``tilt_noise``, the wheel angle's ``phi_quantum`` / sqrt(12)); the fit's weights are the declared noise, the
    wheel angle's floored at :data:`PHI_FLOOR_RAD` (the continuation's last stage). Shared with the experiment's
    prediction (identify/experiment.py), so both use one criterion."""
    simulate, sensitivity = (f.map(int(starts.size)) for f in segment_model(plant_ode, n, period, free_index,
                                                                            p0.size, substeps, compile_c))
    idx = starts[:, None] + np.arange(n)[None, :]
    declared = np.concatenate([np.full(n, tilt_noise), np.full(n, max(phi_quantum / math.sqrt(12), 1e-6))])
    sigma = declared.copy()
    sigma[n:] = np.maximum(declared[n:], PHI_FLOOR_RAD)
    fit = _SegmentFit(simulate, sensitivity, starts, n, len(free_index), p0, u[idx].T,
                      np.vstack([theta[idx].T, phi[idx].T]), bias, sigma)
    return fit, declared


def estimate_greybox(log: Log, plant_ode: Any, plant: Mapping[str, float], keys: Sequence[str],
                     free: Sequence[str], *, tilt_noise: float, segment_s: float = 0.5, bias: bool = True,
                     substeps: int = 2, max_iterations: int = 30, compile_c: bool = True) -> GreyboxEstimate:
    r"""Estimate the plant keys ``free`` (the others at ``plant``'s values) and, with ``bias``, the tilt's constant
    bias :math:`b_\theta` from the balancing rows of ``log`` (:data:`BALANCE_ROUTINES`): ``tilt_rad``, the wheel
    angle (``phi_rad`` or ``encoder_counts``) and the applied current (``u_cmd_A``, else ``u_meas_A``).
    ``plant_ode``: generated/'s CasADi function, ``keys`` the plant vector's order; ``tilt_noise`` [rad] the tilt's
    declared noise (the encoder's is its quantum / sqrt(12)); ``compile_c``: the steps as C (segment_model).
    Raises LogError for a log without the rows or columns, IdentificationError when the free set is not
    identifiable from the log (the weakest combination named)."""
    what = "the closed-loop grey-box estimate"
    rows = _balancing_rows(log, what)
    check_duration(rows, 4 * segment_s, what)
    _, theta = rows.channel("tilt_rad")
    phi = rows.phi
    _, u = rows.channel("u_cmd_A", "u_meas_A")
    gyro = rows.columns.get("gyro_radps")
    period = 1.0 / rows.rate_hz
    n = max(20, round(segment_s * rows.rate_hz))
    starts = _segment_starts(rows.lines, len(rows), n)
    if starts.size < 4:
        raise IdentificationError(f"{log.path}: {what}: {starts.size} segments of {segment_s:g} s; a longer log is needed")
    free_index = _free_indices(keys, free, what)
    p0 = np.array([plant[k] for k in keys], dtype=np.float64)
    fit, declared = segment_fit(plant_ode, p0, free_index, theta, phi, u, starts, n, period, bias=bias,
                                tilt_noise=tilt_noise, phi_quantum=rows.phi_quantum, substeps=substeps,
                                compile_c=compile_c)
    X0 = _initial_states(theta, phi, gyro, period, starts)
    names = list(free) + (["b_theta"] if bias else [])
    z = np.zeros(len(names))   # relative changes of the free keys, then b_theta [rad]
    iterations = 0
    # continuation: the wheel angle's weight raised in stages (its declared noise, an encoder's quantum, makes the
    # cost so steep far from the minimum that Gauss-Newton from the file's values wanders off)
    for inflate in PHI_WEIGHT_STAGES:
        fit.sigma = declared.copy()
        fit.sigma[n:] = np.maximum(declared[n:], PHI_FLOOR_RAD * inflate)
        X0, z, r, jac, stage_iterations = _gauss_newton(fit, X0, z, names, max_iterations, log.path, what)
        iterations += stage_iterations
    return _greybox_result(fit, r, jac, z, names, free_index, iterations)
