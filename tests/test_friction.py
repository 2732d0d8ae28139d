"""Coulomb friction compensation on the integral law (design/friction.py, sim/floor_loop.FrictionCompensation;
our own design beyond the paper, docs/floor.md, "Coulomb friction compensation")."""
import dataclasses
import math

import numpy as np
import pytest

from enuvo_gen.design.friction import (COMPENSATED_FACTOR, DECLARED_COULOMB_A, SIGN_WIDTH, compensation,
                                       travel_pp)
from enuvo_gen.design.integral import integral_law
from enuvo_gen.design.lqg import design_lqg
from enuvo_gen.design.observer import measurement_matrix
from enuvo_gen.params import load_parameters
from enuvo_gen.sim.floor_loop import FloorConditions, FloorLoop, ImuModel, Supply


@pytest.fixture(scope="module")
def setup(runtime_model):
    params = load_parameters()
    p, hw = params.plant_vector(), params.hardware
    law = integral_law(runtime_model, p, hw, design_lqg(runtime_model, p, hw, bound=False).weights)
    names = list(runtime_model.config["plant_parameter_names"])
    return law, hw, p, p[names.index("r_t")], p[names.index("a")], FloorLoop(runtime_model)


def test_the_speed_estimate_is_the_filters_wheel_rate(setup):
    """Cv xi + Dv y is row phi' of x_hat_{k|k} = (I - L C) eta + L y: checked on a random filter state and
    measurement against the filtered estimate written out here; the delay line and the integral get no weight."""
    law, hw, *_ = setup
    comp = compensation(law, hw.sensor_set)
    assert comp.current == pytest.approx(COMPENSATED_FACTOR * DECLARED_COULOMB_A) and comp.width == SIGN_WIDTH
    L = np.array(law.L)
    rng = np.random.default_rng(3)
    eta, y = rng.standard_normal(L.shape[0]), rng.standard_normal(3)
    xi = np.concatenate([eta, rng.standard_normal(len(law.states) - L.shape[0])])
    filtered = eta + L @ (y - measurement_matrix(hw.sensor_set) @ eta)
    assert np.dot(comp.Cv, xi) + np.dot(comp.Dv, y) == pytest.approx(filtered[3], abs=1e-12)


@pytest.mark.slow
def test_no_compensation_is_the_law_alone(setup):
    """A compensation of 0 A changes no bit of the run (the term adds 0 to the command and to what the filter
    sees): the compensated step is the law's step plus the term, nothing else."""
    law, hw, p, _, a, loop = setup
    floor = FloorConditions(coulomb_torque=a * 0.015)
    supply = Supply(hw.supply_voltage, hw.resistance, hw.k_e)
    runs = [loop.run(law, (math.radians(5.0), 0, 0, 0), 5.0, floor, ImuModel(), supply, p_plant=p,
                     quantum=hw.phi_quantum, compensation=c)
            for c in (None, dataclasses.replace(compensation(law, hw.sensor_set), current=0.0))]
    np.testing.assert_array_equal(runs[0].x, runs[1].x)
    np.testing.assert_array_equal(runs[0].u, runs[1].u)


@pytest.mark.slow
def test_the_compensation_stops_the_hunting_at_the_declared_friction(setup):
    """At the declared 0.015 A (level, from 5 deg, IMU noise, RK4 at 8 substeps, 90 s) the integral law alone hunts
    more than 1.5 cm peak to peak over the last 30 s; with the compensation (2x the declared) less than 0.6 cm."""
    law, hw, p, r_t, a, loop = setup
    floor = FloorConditions(coulomb_torque=a * DECLARED_COULOMB_A, coulomb_smoothing=0.001)
    supply = Supply(hw.supply_voltage, hw.resistance, hw.k_e)
    pp = [travel_pp(loop.run(law, (math.radians(5.0), 0, 0, 0), 90.0, floor, ImuModel(), supply, p_plant=p,
                             quantum=hw.phi_quantum, substeps=8, compensation=c).x, r_t, law.rate, 30.0)
          for c in (None, compensation(law, hw.sensor_set))]
    assert pp[0] > 0.015 and pp[1] < 0.006, pp
