"""The real-floor plant (beyond the paper, derive/floor*.py) against independent facts.

Each check is written from its own physics, not from the derived expressions: the paper's plant (derive's
ideal model) when the new terms are zero, the work-energy theorem along an integrated motion with the energy
written out here by hand, the whole robot's torque balance about its contact point, the accelerometer's
specific force from a finite difference of the mount point's trajectory, and a current loop simulated on
the motor's electrical equation.
"""
import math

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from enuvo_gen.derive.floor import (FLOOR_PARAMETERS, FLOOR_PLANT_PARAMETERS, alpha, beta, floor_derivation,
                                    omega_c, tau_c)
from enuvo_gen.derive.floor_imu import IMU_PARAMETERS, Imu, noise_rms
from enuvo_gen.derive.floor_parameters import FLOOR_DEFAULTS, FLOOR_TABLE, MPU6050
from enuvo_gen.derive.floor_supply import SupplyWindow, u_cmd, u_max
from enuvo_gen.derive.motor import R_m, V, V_s, VoltageDrive, k_e
from enuvo_gen.derive.parameters import PLANT_TABLE
from enuvo_gen.derive.paper import PRINTED_PLANT
from enuvo_gen.derive.symbols import (PLANT_PARAMETERS, STATE, J_m, J_p, J_t, M, a, c, g, i, l, m, phi_d,
                                      phi_dd, r_t, theta, theta_d, theta_dd, u)

P = {s.name: v for s, v in PRINTED_PLANT.items()}
#: A floor far from the ideal one: 5 deg slope, 3 deg offset, twice the default Coulomb friction.
FLOOR = {alpha: math.radians(5.0), beta: math.radians(3.0), tau_c: 2 * FLOOR_DEFAULTS["tau_c"],
         omega_c: FLOOR_DEFAULTS["omega_c"]}
NEW_TERMS_ZERO = {alpha: 0, beta: 0, tau_c: 0}


@pytest.fixture(scope="module")
def floor():
    """The real-floor derivation (a few seconds, once per module)."""
    steps = floor_derivation()
    steps.motion.rhs   # derive now, not in the first test
    return steps


@pytest.fixture(scope="module")
def equilibrium(floor):
    """(theta*, u*) of the derived rest solution (solved once per module)."""
    return floor.equilibrium.theta, floor.equilibrium.current


@pytest.fixture(scope="module")
def rhs(floor):
    """Numeric x' = f(x, u) at the paper's plant and :data:`FLOOR` (lambdify of the derived ODE)."""
    expr = floor.motion.rhs.subs(PRINTED_PLANT).subs(FLOOR)
    f = sp.lambdify((STATE, u), list(expr), modules="numpy")
    return lambda x, current: np.array(f(tuple(x), current), dtype=float)


# -- the paper's plant when the new terms are zero -------------------------------------------------------------

def test_ideal_plant_recovered_when_slope_offset_and_coulomb_are_zero(floor, derived_model):
    """Mass matrix and accelerations equal derive's existing (paper) model exactly, term for term."""
    mass = floor.motion.mass_matrix.subs(NEW_TERMS_ZERO)
    assert (mass - derived_model.mass_matrix).applyfunc(sp.expand) == sp.zeros(2, 2)
    acc = floor.motion.accelerations.subs(NEW_TERMS_ZERO)
    ideal = sp.Matrix([derived_model.xdot[1], derived_model.xdot[3]])
    assert (acc - ideal).applyfunc(sp.cancel) == sp.zeros(2, 1)


def test_each_new_term_changes_the_plant(floor, derived_model):
    """Not vacuous: with any one new term non-zero, the accelerations differ from the paper's."""
    ideal = sp.Matrix([derived_model.xdot[1], derived_model.xdot[3]])
    point = (0.1, 0.3, 2.0, 0.05) + tuple(PRINTED_PLANT.values())
    args = (theta, theta_d, phi_d, u) + tuple(PRINTED_PLANT)   # lambdify, not subs: a tenth of the time
    floor_acc = sp.lambdify(args + (alpha, beta, tau_c, omega_c), list(floor.motion.accelerations))
    acc = lambda *terms: np.array(floor_acc(*point, *terms, 0.05))
    paper = np.array(sp.lambdify(args, list(ideal))(*point))
    assert np.allclose(acc(0, 0, 0), paper, rtol=1e-12)
    for values in ((0.05, 0, 0), (0, 0.05, 0), (0, 0, 1e-3)):
        assert np.linalg.norm(acc(*values) - paper) > 1e-3, values


# -- power balance along a motion ------------------------------------------------------------------------------

def _energy(x: np.ndarray) -> float:
    """T + V of the robot on the slope FLOOR, written out here from the geometry (not from derive/floor.py):
    the axle at s (cos alpha, sin alpha), s = r_t (theta + phi); the body's centre of gravity l away at the
    angle theta + beta from the vertical; the rotor at i phi' relative to the body."""
    th, th_d, ph, ph_d = x
    al, be = float(FLOOR[alpha]), float(FLOOR[beta])
    s, s_d = P["r_t"] * (th + ph), P["r_t"] * (th_d + ph_d)
    tangent = np.array([math.cos(al), math.sin(al)])
    axle, axle_v = s * tangent, s_d * tangent
    body = axle + P["l"] * np.array([math.sin(th + be), math.cos(th + be)])
    body_v = axle_v + P["l"] * th_d * np.array([math.cos(th + be), -math.sin(th + be)])
    kinetic = (P["M"] * axle_v @ axle_v + P["J_t"] * (th_d + ph_d) ** 2 + P["m"] * body_v @ body_v
               + P["J_p"] * th_d**2 + P["J_m"] * (th_d + P["i"] * ph_d) ** 2) / 2
    return kinetic + P["g"] * (P["M"] * axle[1] + P["m"] * body[1])


def _input(time: float) -> float:
    return 0.15 * math.sin(4.0 * time) + 0.05


def test_power_balance_along_an_integrated_motion_on_the_slope(rhs):
    r"""E(t) - E(0) = \int (a u - c phi' - tau_c tanh(phi'/omega_c)) phi' dt along 1.5 s of a forced motion
    (the work of motor and frictions, the only non-conservative forces; gravity on the slope is in V)."""
    tc, wc = float(FLOOR[tau_c]), float(FLOOR[omega_c])

    def augmented(time, y):
        x = y[:4]
        current = _input(time)
        power = (P["a"] * current - P["c"] * x[3] - tc * math.tanh(x[3] / wc)) * x[3]
        return np.append(rhs(x, current), power)

    x0 = np.array([0.05, -0.2, 0.0, 1.0])
    sol = solve_ivp(augmented, (0.0, 1.5), np.append(x0, 0.0), method="DOP853", rtol=1e-11, atol=1e-12,
                    dense_output=True)
    assert sol.success
    swing = 0.0
    for time in np.linspace(0.1, 1.5, 8):
        y = sol.sol(time)
        change, work = _energy(y[:4]) - _energy(x0), y[4]
        swing = max(swing, abs(work))
        assert change == pytest.approx(work, abs=1e-9), time
    assert swing > 1e-3   # the motion exchanged energy: the comparison is not 0 == 0


# -- static equilibrium on the slope ---------------------------------------------------------------------------

def _contact_statics(slope: float, offset: float) -> tuple[float, float]:
    """(theta*, u*) from the free bodies, written here: (1) the whole robot is held by gravity and the floor's
    contact force alone, so gravity's moment about the contact point C is zero (the upright root); (2) the
    wheel alone is held by the motor torque -a u (the body's reaction turns it back), the contact force and
    the axle force, so about the axle the motor torque balances the contact force's moment, the contact
    force being what holds the whole robot against gravity along the floor."""
    normal = np.array([-math.sin(slope), math.cos(slope)])
    tangent = np.array([math.cos(slope), math.sin(slope)])
    axle = np.zeros(2)
    contact = axle - P["r_t"] * normal
    weight = lambda mass: np.array([0.0, -mass * P["g"]])
    cross = lambda r, f: r[0] * f[1] - r[1] * f[0]

    def moment_about_contact(th: float) -> float:
        body = axle + P["l"] * np.array([math.sin(th + offset), math.cos(th + offset)])
        return cross(axle - contact, weight(P["M"])) + cross(body - contact, weight(P["m"]))

    theta_star = brentq(moment_about_contact, -1.0, 1.0)
    contact_force = -(weight(P["M"]) + weight(P["m"]))      # the floor holds the whole robot
    along = contact_force @ tangent                            # its part along the floor (friction)
    # about the axle: contact force moment + motor torque on the wheel = 0; the motor turns the wheel by
    # +a u about -z (theta + phi grows clockwise, rolling towards +x), so its z moment is -a u
    friction_moment = cross(contact - axle, along * tangent)
    return theta_star, friction_moment / P["a"]


@pytest.mark.parametrize("slope_deg, offset_deg", [(5.0, 0.0), (0.0, 3.0), (-4.0, 2.5), (8.0, -3.0)])
def test_static_equilibrium_matches_the_torque_balance_about_the_contact_point(floor, equilibrium, slope_deg,
                                                                             offset_deg):
    slope, offset = math.radians(slope_deg), math.radians(offset_deg)
    values = {**PRINTED_PLANT, alpha: slope, beta: offset}
    theta_star, u_star = (float(e.subs(values)) for e in equilibrium)
    expected_theta, expected_u = _contact_statics(slope, offset)
    assert theta_star == pytest.approx(expected_theta, abs=1e-12)
    assert u_star == pytest.approx(expected_u, abs=1e-12)
    # and the derived plant holds still there (with friction: phi' = 0), but not with a little more current
    held = {**values, tau_c: FLOOR[tau_c], omega_c: FLOOR[omega_c], theta: theta_star, theta_d: 0, phi_d: 0}
    acc = floor.motion.accelerations.subs(held)
    assert float(acc.subs(u, u_star).norm()) < 1e-12
    assert float(acc.subs(u, u_star + 0.01).norm()) > 1e-2


def test_the_slope_needs_current_and_tilts_the_body_into_it(equilibrium):
    """Signs: uphill towards +x (alpha > 0) needs u* > 0 and the body leans towards +x (theta* > 0)."""
    values = {**PRINTED_PLANT, alpha: math.radians(5.0), beta: 0}
    theta_star, u_star = (float(e.subs(values)) for e in equilibrium)
    assert u_star > 0 and theta_star > 0


# -- the IMU ---------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def imu():
    imu = Imu()
    imu.specific_force   # derive now, not in the first test
    return imu


@pytest.fixture(scope="module")
def specific_force(imu):
    """The derived specific force as a NumPy function of (theta, theta', theta'', phi', phi'', alpha, h_a, e_a)."""
    f = imu.specific_force.subs(PRINTED_PLANT)
    h_a, e_a = IMU_PARAMETERS[:2]
    fn = sp.lambdify((theta, theta_d, theta_dd, phi_d, phi_dd, alpha, h_a, e_a), list(f), modules="numpy")
    return lambda *args: np.array(fn(*args), dtype=float)


def test_accelerometer_reads_g_upwards_at_rest(specific_force):
    """At rest the proof mass feels g pointing up: (-g sin theta, g cos theta) in body axes, on any slope and at
    any mount point, and the firmware's atan2 tilt is the true tilt."""
    rng = np.random.default_rng(27)
    for _ in range(20):
        th, slope, h, e = rng.uniform(-0.5, 0.5), rng.uniform(-0.2, 0.2), rng.uniform(-0.1, 0.2), rng.uniform(-0.05, 0.05)
        f = specific_force(th, 0.0, 0.0, 0.0, 0.0, slope, h, e)
        assert f == pytest.approx([-P["g"] * math.sin(th), P["g"] * math.cos(th)], abs=1e-12)
        assert math.atan2(-f[0], f[1]) == pytest.approx(th, abs=1e-12)


def _mount_point(th: float, ph: float, slope: float, h: float, e: float) -> np.ndarray:
    """The accelerometer's position, written here: axle s (cos, sin)(slope), then h along and e across the body."""
    s = P["r_t"] * (th + ph)
    return (s * np.array([math.cos(slope), math.sin(slope)]) + h * np.array([math.sin(th), math.cos(th)])
            + e * np.array([math.cos(th), -math.sin(th)]))


@pytest.mark.parametrize("motion", ["rolling", "general"])
def test_accelerometer_reads_the_specific_force_of_a_known_motion(specific_force, motion):
    """Against a central finite difference of the mount point's trajectory: rolling with a constant
    acceleration at a fixed tilt, and a general motion (both angles moving) on a slope."""
    slope, h, e = math.radians(4.0), 0.06, 0.012
    if motion == "rolling":   # theta fixed at 0.1, the axle accelerating at 2 m/s^2 along the floor
        th0, accel = 0.1, 2.0
        traj = lambda tt: (th0, 0.5 * accel * tt**2 / P["r_t"] - th0)
    else:
        traj = lambda tt: (0.2 * math.sin(3 * tt), 4.0 * tt**2 - 1.5 * math.sin(2 * tt))
    step = 1e-4
    for time in (0.3, 0.7, 1.1):
        (th, ph), before, after = traj(time), traj(time - step), traj(time + step)
        rates = [(b - a) / (2 * step) for a, b in zip(before, after)]
        accels = [(b - 2 * x + a) / step**2 for a, x, b in zip(before, (th, ph), after)]
        acc = (_mount_point(*after, slope, h, e) - 2 * _mount_point(th, ph, slope, h, e)
               + _mount_point(*before, slope, h, e)) / step**2
        f = acc + np.array([0.0, P["g"]])
        expected = [f @ np.array([math.cos(th), -math.sin(th)]), f @ np.array([math.sin(th), math.cos(th)])]
        got = specific_force(th, rates[0], accels[0], rates[1], accels[1], slope, h, e)
        assert got == pytest.approx(expected, abs=2e-5), time
        if motion == "rolling":   # exact rates: the axle's acceleration along the floor, plus gravity, in body axes
            exact = specific_force(th0, 0.0, 0.0, accel * time / P["r_t"], accel / P["r_t"], slope, h, e)
            f = accel * np.array([math.cos(slope), math.sin(slope)]) + np.array([0.0, P["g"]])
            assert exact == pytest.approx([f @ [math.cos(th0), -math.sin(th0)], f @ [math.sin(th0), math.cos(th0)]],
                                          abs=1e-12)


def test_gyro_and_accelerometer_carry_their_biases(imu):
    b_ax, b_ay, b_g = IMU_PARAMETERS[2:]
    assert sp.expand(imu.accelerometer - imu.specific_force) == sp.Matrix([b_ax, b_ay])
    assert imu.gyro - theta_d == b_g


def test_noise_density_times_root_bandwidth_is_the_datasheets_total_rms():
    """MPU-6050: rate noise density 0.005 deg/s/sqrt(Hz); its total RMS noise at the 100 Hz DLPF setting is
    printed separately as 0.05 deg/s-rms (Product Specification Sect. 6.1)."""
    assert noise_rms(MPU6050["gyro_density_dps"], 100.0) == pytest.approx(0.05, rel=1e-12)


# -- the supply window -----------------------------------------------------------------------------------------

DRIVE = {i: 30.0, R_m: 4.0, k_e: 0.00209, V_s: 6.0}


@pytest.fixture(scope="module")
def window():
    window = SupplyWindow()
    window.low, window.high   # solve now, not in the first test
    return window


def test_supply_window_matches_the_voltage_drive_in_voltage_mode(window):
    """The ends equal derive/motor.py's current at the full supply; the delivered current equals the motor's
    current at the commanded voltage clipped to +-V_s (duty clipped to +-1)."""
    drive = VoltageDrive()
    assert sp.simplify(window.low - drive.current_low) == 0
    assert sp.simplify(window.high - drive.current_high) == 0
    assert window.window("voltage") == (window.low, window.high)
    symbols = tuple(DRIVE)   # lambdify over the drive's symbols: substituting into Min/Max costs seconds
    delivered = sp.lambdify((u_cmd, phi_d) + symbols, window.delivered("voltage"))
    voltage = sp.lambdify((u, phi_d) + symbols, drive.voltage)
    current = sp.lambdify((V, phi_d) + symbols, drive.current)
    rng = np.random.default_rng(5)
    for command, speed in zip(rng.uniform(-3, 3, 50), rng.uniform(-150, 150, 50)):
        clipped = min(max(voltage(command, speed, *DRIVE.values()), -6.0), 6.0)
        assert delivered(command, speed, *DRIVE.values()) == pytest.approx(current(clipped, speed, *DRIVE.values()),
                                                                            abs=1e-12)


def _current_loop(command: float, speed: float, limit: float, values: dict) -> float:
    """A current driver simulated here: an integral loop on the terminal voltage (clamped to +-V_s, with
    anti-windup) drives the current (V - k_e i phi')/R towards the set point clamped to +-limit."""
    resistance, ke, gear, supply = values[R_m], values[k_e], values[i], values[V_s]
    set_point = min(max(command, -limit), limit)
    voltage = 0.0
    for _ in range(200):   # the error halves each step
        current = (voltage - ke * gear * speed) / resistance
        voltage = min(max(voltage + 0.5 * resistance * (set_point - current), -supply), supply)
    return (voltage - ke * gear * speed) / resistance


def test_current_mode_delivers_what_a_current_loop_on_the_supply_delivers(window):
    values = DRIVE
    drive = tuple(values)
    delivered = sp.lambdify((u_cmd, phi_d, u_max) + drive, window.delivered("current"))
    ends = sp.lambdify((phi_d, u_max) + drive, list(window.window("current")))
    rng = np.random.default_rng(9)
    saturated = beyond = 0
    # up to 200 rad/s and down to 0.1 A: at k_e i phi' > V_s + R u_max the supply's window lies beyond the limit
    for command, speed, limit in zip(rng.uniform(-3, 3, 80), rng.uniform(-200, 200, 80), rng.uniform(0.1, 2, 80)):
        loop = _current_loop(command, speed, limit, values)
        assert delivered(command, speed, limit, *values.values()) == pytest.approx(loop, abs=1e-9)
        low, high = ends(speed, limit, *values.values())
        assert _current_loop(-1e3, speed, limit, values) == pytest.approx(low, abs=1e-9)
        assert _current_loop(1e3, speed, limit, values) == pytest.approx(high, abs=1e-9)
        saturated += abs(loop - min(max(command, -limit), limit)) > 1e-6
        beyond += abs(values[k_e] * values[i] * speed) > values[V_s] + values[R_m] * limit
    assert saturated > 5 and beyond > 3   # the supply, not only the limit, decided some; some beyond the limit


def test_unknown_driver_mode_is_refused():
    with pytest.raises(ValueError, match="driver mode"):
        SupplyWindow().delivered("pwm")


# -- the parameter table ---------------------------------------------------------------------------------------

def test_floor_table_is_separate_from_the_plant_table_and_documents_each_default():
    plant_keys = {e.key for e in PLANT_TABLE}
    assert len(PLANT_PARAMETERS) == 11 and not plant_keys & {e.key for e in FLOOR_TABLE}
    assert [s.name for s in FLOOR_PARAMETERS] == [e.key for e in FLOOR_TABLE]
    assert set(FLOOR_PLANT_PARAMETERS + IMU_PARAMETERS) <= set(FLOOR_PARAMETERS)
    for entry in FLOOR_TABLE:
        assert entry.unit and entry.meaning and len(entry.source) > 10, entry.key
        assert {"positive": entry.default > 0, "nonnegative": entry.default >= 0, "any": True}[entry.range], entry.key


def test_default_coulomb_friction_is_an_equivalent_current_of_a_hundredth_of_an_ampere():
    """Issue 27's 0.01-0.02 A class, referred to the wheel with the paper's torque gain."""
    assert 0.01 <= FLOOR_DEFAULTS["tau_c"] / P["a"] <= 0.02
