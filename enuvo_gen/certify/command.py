"""The ``enuvo-gen certify`` command: the export's gate program, the sampled robots, the runs, the report.

The controller certified is the one ``enuvo-gen export-c`` writes for the same parameter file (its default mode,
lqg, designed for the declared [hardware]); its gate program is rendered by the export's own pipeline
(``export/pipeline.render_gated``) and run per sample by ``certify/runner.py``.
"""
import argparse
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence, TextIO

from ..io.cache import SymbolicCache, command_cache
from ..design.lqg import CONVERGENCE_S, GATE_DURATION_S, gate_conditions
from ..errors import UsageError
from ..export.config import C_NAMES
from ..export.gate import gate_sources
from ..export.modes import ExportRequest, LqgPlan
from ..export.pipeline import Gated, load, render_gated
from ..params import Parameters
from ..io.quoting import shell_word
from ..sim.loader import load_model
from .cluster import check_scheduler, run_batches
from .report import check_out, document, markdown, plot_png, write_report
from .runner import BatchResult, Program, RunConfig, SampleResult, outcome_of, run_sample
from .sampling import ParameterSpread, SamplingPlan, parse_spread_option, spreads_of
from .stats import Summary, clopper_pearson, summarise

__all__ = ["SAMPLES", "WORKERS", "DURATION_RANGE_S", "ONLY_MAX", "CertifyRequest", "prepare", "config_from_gated",
           "rerun_command", "certify", "run_certify", "Progress", "local_cores", "default_export"]

#: Ranges of the options (README, "Option ranges"): samples, workers, condition length [s], --only's index.
SAMPLES = (1, 100_000)
WORKERS = (1, 1024)
DURATION_RANGE_S = (1.0, GATE_DURATION_S)
ONLY_MAX = 10 ** 9


@dataclass(frozen=True)
class CertifyRequest:
    """What to certify and how (the command's options)."""
    params_path: str | None = None
    samples: int = 200
    spread: tuple = ()              # ("NAME=REL", ...)
    seed: int = 1
    workers: int = 1
    scheduler: str | None = None
    out: str | None = "certify_report"
    only: int | None = None
    duration: float = GATE_DURATION_S


def _check(request: CertifyRequest) -> None:
    """UsageError naming the first option out of its range."""
    if not SAMPLES[0] <= request.samples <= SAMPLES[1]:
        raise UsageError(f"--samples must be a whole number from {SAMPLES[0]} to {SAMPLES[1]}, not {request.samples}")
    if not WORKERS[0] <= request.workers <= WORKERS[1]:
        raise UsageError(f"--workers must be a whole number from {WORKERS[0]} to {WORKERS[1]}, not {request.workers}")
    if not DURATION_RANGE_S[0] <= request.duration <= DURATION_RANGE_S[1]:
        raise UsageError(f"--duration must be in [{DURATION_RANGE_S[0]:g}, {DURATION_RANGE_S[1]:g}] s, not {request.duration!r}")
    if request.only is not None and not 0 <= request.only <= ONLY_MAX:
        raise UsageError(f"--only must be a sample index from 0 to {ONLY_MAX}, not {request.only}")
    if not 0 <= request.seed < 2 ** 63:
        raise UsageError(f"--seed must be a whole number from 0 to 2^63 - 1, not {request.seed}")
    if request.scheduler is not None:
        check_scheduler(request.scheduler)


def _spreads(params: "Parameters", request: CertifyRequest) -> tuple:
    """The spread of every plant parameter (``certify/sampling.py``), checked before any work."""
    names = tuple(load_model().config["plant_parameter_names"])
    options = dict(parse_spread_option(text, names) for text in request.spread)
    return spreads_of(names, params.plant, params.path, params.spread, params.identified, options)


def config_from_gated(gated: "Gated", request: CertifyRequest, conditions: Sequence | None = None) -> RunConfig:
    """The run's configuration from the export's rendered gate files ``gated`` (``pipeline.Gated``)."""
    spreads = _spreads(gated.params, request)
    conditions = tuple(gate_conditions(request.duration) if conditions is None else conditions)
    plan = SamplingPlan(request.seed, spreads, len(conditions))

    plan_of_export = gated.designed.plan
    if not isinstance(plan_of_export, LqgPlan):
        raise UsageError(f"certify runs the lqg export's gate program, not mode {gated.config.mode}'s")
    hw = plan_of_export.hardware
    program = Program(tuple(sorted(gated.files.items())), tuple(gate_sources(hw, C_NAMES["model_c"])))
    return RunConfig(program, hw.rate, conditions, plan)


def default_export(params_path: "str | Path | None") -> ExportRequest:
    """The export certify runs for a parameter file: export-c's default (lqg, float, the [hardware] table's)."""
    return ExportRequest(params_path=params_path, precision="float", rate=None, mode="lqg", saturation=None,
                         gains="design", allow_unstable=False, driver=None)


def prepare(request: CertifyRequest, cache: "SymbolicCache | None" = None,
            conditions: Sequence | None = None) -> "tuple[RunConfig, Gated]":
    """(RunConfig, Gated) of ``request``: the export's default (lqg) controller for the parameter file, rendered by
    the export pipeline up to its gate (every option and the spread checked first)."""
    _check(request)
    if request.out is not None and request.only is None:
        check_out(Path(request.out))
    params = load(request.params_path, cache)
    _spreads(params, request)
    gated = render_gated(default_export(request.params_path), params, cache)
    return config_from_gated(gated, request, conditions), gated


def rerun_command(request: CertifyRequest, index: int) -> str:
    """The command that reruns sample ``index`` alone (the same robot and disturbances: seeded per sample)."""
    parts = ["enuvo-gen certify"]
    if request.params_path is not None:
        parts.append(f"--params {shell_word(str(request.params_path))}")
    parts += [f"--spread {shell_word(s)}" for s in request.spread]
    parts.append(f"--seed {request.seed}")
    if request.duration != GATE_DURATION_S:
        parts.append(f"--duration {request.duration!r}")
    parts.append(f"--only {index}")
    return " ".join(parts)


class Progress:
    """One line on stderr per finished batch: samples done, held so far, the bound, time left."""
    def __init__(self, total: int, stream: TextIO) -> None:
        self.total, self.done, self.held, self.start, self.stream = total, 0, 0, time.monotonic(), stream

    def __call__(self, batch: BatchResult) -> None:
        self.done += len(batch.samples)
        self.held += sum(s.held for s in batch.samples)
        elapsed = time.monotonic() - self.start
        left = elapsed / self.done * (self.total - self.done)
        low = clopper_pearson(self.held, self.done)[0]
        print(f"certify: {self.done}/{self.total} samples, {self.held} held, 95 % lower bound {100 * low:.1f} %, "
              f"{_duration(left)} left", file=self.stream, flush=True)


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


def certify(request: CertifyRequest, cache: "SymbolicCache | None" = None, conditions: Sequence | None = None,
            progress: Callable[[BatchResult], None] | None = None, config: RunConfig | None = None
            ) -> tuple[Summary, list[SampleResult], RunConfig, float, float]:
    """Run ``request``: (summary, results, config, wall seconds, busy seconds); writes the report when
    ``request.out`` is set (and ``request.only`` is None)."""
    config, controller = _run_config(request, cache, conditions, config)
    alone = request.only is not None
    indices = list(range(request.samples)) if request.only is None else [request.only]
    start = time.monotonic()
    batches = run_batches(config, indices, 1 if alone else request.workers, None if alone else request.scheduler,
                          progress if progress is not None else (lambda b: None))
    wall = time.monotonic() - start
    results = [s for b in batches for s in b.samples]
    spreads = config.plan.spreads
    summary = summarise(results, [s.name for s in spreads], [s.varied for s in spreads],
                        [c.name for c in config.conditions])
    if request.out is not None and not alone:
        _write(request, controller, summary, results, spreads)
    return summary, results, config, wall, sum(b.seconds for b in batches)


def _run_config(request: CertifyRequest, cache: "SymbolicCache | None", conditions: Sequence | None,
                config: RunConfig | None) -> tuple[RunConfig, str]:
    """The runs' settings (prepared from the request, or ``config`` as given, the request checked) and the
    controller's name in the report."""
    if config is None:
        config, gated = prepare(request, cache, conditions)
        return config, f"mode {gated.config.mode} at {gated.config.rate:g} Hz ({gated.config.precision})"
    _check(request)
    if request.out is not None and request.only is None:
        check_out(Path(request.out))
    return config, "a given program"


def _write(request: CertifyRequest, controller: str, summary: Summary, results: list[SampleResult],
           spreads: Sequence[ParameterSpread]) -> None:
    """The report folder: certify.json, certify.md, certify.png (report.write_report: whole or not at all)."""
    settings = {"controller": controller, "params": request.params_path, "samples": request.samples,
                "seed": request.seed, "spread_options": list(request.spread), "duration_s": request.duration,
                "convergence_s": min(CONVERGENCE_S, request.duration)}
    rerun = {k: rerun_command(request, k) for k in summary.worst}
    assert request.out is not None      # (the caller writes only with --out)
    write_report(Path(request.out), document(summary, results, spreads, settings, rerun),
                 markdown(summary, results, spreads, settings, rerun), plot_png(summary, results, spreads))


def _print_sample(r: SampleResult, config: RunConfig) -> None:
    print(f"sample {r.index}: {'held every condition' if r.held else 'did not hold'}")
    print("factors: " + ", ".join(f"{s.name} x{f:.4f}" for s, f in zip(config.plan.spreads, r.factors) if s.varied))
    for row in r.rows:
        tilt = "" if row.verdict == "fell" else f"max |theta| {row.max_theta_deg:.3g} deg over the last window  "
        print(f"  {outcome_of(row):11s} {row.verdict.split(' (')[0]:9s} {tilt}{row.name}")


def local_cores() -> int:
    """The cores this process may run on (the default number of local workers)."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:        # not Linux
        n = os.cpu_count() or 1
    return max(WORKERS[0], min(WORKERS[1], n))


def run_certify(args: argparse.Namespace) -> int:
    """CLI entry point of ``enuvo-gen certify``."""
    request = CertifyRequest(params_path=args.params, samples=args.samples, spread=tuple(args.spread or ()),
                             seed=args.seed, workers=args.workers if args.workers is not None else local_cores(),
                             scheduler=args.scheduler,
                             out=None if args.only is not None and args.out is None else
                             (args.out or "certify_report"), only=args.only, duration=args.duration)
    total = 1 if request.only is not None else request.samples
    summary, results, config, wall, busy = certify(request, command_cache(args), progress=Progress(total, sys.stderr))
    if request.only is not None:
        _print_sample(results[0], config)
        return 0
    print(f"{summary.held} of {summary.n} robots held every condition ({100 * summary.fraction:.1f} %); "
          f"95 % lower bound {100 * summary.lower:.1f} %")
    for c in summary.conditions:
        print(f"  {c.held:6d}/{c.n} held, {c.failed} failed, {c.unconverged} unconverged: {c.name}")
    if summary.influences:
        print("failures depend most on: " + ", ".join(f"{i.name} ({i.score:.2f}, {i.side})"
                                                       for i in summary.influences[:3]))
    workers = request.workers if request.scheduler is None else "the cluster's"
    print(f"wall time {wall:.1f} s on {workers} worker(s), {busy:.1f} s of runs", file=sys.stderr)
    print(f"wrote {Path(request.out or '.').resolve()}")
    return 0
