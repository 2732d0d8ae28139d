"""export-c --certify N (issue 29 item 3): certify runs on what the export's gate ran, and the README says how many
of N sampled robots held. Without the option every export is byte-identical (the golden tests)."""
import json

import pytest

from enuvo_gen import export_cmd
from enuvo_gen.certify.command import CertifyRequest, certify, prepare
from enuvo_gen.certify.export_line import SAMPLES, certifier
from enuvo_gen.cli import EXPORT_CERTIFY_SAMPLES, main
from enuvo_gen.export.config import EXPORT_MARKER
from enuvo_gen.export.context import CertifiedPart
from enuvo_gen.export.modes import ExportRequest
from enuvo_gen.export.pipeline import export

SHORT_S = 20.0      # certify's test length: the base robot balances within it (tests/test_certify.py)


def _request(**kw):
    base = dict(params_path=None, precision="float", rate=None, mode="lqg", saturation=None, gains="design",
                allow_unstable=False, driver=None)
    return ExportRequest(**{**base, **kw})


def test_the_note_says_when_certify_runs_another_export_than_this_one():
    """The README's certify command reproduces this export only when its settings are certify's default export's
    (float lqg of the file's [hardware]); double, --integral, --cautious, --coulomb, another rate or current limit
    are another program, and the paragraph says so."""
    from dataclasses import replace

    from enuvo_gen.certify.export_line import _certify_default
    from enuvo_gen.export.modes import MODES
    from enuvo_gen.export.pipeline import Gated
    from enuvo_gen.params import load_parameters

    params = load_parameters()
    config = MODES["lqg"].config(_request(), params)
    gated = Gated(MODES["lqg"], config, params, None, None, {})
    assert _certify_default(gated, None)
    assert _certify_default(replace(gated, config=replace(config, allow_unstable=True)), None)
    for change in ({"precision": "double"}, {"integral": True}, {"cautious": True}, {"coulomb": 0.01},
                   {"rate": 500.0}, {"saturation": 2.0}):
        assert not _certify_default(replace(gated, config=replace(config, **change)), None), change


def test_the_cli_range_is_the_certifiers():
    assert EXPORT_CERTIFY_SAMPLES == SAMPLES


@pytest.mark.slow
@pytest.mark.needs_cc
def test_the_readme_says_what_the_certifier_found_and_the_marker_counts_it(tmp_path):
    """A certifier given to the pipeline is called once with what the gate ran, after it passed; its numbers are
    the README's paragraph and the marker's "certified"."""
    calls = []

    def fake(gated):
        calls.append(gated)
        return CertifiedPart(held="7", samples="9", percent="77.8", lower_percent="40.0",
                             spreads=("m: factor uniform on [0.9, 1.1] (test)",), worst="The worst samples: 3.",
                             command="enuvo-gen certify --samples 9 --seed 1", command_note="")

    out = export(tmp_path / "x", _request(), None, fake)
    assert len(calls) == 1 and "main.c" in calls[0].files
    readme = (out / "README.md").read_text()
    assert "7 of 9 sampled robots held every 10-minute condition" in readme and "lower bound 40.0 %" in readme
    assert "- m: factor uniform on [0.9, 1.1] (test)" in readme
    assert json.loads((out / EXPORT_MARKER).read_text())["certified"] == {"held": 7, "samples": 9}
    plain = export(tmp_path / "y", _request(), None, None)
    assert "sampled robots held" not in (plain / "README.md").read_text()
    assert "certified" not in json.loads((plain / EXPORT_MARKER).read_text())


@pytest.mark.slow
@pytest.mark.needs_cc
def test_a_failed_gate_exported_anyway_is_not_certified(tmp_path):
    """--allow-unstable past a failed gate: the certifier is not run (a controller that fails the gate has no
    fraction to report)."""
    from hardware_files import robot_with_hardware

    robot = robot_with_hardware(tmp_path, tilt_noise="10.0")
    called = []
    export(tmp_path / "x", _request(params_path=str(robot), allow_unstable=True), None,
           lambda g: called.append(g))
    assert not called


@pytest.mark.slow
@pytest.mark.needs_cc
def test_the_certifier_gives_what_certify_gives_for_the_same_file(tmp_path):
    """Three robots, 20 s conditions: the export's paragraph counts what `enuvo-gen certify` of the same file
    finds, sample for sample (the same program, the same seeded draws)."""
    out = export(tmp_path / "x", _request(), None, certifier(3, 1, None, SHORT_S))
    readme = (out / "README.md").read_text()
    request = CertifyRequest(samples=3, workers=1, out=None, duration=SHORT_S)
    config, _ = prepare(request)
    summary = certify(request, config=config)[0]
    assert f"{summary.held} of 3 sampled robots held" in readme
    assert f"`enuvo-gen certify --samples 3 --seed 1 --duration {SHORT_S!r}`." in readme


@pytest.mark.slow
@pytest.mark.needs_cc
def test_export_c_certify_on_the_command_line(tmp_path, monkeypatch, capsys):
    """--certify 1 on one local worker: the paragraph with the gate's 10-minute conditions, progress on stderr."""
    monkeypatch.setattr(export_cmd, "local_cores", lambda: 1)
    assert main(["export-c", "--certify", "1", "--out", str(tmp_path / "x")]) == 0
    assert "certify: 1/1 samples" in capsys.readouterr().err
    readme = (tmp_path / "x" / "README.md").read_text()
    assert "of 1 sampled robots held every 10-minute condition" in readme
    assert "`enuvo-gen certify --samples 1 --seed 1`." in readme


@pytest.mark.parametrize("argv, match", [
    (["--certify", "0"], "--certify"), (["--certify", "1001"], "--certify"),
    (["--certify", "2", "--mode", "lq_est"], "--certify 2: certify runs the lqg export's gate program")])
def test_bad_certify_options_give_one_line_and_exit_2(argv, match, tmp_path, capsys):
    assert main(["export-c", *argv, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "x").exists()
