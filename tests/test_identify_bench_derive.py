"""The bench subsystems of derive/bench.py against an independent fact: the full rolling model of
derive/lagrangian.py with a zero wheel radius (x = r_t(theta + phi) is then constant: the axle held) and the
bench's constraint put into its two equations (the constraint's direction for the wheel held), plus the
shared Coulomb term; friction dissipates energy; and a subsystem built wrong on purpose is caught."""
import pytest
import sympy as sp

from enuvo_gen.derive.bench import (HeldAxleEnergies, Pendulum, WheelBench, constrained_residual,
                                    free_wheel_pivot_inertia, psi, psi_d, psi_dd, psi_t, tau_c, theta_0)
from enuvo_gen.derive.lagrangian import Energies, EulerLagrange
from enuvo_gen.derive.symbols import (J_m, J_p, J_t, M, a, c, g, i, l, m, phi, phi_d, phi_dd, r_t, theta,
                                      theta_d, theta_dd, u)


@pytest.fixture(scope="module")
def held_axle_rows():
    """The full model's residuals (theta row, phi row) with r_t = 0 and the Coulomb term the paper lacks added to
    the phi row as the shared convention has it (it opposes phi')."""
    rows = EulerLagrange().residuals.subs(r_t, 0)
    return rows[0], rows[1] + tau_c * sp.sign(phi_d)


def _same(left, right):
    difference = sp.expand(left - right)
    return difference == 0 or sp.simplify(difference) == 0


#: One instance each, so that each residual is derived once per module (cached_property).
WHEEL = WheelBench()
LOCKED, HELD = Pendulum("wheel_locked"), Pendulum("wheel_held")


def test_the_wheel_bench_is_the_full_models_wheel_row_with_the_body_held_still(held_axle_rows):
    _, phi_row = held_axle_rows
    reference = phi_row.subs({theta_dd: 0, theta_d: 0, theta: theta_0})
    bench = WHEEL.residual.subs({psi_dd: phi_dd, psi_d: phi_d, psi: phi})
    assert _same(bench, reference)
    assert _same(WHEEL.inertia, J_t + i**2 * J_m)
    assert not (WHEEL.residual.free_symbols & {M, r_t, m, l, J_p})   # no ground contact, no body motion


def test_the_wheel_bench_determines_only_ratios_to_the_wheel_inertia():
    ratios = WHEEL.ratios
    J_w = J_t + i**2 * J_m
    assert _same(ratios["a/J_w"], a / J_w) and _same(ratios["c/J_w"], c / J_w) and _same(ratios["tau_c/J_w"], tau_c / J_w)
    # scaling a, c, tau_c and both inertias by one factor leaves the acceleration unchanged: J_w is not identifiable
    k = sp.Symbol("k", positive=True)
    acc = WHEEL.acceleration
    assert _same(acc.subs({a: k * a, c: k * c, tau_c: k * tau_c, J_t: k * J_t, J_m: k * J_m}, simultaneous=True), acc)


def test_the_locked_wheel_pendulum_is_the_full_models_body_row_upside_down(held_axle_rows):
    theta_row, _ = held_axle_rows
    upside_down = {theta_dd: psi_dd, theta_d: psi_d, theta: sp.pi + psi}
    reference = theta_row.subs({phi_dd: 0, phi_d: 0}).subs(upside_down)
    assert _same(LOCKED.residual, reference)
    assert _same(LOCKED.pivot_inertia, J_p + m * l**2 + J_t + J_m)
    assert _same(LOCKED.kappa, m * g * l / (J_p + m * l**2 + J_t + J_m))


def test_the_held_wheel_pendulum_is_the_full_model_along_the_constraint(held_axle_rows):
    """theta + phi constant: the virtual displacement is (1, -1) d psi, so the equation is theta row - phi row."""
    theta_row, phi_row = held_axle_rows
    along = {phi_dd: -psi_dd, phi_d: -psi_d, theta_dd: psi_dd, theta_d: psi_d, theta: sp.pi + psi}
    reference = (theta_row - phi_row).subs(along)
    pendulum = HELD
    assert _same(pendulum.residual, reference)
    assert _same(pendulum.pivot_inertia, J_p + m * l**2 + (i - 1) ** 2 * J_m)
    assert _same(pendulum.damping, c / pendulum.pivot_inertia) and _same(pendulum.coulomb, tau_c / pendulum.pivot_inertia)


def test_the_free_wheel_inertia_is_the_full_models_schur_complement(held_axle_rows):
    theta_row, phi_row = held_axle_rows
    mass = sp.Matrix([[row.diff(acc) for acc in (theta_dd, phi_dd)] for row in (theta_row, phi_row)])
    assert _same(free_wheel_pivot_inertia(), mass[0, 0] - mass[0, 1] * mass[1, 0] / mass[1, 1])


@pytest.mark.parametrize("wheel", ["wheel_locked", "wheel_held"])
def test_friction_only_takes_energy_out_of_a_swing(wheel):
    """dE/dt = psi' (J psi'' + m g l sin psi) with psi'' of the subsystem and u = 0 is -c psi'^2 - tau_c |psi'|
    with the wheel held (the gear rubs) and 0 with it locked (the model has no pivot friction)."""
    pendulum = LOCKED if wheel == "wheel_locked" else HELD
    power = sp.expand(psi_d * (pendulum.pivot_inertia * pendulum.acceleration + m * g * l * sp.sin(psi))).subs(u, 0)
    expected = -c * psi_d**2 - tau_c * psi_d * sp.sign(psi_d) if wheel == "wheel_held" else 0
    assert _same(power, expected)


def test_a_bench_built_wrong_is_caught_by_the_same_comparison(held_axle_rows):
    """Broken on purpose: the rolling energies (the wheel on the floor: M r_t^2 in the inertia) and a Coulomb
    friction with the wrong sign both differ from the full model under the bench's constraint."""
    _, phi_row = held_axle_rows
    reference = phi_row.subs({theta_dd: 0, theta_d: 0, theta: theta_0})
    rolling = constrained_residual(theta_0 + 0 * psi_t, psi_t, Energies())
    assert M in rolling.free_symbols and r_t in rolling.free_symbols
    assert not _same(rolling.subs({psi_dd: phi_dd, psi_d: phi_d, psi: phi}), reference)
    flipped = WHEEL.residual - 2 * tau_c * sp.sign(psi_d)
    assert not _same(flipped.subs({psi_dd: phi_dd, psi_d: phi_d, psi: phi}), reference)
    assert isinstance(HeldAxleEnergies(), Energies)
