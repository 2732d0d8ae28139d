"""``export-c --certify N``: ``enuvo-gen certify`` run on the export's own gate program, as one README paragraph.

The export pipeline (export/pipeline.py) calls the certifier made here once its gate has passed, with what the
gate ran (``pipeline.Gated``); certify runs that program over N sampled robots (the parameter file's
``[identified]`` intervals or ``[spread]``, else certify's default spread; seed 1), the same samples as
``enuvo-gen certify --samples N`` of the same file, and the README says how many held and how they were drawn.
"""
import sys
from dataclasses import replace
from typing import Callable

from ..design.lqg import GATE_DURATION_S
from ..export.context import CertifiedPart
from ..export.pipeline import Gated
from ..io.quoting import shell_word
from .command import CertifyRequest, Progress, certify, config_from_gated, default_export

__all__ = ["SAMPLES", "certifier"]

#: --certify N's range: at least one robot; at most what one machine runs in minutes (about 2-4 s a robot per
#: core: 1000 robots are 17-33 minutes on 2 cores), more is `enuvo-gen certify`'s job (a cluster).
SAMPLES = (1, 1000)


def certifier(samples: int, workers: int, params_path: "str | None", duration: float = GATE_DURATION_S
              ) -> Callable[[Gated], CertifiedPart]:
    """The pipeline's certifier: ``samples`` robots (seed 1) on ``workers`` local workers, each gate condition
    ``duration`` s long (the gate's 10 minutes)."""
    def run(gated: Gated) -> CertifiedPart:
        request = CertifyRequest(params_path=params_path, samples=samples, workers=workers, out=None,
                                 duration=duration)
        config = config_from_gated(gated, request)
        summary, _, _, _, _ = certify(request, config=config, progress=Progress(samples, sys.stderr))
        command = "enuvo-gen certify" + (f" --params {shell_word(str(params_path))}" if params_path else "") + \
            f" --samples {samples} --seed {request.seed}" + \
            (f" --duration {duration!r}" if duration != GATE_DURATION_S else "")
        note = ("" if _certify_default(gated, params_path) else      # certify runs the file's default export
                " (it certifies the file's default export, float lqg; this export's options differ, and the numbers "
                "above are this export's)")
        worst = ("Every sample held." if not summary.worst else
                 f"The worst samples: {', '.join(str(i) for i in summary.worst)} (`enuvo-gen certify ... --only K` "
                 "reruns sample K alone).")
        return CertifiedPart(held=str(summary.held), samples=str(summary.n), percent=f"{100 * summary.fraction:.1f}",
                             lower_percent=f"{100 * summary.lower:.1f}",
                             spreads=tuple(s.describe() for s in config.plan.spreads if s.varied),
                             worst=worst, command=command, command_note=note)
    return run


def _certify_default(gated: Gated, params_path: "str | None") -> bool:
    """Whether ``enuvo-gen certify`` of the same file runs this export's program: its settings are those of the
    export certify makes (``command.default_export``; --allow-unstable aside, which changes no program)."""
    default = gated.mode.config(default_export(params_path), gated.params)
    return replace(gated.config, allow_unstable=False) == default
