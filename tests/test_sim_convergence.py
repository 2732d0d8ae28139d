"""Sampled-data vs continuous-time, the continuous integrator vs scipy, CLI and error paths."""
import json
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from enuvo_gen.cli import main
from enuvo_gen.sim.controllers import controller, joint_rhs
from enuvo_gen.sim.errors import SimulationError
from enuvo_gen.sim.loader import load_model
from enuvo_gen.sim.metrics import METRIC_KEYS, settling_time
from enuvo_gen.sim.scenarios import initial_state
from enuvo_gen.sim.simulate import SimOptions, Simulator


@pytest.fixture(scope="module")
def model():
    return load_model()


@pytest.mark.parametrize("name", ["bs_sf_nowheel", "lq_est"])
def test_sampled_approaches_continuous_as_rate_rises(model, name):
    spec = controller(model, name)
    x0 = initial_state(5.0)
    cont = Simulator(model, SimOptions(continuous=True)).run(spec, x0, 1.0)
    errs = []
    for rate in (1000.0, 4000.0, 16000.0):
        run = Simulator(model, SimOptions(rate=rate)).run(spec, x0, 1.0)
        stride = int(rate / 1000)
        theta = run.x[::stride, 0]
        n = min(len(theta), len(cont.t))
        errs.append(np.max(np.abs(theta[:n] - cont.x[:n, 0])))
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 0.5 * errs[1]


def test_continuous_rk4_matches_solve_ivp(model):
    """The fixed-step continuous-time closed loop vs Radau at 1e-10 on the smooth bs_sf_nowheel law."""
    spec = controller(model, "bs_sf_nowheel")
    x0 = np.array(initial_state(10.0))
    run = Simulator(model, SimOptions(continuous=True)).run(spec, x0, 0.5)
    rhs, jac = joint_rhs(model, spec.mode)
    args = (list(spec.gains), list(spec.nominal), list(spec.nominal))
    w0 = np.concatenate([spec.initial_state(model, x0), x0])
    ref = solve_ivp(lambda t, w: np.asarray(rhs(w, *args)[0]).ravel(), (0, 0.5), w0, method="Radau",
                    jac=lambda t, w: np.asarray(jac(w, *args)), rtol=1e-10, atol=1e-12, t_eval=run.t)
    np.testing.assert_allclose(run.x, ref.y.T[:, 10:], atol=1e-7)


def test_vm_backend_equals_compiled(model):
    spec = controller(model, "bs_est")
    a = Simulator(model, SimOptions(backend="vm")).run(spec, initial_state(5.0), 0.04)
    b = Simulator(model, SimOptions(backend="compiled")).run(spec, initial_state(5.0), 0.04)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-12)


def test_fall_ends_run_without_exception(model):
    run = Simulator(model).run(controller(model, "bs_est"), initial_state(60.0), 10.0)
    assert run.fell and run.reason in ("fell", "diverged") and run.t_end < 1.0
    assert np.all(np.isfinite(run.x))


def test_settling_time():
    t = np.linspace(0, 1, 11)
    th = np.radians([5, 4, 3, 2, 1, 0.4, 0.3, 0.6, 0.2, 0.1, 0.0])
    assert settling_time(t, th) == pytest.approx(0.8)
    assert settling_time(t, np.radians(np.full(11, 1.0))) is None


@pytest.mark.parametrize("kwargs, match", [({"rate": 0.0}, "rate"), ({"u_max": -1.0}, "u_max"),
                                           ({"backend": "gpu"}, "backend")])
def test_bad_options_raise(kwargs, match):
    with pytest.raises(SimulationError, match=match):
        SimOptions(**kwargs)


def test_bad_duration_raises(model):
    with pytest.raises(SimulationError, match="duration"):
        Simulator(model).run(controller(model, "lq_est"), initial_state(5.0), -1.0)


def test_missing_model_dir_raises(tmp_path):
    with pytest.raises(SimulationError, match="missing"):
        load_model(tmp_path)


def test_cli_simulate_json(capsys):
    assert main(["simulate", "fig5", "--duration", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scenario"] == "fig5" and len(out["runs"]) == 2
    assert set(out["runs"][0]) == set(METRIC_KEYS)


def test_cli_simulate_plot_and_table(tmp_path, capsys):
    png = tmp_path / "fig3.png"
    assert main(["simulate", "fig3", "--duration", "0.5", "--plot", str(png)]) == 0
    assert png.stat().st_size > 10_000
    assert "bs_sf" in capsys.readouterr().out


def test_cli_unknown_scenario_exit_2(capsys):
    assert main(["simulate", "fig9"]) == 2
    assert "unknown scenario" in capsys.readouterr().err


def test_cli_sweep_json(capsys, tmp_path):
    assert main(["sweep", "--samples", "3", "--json", "--plot", str(tmp_path / "s.png")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["roa"]["bs_sf_nowheel"]["largest_deg"] >= 40
    assert out["roa"]["bs_sf"]["largest_deg"] == 0
    assert out["robustness"]["samples"] == 3
