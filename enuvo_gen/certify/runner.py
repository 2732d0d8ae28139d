"""Run batches of sampled robots x gate conditions through the export's own compiled C, judged by the gate.

Each run is the export gate's (``export/gate.py``): the exported example built by :func:`gate.gate_program`
(with the host cc, from the compile memo when the same compiler built the same bytes before), each condition run
in full and its first CONVERGENCE_S seconds at 1x and 2x plant substeps (:func:`gate.condition_jobs`), judged by
:func:`gate.judged_row` (``design.verdict.settled``; a verdict counts only when the halved substep agrees). The
sample adds its plant factors, its noise seed and its bias fraction (``certify/sampling.py``). The program is
built once per process (a dask worker, or the command itself with one worker), not per batch.
"""
import atexit
import hashlib
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

from ..io.atomic import write_checked
from ..design.lqg import Condition, plant_substeps
from ..export.gate import GATE_PROGRAM, GateRow, condition_jobs, gate_program, judged_row, run_example
from .sampling import Sample, SamplingPlan, draw

__all__ = ["Program", "RunConfig", "SampleResult", "outcome_of", "OUTCOMES", "program_path", "run_sample",
           "run_batch", "BatchResult"]

#: What a run of a condition can give: held (balanced, converged), failed (fell or drifted, converged),
#: unconverged (the halved substep changes the verdict: the run proves nothing, and does not count as held).
OUTCOMES = ("held", "failed", "unconverged")


@dataclass(frozen=True)
class Program:
    """The export's gate program as sources: ((name, bytes), ...) of every rendered file and the names it is built
    from (``gate.gate_sources``)."""

    files: tuple
    sources: tuple

    @property
    def key(self) -> str:
        h = hashlib.sha256()
        for name, data in self.files:
            h.update(name.encode() + b"\0" + hashlib.sha256(data).digest())
        h.update("\0".join(self.sources).encode())
        return h.hexdigest()


@dataclass(frozen=True)
class RunConfig:
    """What every batch runs: the program, the control rate [Hz], the gate's conditions and the sampling plan."""

    program: Program
    rate: float
    conditions: tuple
    plan: SamplingPlan


@dataclass(frozen=True)
class SampleResult:
    """One sample: its plant factors (the plan's order) and its gate rows (the conditions' order)."""

    index: int
    factors: tuple
    rows: tuple

    @property
    def held(self) -> bool:
        return all(r.passed for r in self.rows)


@dataclass(frozen=True)
class BatchResult:
    """A batch's samples and the seconds of compute it took (in the worker)."""

    samples: tuple
    seconds: float


def outcome_of(row: GateRow) -> str:
    """One of :data:`OUTCOMES` for a gate row."""
    if not row.converged:
        return "unconverged"
    return "held" if row.passed else "failed"


_BUILT: dict[str, Path] = {}
_LOCK = threading.Lock()


def program_path(program: Program) -> Path:
    """The built program of ``program`` in this process: built (or taken from the compile memo) once, into a
    private temporary folder removed at exit."""
    with _LOCK:
        exe = _BUILT.get(program.key)
        if exe is not None and exe.is_file():
            return exe
        folder = Path(tempfile.mkdtemp(prefix="enuvo-certify-"))
        atexit.register(shutil.rmtree, folder, True)
        for name, data in program.files:
            write_checked(folder / name, data)
        exe = gate_program(folder, list(program.sources)).write(folder, GATE_PROGRAM)
        _BUILT[program.key] = exe
        return exe


def _sample_condition(c: Condition, sample: Sample, j: int) -> Condition:
    """Condition ``c`` with sample's bias fraction (the sign stays the condition's)."""
    return replace(c, bias_sign=c.bias_sign * sample.bias[j])


def run_sample(config: RunConfig, index: int) -> SampleResult:
    """Sample ``index`` under every condition of ``config`` (module doc)."""
    exe = program_path(config.program)
    sample = draw(config.plan, index)
    n = plant_substeps(config.rate)
    rows = []
    for j, c in enumerate(config.conditions):
        c = _sample_condition(c, sample, j)
        runs = [run_example(exe, exe.parent, job_c, substeps, duration, seed=sample.seeds[j],
                            plant_factors=sample.factors) for job_c, substeps, duration in condition_jobs(c, n)]
        rows.append(judged_row(config.conditions[j].name, runs))
    return SampleResult(index, sample.factors, tuple(rows))


def run_batch(config: RunConfig, indices: Sequence[int]) -> BatchResult:
    """The samples ``indices`` in order (a dask task, or the command's own loop with one worker)."""
    start = time.perf_counter()
    samples = tuple(run_sample(config, k) for k in indices)
    return BatchResult(samples, time.perf_counter() - start)
