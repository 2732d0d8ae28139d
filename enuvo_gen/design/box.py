"""The uncertainty box of a cautious export: each widened [plant] value as a factor range, and its corners.

Beyond the paper (issue 32, item 2; docs/design.md, "A cautious first controller"). A user who does not yet know
the robot declares how far each number of the parameter file may be off, as a factor on the file's value
(``export-c --cautious --box J_p=0.5:1.5``); what is not declared keeps :data:`DEFAULT_BOX`'s range (the stated
default: the inertias +-50 %, the viscous friction x0.2-x20, the torque gain x0.5-x1.5), and ``NAME=1:1`` takes a
key out of the box. The design and the gate run every corner (:meth:`UncertaintyBox.corners`): for an affine
dependence that would be the whole box's worst case; for the derived model it is the documented choice, not a
proof of the box's interior.
"""
import itertools
import math
from dataclasses import dataclass
from typing import Iterable, Sequence

from ..errors import UsageError

__all__ = ["BOX_KEYS", "DEFAULT_BOX", "FACTOR_RANGE", "MAX_WIDENED", "Corner", "UncertaintyBox", "parse_box"]

#: The [plant] keys a box may widen (g and the gear ratio i are known: gravity, and the gearbox's count of teeth).
BOX_KEYS = ("m", "M", "J_p", "J_t", "J_m", "l", "r_t", "c", "a")
#: The stated default (issue 32): inertias +-50 %, viscous friction x0.2-x20, torque gain x0.5-x1.5.
_DEFAULT_RANGES = (("J_p", 0.5, 1.5), ("J_t", 0.5, 1.5), ("J_m", 0.5, 1.5), ("c", 0.2, 20.0), ("a", 0.5, 1.5))
#: Factors a box accepts: LOW in [FACTOR_RANGE[0], 1], HIGH in [1, FACTOR_RANGE[1]].
FACTOR_RANGE = (0.01, 100.0)
#: At most this many widened keys: 2^6 = 64 corners, each run under the gate's 10-minute conditions.
MAX_WIDENED = 6


@dataclass(frozen=True)
class Corner:
    """One corner of a box: its factors {key: factor} (as a sorted tuple) and a label such as "J_p x1.5, c x0.2"."""

    factors: tuple[tuple[str, float], ...]

    @property
    def label(self) -> str:
        return ", ".join(f"{k} x{f:g}" for k, f in self.factors)

    def plant(self, names: Sequence[str], p: Sequence[float]) -> tuple[float, ...]:
        """The plant vector ``p`` (in ``names``' order) with this corner's factors applied."""
        out = [float(v) for v in p]
        for key, factor in self.factors:
            out[list(names).index(key)] *= factor
        return tuple(out)


@dataclass(frozen=True)
class UncertaintyBox:
    """Factor ranges (key, low, high) on [plant] values, in :data:`BOX_KEYS`' order; low <= 1 <= high."""

    ranges: tuple[tuple[str, float, float], ...]

    @property
    def widened(self) -> tuple[tuple[str, float, float], ...]:
        """The ranges that are not a single point (1:1 takes a key out of the box)."""
        return tuple(r for r in self.ranges if r[1] < r[2])

    def corners(self) -> tuple[Corner, ...]:
        """Every corner (2^k for k widened keys), low before high in each key, the first key slowest."""
        keys = [k for k, _, _ in self.widened]
        return tuple(Corner(tuple(zip(keys, bits))) for bits in itertools.product(*((lo, hi) for _, lo, hi in self.widened)))

    def text(self) -> str:
        """One line for the README, the design table and the refusal: "J_p x0.5-x1.5, c x0.2-x20, ..."."""
        return ", ".join(f"{k} x{lo:g}-x{hi:g}" for k, lo, hi in self.widened) or "no parameter widened"

    def as_list(self) -> list[str]:
        """Every range as ``NAME=LOW:HIGH`` words, 1:1 included (design.toml's record; ``--box`` reads them back
        to this box over any base)."""
        return [f"{k}={lo!r}:{hi!r}" for k, lo, hi in self.ranges]


#: The stated default box (module doc).
DEFAULT_BOX = UncertaintyBox(_DEFAULT_RANGES)


def _factor(text: str, item: str, what: str, low: float, high: float) -> float:
    """A factor of ``--box ITEM`` parsed with float() (never evaluated) and checked against [low, high]."""
    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"--box {item}: {what} {text!r} is not a number") from None
    if not (math.isfinite(value) and low <= value <= high):
        raise UsageError(f"--box {item}: {what} must be a factor in [{low:g}, {high:g}], not {text}")
    return value


def parse_box(items: Iterable[str], base: UncertaintyBox = DEFAULT_BOX) -> UncertaintyBox:
    """``base`` with each ``NAME=LOW:HIGH`` of ``items`` (``--box``) replacing its key's range; UsageError, one line
    naming the item, for anything else (not NAME=LOW:HIGH, not a box key, twice, a factor out of range, too many
    widened keys)."""
    ranges = {k: (lo, hi) for k, lo, hi in base.ranges}
    seen: set[str] = set()
    for item in items:
        name, sep, span = item.partition("=")
        low_text, colon, high_text = span.partition(":")
        name = name.strip()
        if not sep or not colon:
            raise UsageError(f"--box {item}: expected NAME=LOW:HIGH, factors on the file's value (e.g. J_p=0.5:1.5)")
        if name not in BOX_KEYS:
            raise UsageError(f"--box {item}: {name!r} is not a [plant] value a box widens (one of "
                             f"{', '.join(BOX_KEYS)})")
        if name in seen:
            raise UsageError(f"--box {item}: {name} is given twice")
        seen.add(name)
        ranges[name] = (_factor(low_text, item, "LOW", FACTOR_RANGE[0], 1.0),
                        _factor(high_text, item, "HIGH", 1.0, FACTOR_RANGE[1]))
    box = UncertaintyBox(tuple((k, *ranges[k]) for k in BOX_KEYS if k in ranges))
    if len(box.widened) > MAX_WIDENED:
        raise UsageError(f"--box: {len(box.widened)} parameters widened ({box.text()}); at most {MAX_WIDENED} "
                         f"({2 ** MAX_WIDENED} corners): take one out with NAME=1:1")
    return box
