"""The default lqg law on the real floor (beyond the paper; sim/floor_loop.py, design/floor_findings.py, docs/floor.md).

Each check has an independent fact or could come out the other way: the rest on a slope or with an offset centre
of gravity is derive's static equilibrium (the law has no say in it), the second integrator has its order, the
accelerometer's tilt errs while the robot accelerates and not at rest, a supply too low to drive the recovery
drops the robot the ideal source holds, and Coulomb friction makes the level-floor rest a cycle that grows with
the friction.
"""
import math

import numpy as np
import pytest

from enuvo_gen.design.floor_findings import INTEGRATIONS, converged, limit_cycle, settled
from enuvo_gen.sim.floor_loop import (FloorConditions, FloorLoop, ImuModel, Supply, dormand_prince5_step,
                                      wheel_travel)
from enuvo_gen.sim.plant import rk4_step


@pytest.fixture(scope="module")
def setup(runtime_model):
    """(loop, law, p, hardware): the default lqg law as export-c designs it (the design store serves it)."""
    from enuvo_gen.design.lqg import design_lqg
    from enuvo_gen.params import load_parameters

    params = load_parameters()
    p, hw = params.plant_vector(), params.hardware
    return FloorLoop(runtime_model), design_lqg(runtime_model, p, hw, bound=False).law, p, hw


def _named(runtime_model, p, name):
    return p[list(runtime_model.config["plant_parameter_names"]).index(name)]


def _supply(hw):
    return Supply(hw.supply_voltage, hw.resistance, hw.k_e)


def test_defaults_are_the_floor_parameter_tables():
    from enuvo_gen.derive.floor_parameters import FLOOR_DEFAULTS

    floor, imu = FloorConditions(), ImuModel()
    assert floor.coulomb_torque == pytest.approx(FLOOR_DEFAULTS["tau_c"], rel=1e-15)
    assert floor.coulomb_smoothing == FLOOR_DEFAULTS["omega_c"]
    assert (floor.slope, floor.cog_offset) == (FLOOR_DEFAULTS["alpha"], FLOOR_DEFAULTS["beta"])
    assert (imu.mount_along, imu.mount_across) == (FLOOR_DEFAULTS["h_a"], FLOOR_DEFAULTS["e_a"])
    for mine, key in ((imu.accel_density, "n_a"), (imu.accel_bandwidth, "f_a"), (imu.gyro_density, "n_g"),
                      (imu.gyro_bandwidth, "f_g")):
        assert mine == pytest.approx(FLOOR_DEFAULTS[key], rel=1e-15), key


def test_dormand_prince_step_is_fifth_order_and_rk4_fourth():
    """On the pendulum x'' = -sin x the error of one second's integration falls by 2^5 (2^4) per halved step."""
    def pendulum(v):
        return np.array([v[1], -math.sin(v[0])])

    def integrate(step, n):
        v = np.array([1.0, 0.0])
        for _ in range(n):
            v = step(pendulum, v, 1.0 / n)
        return v

    exact = integrate(dormand_prince5_step, 4096)
    for step, order in ((dormand_prince5_step, 5), (rk4_step, 4)):
        errors = [np.max(np.abs(integrate(step, n) - exact)) for n in (8, 16, 32)]
        ratios = [errors[0] / errors[1], errors[1] / errors[2]]
        assert all(0.7 * 2 ** order < r < 1.4 * 2 ** order for r in ratios), (order, ratios)


def _statics(p_named, slope):
    """(theta*, u*) of the robot held still on the slope, from the free bodies (not from derive, not from the
    simulator): gravity's moment about the contact point vanishes for the whole robot, sin(theta*) = (m + M) r_t
    sin(alpha) / (m l), and about the axle the motor torque balances the floor's friction force (m + M) g
    sin(alpha), a u* = (m + M) g r_t sin(alpha) (tests/test_floor_model.py checks derive's FloorEquilibrium
    against the same)."""
    m, M, l, r_t, a, g = (p_named(k) for k in ("m", "M", "l", "r_t", "a", "g"))
    return math.asin((m + M) * r_t * math.sin(slope) / (m * l)), (m + M) * g * r_t * math.sin(slope) / a


def test_the_cycle_and_rest_measures_read_a_known_signal():
    """limit_cycle on a travel of 3 cm amplitude and 7 s period gives 6 cm peak to peak and 7 s; settled on a
    constant travel gives it with no spread (and a mean from the run's start)."""
    from enuvo_gen.sim.hardware_loop import HwRun

    r_t, t = 0.025, np.arange(0, 120.0, 1e-3)
    x = np.zeros((len(t), 4))
    x[:, 2] = 0.03 * np.sin(2 * np.pi * t / 7.0 + 0.3) / r_t
    run = HwRun(t=t, x=x, u=np.zeros(len(t)), xi=np.empty((0, 1)), fell=False, duration=t[-1])
    cycle = limit_cycle(run, r_t, 60.0)
    assert cycle.travel_pp == pytest.approx(0.06, rel=1e-6) and cycle.period == pytest.approx(7.0, rel=1e-6)
    x[:, 2] = np.where(t < 10, 0.0, 0.2 / r_t)
    rest = settled(HwRun(t=t, x=x, u=np.full(len(t), 0.1), xi=np.empty((0, 1)), fell=False, duration=t[-1]), r_t)
    assert (rest.travel, rest.travel_spread, rest.current) == (pytest.approx(0.2), 0.0, pytest.approx(0.1))


@pytest.mark.parametrize("slope_deg", [5.0, -2.0])
def test_rest_on_a_slope_is_the_static_equilibrium(setup, runtime_model, slope_deg):
    """The robot comes to rest where the statics hold it (theta*, u*), whatever the law; and it has travelled
    from its start (the law has no integral action)."""
    loop, law, p, hw = setup
    theta_star, u_star = _statics(lambda k: _named(runtime_model, p, k), math.radians(slope_deg))
    floor = FloorConditions(slope=math.radians(slope_deg), coulomb_torque=0.0)
    rest = settled(loop.run(law, [0, 0, 0, 0], 30.0, floor, ImuModel(noise=False), _supply(hw),
                            quantum=hw.phi_quantum), _named(runtime_model, p, "r_t"))
    assert not rest.fell and rest.travel_spread < 1e-3      # at rest but for an encoder count's dither
    assert rest.tilt == pytest.approx(theta_star, abs=math.radians(0.01))
    assert rest.current == pytest.approx(u_star, rel=1e-3)
    assert abs(rest.travel) > 0.05


@pytest.mark.slow
def test_the_rest_on_a_slope_is_the_same_under_every_integration(setup, runtime_model):
    """floor_findings.INTEGRATIONS (RK4, RK4 at the halved step, Dormand-Prince 5) agree on the 5 deg rest's
    travel to 0.1 mm; and their tilts agree, so the comparison is not of a constant."""
    loop, law, p, hw = setup
    floor = FloorConditions(slope=math.radians(5.0), coulomb_torque=0.0)
    rests = [settled(loop.run(law, [0, 0, 0, 0], 30.0, floor, ImuModel(noise=False), _supply(hw),
                              quantum=hw.phi_quantum, method=m, substeps=n), _named(runtime_model, p, "r_t"))
             for m, n in INTEGRATIONS]
    assert converged([r.travel for r in rests], 1e-3, 1e-4) and converged([r.tilt for r in rests], 1e-3, 1e-6)
    assert min(abs(r.travel) for r in rests) > 0.4


def test_an_offset_centre_of_gravity_balances_at_minus_beta(setup, runtime_model):
    loop, law, p, hw = setup
    beta = math.radians(3.0)
    rest = settled(loop.run(law, [0, 0, 0, 0], 20.0, FloorConditions(cog_offset=beta, coulomb_torque=0.0),
                            ImuModel(noise=False), _supply(hw), quantum=hw.phi_quantum), _named(runtime_model, p, "r_t"))
    assert rest.tilt == pytest.approx(-beta, abs=math.radians(0.01))
    assert abs(rest.current) < 1e-4 and abs(rest.travel) > 0.05


def test_the_accelerometer_tilt_errs_while_the_robot_accelerates_and_not_at_rest(setup):
    """The law's tilt is the fused IMU tilt: during the recovery from 5 deg the robot's own acceleration moves it
    off the true tilt; after it settles on a level floor it is the true tilt."""
    loop, law, p, hw = setup
    run = loop.run(law, [math.radians(5.0), 0, 0, 0], 10.0, FloorConditions(coulomb_torque=0.0),
                   ImuModel(noise=False), _supply(hw), quantum=hw.phi_quantum)
    error = run.extra["fused_tilt"] - run.x[:, 0]
    assert np.max(np.abs(error[:500])) > math.radians(0.5)
    assert np.max(np.abs(error[-1000:])) < math.radians(0.01)


def test_a_supply_too_low_for_the_recovery_drops_what_the_ideal_source_holds(setup):
    """From 15 deg the recovery needs wheel speed: at 1.5 V the window (-+V_s - k_e i phi')/R closes and the robot
    falls; the paper's ideal current source and the declared 6 V hold it."""
    loop, law, p, hw = setup
    x0 = [math.radians(15.0), 0, 0, 0]

    def fell(supply):
        return loop.run(law, x0, 4.0, FloorConditions(coulomb_torque=0.0), ImuModel(noise=False), supply,
                        quantum=hw.phi_quantum).fell

    assert not fell(None) and not fell(_supply(hw))
    assert fell(Supply(1.5, hw.resistance, hw.k_e))


@pytest.mark.slow
def test_coulomb_friction_turns_the_rest_into_a_cycle_that_grows_with_it(setup, runtime_model):
    loop, law, p, hw = setup
    r_t, a = _named(runtime_model, p, "r_t"), _named(runtime_model, p, "a")
    x0 = [math.radians(5.0), 0, 0, 0]

    def run(amps):
        return loop.run(law, x0, 60.0, FloorConditions(coulomb_torque=a * amps), ImuModel(noise=False),
                        _supply(hw), quantum=hw.phi_quantum)

    assert settled(run(0.0), r_t).travel_spread < 1e-3         # an encoder count's dither, no cycle
    small, large = (limit_cycle(run(amps), r_t, 30.0) for amps in (0.01, 0.05))
    assert 0.01 < small.travel_pp < large.travel_pp
    assert 5.0 < small.period < 20.0 and 5.0 < large.period < 20.0


# --- integral action (design/integral.py, beyond the paper) -------------------------------------------------------

@pytest.fixture(scope="module")
def integral(setup, runtime_model):
    from enuvo_gen.design.integral import integral_law
    from enuvo_gen.design.lqg import design_lqg

    loop, law, p, hw = setup
    weights = design_lqg(runtime_model, p, hw, bound=False).weights
    return integral_law(runtime_model, p, hw, weights)


def test_the_integral_law_is_stable_and_its_anti_windup_acts_only_when_clamped(setup, integral):
    """The sampled loop with the ZOH plant is stable; one NumPy step of the law moves the integral state by
    dt phi_m unclamped and by dt phi_m + k_aw (u - u_cmd) clamped (back-calculation, module doc)."""
    from enuvo_gen.design.integral import ANTI_WINDUP_S
    from enuvo_gen.sim.linear import zoh

    loop, law, p, hw = setup
    Ad, Bd = zoh(*loop.model.linearization(p), hw.dt)
    assert np.max(np.abs(np.linalg.eigvals(integral.loop_matrix(Ad, Bd)))) < 1.0
    a = integral.arrays()
    k_aw = hw.dt / (ANTI_WINDUP_S * integral.K[-1])
    rng = np.random.default_rng(3)
    for scale in (1e-3, 10.0):          # unclamped, then far beyond the limit
        xi = rng.normal(size=len(integral.states)) * scale
        y = rng.normal(size=3) * scale
        u_cmd = float(a["Cc"] @ xi + a["Dc"] @ y)
        xi_next, u = integral.step(xi, y)
        assert (abs(u_cmd) > integral.u_max) == (scale > 1)
        assert xi_next[-1] == pytest.approx(xi[-1] + hw.dt * y[1] + k_aw * (u - u_cmd), rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("floor", [FloorConditions(slope=math.radians(5.0), coulomb_torque=0.0),
                                   FloorConditions(cog_offset=math.radians(3.0), coulomb_torque=0.0)],
                         ids=["slope 5 deg", "offset 3 deg"])
def test_the_integral_law_holds_its_place_on_a_slope_and_with_an_offset(setup, runtime_model, integral, floor):
    """Where the default law settles 0.48 m (5 deg) and 0.15 m (3 deg offset) away, the integral law comes back
    to its start: the wheel at phi = 0, the axle r_t theta* from it (0.6 mm on 5 deg)."""
    loop, law, p, hw = setup
    r_t = _named(runtime_model, p, "r_t")
    rest = settled(loop.run(integral, [0, 0, 0, 0], 30.0, floor, ImuModel(noise=False), _supply(hw),
                            quantum=hw.phi_quantum), r_t)
    assert not rest.fell
    assert abs(rest.travel - r_t * rest.tilt) < 1e-3
