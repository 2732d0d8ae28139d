"""Sampled-data vs continuous-time, the continuous integrator vs scipy, CLI and error paths."""
import json
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from dataclasses import replace

from enuvo_gen.cli import main
from enuvo_gen.sim.cli import CONVERGENCE_KEYS
from enuvo_gen.sim.continuous import regularised_rhs, uses_switching
from enuvo_gen.sim.controllers import controller, joint_rhs
from enuvo_gen.sim.convergence import REL_TOL, VERDICT, checked_batch, compare
from enuvo_gen.sim.errors import SimulationError
from enuvo_gen.sim.loader import load_model
from enuvo_gen.sim.metrics import METRIC_KEYS, recovered, settling_time
from enuvo_gen.sim.scenarios import initial_state
from enuvo_gen.sim.simulate import SimOptions, Simulator


@pytest.mark.parametrize("name", ["bs_sf_nowheel", "lq_est"])
def test_sampled_approaches_continuous_as_rate_rises(runtime_model, name):
    spec = controller(runtime_model, name)
    x0 = initial_state(5.0)
    cont = Simulator(runtime_model, SimOptions(continuous=True)).run(spec, x0, 1.0)
    errs = []
    for rate in (1000.0, 4000.0, 16000.0):
        run = Simulator(runtime_model, SimOptions(rate=rate)).run(spec, x0, 1.0)
        stride = int(rate / 1000)
        theta = run.x[::stride, 0]
        n = min(len(theta), len(cont.t))
        errs.append(np.max(np.abs(theta[:n] - cont.x[:n, 0])))
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 0.5 * errs[1]


def test_continuous_lsoda_matches_an_independent_reference(runtime_model):
    """The continuous-time closed loop (LSODA, default tolerances) vs DOP853 at 1e-11 on the smooth
    bs_sf_nowheel law, through the same emitted rhs but a different method (explicit, no Jacobian)."""
    spec = controller(runtime_model, "bs_sf_nowheel")
    x0 = np.array(initial_state(10.0))
    run = Simulator(runtime_model, SimOptions(continuous=True)).run(spec, x0, 0.5)
    assert run.extra["integrator"] == "lsoda" and not run.fell
    rhs, _ = joint_rhs(runtime_model, spec.mode)
    args = (list(spec.gains), list(spec.nominal), list(spec.nominal))
    w0 = np.concatenate([spec.initial_state(runtime_model, x0), x0])
    ref = solve_ivp(lambda t, w: np.asarray(rhs(w, *args)[0]).ravel(), (0, 0.5), w0, method="DOP853",
                    rtol=1e-11, atol=1e-13, t_eval=run.t)
    np.testing.assert_allclose(run.x, ref.y.T[:, 10:], atol=1e-5)


@pytest.mark.slow
def test_former_fixed_step_rk4_verdict_is_an_artefact_and_the_check_says_so(runtime_model):
    """The issue's observation, kept as a test of the checker: bs_sf from 60 deg by fixed-step RK4
    at 10 us "diverges" near 0.58 s, at 5 us it does not; the convergence check flags it."""
    sim = Simulator(runtime_model, SimOptions(continuous=True, integrator="rk4"))
    run, record = checked_batch(sim, controller(runtime_model, "bs_sf"), [initial_state(60.0)], 1.0)[0]
    assert run.fell and 0.5 < run.t_end < 0.7
    assert not record["comparisons"][0]["fell"]
    assert not record["converged"]


@pytest.mark.slow
def test_every_continuous_fig3_verdict_survives_tolerance_and_second_integrator(runtime_model):
    """LSODA at 1e-6, LSODA at 1e-8 and Radau agree on bs_sf from 5 and 60 deg: both recover."""
    sim = Simulator(runtime_model, SimOptions(continuous=True))
    for run, record in checked_batch(sim, controller(runtime_model, "bs_sf"), [initial_state(5.0), initial_state(60.0)],
                                     10.0):
        assert record["converged"], record
        assert [c["against"] for c in record["comparisons"]] == ["tol/100", "radau"]
        assert recovered(run)
        for c in record["comparisons"]:
            assert c["settling_rel_diff"] <= REL_TOL and c["max_abs_u_rel_diff"] <= REL_TOL


def test_sgn_regularisation_width_does_not_decide_the_verdict(runtime_model):
    """lq_est (sgn term active, sliding observer) in continuous time: widths w and w/10 give the
    same run to well within 1 %, and the regularised rhs equals the emitted law away from e = 0."""
    spec = controller(runtime_model, "lq_est")
    sim = Simulator(runtime_model, SimOptions(continuous=True))
    run, record = checked_batch(sim, spec, [initial_state(5.0)], 2.0)[0]
    narrow = next(c for c in record["comparisons"] if c["against"] == "sgn_width/10")
    assert narrow["sgn_width"] == pytest.approx(run.extra["sgn_width"] / 10)
    assert narrow["agree"] and narrow["max_abs_u_rel_diff"] < 1e-3
    rhs, _ = regularised_rhs(runtime_model, spec.mode)
    s = spec.initial_state(runtime_model, np.zeros(4))
    s[4], s[6] = 1e-3, 0.2                                  # e = 1e-3 rad >> w, epsilonhat = 0.2
    w = np.concatenate([s, np.zeros(4)])
    wdot, _ = rhs(w, list(spec.gains), list(spec.nominal), list(spec.nominal), 1e-6)
    _, sdot = spec.evaluate(runtime_model, s, [0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(np.asarray(wdot).ravel()[:10], sdot, rtol=0, atol=1e-12)
    wdot_in, _ = rhs(w, list(spec.gains), list(spec.nominal), list(spec.nominal), 1e-2)   # e < w: smoothed
    assert abs(float(wdot_in[4]) - sdot[4]) > 0.01


def test_state_feedback_law_has_no_switching_term(runtime_model):
    assert not uses_switching(runtime_model, "bs_sf")
    assert uses_switching(runtime_model, "bs_est") and uses_switching(runtime_model, "lq_est")


def test_sampled_verdicts_survive_a_halved_substep(runtime_model):
    """fig4 at 1 kHz: the plant substep halved (two RK4 steps per hold) changes nothing that counts."""
    sim = Simulator(runtime_model)
    for run, record in checked_batch(sim, controller(runtime_model, "bs_est"), [initial_state(5.0), initial_state(60.0)],
                                     10.0):
        assert record["converged"] and record["substep_s"] == pytest.approx(1e-3)
        assert record["comparisons"][0]["substep_s"] == pytest.approx(5e-4)


def test_compare_flags_a_changed_verdict_and_a_1_percent_difference(runtime_model):
    sim = Simulator(runtime_model)
    spec = controller(runtime_model, "bs_sf_nowheel")
    a = sim.run(spec, initial_state(5.0), 10.0)
    b = replace(a, u=a.u * 1.02)
    assert compare(a, a)["agree"]
    assert not compare(a, b)["agree"] and compare(a, b, VERDICT)["agree"]
    fallen = sim.run(controller(runtime_model, "bs_est"), initial_state(5.0), 10.0)
    assert not compare(a, fallen, VERDICT)["agree"]
    # a sampled fall one sample later is the same fall (the grid), two samples later is not
    for shift, agree in ((1, True), (2, False)):
        later = replace(fallen, t=fallen.t + shift * 1e-3)
        assert compare(fallen, later, ("fall_time",))["agree"] is agree


def test_vm_backend_equals_compiled(runtime_model):
    spec = controller(runtime_model, "bs_est")
    a = Simulator(runtime_model, SimOptions(backend="vm")).run(spec, initial_state(5.0), 0.04)
    b = Simulator(runtime_model, SimOptions(backend="compiled")).run(spec, initial_state(5.0), 0.04)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-12)


def test_fall_ends_run_without_exception(runtime_model):
    run = Simulator(runtime_model).run(controller(runtime_model, "bs_est"), initial_state(60.0), 10.0)
    assert run.fell and run.reason in ("fell", "diverged") and run.t_end < 1.0
    assert np.all(np.isfinite(run.x))


def test_settling_time():
    t = np.linspace(0, 1, 11)
    th = np.radians([5, 4, 3, 2, 1, 0.4, 0.3, 0.6, 0.2, 0.1, 0.0])
    assert settling_time(t, th) == pytest.approx(0.7 + 0.1 * (0.6 - 0.5) / (0.6 - 0.2))   # last entry, interpolated
    assert settling_time(t, np.radians(np.full(11, 1.0))) is None


@pytest.mark.parametrize("kwargs, match", [({"rate": 0.0}, "rate"), ({"u_max": -1.0}, "u_max"),
                                           ({"backend": "gpu"}, "backend"), ({"integrator": "euler"}, "integrator"),
                                           ({"rtol": 0.0}, "rtol"), ({"sgn_width": -1.0}, "sgn_width")])
def test_bad_options_raise(kwargs, match):
    with pytest.raises(SimulationError, match=match):
        SimOptions(**kwargs)


def test_bad_duration_raises(runtime_model):
    with pytest.raises(SimulationError, match="duration"):
        Simulator(runtime_model).run(controller(runtime_model, "lq_est"), initial_state(5.0), -1.0)


def test_missing_model_dir_raises(tmp_path):
    with pytest.raises(SimulationError, match="missing"):
        load_model(tmp_path)


def test_cli_simulate_json(capsys):
    assert main(["simulate", "fig5", "--duration", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scenario"] == "fig5" and len(out["runs"]) == 2
    assert set(out["runs"][0]) == set(METRIC_KEYS) | set(CONVERGENCE_KEYS)
    assert all(r["converged"] for r in out["runs"])
    assert out["runs"][0]["integrator"] == "rk4-zoh" and out["runs"][0]["substep_s"] == pytest.approx(1e-3)


def test_cli_simulate_continuous_json_carries_tolerances(capsys):
    assert main(["simulate", "fig3", "--continuous", "--duration", "0.5", "--rtol", "1e-7", "--atol", "1e-10",
                 "--json"]) == 0
    run = json.loads(capsys.readouterr().out)["runs"][0]
    assert (run["integrator"], run["rtol"], run["atol"]) == ("lsoda", 1e-7, 1e-10)
    against = {c["against"]: c for c in run["convergence"]}
    assert against["tol/100"]["rtol"] == pytest.approx(1e-9) and against["radau"]["integrator"] == "radau"
    assert isinstance(run["converged"], bool)


@pytest.mark.parametrize("extra, message", [(["--rtol", "0"], "argument --rtol: must be a"),
                                            (["--atol", "1e-9"], "--atol applies to continuous-time runs")])
def test_cli_bad_tolerance_exit_2(capsys, extra, message):
    assert main(["simulate", "fig3", *extra] + (["--continuous"] if "0" in extra else [])) == 2
    assert message in capsys.readouterr().err


@pytest.mark.slow
def test_cli_simulate_plot_and_table(tmp_path, capsys):
    png = tmp_path / "fig3.png"
    assert main(["simulate", "fig3", "--duration", "0.5", "--plot", str(png)]) == 0
    assert png.stat().st_size > 10_000
    assert "bs_sf" in capsys.readouterr().out


def test_plots_draw_a_fall_where_it_happened(runtime_model):
    """Issue 18: the plot's last point of a sampled fall is |theta| = 90 deg between the last two samples (not
    the sample before it, which made a fall from 60 deg look like a recovery at 28 deg), and the legend says
    what the controller did, not whether the numbers converged."""
    from enuvo_gen.sim.plots import _times, _to_fall, outcome

    sim = Simulator(runtime_model)
    fell = sim.run(controller(runtime_model, "bs_sf"), initial_state(60.0), 0.05)
    assert fell.fell and fell.reason == "fell"
    theta = np.degrees(fell.plant("theta"))
    drawn, t = _to_fall(fell, theta), _times(fell)
    assert len(drawn) == len(theta) and abs(drawn[-1]) == pytest.approx(90.0)
    assert np.sign(drawn[-1]) == np.sign(theta[-1]) and fell.t[-2] <= t[-1] <= fell.t[-1]
    assert np.array_equal(drawn[:-1], theta[:-1])
    assert outcome(fell).startswith("fell (|theta| = 90 deg) at t = ")
    up = sim.run(controller(runtime_model, "lq_est"), initial_state(5.0), 3.0)
    assert not up.fell and np.array_equal(_to_fall(up, up.plant("theta")), up.plant("theta"))
    assert outcome(up).startswith("up, not balanced")


def test_cli_unknown_scenario_exit_2(capsys):
    assert main(["simulate", "fig9"]) == 2
    assert "unknown scenario" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_sweep_json(capsys, tmp_path):
    assert main(["sweep", "--samples", "3", "--json", "--plot", str(tmp_path / "s.png")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["roa"]["bs_sf_nowheel"]["largest_deg"] >= 40
    assert out["roa"]["bs_sf"]["largest_deg"] == 0
    assert out["robustness"]["samples"] == 3


def test_every_simulate_json_key_is_documented():
    from pathlib import Path

    doc = (Path(__file__).resolve().parent.parent / "docs" / "simulation.md").read_text()
    for key in list(METRIC_KEYS) + list(CONVERGENCE_KEYS) + ["settling_rel_diff", "max_abs_u_rel_diff",
                                                             "fall_time_rel_diff", "below_verdict_converged",
                                                             "recovers_above", "spectral_radius"]:
        assert f"`{key}`" in doc, key
