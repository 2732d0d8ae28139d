"""export-c --cautious end to end (slow): a box whose every corner holds is exported with its corners' table; the
corners' gate fails a law that is not robust (broken on purpose); the stated default box at the declared 1 A."""
import json
import tomllib

import pytest

from enuvo_gen.cli import main
from enuvo_gen.design.box import DEFAULT_BOX, parse_box
from enuvo_gen.design.cautious import corner_verdicts
from enuvo_gen.design.lqg import design_lqg
from enuvo_gen.params import load_parameters
from enuvo_gen.sim.loader import load_model

pytestmark = [pytest.mark.slow, pytest.mark.needs_cc]

#: A small box (8 corners) whose gate runs in about a minute.
SMALL = ["J_t=1:1", "J_m=1:1", "J_p=0.8:1.2", "c=0.5:2", "a=0.8:1.2"]


def test_a_cautious_export_proves_every_corner_and_says_what_it_gives_up(tmp_path, capsys):
    out = tmp_path / "fw"
    assert main(["export-c", "--cautious", *[w for item in SMALL for w in ("--box", item)], "--out", str(out)]) == 0
    readme = (out / "README.md").read_text()
    assert "**And over the declared uncertainty box**" in readme and "J_p x0.8-x1.2, c x0.5-x2, a x0.8-x1.2" in readme
    rows = [ln for ln in readme.splitlines() if ln.startswith("| J_p x")]
    assert len(rows) == 8 and all("| 5/5 balanced | yes |" in ln for ln in rows), rows
    assert "**What it gives up**" in readme and "| region at the limit from rest [deg] |" in readme
    assert "WARNING" not in readme
    design = tomllib.loads((out / "design.toml").read_text())["design"]
    assert design["cautious_box"] == parse_box(SMALL).as_list() and design["cautious_corners"] == 8
    marker = json.loads((out / "enuvo_export.json").read_text())
    assert marker["cautious"] is True and "--cautious --box J_t=1:1" in marker["regenerate"]


def test_the_corners_gate_fails_a_law_designed_for_the_file_alone():
    """Broken on purpose: the default lqg law (not designed for the box) under the corners' gate of the stated box
    fails at a corner, and the gate stops there."""
    params = load_parameters()
    model = load_model()
    p = params.plant_vector()
    law = design_lqg(model, p, params.hardware, bound=False).law
    results = corner_verdicts(model, law, params.hardware, p, DEFAULT_BOX)
    assert not all(r.passed for r in results)
    assert all(r.passed for r in results[:-5])          # it stopped after the first failing corner


def test_the_stated_default_box_is_refused_at_the_declared_1_a(tmp_path, capsys):
    """Measured, not tuned (docs/design.md): at +-1 A a push of 1 rad/s falls at the box's weak-motor, heavy
    corners; the export says so in one line naming the corner and the condition, and writes nothing."""
    out = tmp_path / "fw"
    assert main(["export-c", "--cautious", "--out", str(out)]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "not exported: mode lqg --cautious at 1000 Hz (float) fails at the corner 'J_p x" in err[0]
    assert "a x0.5' of the box" in err[0] and "push theta'(0)" in err[0] and ": fell" in err[0]
    assert not out.exists()
