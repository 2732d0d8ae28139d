"""export-c's hardware gate of the paper-structure modes (export/gate.py): lq_est/bs_est/bs_sf under the 10-minute
conditions of the declared hardware, in the exported C and precision at the export's rate (issue 15)."""
import json
import math

import pytest

from enuvo_gen.cli import main
from enuvo_gen.design.lqg import gate_conditions
from enuvo_gen.export import gate as export_gate
from enuvo_gen.export.config import EXPORT_MARKER, ExportConfig
from enuvo_gen.export.gate import hardware_gate, harness_context, render_harness
from enuvo_gen.export.pipeline import export_c, export_context
from enuvo_gen.params import load_parameters

from hardware_files import ideal_robot

BASE = gate_conditions()[0].name      # "declared hardware (noise, encoder, bias +, delay, clamp)"


@pytest.mark.slow
@pytest.mark.needs_cc
def test_designed_lq_est_under_the_declared_noise_is_refused_in_one_line_and_nothing_written(tmp_path, capsys):
    """The designed lq_est passes the nominal 10 s gate but its differentiator drifts under the declared
    hardware: exit 3, one line naming the base condition and the reason, nothing written. (Fails if the
    hardware conditions are dropped from the lq_est gate: the nominal gate alone exports it.)"""
    out = tmp_path / "pkg"
    assert main(["export-c", "--out", str(out), "--mode", "lq_est", "--precision", "double"]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    for needle in (f"'{BASE}'", "drifts (|theta|", "tilt noise 0.2 deg", "eps_hat integrates the noise",
                   "export the default lqg", "--allow-unstable"):
        assert needle in err, needle
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == []


@pytest.mark.slow
@pytest.mark.needs_cc
def test_allow_unstable_exports_it_and_says_so_with_the_whole_table(tmp_path, capsys):
    """The export the test above refuses, written with --allow-unstable (the same program: its rows are served)."""
    out = export_c(tmp_path / "pkg", precision="double", mode="lq_est", allow_unstable=True)
    err = capsys.readouterr().err
    assert "warning: --allow-unstable" in err and "not proved under the declared hardware" in err and BASE in err
    marker = json.loads((out / EXPORT_MARKER).read_text())
    assert marker["gate_passed"] is False and marker["allow_unstable"] is True
    readme = (out / "README.md").read_text()
    assert "WARNING: not proved under the declared hardware" in readme
    assert f"| {BASE} | drifting" in readme
    for c in gate_conditions():                 # --allow-unstable runs the whole table
        assert f"| {c.name} | " in readme, c.name
    assert not (out / export_gate.HARNESS_FILE).exists()      # the harness is the gate's, not the export's


@pytest.mark.slow
@pytest.mark.needs_cc
def test_ideal_hardware_lets_the_designed_lq_est_through_with_every_condition_balanced(tmp_path, capsys):
    robot = ideal_robot(tmp_path)
    out = export_c(tmp_path / "pkg", params_path=str(robot), precision="double", mode="lq_est")
    assert "warning" not in capsys.readouterr().err
    marker = json.loads((out / EXPORT_MARKER).read_text())
    assert marker["gate_passed"] is True and marker["mode"] == "lq_est"
    readme = (out / "README.md").read_text()
    assert "And under the declared hardware" in readme
    for c in gate_conditions():
        assert f"| {c.name} | balanced | yes |" in readme, c.name


def test_the_gate_runs_every_condition_of_the_declared_hardware_at_the_exports_rate(tmp_path, monkeypatch):
    """hardware_gate runs design.lqg.gate_conditions() (the base case first and alone), with the parameter
    file's [hardware] at the export's rate; a failing base case stops it (one 10-minute run to refuse)."""
    from enuvo_gen.export.gate import GateRow

    calls = []

    def fake(folder, context, hw, p, rate, conditions):
        calls.append((hw, rate, [c.name for c in conditions]))
        return [GateRow(c.name, "balanced", True, 0.1, 0.1, 0.0, 0.5, 0.1) for c in conditions]

    monkeypatch.setattr(export_gate, "run_harness", fake)
    monkeypatch.setattr(export_gate.shutil, "which", lambda name: "/usr/bin/cc")
    config = ExportConfig(precision="float", rate=500.0, mode="bs_sf", gains="file")
    g = hardware_gate(tmp_path, export_context(config), config)
    assert g.passed and g.failure == ""
    assert calls[0][2] == [BASE] and calls[0][2] + calls[1][2] == [c.name for c in gate_conditions()]
    declared = load_parameters().hardware
    assert calls[0][1] == 500.0 and calls[0][0] == declared.override(rate=500.0)

    def drifting(folder, context, hw, p, rate, conditions):
        calls.append(len(conditions))
        return [GateRow(c.name, "drifting (|theta| 3 deg > 1 deg)", True, 3.0, 1.0, 0.0, 1.0, 0.5) for c in conditions]

    calls.clear()
    monkeypatch.setattr(export_gate, "run_harness", drifting)
    g = hardware_gate(tmp_path, export_context(config), config)
    assert calls == [1] and not g.passed
    assert g.refusal.startswith("not exported: mode bs_sf at 500 Hz (float, gains file) drifts (|theta| 3 deg")
    assert "eps_hat" not in g.refusal            # bs_sf has no differentiator
    assert g.refusal.count("\n") == 0


def test_no_compiler_means_not_proved(tmp_path, monkeypatch):
    monkeypatch.setattr(export_gate.shutil, "which", lambda name: None)
    config = ExportConfig(precision="double", mode="lq_est")
    g = hardware_gate(tmp_path, export_context(config), config)
    assert not g.passed and g.rows == () and "no C compiler" in g.refusal and "--allow-unstable" in g.refusal


@pytest.mark.parametrize("precision, rate", [("float", 500.0), ("double", 1000.0), ("double", 250.0)])
def test_harness_is_rendered_in_the_exports_precision_rate_and_declared_hardware(precision, rate):
    config = ExportConfig(precision=precision, rate=rate, mode="lq_est")
    hw = load_parameters().hardware.override(rate=rate)
    p = load_parameters().plant_vector()
    text = render_harness(export_context(config), hw, p)
    assert f"typedef {precision} example_real_t;" in text
    ctx = harness_context(export_context(config), hw, p)["ctx"]
    assert f"const example_real_t dt = {ctx.controller.dt};" in text and ctx.controller.dt_text == repr(1.0 / rate)
    assert f"* {rate!r}" in text                                   # steps = duration x rate
    assert repr(math.radians(hw.tilt_noise)) in text and ctx.harness.delay == hw.delay == 1
    assert "applied = delay_line[1 - 1];" in text                 # one sample of delay, declared
    assert f"u > {ctx.harness.u_limit} ?" in text                   # the driver's clamp
    assert "y_theta_d = (example_real_t)((double)x[1] + b_gyro" in text    # the declared gyro feeds bs_sf's rate
