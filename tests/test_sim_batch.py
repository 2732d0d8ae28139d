"""sim/batch.py: the batched C loop gives the numbers of the full runs (Simulator.sampled_batch + metrics)."""
import math

import numpy as np
import pytest

from enuvo_gen.sim.batch import BatchRunner, RunSummary, summary_of
from enuvo_gen.io.compile import find_compiler
from enuvo_gen.sim.controllers import CONTROLLER_NAMES, controller
from enuvo_gen.sim.convergence import VERDICT, checked_batch
from enuvo_gen.sim.errors import SimulationError
from enuvo_gen.sim.metrics import recovered
from enuvo_gen.sim.rates import lowest_rate
from enuvo_gen.sim.scenarios import initial_state
from enuvo_gen.sim.simulate import SimOptions, Simulator

pytestmark = pytest.mark.skipif(find_compiler() is None, reason="the batch driver needs a C compiler")

#: Agreement asked of the batched numbers: the same step function, compiled alike, so in practice equal.
REL = 1e-12


def _same(a: RunSummary, b: RunSummary) -> None:
    assert (a.fell, a.reason, a.recovered, a.controller) == (b.fell, b.reason, b.recovered, b.controller)
    for x, y in ((a.t_end, b.t_end), (a.settling_time_s, b.settling_time_s), (a.max_abs_u_A, b.max_abs_u_A),
                 (a.theta0, b.theta0), (a.rate, b.rate)):
        if x is None or y is None:
            assert x is None and y is None
        elif math.isnan(x) or math.isnan(y):
            assert math.isnan(x) and math.isnan(y)
        else:
            assert x == pytest.approx(y, rel=REL, abs=1e-15)
    assert a.extra == b.extra


def _starts() -> list:
    # recovers, falls late, falls at once; 95 deg is past the fall angle at sample 0
    return [initial_state(d) for d in (1.0, 5.0, 30.0, 60.0, 89.0, 95.0)]


# the first case pays the session's compiles for 1 substep (3 modes: the batch driver, the chunk)
@pytest.mark.parametrize("options", [SimOptions(), pytest.param(SimOptions(max_substep=5e-4), marks=pytest.mark.slow),
                                     pytest.param(SimOptions(rate=137.3), marks=pytest.mark.slow),   # compiles 6
                                     pytest.param(SimOptions(rate=20_000.0), marks=pytest.mark.slow),   # 60 000 steps
                                     SimOptions(u_max=2.0)],
                         ids=["1kHz", "1kHz-substep/2", "137Hz", "20kHz", "saturated"])
def test_batched_summaries_equal_the_full_runs(runtime_model, options):
    sim = Simulator(runtime_model, options)
    runner = BatchRunner(sim)
    seen = set()
    for name in CONTROLLER_NAMES:
        spec = controller(runtime_model, name)
        batched = runner.summaries(spec, _starts(), 3.0)
        runs = sim.sampled_batch(spec, _starts(), 3.0)
        full = [summary_of(r) for r in runs]
        for a, b, run in zip(batched, full, runs):
            _same(a, b)
            assert a.recovered == recovered(run)          # the summary's verdict is metrics.recovered's
            seen.add((a.reason, a.recovered))
    assert ("none", True) in seen and ("fell", False) in seen


def test_a_diverging_run_is_cut_as_the_full_run_cuts_it(runtime_model):
    """A NaN plant parameter makes the state non-finite after the first hold: 'diverged', kept up to sample 0,
    max |u| of u[0] alone; a start beyond the fall angle ends at sample 0 with u[0]."""
    sim = Simulator(runtime_model)
    spec = controller(runtime_model, "bs_sf_nowheel")
    bad = np.array(spec.nominal, dtype=float)
    bad[0] = np.nan
    x0s = [initial_state(5.0), initial_state(5.0), initial_state(100.0)]
    plants = [bad, spec.nominal, spec.nominal]
    batched = BatchRunner(sim).summaries(spec, x0s, 1.0, plants)
    full = [summary_of(r) for r in sim.sampled_batch(spec, x0s, 1.0, plants)]
    for a, b in zip(batched, full):
        _same(a, b)
    assert batched[0].reason == "diverged" and batched[0].t_end == 0.0 and math.isfinite(batched[0].max_abs_u_A)
    assert batched[1].reason == "none"
    assert batched[2].reason == "fell" and batched[2].t_end == 0.0


def test_checked_records_equal_the_unbatched_check(runtime_model):
    """runner.checked gives convergence.checked_batch's verdicts, flags and relative differences."""
    sim = Simulator(runtime_model)
    spec = controller(runtime_model, "bs_sf_nowheel")
    x0s = [initial_state(d) for d in (5.0, 45.0, 55.0)]
    for (s, rec), (run, ref) in zip(BatchRunner(sim).checked(spec, x0s, 10.0, criterion=VERDICT),
                                    checked_batch(sim, spec, x0s, 10.0, criterion=VERDICT)):
        _same(s, summary_of(run))
        assert rec["converged"] == ref["converged"] and rec["criterion"] == ref["criterion"]
        for c, d in zip(rec["comparisons"], ref["comparisons"]):
            assert c["against"] == d["against"] and c["agree"] == d["agree"]
            for key in ("settling_rel_diff", "max_abs_u_rel_diff", "substep_s"):
                assert (c[key] is None) == (d[key] is None)
                if c[key] is not None:
                    assert c[key] == pytest.approx(d[key], rel=1e-9, abs=1e-15)


#: bs_sf_nowheel from 60 deg recovers from about 1.27 kHz on: a bracket above 1 kHz needs the steps of 1 and 2
#: RK4 substeps only (compiled once per test session, the cache being the session's).
BRACKET_60 = (1000.0, 3000.0)


def test_a_run_already_done_is_not_run_again(runtime_model):
    """The bisection's runs answer the checks: after lowest_rate, the found rate and the one below it are
    memoised (asking again runs nothing), and the bisection's own runs there were not repeated by the checks."""
    sim = Simulator(runtime_model)
    spec = controller(runtime_model, "bs_sf_nowheel")
    runner = BatchRunner(sim)
    r = lowest_rate(sim, spec, 60.0, bracket=BRACKET_60, runner=runner)
    assert r["status"] == "found" and len(r["recovers_above"]) == 1
    done = runner.runs_done
    runner.summaries(spec, [initial_state(60.0)], 10.0, rate=r["rate_hz"])
    runner.summaries(spec, [initial_state(60.0)], 10.0, rate=r["below_hz"])
    assert runner.runs_done == done
    # distinct runs: bracket top (recovers) and bottom (does not): unchecked, their verdicts are not published
    # (2); the bisection's mids, the check of the found and the one below at half the substep (2), the
    # re-checks above; the found and below are mids themselves
    mids = math.ceil(math.log(math.log(BRACKET_60[1] / BRACKET_60[0]) / math.log(1.01), 2))
    assert done == 2 + mids + 2 + len(r["recovers_above"])


def test_batched_runs_through_the_vm_agree_with_the_compiled_ones(runtime_model):
    """Without a compiler the runner reduces CasADi-VM runs: the same verdicts, numbers within 1e-6."""
    spec = controller(runtime_model, "bs_sf_nowheel")
    x0s = [initial_state(d) for d in (5.0, 60.0)]
    vm = BatchRunner(Simulator(runtime_model, SimOptions(backend="vm"))).summaries(spec, x0s, 2.0)
    cc = BatchRunner(Simulator(runtime_model)).summaries(spec, x0s, 2.0)
    for a, b in zip(vm, cc):
        assert (a.fell, a.reason, a.recovered) == (b.fell, b.reason, b.recovered)
        assert a.t_end == b.t_end and a.max_abs_u_A == pytest.approx(b.max_abs_u_A, rel=1e-6)


def test_threads_do_not_change_a_result(runtime_model):
    """The runs dealt to 3 threads, and tasks mapped over threads, give what one thread gives, in order."""
    sim = Simulator(runtime_model)
    spec = controller(runtime_model, "bs_sf_nowheel")
    x0s = [initial_state(d) for d in range(1, 90, 4)]
    one = BatchRunner(sim, jobs=1).summaries(spec, x0s, 2.0)
    three = BatchRunner(sim, jobs=3)
    assert three.summaries(spec, x0s, 2.0) == one
    assert three.map(lambda d: three.summaries(spec, [initial_state(d)], 2.0)[0],
                     list(range(1, 90, 4))) == one


def test_jobs_out_of_range_is_refused(runtime_model):
    with pytest.raises(SimulationError, match="jobs must be a whole number from 1 to 256"):
        BatchRunner(Simulator(runtime_model), jobs=0)


def test_an_error_in_one_task_stops_the_others(runtime_model):
    runner = BatchRunner(Simulator(runtime_model), jobs=2)
    spec = controller(runtime_model, "bs_sf_nowheel")

    def task(k):
        if k == 0:
            raise ValueError("boom")
        return runner.summaries(spec, [initial_state(float(k))], 1.0)[0]

    with pytest.raises(ValueError, match="boom"):
        runner.map(task, list(range(8)))
    with pytest.raises(SimulationError, match="stopped"):
        runner.summaries(spec, [initial_state(33.0)], 1.0)


def test_lowest_rate_batched_equals_unbatched(runtime_model):
    """The whole search (bisection, checks, re-checks above) gives the same dict through the C loop as through
    full runs of Simulator.sampled_batch: the same rates, verdicts and numbers (exactly: the same step)."""
    sim = Simulator(runtime_model)
    spec = controller(runtime_model, "bs_sf_nowheel")
    ours = lowest_rate(sim, spec, 60.0, bracket=BRACKET_60, runner=BatchRunner(sim))
    reference = lowest_rate(sim, spec, 60.0, bracket=BRACKET_60, runner=BatchRunner(sim, batched=False))
    assert ours["status"] == "found" and ours == reference
