"""The Euler-Lagrange derivation against sympy.physics.mechanics.LagrangesMethod on the same bodies."""
import pytest
import sympy as sp
from sympy.physics.mechanics import (LagrangesMethod, Point, ReferenceFrame, RigidBody, inertia,
                                     Lagrangian)

from enuvo_gen.derive.lagrangian import MotionEquations
from enuvo_gen.derive.symbols import (J_m, J_p, J_t, M, a, c, g, i, l, m, phi_t, r_t, t, theta_t,
                            to_plain, u)


def _lagranges_method():
    """Build the robot from frames, points and rigid bodies; energies come from mechanics itself."""
    N = ReferenceFrame("N")
    # theta and the wheel angle theta + phi are both clockwise (about -N.z) for motion towards +x.
    body = N.orientnew("body", "Axis", [-theta_t, N.z])
    wheel = N.orientnew("wheel", "Axis", [-(theta_t + phi_t), N.z])
    rotor = N.orientnew("rotor", "Axis", [-(theta_t + i * phi_t), N.z])
    O = Point("O")
    O.set_vel(N, 0)
    axle = O.locatenew("axle", r_t * (theta_t + phi_t) * N.x)
    axle.set_vel(N, axle.pos_from(O).dt(N))
    com = axle.locatenew("com", l * body.y)
    com.v2pt_theory(axle, N, body)
    wheel_body = RigidBody("wheel", axle, wheel, M, (inertia(wheel, 0, 0, J_t), axle))
    body_body = RigidBody("body", com, body, m, (inertia(body, 0, 0, J_p), com))
    rotor_body = RigidBody("rotor", axle, rotor, 0, (inertia(rotor, 0, 0, J_m), axle))
    body_body.potential_energy = m * g * com.pos_from(O).dot(N.y)
    L = Lagrangian(N, wheel_body, body_body, rotor_body)
    torque = (a * u - c * phi_t.diff(t)) * (-N.z)   # on the wheel, reaction on the body
    forces = [(wheel, torque), (body, -torque)]
    lm = LagrangesMethod(L, [theta_t, phi_t], forcelist=forces, frame=N)
    lm.form_lagranges_equations()
    return lm


@pytest.mark.slow
def test_mass_matrix_matches_lagranges_method():
    lm = _lagranges_method()
    ours = MotionEquations().mass_matrix
    theirs = to_plain(lm.mass_matrix)
    assert sp.simplify(ours - theirs) == sp.zeros(2, 2)


def test_forcing_matches_lagranges_method():
    lm = _lagranges_method()
    ours = MotionEquations().forcing
    theirs = to_plain(lm.forcing)
    assert sp.simplify(ours - theirs) == sp.zeros(2, 1)


def test_independent_route_can_disagree():
    """A wrong inertia in the reference route must show up (the comparison is not vacuous)."""
    lm = _lagranges_method()
    ours = MotionEquations().mass_matrix
    wrong = to_plain(lm.mass_matrix).subs(J_m, 2 * J_m)
    assert sp.simplify(ours - wrong) != sp.zeros(2, 2)


def test_coordinates_are_mechanics_dynamicsymbols():
    """derive.symbols writes t, theta(t), phi(t) out (no sympy.physics import); they are the same objects."""
    from sympy.physics.mechanics import dynamicsymbols

    assert t == dynamicsymbols._t
    assert theta_t == dynamicsymbols("theta") and phi_t == dynamicsymbols("phi")
    assert theta_t.diff(t) == dynamicsymbols("theta", 1)
