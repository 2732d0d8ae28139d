"""Issue 32's Done-when on its simulated robot (slow): J_p x1.5, viscous friction x10, torque gain x0.7, Coulomb
friction 0.02 A x a, an IMU with biased accelerometers (0.05, -0.08 m/s^2) and gyro (1 deg/s).

The robot is simulated by the real-floor loop (sim/floor_loop.py: derive/floor.py's plant with the Coulomb
friction tau_c tanh(phi'/omega_c), the accelerometer fused with the gyro as the law's tilt, with the datasheet's
noise; the encoder of [hardware], one sample of delay, the 1 A clamp): a plant other than the one the laws are
designed on, with friction and sensors the design does not model. Each law runs 10 minutes from 5 deg on a level
floor, judged by the one verdict (design/verdict.py: balanced = no fall, |theta| <= 1 deg, |phi'| <= 2 rad/s and
a drift of at most 0.05 rad/s over the last minute), and the verdict must be the same under RK4 at 8 and 16
substeps per period and Dormand-Prince 5 at 8 (the Coulomb term's stiffness needs the substeps:
design/floor_findings.CYCLE_INTEGRATIONS).

(a) the cautious law designed from the paper's parameter file for the stated default box holds it; (b) the
default law designed from the file the bench experiments alone give (identify on simulated bench logs of the same
robot, the masses and the wheel's inertias fixed as a user who weighed them would) holds it. The contrast: the
default law of the paper's file falls (issue 32's finding), in the same harness.
"""
import math

import numpy as np
import pytest

from enuvo_gen.design.box import DEFAULT_BOX
from enuvo_gen.design.cautious import cautious_design
from enuvo_gen.design.lqg import design_lqg
from enuvo_gen.design.verdict import settled, window_stats
from enuvo_gen.identify import simulate
from enuvo_gen.identify.pipeline import identified_toml, identify_bench
from enuvo_gen.params import load_parameters
from enuvo_gen.sim.floor_loop import FloorConditions, FloorLoop, ImuModel
from enuvo_gen.sim.loader import load_model

pytestmark = pytest.mark.slow

PAPER = load_parameters()
PLANT = {**PAPER.plant, "J_p": 1.5 * PAPER.plant["J_p"], "c": 10 * PAPER.plant["c"], "a": 0.7 * PAPER.plant["a"]}
COULOMB = 0.02 * PLANT["a"]
ACC_BIAS, GYRO_BIAS = (0.05, -0.08), math.radians(1.0)
INTEGRATIONS = (("rk4", 8), ("rk4", 16), ("dp5", 8))
DURATION_S = 600.0


def _hold(law):
    """The verdict of each integration of the robot under ``law`` (module doc), and the last minute's figures."""
    model = load_model()
    names = list(model.config["plant_parameter_names"])
    loop = FloorLoop(model)
    out = []
    for method, substeps in INTEGRATIONS:
        run = loop.run(law, (math.radians(5.0), 0.0, 0.0, 0.0), DURATION_S, FloorConditions(coulomb_torque=COULOMB),
                       ImuModel(accel_bias=ACC_BIAS, gyro_bias=GYRO_BIAS), p_plant=[PLANT[n] for n in names],
                       quantum=PAPER.hardware.phi_quantum, method=method, substeps=substeps)
        stats = window_stats(run.t, run.x[:, 0], run.x[:, 2], run.x[:, 3], run.duration, run.fell)
        out.append((settled(stats), run.t[-1], stats))
    return out


def test_the_default_law_of_the_papers_file_falls_on_that_robot():
    verdicts = _hold(design_lqg(load_model(), PAPER.plant_vector(), PAPER.hardware, bound=False).law)
    assert [v for v, _, _ in verdicts] == ["fell"] * 3, verdicts
    assert all(t < 60.0 for _, t, _ in verdicts)          # measured: 6.2 s after the start, every integration


def test_a_the_cautious_law_from_the_papers_file_holds_that_robot():
    d = cautious_design(load_model(), PAPER.plant_vector(), PAPER.hardware, DEFAULT_BOX)
    verdicts = _hold(d.law)
    assert [v for v, _, _ in verdicts] == ["balanced"] * 3, verdicts


def test_b_the_bench_experiments_alone_give_a_file_whose_default_law_holds_that_robot(tmp_path):
    truth = simulate.BenchTruth(PLANT, tau_c=COULOMB, acc_bias=ACC_BIAS, gyro_bias=GYRO_BIAS)
    logs = simulate.write_bench_logs(tmp_path, truth, seed=0)
    fixes = [f"{k}={PLANT[k]!r}" for k in ("m", "l", "J_t", "J_m")]
    out = tmp_path / "identified.toml"
    out.write_text(identified_toml(identify_bench(logs, None, fixes)))
    identified = load_parameters(out)
    for key in ("J_p", "c", "a"):
        assert identified.plant[key] == pytest.approx(PLANT[key], rel=0.02), key
    verdicts = _hold(design_lqg(load_model(), identified.plant_vector(), identified.hardware, bound=False).law)
    assert [v for v, _, _ in verdicts] == ["balanced"] * 3, verdicts
    assert max(s.drift for _, _, s in verdicts) < np.float64(0.01)     # measured 0.001 rad/s
