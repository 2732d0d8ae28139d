"""export-c --cautious: the uncertainty box, its corners, the robust design's linear claim and bad input.

The box's parsing and corners are unit tests; the design's claim that its linear loop decays at every corner is
checked against the default lqg law, which does not (broken on purpose: the same check fails for it). The gate's
runs and the issue-32 robot are tests/test_cautious_export.py's and tests/test_cautious_robot.py's (slow).
"""
import math

import pytest

from enuvo_gen.cli import main
from enuvo_gen.design.box import DEFAULT_BOX, MAX_WIDENED, Corner, parse_box
from enuvo_gen.design.cautious import MIN_DECAY_PER_S, cautious_design, weakest_point, worst_decay
from enuvo_gen.design.lqg import design_lqg
from enuvo_gen.errors import UsageError
from enuvo_gen.export.config import ExportConfig, regenerate_command
from enuvo_gen.params import load_parameters
from enuvo_gen.sim.hardware_loop import HardwareLoop, Impairments
from enuvo_gen.sim.loader import load_model

PAPER = load_parameters()


def test_the_default_box_is_the_stated_one_and_has_32_corners():
    assert DEFAULT_BOX.widened == (("J_p", 0.5, 1.5), ("J_t", 0.5, 1.5), ("J_m", 0.5, 1.5), ("c", 0.2, 20.0),
                                   ("a", 0.5, 1.5))
    corners = DEFAULT_BOX.corners()
    assert len(corners) == 32 and len(set(corners)) == 32
    assert corners[0].label == "J_p x0.5, J_t x0.5, J_m x0.5, c x0.2, a x0.5"
    assert corners[-1].label == "J_p x1.5, J_t x1.5, J_m x1.5, c x20, a x1.5"


def test_a_box_item_replaces_its_key_and_one_to_one_takes_it_out():
    box = parse_box(["a=0.7:1.2", "J_t=1:1", "m=0.9:1.1"])
    assert box.widened == (("m", 0.9, 1.1), ("J_p", 0.5, 1.5), ("J_m", 0.5, 1.5), ("c", 0.2, 20.0), ("a", 0.7, 1.2))
    assert len(box.corners()) == 32
    assert parse_box(box.as_list(), DEFAULT_BOX) == parse_box(["a=0.7:1.2", "J_t=1:1", "m=0.9:1.1"])


def test_a_corner_scales_only_its_keys():
    names = ["m", "M", "J_p", "J_t", "J_m", "l", "r_t", "c", "i", "a", "g"]
    p = PAPER.plant_vector()
    q = Corner((("J_p", 1.5), ("c", 0.2))).plant(names, p)
    assert q[2] == pytest.approx(1.5 * p[2]) and q[7] == pytest.approx(0.2 * p[7])
    assert [a for j, a in enumerate(q) if j not in (2, 7)] == [a for j, a in enumerate(p) if j not in (2, 7)]
    weak = weakest_point(DEFAULT_BOX, names, p)
    assert weak[2:5] == pytest.approx([1.5 * v for v in p[2:5]]) and weak[9] == pytest.approx(0.5 * p[9])
    assert weak[7] == p[7]          # the friction is not an inertia: the file's


@pytest.mark.parametrize("item, message", [
    ("J_p", "expected NAME=LOW:HIGH"), ("J_p=0.5", "expected NAME=LOW:HIGH"),
    ("g=0.9:1.1", "'g' is not a \\[plant\\] value a box widens"), ("mass=0.9:1.1", "'mass' is not"),
    ("J_p=abc:1.5", "LOW 'abc' is not a number"), ("J_p=1.2:1.5", "LOW must be a factor in \\[0.01, 1\\]"),
    ("J_p=0.5:0.9", "HIGH must be a factor in \\[1, 100\\]"), ("c=0:20", "LOW must be a factor"),
    ("c=0.2:1e9", "HIGH must be a factor"), ("a=nan:1.5", "LOW must be a factor"),
    ("a=__import__('os'):1", "is not a number")])
def test_a_bad_box_item_is_one_line_naming_it(item, message):
    with pytest.raises(UsageError, match=f"^--box {item.split('=')[0]}.*{message}"):
        parse_box([item])


def test_a_key_twice_and_too_many_keys_are_refused():
    with pytest.raises(UsageError, match="--box a=0.6:1.5: a is given twice"):
        parse_box(["a=0.7:1.5", "a=0.6:1.5"])
    with pytest.raises(UsageError, match=f"at most {MAX_WIDENED}"):
        parse_box(["m=0.9:1.1", "M=0.9:1.1"])


def test_the_regenerate_command_names_cautious_and_the_box():
    config = ExportConfig(mode="lqg", cautious=True, box=("a=0.7:1.5", "J_t=1:1"))
    assert regenerate_command(config).endswith("--cautious --box a=0.7:1.5 --box J_t=1:1")
    assert "--cautious" not in regenerate_command(ExportConfig(mode="lqg"))


@pytest.mark.parametrize("argv, message", [
    (["--box", "a=0.7:1.5"], "--box a=0.7:1.5: declares the uncertainty box of --cautious; add --cautious"),
    (["--cautious", "--box", "a=2:3"], "--box a=2:3: LOW must be a factor"),
    (["--cautious", "--integral"], "--cautious: the cautious law has no integral action yet"),
    (["--cautious", "--mode", "lq_est"], "--cautious: the cautious controller is designed for --mode lqg only"),
    (["--cautious", "--driver", "voltage"], "--cautious: the cautious law is designed for the current driver only"),
])
def test_bad_cautious_options_exit_2_with_one_line_and_write_nothing(tmp_path, capsys, argv, message):
    out = tmp_path / "fw"
    assert main(["export-c", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not out.exists()


@pytest.mark.slow
def test_the_cautious_law_decays_at_every_corner_and_the_default_law_does_not():
    """The design's linear claim (design/cautious.py): its loop decays at every corner of the box by
    MIN_DECAY_PER_S. The default lqg law, designed for the file alone, is unstable at some corner of the stated
    box: the same check fails for it (the check is not vacuous)."""
    model = load_model()
    p = PAPER.plant_vector()
    hw = PAPER.hardware
    names = list(model.config["plant_parameter_names"])
    plants = [c.plant(names, p) for c in DEFAULT_BOX.corners()]
    cautious = cautious_design(model, p, hw, DEFAULT_BOX)
    decay, _ = worst_decay(model, cautious.law, plants)
    assert decay >= MIN_DECAY_PER_S
    assert cautious.extra["cautious"]["worst_corner_decay_per_s"] == pytest.approx(decay)
    default = design_lqg(model, p, hw, bound=False)
    bad, worst = worst_decay(model, default.law, plants)
    assert bad < 0, bad                     # unstable there
    assert math.isfinite(bad) and 0 <= worst < len(plants)


@pytest.mark.slow
def test_the_hardware_loops_second_integrator_is_another_integration_of_the_same_plant():
    """The corners' gate counts a verdict only when Dormand-Prince 5 agrees (design/cautious.INTEGRATIONS): its run
    follows RK4's to integration error, and is not RK4's run (a dp5 that silently ran RK4 would be equal)."""
    model = load_model()
    law = design_lqg(model, PAPER.plant_vector(), PAPER.hardware, bound=False).law
    loop = HardwareLoop(model)
    x0 = (math.radians(5.0), 0.0, 0.0, 0.0)
    rk4 = loop.run(law, x0, 1.0, Impairments(), substeps=1, keep_xi=False)
    dp5 = loop.run(law, x0, 1.0, Impairments(), substeps=1, keep_xi=False, method="dp5")
    diff = float(abs(rk4.x - dp5.x).max())
    assert 0.0 < diff < 1e-6, diff
    with pytest.raises(Exception, match="method must be one of rk4, dp5"):
        loop.run(law, x0, 1.0, Impairments(), method="euler")
