"""The public API (enuvo_gen/api.py): docs/api.md runs as written, and its objects agree with independent builds."""
import re
from pathlib import Path

import numpy as np
import pytest

import enuvo_gen.api as eg
from enuvo_gen.hardware import Hardware
from enuvo_gen.errors import ParameterError, UsageError

DOC = Path(__file__).resolve().parent.parent / "docs" / "api.md"


@pytest.fixture(scope="module")
def robot():
    return eg.load()


@pytest.mark.slow
@pytest.mark.needs_cc
def test_docs_api_runs_as_written(tmp_path, monkeypatch):
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(encoding="utf-8"), flags=re.S)
    assert len(blocks) >= 3
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    for block in blocks:
        exec(compile(block, str(DOC), "exec"), scope)   # noqa: S102 - the project's own documentation
    assert (tmp_path / "firmware" / "enuvo_export.json").is_file()


def test_linearization_is_the_models_and_its_state_space_too(robot):
    control = pytest.importorskip("control")
    lin = eg.linearize(robot)
    A, B = robot.model.linearization(robot.plant_vector)
    assert np.array_equal(lin.A, A) and np.array_equal(lin.B, B)
    sys = lin.state_space()
    assert np.array_equal(sys.A, A) and np.array_equal(sys.B, B)
    # The ZOH pair against python-control's own c2d.
    Ad, Bd = lin.discretized(500.0)
    ref = control.c2d(sys, 1 / 500.0, method="zoh")
    assert np.allclose(Ad, ref.A, rtol=1e-9, atol=1e-12) and np.allclose(Bd, ref.B, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("rate", [0.0, -1.0, float("nan"), float("inf")])
def test_a_bad_rate_is_refused(robot, rate):
    with pytest.raises(UsageError, match="rate must be a finite positive number"):
        eg.linearize(robot).discretized(rate)


@pytest.mark.slow
def test_the_laws_state_space_closes_the_loop_the_design_reports(robot):
    """Without a delay, the sampled plant and the law's (A, B, C, D) connected by python-control's feedback (an
    interconnection written independently of DiscreteLaw.loop_matrix) have the loop's eigenvalues."""
    control = pytest.importorskip("control")
    hw = Hardware(delay=0)
    design = eg.design(robot, hardware=hw, bound=False)
    assert design.law.delay == 0
    lin = design.linearization
    names = design.law.measurements
    C = np.array([[1.0 if state == name else 0.0 for state in lin.states] for name in names])
    plant = control.c2d(control.ss(lin.A, lin.B, C, np.zeros((len(names), 1))), hw.dt, method="zoh")
    law = design.controller_state_space()
    loop = control.feedback(plant, law, sign=+1)           # u = +law(y): the law's sign convention
    ours = np.sort_complex(np.linalg.eigvals(design.closed_loop_matrix()))
    theirs = np.sort_complex(loop.poles())
    assert np.allclose(ours, theirs, atol=1e-9)
    assert max(abs(theirs)) < 1


def test_a_bad_parameter_file_names_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[plant]\nm = { value = -1, unit = "kg" }\n')
    with pytest.raises(ParameterError, match=r"bad.toml"):
        eg.load(bad)


def test_an_unknown_scenario_is_refused(robot):
    with pytest.raises(UsageError, match="fig3, fig4, fig5, fig6"):
        eg.simulate(robot, "fig9")
