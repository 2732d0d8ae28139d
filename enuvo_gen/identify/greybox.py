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

from ..sim.compile import compiled, find_compiler
from .errors import IdentificationError
from .log import Log, check_duration
from .regression import Estimate

__all__ = ["BALANCE_ROUTINES", "GreyboxEstimate", "estimate_greybox", "segment_model", "MAX_CONDITION"]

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
    h = period / substeps
    y = x
    for _ in range(substeps):
        k1 = plant_ode(y, u, p)
        k2 = plant_ode(y + h / 2 * k1, u, p)
        k3 = plant_ode(y + h / 2 * k2, u, p)
        k4 = plant_ode(y + h * k3, u, p)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    S = ca.SX.sym("S", 4, 4 + k)
    S_next = ca.jacobian(y, x) @ S + ca.horzcat(ca.SX.zeros(4, 4), ca.jacobian(y, s))
    plain = ca.Function("greybox_step", [x, u, p0, s], [y])
    augmented = ca.Function("greybox_step_s", [ca.vertcat(x, ca.vec(S)), u, p0, s], [ca.vertcat(y, ca.vec(S_next))])
    if compile_c:   # the steps as C (sim/compile.py, cached by content): ten times the CasADi VM's speed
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
    mask = np.zeros(len(log), dtype=bool)
    for name in BALANCE_ROUTINES:
        mask |= log.rows_of(name)
    if not mask.any():
        raise IdentificationError(f"{log.path}: column experiment: no rows of {' or '.join(BALANCE_ROUTINES)}; "
                                  f"{what} needs a balancing log")
    rows = log.select(mask)
    check_duration(rows, 4 * segment_s, what)
    _, theta = rows.channel("tilt_rad")
    phi = rows.phi
    _, u = rows.channel("u_cmd_A", "u_meas_A")
    gyro = rows.columns.get("gyro_radps")
    period = 1.0 / rows.rate_hz
    n = max(20, round(segment_s * rows.rate_hz))
    breaks = np.flatnonzero(np.diff(rows.lines) != 1) + 1
    edges = np.concatenate(([0], breaks, [len(rows)]))
    starts = np.asarray([s for b, e in zip(edges[:-1].tolist(), edges[1:].tolist()) for s in range(b, e - n + 1, n)],
                        dtype=np.int64)
    if starts.size < 4:
        raise IdentificationError(f"{log.path}: {what}: {starts.size} segments of {segment_s:g} s; a longer log is needed")
    unknown = [k for k in free if k not in keys]
    if unknown:
        raise IdentificationError(f"{what}: {', '.join(unknown)} are not plant keys")
    free_index = [list(keys).index(k) for k in free]
    p0 = np.array([plant[k] for k in keys], dtype=np.float64)
    simulate, sensitivity = (f.map(int(starts.size)) for f in segment_model(plant_ode, n, period, free_index,
                                                                            p0.size, substeps, compile_c))
    idx = starts[:, None] + np.arange(n)[None, :]
    U = u[idx].T                                  # (n, segments)
    Y = np.vstack([theta[idx].T, phi[idx].T])     # (2n, segments)
    sigma = np.concatenate([np.full(n, tilt_noise), np.full(n, max(rows.phi_quantum / math.sqrt(12), 1e-6))])
    X0 = _initial_states(theta, phi, gyro, period, starts)
    k = len(free_index)
    names = list(free) + (["b_theta"] if bias else [])
    m = len(names)
    z = np.zeros(m)   # relative changes of the free keys, then b_theta [rad]

    def evaluate(X0: npt.NDArray[np.float64], z: npt.NDArray[np.float64], jacobian: bool = True) -> tuple[Any, Any, float]:
        args = (X0, np.tile(z[:k, None], (1, starts.size)), np.tile(p0[:, None], (1, starts.size)), U)
        out, jac = sensitivity(*args) if jacobian else (simulate(*args), None)
        sim = np.array(out)
        if bias:
            sim[:n] += z[k]
        with np.errstate(over="ignore", invalid="ignore"):   # a trial step that diverges costs inf and is refused
            r = (Y - sim) / sigma[:, None]
            cost = float(np.sum(r * r))
        return r, (np.array(jac) if jacobian else None), cost if math.isfinite(cost) else math.inf

    def blocks(jac: Any, j: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        J = jac[:, j * (4 + k):(j + 1) * (4 + k)] / sigma[:, None]
        B = J[:, 4:]
        if bias:
            B = np.hstack([B, np.concatenate([np.ones(n), np.zeros(n)])[:, None] / sigma[:, None]])
        return J[:, :4], B

    def reduced(r: Any, jac: Any) -> tuple[Any, Any, list[Any], list[npt.NDArray[np.float64]]]:
        H = np.zeros((m, m))
        g = np.zeros(m)
        parts, scores = [], []
        for j in range(starts.size):
            A, B = blocks(jac, j)
            Q, _ = np.linalg.qr(A)
            Bt = B - Q @ (Q.T @ B)        # B with the segment's states projected out
            rt = r[:, j] - Q @ (Q.T @ r[:, j])
            H += Bt.T @ Bt
            g += Bt.T @ rt
            scores.append(Bt.T @ rt)
            parts.append((A, B))
        return H, g, parts, scores

    declared = sigma.copy()
    iterations = 0
    # continuation: the wheel angle's weight raised in stages (its declared noise, an encoder's quantum, makes the
    # cost so steep far from the minimum that Gauss-Newton from the file's values wanders off)
    for inflate in PHI_WEIGHT_STAGES:
        sigma = declared.copy()
        sigma[n:] = np.maximum(declared[n:], PHI_FLOOR_RAD * inflate)
        r, jac, cost = evaluate(X0, z)
        for _ in range(max_iterations):
            iterations += 1
            H, g, parts, _ = reduced(r, jac)
            scale = np.sqrt(np.maximum(np.diag(H), 1e-300))
            singular = np.linalg.svd(H / np.outer(scale, scale), compute_uv=False)
            if singular[-1] <= 0 or math.sqrt(singular[0] / singular[-1]) > MAX_CONDITION:
                _, _, vt = np.linalg.svd(H / np.outer(scale, scale))
                weak = [names[int(i)] for i in np.argsort(-np.abs(vt[-1]))[:2]]
                raise IdentificationError(f"{log.path}: {what}: {' and '.join(weak)} are not separable in this log "
                                          f"(condition {math.sqrt(singular[0] / max(singular[-1], 1e-300)):.3g}); fix "
                                          "one of them or excite the robot differently")
            dz = np.linalg.solve(H, g)
            dX = np.empty_like(X0)
            for j, (A, B) in enumerate(parts):
                dX[:, j] = np.linalg.lstsq(A, r[:, j] - B @ dz, rcond=None)[0]
            step = 1.0
            while True:
                candidate = (X0 + step * dX, z + step * dz)
                _, _, cost_new = evaluate(*candidate, jacobian=False)
                if cost_new <= cost or step < 1e-4:
                    break
                step /= 2
            if not cost_new <= cost:   # no step along Gauss-Newton's direction lowers the cost: a minimum, or stuck
                break
            X0, z = candidate
            improvement = (cost - cost_new) / max(cost, 1e-300)
            r, jac, cost = evaluate(X0, z)
            if np.max(np.abs(step * dz)) < 1e-10 or improvement < 1e-12:
                break
    H, g, _, scores = reduced(r, jac)
    bread = np.linalg.inv(H)
    meat = sum(np.outer(s, s) for s in scores)
    clusters = starts.size
    covariance = bread @ meat @ bread * clusters / (clusters - 1)
    scale = np.sqrt(np.maximum(np.diag(H), 1e-300))
    singular = np.sqrt(np.linalg.svd(H / np.outer(scale, scale), compute_uv=False))
    q = float(stats.t.ppf(0.5 + _LEVEL / 2, clusters - 1))
    estimates = []
    for j, name in enumerate(names):
        if j < k:
            base = p0[free_index[j]]
            value, sd, unit = base * (1 + z[j]), abs(base) * math.sqrt(covariance[j, j]), ""
        else:
            value, sd, unit = z[j], math.sqrt(covariance[j, j]), "rad"
        estimates.append(Estimate(name, float(value), float(sd), float(value - q * sd), float(value + q * sd), unit))
    sd = np.sqrt(np.diag(covariance))
    residual = r * sigma[:, None]
    nrmse = {name: float(np.linalg.norm(residual[rows]) / max(float(np.linalg.norm(Y[rows] - Y[rows].mean())), 1e-300))
             for name, rows in (("tilt_rad", slice(0, n)), ("phi", slice(n, 2 * n)))}
    return GreyboxEstimate(tuple(estimates), covariance / np.outer(sd, sd), singular, int(clusters), iterations,
                           {"tilt_rad": float(np.sqrt(np.mean(r[:n] ** 2))), "phi": float(np.sqrt(np.mean(r[n:] ** 2)))},
                           nrmse)
