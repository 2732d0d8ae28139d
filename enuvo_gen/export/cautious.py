"""export-c ``--cautious``: the box's gate (every corner, design/cautious.py) and its README part (beyond the paper).

The law is an lqg law (its C, example and nominal 10-minute gate are the default's: export/modes.py); this module
adds what is the cautious export's own: the corners of the declared box run under the gate's conditions that leave
the plant as it is (Python simulator, the law's matrices, double; three integrations must agree), the refusal
line that names the first failing corner, and the README's table of the corners and of what the cautious law gives
up against the default lqg at the file's values (measured at export time).
"""
import math
from dataclasses import dataclass
from typing import Sequence

from ..design.box import UncertaintyBox, parse_box
from ..design.cautious import CornerResult, corner_conditions, corner_verdicts, gives_up
from ..design.lqg import LqgDesign, design_lqg
from ..sim.loader import EmittedModel
from .context import BoxRow, BoxTable, GiveUpRow

__all__ = ["BoxGate", "request_box", "box_gate", "box_rows", "box_table"]


@dataclass(frozen=True)
class BoxGate:
    """The box's results (in corner order; after the first failing corner only with --allow-unstable) and the
    failure line ("" when every corner held every condition)."""

    results: tuple[CornerResult, ...]
    failure: str

    @property
    def passed(self) -> bool:
        return not self.failure


def request_box(items: Sequence[str]) -> UncertaintyBox:
    """The box of ``--box`` items over the stated default (UsageError naming the item; design/box.py)."""
    return parse_box(items)


def box_gate(model: EmittedModel, d: LqgDesign, p: Sequence[float], box: UncertaintyBox,
             allow_unstable: bool) -> BoxGate:
    """Every corner under the corner conditions (design/cautious.corner_verdicts); the failure names the first
    corner and condition that did not balance or whose verdict changed with the integration."""
    results = corner_verdicts(model, d.law, d.hardware, p, box, stop_at_failure=not allow_unstable)
    bad = next((r for r in results if not r.passed), None)
    if bad is None:
        return BoxGate(tuple(results), "")
    what = bad.verdict if bad.converged else "a verdict that changes with a halved substep or the second integrator"
    return BoxGate(tuple(results), f"the corner '{bad.corner}' of the box ({box.text()}) under the 10-minute "
                                   f"condition '{bad.condition}': {what}")


def _corner_row(corner: str, rs: Sequence[CornerResult]) -> BoxRow:
    """One corner's README row: how many conditions balanced (naming those that did not) and the largest figures
    over the runs that did not fall."""
    held = sum(r.verdict == "balanced" for r in rs)
    failed = "; ".join(f"{r.condition}: {r.verdict}" for r in rs if r.verdict != "balanced")
    verdicts = f"{held}/{len(rs)} balanced" + (f" ({failed})" if failed else "")
    finite = [r for r in rs if r.verdict != "fell"] or list(rs)
    return BoxRow(corner, verdicts, "yes" if all(r.converged for r in rs) else "no",
                  f"{max(math.degrees(r.stats.max_theta) for r in finite):.3g}",
                  f"{max(r.stats.max_phi_d for r in finite):.3g}", f"{max(r.stats.drift for r in finite):.2g}",
                  f"{max(r.peak_current for r in rs):.3g}")


def box_rows(results: Sequence[CornerResult]) -> tuple[BoxRow, ...]:
    """One README row per corner, in corner order (:func:`_corner_row`)."""
    corners: dict[str, list[CornerResult]] = {}
    for r in results:
        corners.setdefault(r.corner, []).append(r)
    return tuple(_corner_row(corner, rs) for corner, rs in corners.items())


def _figure(value: float | None) -> str:
    return "not within the run" if value is None else f"{value:.3g}"


def box_table(model: EmittedModel, d: LqgDesign, p: Sequence[float], gate: BoxGate) -> BoxTable:
    """The README's box part of the cautious design ``d`` (its ``extra["cautious"]``) and its gate; the default
    lqg for the same plant and hardware is designed (from the design store when it ran before) to measure what the
    cautious law gives up."""
    info = d.extra["cautious"]
    default = design_lqg(model, p, d.hardware, bound=False)
    w = d.weights
    return BoxTable(
        how="enuvo-gen's Python simulator (sim/hardware_loop.py; the law's matrices are those of the C, double)",
        box=info["box_text"], corners=str(info["corners"]),
        conditions="; ".join(c.name for c in corner_conditions()), design_point=info["design_point"],
        weights=f"q_theta = {w.theta:g}, q_phi = {w.phi:g}, q_phi' = {w.phi_d:g}",
        worst_corner=info["worst_corner"], worst_decay=f"{info['worst_corner_decay_per_s']:.3g}",
        screen_held=info["screen_held"], rows=box_rows(gate.results),
        gives_up=tuple(GiveUpRow(name, _figure(a), _figure(b)) for name, a, b in gives_up(model, p, d, default)),
        failures=() if gate.passed else (gate.failure,))
