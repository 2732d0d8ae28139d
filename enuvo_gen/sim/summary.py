"""RunSummary: what a verdict reads of one sampled-data run, without its trajectory (batch.py makes them in C).

Its own module so that the convergence checks (convergence.py), which compare summaries as they compare runs,
and the batched runner (batch.py), which makes them and runs those checks, import it without a circle.
"""
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from .metrics import SETTLE_DWELL, max_abs_u, settling_time

if TYPE_CHECKING:
    from .simulate import Run

__all__ = ["RunSummary", "summary_of"]


@dataclass(frozen=True)
class RunSummary:
    """What a verdict reads of one sampled-data run (no trajectory): ``fell``, ``reason`` ("none", "fell",
    "diverged"), ``t_end`` [s], ``settling_time_s`` (None when it fell or ends outside the band),
    ``max_abs_u_A``; ``rate`` [Hz] and ``extra`` (how it was integrated) as on a
    :class:`~enuvo_gen.sim.simulate.Run`, so ``convergence.check`` compares summaries as it compares runs."""

    controller: str
    theta0: float
    fell: bool
    reason: str
    t_end: float
    settling_time_s: float | None
    max_abs_u_A: float
    rate: float
    extra: dict = field(default_factory=dict)
    continuous: bool = False

    @property
    def recovered(self) -> bool:
        """:func:`~enuvo_gen.sim.metrics.recovered` from the stored numbers."""
        return (not self.fell and self.settling_time_s is not None
                and self.settling_time_s <= self.t_end - SETTLE_DWELL)

    def numbers(self) -> dict[str, Any]:
        """The numbers ``convergence.compare`` reads (its ``_numbers`` of a Run)."""
        return {"fell": self.fell, "reason": self.reason, "recovered": self.recovered, "t_end_s": self.t_end,
                "settling_time_s": self.settling_time_s, "max_abs_u_A": self.max_abs_u_A}


def summary_of(run: "Run") -> RunSummary:
    """The summary of a full run, by the metrics functions (the unbatched reference)."""
    ts = None if run.fell else settling_time(run.t, run.plant("theta"))
    return RunSummary(run.controller, run.theta0, bool(run.fell), run.reason, run.t_end, ts, max_abs_u(run),
                      float(run.rate or 0.0), dict(run.extra))
