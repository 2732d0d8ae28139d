r"""What the samples say: the fraction held, its Clopper-Pearson bound, and the parameters the failures depend on.

* **Bound**: of n samples, k held; the two-sided 95 % Clopper-Pearson interval of the probability of holding is
  [B(alpha/2; k, n - k + 1), B(1 - alpha/2; k + 1, n - k)] (B the beta distribution's quantile, alpha = 0.05),
  with the lower end 0 for k = 0 and the upper 1 for k = n; the report states its lower end (so the probability
  is at least that with 97.5 % confidence). For k = n it is (alpha/2)^(1/n): 0.9817 for n = 200.
* **Influence** of a parameter on the failures: the two-sample rank statistic (Mann-Whitney's U / (n_fail n_held),
  the probability that a failing sample's factor is above a held one's) A, reported as |2 A - 1| in [0, 1] (0:
  the failures do not depend on it, 1: its value alone separates them) with the side it fails on. Undefined
  (None) unless some samples failed and some held.
* **Worst samples**: most conditions not held first, then a fall, then the largest |theta| over the last window.
"""
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy import stats as _scipy_stats

from .runner import OUTCOMES, SampleResult, outcome_of

__all__ = ["LEVEL", "clopper_pearson", "Influence", "ConditionSummary", "Summary", "influence", "summarise",
           "worst"]

#: Confidence level of the two-sided interval.
LEVEL = 0.95


def clopper_pearson(k: int, n: int, level: float = LEVEL) -> tuple[float, float]:
    """The two-sided ``level`` Clopper-Pearson interval of a binomial probability after ``k`` successes in ``n``."""
    if not (0 <= k <= n and n >= 1):
        raise ValueError(f"need 0 <= k <= n and n >= 1, not k={k}, n={n}")
    alpha = 1.0 - level
    low = 0.0 if k == 0 else float(_scipy_stats.beta.ppf(alpha / 2, k, n - k + 1))
    high = 1.0 if k == n else float(_scipy_stats.beta.ppf(1 - alpha / 2, k + 1, n - k))
    return low, high


@dataclass(frozen=True)
class Influence:
    """A parameter's influence on the failures (module doc): score |2A - 1|, and "larger" or "smaller" when the
    failing samples have the larger or the smaller factors."""

    name: str
    score: float
    side: str


@dataclass(frozen=True)
class ConditionSummary:
    """One gate condition over the samples: how many held, failed, were unconverged; the fraction held and its
    bound."""

    name: str
    n: int
    held: int
    failed: int
    unconverged: int
    fraction: float
    lower: float


@dataclass(frozen=True)
class Summary:
    """The outcome: samples held (every condition held), the fraction and its bound, per condition, the
    influences (most influential first; empty unless samples both failed and held), the worst samples."""

    n: int
    held: int
    fraction: float
    lower: float
    upper: float
    conditions: tuple
    influences: tuple
    worst: tuple


def influence(results: Sequence[SampleResult], names: Sequence[str], varied: Sequence[bool]) -> tuple[Influence, ...]:
    """The varied parameters by influence on the failures, most first (ties: the model's order)."""
    held = np.array([r.held for r in results])
    if held.all() or not held.any():
        return ()
    factors = np.array([r.factors for r in results], dtype=float)
    out = []
    for j, name in enumerate(names):
        if not varied[j]:
            continue
        fail, ok = factors[~held, j], factors[held, j]
        a = float(_scipy_stats.mannwhitneyu(fail, ok, alternative="two-sided").statistic) / (len(fail) * len(ok))
        out.append(Influence(name, abs(2.0 * a - 1.0), "larger" if a >= 0.5 else "smaller"))
    order = sorted(range(len(out)), key=lambda i: (-round(out[i].score, 12), i))
    return tuple(out[i] for i in order)


def worst(results: Sequence[SampleResult], count: int = 5) -> tuple[int, ...]:
    """The indices of the ``count`` worst samples that did not hold (module doc)."""
    def badness(r: SampleResult) -> tuple:
        misses = sum(not row.passed for row in r.rows)
        theta = max((math.inf if row.verdict == "fell" or not math.isfinite(row.max_theta_deg)
                     else row.max_theta_deg) for row in r.rows)     # a fall is worse than any tilt
        return (-misses, -theta, r.index)

    return tuple(r.index for r in sorted((r for r in results if not r.held), key=badness)[:count])


def summarise(results: Sequence[SampleResult], names: Sequence[str], varied: Sequence[bool],
              condition_names: Sequence[str]) -> Summary:
    """The :class:`Summary` of ``results`` (in any order; read by index)."""
    results = sorted(results, key=lambda r: r.index)
    n = len(results)
    held = sum(r.held for r in results)
    low, high = clopper_pearson(held, n)
    conditions = []
    for j, name in enumerate(condition_names):
        counts = {o: 0 for o in OUTCOMES}
        for r in results:
            counts[outcome_of(r.rows[j])] += 1
        conditions.append(ConditionSummary(name, n, counts["held"], counts["failed"], counts["unconverged"],
                                           counts["held"] / n, clopper_pearson(counts["held"], n)[0]))
    return Summary(n, held, held / n, low, high, tuple(conditions), influence(results, names, varied),
                   worst(results))
