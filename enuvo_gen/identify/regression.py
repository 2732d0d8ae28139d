r"""Linear least squares with 95 % intervals, and the modulating-function integrals the bench regressions are made of.

Beyond the paper (docs/identify.md, "Bench estimators"). A bench equation :math:`\ddot q = \sum_j p_j f_j`
(linear in its parameters) is multiplied by a test function :math:`w` that vanishes with its first three
derivatives at both ends of a window :math:`[0, T]` and integrated; by parts,

.. math:: \int_0^T w''\,q\,dt = \sum_j p_j \int_0^T w\,f_j\,dt,\qquad \int_0^T w\,\dot q\,dt = -\int_0^T w' q\,dt,

so no derivative of a measured signal is ever formed (a filtered derivative, the filter being :math:`w`) and no
initial condition enters. :math:`w(\tau) = \sin^4(\pi\tau/T)`: its trapezoidal sums are exact to
:math:`O(\Delta t^4)` because the integrands' first derivatives vanish at the ends (Euler-Maclaurin), and a
current held over each period is integrated exactly (:func:`held_integral`). Disjoint windows have independent
errors (the noise of one sample enters one window), so the ordinary least-squares covariance applies; it is
taken heteroscedasticity-robust (HC3 sandwich) because the windows' error variance differs with the speed.
"""
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import stats

from .errors import IdentificationError

__all__ = ["Estimate", "LinearFit", "fit_linear", "derived_estimate", "Windows", "windows_in_runs", "windows_at_turns", "windows_between_turns",
           "MAX_CONDITION"]

#: Largest condition number of the scaled regressor matrix a fit accepts: beyond it a combination of the
#: parameters is not determined by the log.
MAX_CONDITION = 1e8
_LEVEL = 0.95


@dataclass(frozen=True)
class Estimate:
    """One identified number: ``value`` with standard deviation ``sd`` and the 95 % interval [``low``, ``high``]."""

    name: str
    value: float
    sd: float
    low: float
    high: float
    unit: str

    def contains(self, truth: float) -> bool:
        return self.low <= truth <= self.high

    @property
    def relative_half_width(self) -> float:
        return (self.high - self.low) / 2 / abs(self.value) if self.value else math.inf

    def __str__(self) -> str:
        return (f"{self.name} = {self.value:.6g} {self.unit} (95 %: {self.low:.6g} .. {self.high:.6g}, "
                f"+-{100 * self.relative_half_width:.2g} %)")


@dataclass(frozen=True)
class LinearFit:
    """``y = X p + e`` solved for ``p`` (``names``, ``units``): ``covariance`` (HC3), ``dof`` = rows - parameters,
    ``quantile`` the two-sided 95 % Student t quantile, ``residual_rms``."""

    names: tuple[str, ...]
    units: tuple[str, ...]
    values: npt.NDArray[np.float64]
    covariance: npt.NDArray[np.float64]
    dof: int
    residual_rms: float

    @property
    def quantile(self) -> float:
        return float(stats.t.ppf(0.5 + _LEVEL / 2, self.dof))

    def estimate(self, name: str) -> Estimate:
        k = self.names.index(name)
        sd = math.sqrt(self.covariance[k, k])
        value = float(self.values[k])
        return Estimate(name, value, sd, value - self.quantile * sd, value + self.quantile * sd, self.units[k])

    @property
    def estimates(self) -> tuple[Estimate, ...]:
        return tuple(self.estimate(n) for n in self.names)

    @property
    def correlation(self) -> npt.NDArray[np.float64]:
        sd = np.sqrt(np.diag(self.covariance))
        return np.asarray(self.covariance / np.outer(sd, sd), dtype=np.float64)


def fit_linear(X: npt.NDArray[np.float64], y: npt.NDArray[np.float64], names: Sequence[str],
               units: Sequence[str], what: str) -> LinearFit:
    r"""Least squares :math:`\hat p = (X^TX)^{-1}X^Ty` with the heteroscedasticity-robust HC3 covariance
    :math:`(X^TX)^{-1}X^T\mathrm{diag}\big(e_i^2/(1-h_i)^2\big)X(X^TX)^{-1}` (:math:`h_i` the leverages: the
    jackknife-like form that keeps its coverage with a few tens of windows, where HC1's is too narrow).

    Raises IdentificationError (naming ``what`` and the parameters of the weakest direction) when there are
    fewer rows than twice the parameters or the column-scaled matrix has a condition number above
    :data:`MAX_CONDITION`."""
    rows, k = X.shape
    if rows < 2 * k:
        raise IdentificationError(f"{what}: {rows} usable windows for {k} parameters; a longer or richer log is needed")
    scale = np.linalg.norm(X, axis=0)
    if np.any(scale == 0):
        missing = [names[int(j)] for j in np.flatnonzero(scale == 0)]
        raise IdentificationError(f"{what}: the log does not excite {', '.join(missing)} (its regressor is zero)")
    Xs = X / scale
    singular = np.linalg.svd(Xs, compute_uv=False)
    if singular[-1] == 0 or singular[0] / singular[-1] > MAX_CONDITION:
        _, _, vt = np.linalg.svd(Xs)
        weak = [names[int(j)] for j in np.argsort(-np.abs(vt[-1]))[:2]]
        raise IdentificationError(f"{what}: {' and '.join(weak)} are not separable in this log (condition "
                                  f"{singular[0] / max(singular[-1], 1e-300):.3g}); excite them differently")
    solution, *_ = np.linalg.lstsq(Xs, y, rcond=None)
    values = solution / scale
    residual = y - X @ values
    bread = np.linalg.inv(Xs.T @ Xs)
    leverage = np.einsum("ij,jk,ik->i", Xs, bread, Xs)
    weighted = Xs * (residual / (1 - leverage))[:, None]
    covariance = (bread @ (weighted.T @ weighted) @ bread) / np.outer(scale, scale)
    return LinearFit(tuple(names), tuple(units), values, covariance, rows - k,
                     float(np.sqrt(np.mean(residual**2))))


def derived_estimate(name: str, unit: str, value: float, gradient: npt.NDArray[np.float64],
                     covariance: npt.NDArray[np.float64], dof: int) -> Estimate:
    r"""An estimate of :math:`h(p)` by the delta method: :math:`\mathrm{sd}^2 = \nabla h^T\,\Sigma\,\nabla h`."""
    sd = float(math.sqrt(gradient @ covariance @ gradient))
    q = float(stats.t.ppf(0.5 + _LEVEL / 2, dof))
    return Estimate(name, value, sd, value - q * sd, value + q * sd, unit)


@dataclass(frozen=True)
class Windows:
    r"""Disjoint windows of the samples ``starts[j]`` .. ``stops[j]`` (both included) of the times ``t``: the test
    function :math:`w = \sin^4(\pi\tau/T)` (:math:`T` the window's span) and its integrals against signals.
    A sample at a window's edge has weight zero in every integral, so two windows may share it."""

    t: npt.NDArray[np.float64]
    starts: npt.NDArray[np.int64]
    stops: npt.NDArray[np.int64]

    def _each(self, kernel: Callable[[npt.NDArray[np.float64], float, slice], float]) -> npt.NDArray[np.float64]:
        out = np.empty(self.starts.size)
        for j, (begin, end) in enumerate(zip(self.starts.tolist(), self.stops.tolist())):
            rows = slice(begin, end + 1)
            tau = self.t[rows] - self.t[begin]
            out[j] = kernel(tau, float(tau[-1]), rows)
        return out

    @staticmethod
    def _trapezoid(tau: npt.NDArray[np.float64], integrand: npt.NDArray[np.float64]) -> float:
        return float(np.sum((integrand[1:] + integrand[:-1]) * np.diff(tau)) / 2)

    def w(self, signal: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        r""":math:`\int w\,x\,dt` of a smooth sampled signal (trapezoid)."""
        return self._each(lambda tau, T, rows: self._trapezoid(tau, np.sin(np.pi * tau / T) ** 4 * signal[rows]))

    def w1(self, signal: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        r""":math:`\int w'\,x\,dt`, :math:`w' = \frac{4\pi}{T}\sin^3 x\cos x` (:math:`x = \pi\tau/T`)."""
        def kernel(tau: npt.NDArray[np.float64], T: float, rows: slice) -> float:
            x = np.pi * tau / T
            return self._trapezoid(tau, 4 * np.pi / T * np.sin(x) ** 3 * np.cos(x) * signal[rows])
        return self._each(kernel)

    def w2(self, signal: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        r""":math:`\int w''\,x\,dt`, :math:`w'' = (\pi/T)^2(12\sin^2x\cos^2x - 4\sin^4x)`."""
        def kernel(tau: npt.NDArray[np.float64], T: float, rows: slice) -> float:
            x = np.pi * tau / T
            s, c = np.sin(x), np.cos(x)
            return self._trapezoid(tau, (np.pi / T) ** 2 * (12 * s**2 * c**2 - 4 * s**4) * signal[rows])
        return self._each(kernel)

    def held_integral(self, held: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        r""":math:`\int w\,u\,dt` of a signal held over each period (row k's value on :math:`[t_k, t_{k+1})`),
        exactly: :math:`\int\sin^4 = \tfrac{3\tau}{8} - \tfrac{T}{4\pi}\sin\tfrac{2\pi\tau}{T}
        + \tfrac{T}{32\pi}\sin\tfrac{4\pi\tau}{T}`."""
        def kernel(tau: npt.NDArray[np.float64], T: float, rows: slice) -> float:
            F = 3 * tau / 8 - T / (4 * np.pi) * np.sin(2 * np.pi * tau / T) + T / (32 * np.pi) * np.sin(4 * np.pi * tau / T)
            return float(np.sum(np.diff(F) * held[rows][:-1]))
        return self._each(kernel)

    def switched(self, at: npt.NDArray[np.float64], before: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        r""":math:`\int w\,s\,dt` of a sign ``before[j]`` up to the time ``at[j]`` and its opposite after it, exactly
        (:math:`F` the antiderivative of :meth:`held_integral`)."""
        T = self.t[self.stops] - self.t[self.starts]
        tau = np.clip(at - self.t[self.starts], 0, T)

        def F(x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
            return np.asarray(3 * x / 8 - T / (4 * np.pi) * np.sin(2 * np.pi * x / T) + T / (32 * np.pi) * np.sin(4 * np.pi * x / T))
        return np.asarray(before * (2 * F(tau) - F(T) - F(np.zeros_like(T))), dtype=np.float64)

    def ones(self) -> npt.NDArray[np.float64]:
        r""":math:`\int w\,dt = 3T/8`."""
        return np.asarray(3 * (self.t[self.stops] - self.t[self.starts]) / 8, dtype=np.float64)


def windows_in_runs(t: npt.NDArray[np.float64], keep: npt.NDArray[np.bool_], label: npt.NDArray[np.int64],
                    samples: int) -> tuple[Windows, npt.NDArray[np.int64]]:
    """Tile every run of consecutive rows with ``keep`` true and one ``label`` with disjoint windows of
    ``samples`` periods; returns the windows and each window's label."""
    starts: list[int] = []
    labels: list[int] = []
    edges = np.flatnonzero(np.diff(np.concatenate(([0], keep.astype(np.int8), [0]))) != 0)
    for begin, end in zip(edges[::2].tolist(), edges[1::2].tolist()):   # runs of keep: rows begin .. end - 1
        k = begin
        while k + samples < end:
            same = label[k:k + samples + 1] == label[k]
            if np.all(same):
                starts.append(k)
                labels.append(int(label[k]))
                k += samples + 1
            else:
                k += int(np.argmin(same))
    first = np.asarray(starts, dtype=np.int64)
    return Windows(t, first, first + samples), np.asarray(labels, dtype=np.int64)


def _half_swings(rate: npt.NDArray[np.float64], min_rate: float,
                 segment: npt.NDArray[np.int64]) -> tuple[list[tuple[int, int]], npt.NDArray[np.float64]]:
    """The runs ``(first, end)`` of rows in which ``rate`` stays beyond ``min_rate`` with one sign, and the sign of
    each row (0 where slow)."""
    fast = np.abs(np.nan_to_num(rate)) >= min_rate
    sign = np.sign(np.nan_to_num(rate)) * fast
    edges = np.flatnonzero(np.diff(np.concatenate(([0], fast.astype(np.int8), [0]))) != 0)
    runs = [(b, e) for b, e in zip(edges[::2].tolist(), edges[1::2].tolist())
            if np.all(sign[b:e] == sign[b]) and segment[b] == segment[e - 1]]
    return runs, sign


def windows_at_turns(t: npt.NDArray[np.float64], angle: npt.NDArray[np.float64], rate: npt.NDArray[np.float64],
                     min_rate: float, segment: npt.NDArray[np.int64]) -> tuple[Windows, npt.NDArray[np.float64],
                                                                                npt.NDArray[np.float64]]:
    """One window per turning point of a swing, from the middle of the half swing before it to the middle of the
    half swing after it (where the acceleration, the stiffness' signal, is largest).

    The half swings are the runs in which ``rate`` stays beyond ``min_rate`` with one sign, alternating; the turning
    time :math:`t^*` is the vertex of a parabola fitted by least squares to ``angle`` over the slow gap and a
    quarter of each neighbouring half swing (its error, a fraction of a millisecond at an encoder's resolution,
    enters only the Coulomb regressor, times :math:`2w(t^*)`). Returns the windows, each one's :math:`t^*` and the
    rate's sign before it. Turns without a half swing on both sides are left out (the release from the hand, the
    end of the log). Neighbouring windows share their edge sample, where every integral's weight is zero."""
    runs, sign = _half_swings(rate, min_rate, segment)
    starts: list[int] = []
    stops: list[int] = []
    turns: list[float] = []
    before: list[float] = []
    for (b0, e0), (b1, e1) in zip(runs, runs[1:]):
        if sign[b0] == sign[b1] or segment[b0] != segment[b1]:
            continue
        lo, hi = e0 - (e0 - b0) // 4, b1 + (e1 - b1) // 4
        centre = float(t[(e0 + b1) // 2])
        p2, p1, _ = np.polyfit(t[lo:hi + 1] - centre, angle[lo:hi + 1], 2)
        turn = centre - p1 / (2 * p2) if p2 != 0 else math.nan
        if t[lo] < turn < t[hi]:
            starts.append((b0 + e0) // 2)
            stops.append((b1 + e1) // 2)
            turns.append(turn)
            before.append(float(sign[b0]))
    windows = Windows(t, np.asarray(starts, dtype=np.int64), np.asarray(stops, dtype=np.int64))
    return windows, np.asarray(turns, dtype=np.float64), np.asarray(before, dtype=np.float64)


def windows_between_turns(t: npt.NDArray[np.float64], rate: npt.NDArray[np.float64], min_rate: float,
                          segment: npt.NDArray[np.int64]) -> tuple[Windows, npt.NDArray[np.float64]]:
    """One window per half swing, from the middle of the slow gap before it to the middle of the gap after it
    (where the rate, the friction's signal, is largest; its sign is the half swing's everywhere but at the
    window's ends, where the test function and its integrals vanish); returns the windows and their signs."""
    runs, sign = _half_swings(rate, min_rate, segment)
    starts: list[int] = []
    stops: list[int] = []
    signs: list[float] = []
    for (_, prev_e), (b, e), (next_b, _) in zip(runs, runs[1:], runs[2:]):
        begin, end = (prev_e + b) // 2, (e + next_b) // 2
        if segment[begin] == segment[end] and sign[prev_e - 1] != sign[b] != sign[next_b]:
            starts.append(begin)
            stops.append(end)
            signs.append(float(sign[b]))
    return (Windows(t, np.asarray(starts, dtype=np.int64), np.asarray(stops, dtype=np.int64)),
            np.asarray(signs, dtype=np.float64))
