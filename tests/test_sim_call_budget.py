"""A command's continuous-time integrations share one call budget (issue 31 item 4: every range edge answers in
bounded time). The budget is counted in right-hand-side calls, so what it stops is deterministic."""
import pytest

from enuvo_gen.cli import main
from enuvo_gen.sim import cli as sim_cli
from enuvo_gen.sim.continuous import CALL_COST, COMMAND_CALL_BUDGET, CallBudget
from enuvo_gen.sim.controllers import controller
from enuvo_gen.sim.convergence import checked_batch
from enuvo_gen.sim.errors import SimulationError
from enuvo_gen.sim.scenarios import initial_state
from enuvo_gen.sim.simulate import SimOptions, Simulator


def test_a_budget_gives_what_it_has_and_refuses_more():
    budget = CallBudget(5)
    assert budget.spend(3) and budget.left == 2
    assert not budget.spend(3) and budget.left == 2      # a refused spend takes nothing
    assert budget.spend(2) and budget.left == 0
    with pytest.raises(SimulationError, match="at least 1"):
        CallBudget(0)


@pytest.mark.slow
def test_a_spent_budget_stops_the_run_and_its_refinements_and_nothing_is_a_verdict(runtime_model):
    """lq_est from 5 deg for 2 s needs thousands of calls: with 3000 for the run and its three refinements, the
    run (or a refinement) stops, failed, and the record says why and is not converged; with no budget the same
    call converges. The refinements spend the same budget (with_options shares it)."""
    spec = controller(runtime_model, "lq_est")
    free = checked_batch(Simulator(runtime_model, SimOptions(continuous=True)), spec, [initial_state(5.0)], 2.0)[0]
    assert free[1]["converged"]
    calls = free[0].extra["nfev"]
    assert calls < 3000 < calls + sum(1 for _ in free[1]["comparisons"]) * calls   # the run fits, all do not
    budget = CallBudget(3000)
    sim = Simulator(runtime_model, SimOptions(continuous=True), budget)
    assert sim.with_options(SimOptions(continuous=True, integrator="radau")).budget is budget
    run, record = checked_batch(sim, spec, [initial_state(5.0)], 2.0)[0]
    assert not record["converged"]
    stopped = [c for c in record["comparisons"] if "stopped" in c]
    assert stopped and all("budget of 3000" in c["stopped"] for c in stopped)
    assert not run.fell and run.extra["nfev"] == calls            # the run itself was not cut
    assert budget.left < max(CALL_COST.values())


@pytest.mark.slow
def test_the_simulate_command_shares_one_budget_and_the_paper_runs_spend_a_fraction(runtime_model):
    """The simulate command's simulator holds COMMAND_CALL_BUDGET; fig5 in continuous time at the default
    tolerances (the most expensive paper scenario measured) spends under a quarter of it, so the budget never
    decides a default run."""
    sc, sim, batches, duration = sim_cli._scenario_batches(runtime_model, "fig5", SimOptions(continuous=True),
                                                           None, None)
    assert isinstance(sim.budget, CallBudget) and sim.budget.total == COMMAND_CALL_BUDGET
    for spec, x0s in batches:
        for _, record in checked_batch(sim, spec, x0s, duration):
            assert record["converged"], record
    assert COMMAND_CALL_BUDGET - sim.budget.left < COMMAND_CALL_BUDGET / 4


def test_the_table_names_a_spent_budget(runtime_model, monkeypatch, capsys):
    """A budget too small for the refinements: the table says the runs did not converge and why, in one line."""
    monkeypatch.setattr(sim_cli, "COMMAND_CALL_BUDGET", 3000)
    assert main(["simulate", "fig5", "--continuous", "--duration", "2"]) == 0
    out = capsys.readouterr().out
    assert "An integration stopped: the budget of 3000 right-hand-side calls" in out
    assert "loosen --rtol, --atol or --sgn-width" in out
