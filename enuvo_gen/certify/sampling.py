r"""The robots ``enuvo-gen certify`` runs: a factor on each plant parameter, and each run's disturbances.

**Where the spread comes from**, per plant parameter, first match wins:

1. ``--spread NAME=REL`` on the command line (``--spread default=REL``: every parameter not named otherwise);
2. the parameter file's ``[identified]`` table: ``NAME = { low = L, high = H }`` in the unit of ``[plant]`` (a
   95 % interval from identification); the robot's value is drawn uniformly from [L, H], so the factor is
   uniform on [L / nominal, H / nominal] (correlations between identified parameters are not modelled); the
   file ``enuvo-gen identify`` writes is read as it is: its provenance entries and its bench quantities without a
   ``[plant]`` key (``in_parameter_file = false``) are not sampled;
3. the parameter file's ``[spread]`` table: ``NAME = REL`` and ``default = REL`` for every parameter it does not
   name, with ``distribution = "uniform"`` (the factor uniform on [1 - REL, 1 + REL], the default) or
   ``"normal"`` (the factor 1 + REL z, z standard normal cut at +-NORMAL_CUT: drawn again beyond);
4. the documented default: uniform +-DEFAULT_SPREAD (10 %) on every parameter but :data:`FIXED` (g and the gear
   ratio i, known exactly), which stay at their nominal values unless named.

**Disturbances**, per sample and gate condition: the sensor biases are the condition's sign times a fraction
drawn uniformly from [0, 1] of the declared bounds ([hardware] tilt_bias, gyro_bias; one fraction for both: the
example takes one bias argument), and the noise seed is drawn uniformly from [0, 2^32). The pushes and the impulse
are the gate's (their bound); the model has no slope, so none is drawn.

**Seeding**: sample k's generator is ``numpy.random.default_rng(SeedSequence(seed, spawn_key=(k,)))``, the k-th
child that ``SeedSequence(seed).spawn`` gives, so sample k is the same robot whatever the number of workers, the
batch it runs in, or whether it runs alone (``--only K``).
"""
import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from ..errors import ParameterError, UsageError
from ..identify.pipeline import ENTRY_FIELDS, PROVENANCE_KEYS

__all__ = ["DEFAULT_SPREAD", "FIXED", "SPREAD_RANGE", "NORMAL_SPREAD_MAX", "NORMAL_CUT", "DISTRIBUTIONS",
           "FACTOR_RANGE", "ParameterSpread", "SamplingPlan", "Sample", "parse_spread_option", "spreads_of", "draw"]

#: The default relative half-width of the uniform spread [1] (docs/certify.md).
DEFAULT_SPREAD = 0.1
#: Plant parameters known exactly (gravity, the gear ratio): not varied unless named.
FIXED = ("g", "i")
#: Range of a relative spread REL (uniform half-width) [1]: factors stay in [0.5, 1.5].
SPREAD_RANGE = (0.0, 0.5)
#: Largest relative standard deviation of a normal spread [1] (with the cut, factors stay in [0.25, 1.75]).
NORMAL_SPREAD_MAX = 0.25
#: A normal factor is cut at this many standard deviations (drawn again beyond).
NORMAL_CUT = 3.0
DISTRIBUTIONS = ("uniform", "normal")
#: The range of a plant factor the exported example accepts (main_lqg.c.jinja).
FACTOR_RANGE = (0.1, 10.0)


@dataclass(frozen=True)
class ParameterSpread:
    """How one plant parameter is drawn: ``fixed``, ``uniform`` on [low, high] (factors of the nominal value), or
    ``normal`` with standard deviation ``sd`` (a factor 1 + sd z, |z| <= NORMAL_CUT); ``source`` says where
    the spread was declared."""

    name: str
    distribution: str
    low: float = 1.0
    high: float = 1.0
    sd: float = 0.0
    source: str = "default"

    @property
    def varied(self) -> bool:
        return self.distribution != "fixed"

    def describe(self) -> str:
        """One line for the report."""
        if self.distribution == "fixed":
            return f"{self.name}: fixed at its nominal value ({self.source})"
        if self.distribution == "normal":
            return f"{self.name}: factor 1 + {self.sd:g} z, z normal cut at +-{NORMAL_CUT:g} ({self.source})"
        return f"{self.name}: factor uniform on [{self.low:.6g}, {self.high:.6g}] ({self.source})"


@dataclass(frozen=True)
class SamplingPlan:
    """Everything that draws the samples: the seed, one spread per plant parameter (the model's order) and the
    number of gate conditions (each run's disturbances)."""

    seed: int
    spreads: tuple
    n_conditions: int

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.spreads)


@dataclass(frozen=True)
class Sample:
    """Sample ``index``: a factor on each plant parameter (the model's order) and, per gate condition, the noise
    seed and the fraction [0, 1] of the declared sensor biases."""

    index: int
    factors: tuple
    seeds: tuple
    bias: tuple


def parse_spread_option(text: str, names: Sequence[str]) -> tuple[str, float]:
    """``NAME=REL`` of ``--spread`` (NAME a plant parameter or ``default``); UsageError naming the problem."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep:
        raise UsageError(f"--spread {text!r}: expected NAME=REL, e.g. m=0.2")
    if name not in names and name != "default":
        raise UsageError(f"--spread {text!r}: {name!r} is not a plant parameter (one of {', '.join(names)}, "
                         f"or default)")
    try:
        rel = float(value)
    except ValueError:
        raise UsageError(f"--spread {text!r}: {value!r} is not a number") from None
    if not (math.isfinite(rel) and SPREAD_RANGE[0] <= rel <= SPREAD_RANGE[1]):
        raise UsageError(f"--spread {text!r}: REL must be in [{SPREAD_RANGE[0]:g}, {SPREAD_RANGE[1]:g}]")
    return name, rel


def _number(path: str, key: str, raw: Any, low: float, high: float) -> float:
    if isinstance(raw, bool) or not isinstance(raw, (int, float)) or not math.isfinite(float(raw)):
        raise ParameterError(f"{path}: {key}: must be a finite number, not {raw!r}"[:200])
    value = float(raw)
    if not low <= value <= high:
        raise ParameterError(f"{path}: {key}: {value!r} is outside [{low:g}, {high:g}]")
    return value


def _declared(path: str, table: Mapping[str, Any] | None, names: Sequence[str]) -> tuple[str, dict[str, float]]:
    """[spread]: its distribution and {name or "default": REL}, checked."""
    if not table:
        return "uniform", {}
    distribution = table.get("distribution", "uniform")
    if distribution not in DISTRIBUTIONS:
        raise ParameterError(f"{path}: spread.distribution: must be one of {', '.join(DISTRIBUTIONS)}, "
                             f"not {distribution!r}"[:200])
    high = NORMAL_SPREAD_MAX if distribution == "normal" else SPREAD_RANGE[1]
    out = {}
    for key, raw in table.items():
        if key == "distribution":
            continue
        if key not in names and key != "default":
            raise ParameterError(f"{path}: spread.{key}: unknown key (a plant parameter, default or distribution)"
                                 [:200])
        out[key] = _number(path, f"spread.{key}", raw, SPREAD_RANGE[0], high)
    return distribution, out


def _identified(path: str, table: Mapping[str, Any] | None, nominal: Mapping[str, float]) -> dict[str, tuple]:
    """[identified]: {name: (low factor, high factor)}, checked."""
    out = {}
    for key, raw in (table or {}).items():
        if key in PROVENANCE_KEYS and key not in nominal:      # what enuvo-gen identify records of its run
            continue
        if key not in nominal and isinstance(raw, dict) and raw.get("in_parameter_file") is False:
            continue                                            # a bench quantity (tau_c, a/J_w, ...): not sampled
        if key not in nominal:
            raise ParameterError(f"{path}: identified.{key}: unknown key (a plant parameter)"[:200])
        if not isinstance(raw, dict) or set(raw) - ENTRY_FIELDS - {"source"} or not {"low", "high"} <= set(raw):
            raise ParameterError(f"{path}: identified.{key}: must be a table {{ low = L, high = H }} (unit, "
                                 f"source optional)")
        lo = _number(path, f"identified.{key}.low", raw["low"], -math.inf, math.inf) / nominal[key]
        hi = _number(path, f"identified.{key}.high", raw["high"], -math.inf, math.inf) / nominal[key]
        if not FACTOR_RANGE[0] <= lo <= hi <= FACTOR_RANGE[1]:
            raise ParameterError(f"{path}: identified.{key}: the interval must satisfy low <= high and lie within "
                                 f"[{FACTOR_RANGE[0]:g}, {FACTOR_RANGE[1]:g}] x the nominal value")
        out[key] = (lo, hi)
    return out


def spreads_of(names: Sequence[str], nominal: Mapping[str, float], path: str, spread: Mapping[str, Any] | None,
               identified: Mapping[str, Any] | None, options: Mapping[str, float]) -> tuple[ParameterSpread, ...]:
    """One :class:`ParameterSpread` per plant parameter ``names``, first match: ``--spread NAME``, [identified],
    [spread] NAME, FIXED (known exactly), ``--spread default``, [spread] default, enuvo-gen's default;
    ``options`` from ``--spread``. A spread of 0 fixes the parameter."""
    distribution, declared = _declared(path, spread, names)
    intervals = _identified(path, identified, nominal)
    out = []
    for name in names:
        if name in intervals and name not in options:
            lo, hi = intervals[name]
            out.append(ParameterSpread(name, "uniform" if hi > lo else "fixed", lo, hi, 0.0, "[identified]"))
            continue
        kind = distribution
        if name in options:
            rel, source = options[name], "--spread"
        elif name in declared:
            rel, source = declared[name], "[spread]"
        elif name in FIXED:
            out.append(ParameterSpread(name, "fixed", source="known exactly"))
            continue
        elif "default" in options:
            rel, source = options["default"], "--spread default"
        elif "default" in declared:
            rel, source = declared["default"], "[spread] default"
        else:
            rel, source, kind = DEFAULT_SPREAD, "enuvo-gen's default", "uniform"
        if kind == "normal" and rel > NORMAL_SPREAD_MAX:
            raise UsageError(f"--spread {name}={rel:g}: a normal spread is at most {NORMAL_SPREAD_MAX:g}")
        if rel == 0.0:
            out.append(ParameterSpread(name, "fixed", source=source))
        elif kind == "normal":
            out.append(ParameterSpread(name, "normal", 1.0 - NORMAL_CUT * rel, 1.0 + NORMAL_CUT * rel, rel, source))
        else:
            out.append(ParameterSpread(name, "uniform", 1.0 - rel, 1.0 + rel, 0.0, source))
    return tuple(out)


def _factor(rng: np.random.Generator, s: ParameterSpread) -> float:
    if s.distribution == "fixed":
        return 1.0
    if s.distribution == "uniform":
        return float(rng.uniform(s.low, s.high))
    while True:
        z = float(rng.standard_normal())
        if abs(z) <= NORMAL_CUT:
            return 1.0 + s.sd * z


def draw(plan: SamplingPlan, index: int) -> Sample:
    """Sample ``index`` of ``plan`` (module doc: its own generator, so the same whoever draws it)."""
    rng = np.random.default_rng(np.random.SeedSequence(plan.seed, spawn_key=(index,)))
    factors = tuple(_factor(rng, s) for s in plan.spreads)
    seeds = tuple(int(v) for v in rng.integers(0, 2 ** 32, size=plan.n_conditions, dtype=np.uint64))
    bias = tuple(float(v) for v in rng.uniform(0.0, 1.0, size=plan.n_conditions))
    return Sample(index, factors, seeds, bias)
