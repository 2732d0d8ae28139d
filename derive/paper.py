r"""The paper's equations AS PRINTED (Sections 2-5, plus the LQ gain of 6.3), one entry each.

Nothing here is used to build the model: each entry is the printed text turned into SymPy
symbol by symbol, including its typos, so that :mod:`derive.verify` can compare it with the
derivation. ``quote`` is a short excerpt of the print (LaTeX as extracted from the PDF).

Printed equations that refer to :math:`M_0 \ldots M_4` are written with the *derived* coefficients
(each coefficient is checked in its own entry), so a structural verdict does not inherit a
coefficient's erratum.
"""
from dataclasses import dataclass
from typing import Any

import sympy as sp

from . import backstepping as bs
from . import differentiator as df
from .model import derivation
from .symbols import (PLANT_PARAMETERS, J_m, J_p, J_t, M, a, c, g, i, l, m, phi, phi_d, phi_dd, r_t, theta, theta_d,
                      theta_dd, u, u_0)

__all__ = ["PrintedEquation", "printed_equations", "PRINTED_K", "PRINTED_PLANT", "concrete", "latex_names"]

# Display symbols for corrected forms, written the way the paper writes them; CONCRETE maps them
# to the derivation so every corrected form is checked, not just typed.
M_0, M_1, M_2, M_3, M_4 = (sp.Symbol(f"M_{k}") for k in range(5))
M_00, M_20 = sp.Symbol("M_0(0)"), sp.Symbol("M_2(0)")
e_1, e_2, xi_s, delta_s, V_1 = sp.symbols("e_1 e_2 xi delta V_1")
gtilde_d, Gammatilde_d = sp.symbols("gtildedot Gammatildedot", real=True)
g_tilde_s, Gamma_tilde_s = sp.symbols("gtilde Gammatilde")


def latex_names() -> dict[sp.Symbol, str]:
    """How the plain boundary Symbols are written in the paper (for sympy.latex(symbol_names=...))."""
    return {theta_d: r"\dot\theta", theta_dd: r"\ddot\theta", phi_d: r"\dot\phi", phi_dd: r"\ddot\phi",
            gtilde_d: r"\dot{\tilde g}", Gammatilde_d: r"\dot{\tilde\Gamma}", bs.g_s: r"g(\theta)",
            bs.g_hat: r"\hat g", bs.Gamma_hat: r"\hat\Gamma", bs.phi_int: r"\int\phi", xi_s: r"\xi",
            M_00: r"M_0(0)", M_20: r"M_2(0)"}


def concrete() -> dict[sp.Symbol, sp.Expr]:
    """Display symbol -> derived expression (used to check corrected forms)."""
    me = derivation().motion
    base = bs.Backstepping()
    return {M_0: me.M0, M_1: me.M1, M_2: me.M2, M_3: me.M3, M_4: me.M4,
            M_00: me.M0.subs(theta, 0), M_20: me.M2.subs(theta, 0),
            e_1: base.e1, e_2: base.e2, xi_s: base.xi}


#: Section 6's plant parameters as printed, plus gravity (the paper uses g in M4 without a value).
#: The same numbers as enuvo_gen/data/paper.toml (a test checks that they agree); derive/ cannot
#: read that file (it never imports enuvo_gen), and the checks sample parameters around these.
PRINTED_PLANT = dict(zip(PLANT_PARAMETERS,
                         (0.5392, 0.071, 2.16e-3, 8.632e-5, 1.30e-7, 0.1073, 0.02485, 1.0e-4, 30.0, 0.0627,
                          9.81)))

#: Section 6.3's LQ gain as printed (order and sign convention not printed).
PRINTED_K = (19.0876, 0.1732, 2.25220, 0.1991)


@dataclass(frozen=True)
class PrintedEquation:
    """One printed equation: ``expr`` is (lhs - rhs) for equations, the value for definitions."""

    id: str
    where: str
    quote: str
    expr: Any                  # a SymPy expression, matrix or number
    kind: str = "expression"   # "expression", "equation" or "sign"
    erratum_reason: str = ""   # why the print differs, if the check finds that it does
    text_erratum: str = ""     # an error in the surrounding text (e.g. a wrong reference)
    corrected: tuple = ()      # corrected form: sp.Eq(s) in display symbols (checked by verify)
    note: str = ""             # remarks that hold either way (ambiguity, assumptions)


def printed_equations() -> list[PrintedEquation]:
    """All entries in the paper's order."""
    me = derivation().motion
    M0, M1, M2, M3, M4 = me.M0, me.M1, me.M2, me.M3, me.M4
    cos, sin = sp.cos, sp.sin
    A_p = M0 - M1 * M2 / M0
    base = bs.Backstepping()
    e1, e2, x1, xi = base.e1, base.e2, bs.x_1, base.xi
    g_, h_, G_ = bs.g_s, bs.h_s, bs.Gamma_s
    gt, Gt = g_ - bs.g_hat, G_ - bs.Gamma_hat
    gtd, Gtd = sp.symbols("gtildedot Gammatildedot", real=True)
    M00, M10, M20 = (e.subs(theta, 0) for e in (M0, M1, M2))
    delta_printed = a * M20 / (M00 - M10 * M20)
    out = [
        PrintedEquation("M0", "Section 2", r"M_0(\theta) = (M+m)r_t^2 + mlr_t\cos\theta + J_t + iJ_m",
                        (M + m) * r_t**2 + m * l * r_t * cos(theta) + J_t + i * J_m),
        PrintedEquation("M1", "Section 2", r"M_1 = (M+m)r_t^2 + J_t + i^2 J_m",
                        (M + m) * r_t**2 + J_t + i**2 * J_m),
        PrintedEquation("M2", "Section 2",
                        r"M_2(\theta) = (M+m)r_t^2 + 2mlr_t\cos\theta + ml^2 + J_p + J_t + J_m",
                        (M + m) * r_t**2 + 2 * m * l * r_t * cos(theta) + m * l**2 + J_p + J_t + J_m),
        PrintedEquation("M3", "Section 2", r"M_3(\theta) = mlr_t\sin\theta", m * l * r_t * sin(theta)),
        PrintedEquation("M4", "Section 2", r"M_4(\theta) = mgl\sin\theta", m * g * l * sin(theta)),
        PrintedEquation("eq1", "(1)", r"M_0\ddot\theta - M_3\dot\theta^2 + M_1\ddot\phi + c\dot\phi = au",
                        M0 * theta_dd - M3 * theta_d**2 + M1 * phi_dd + c * phi_d - a * u, "equation"),
        PrintedEquation("eq2", "(2)", r"M_2\ddot\theta - M_3\dot\theta^2 - M_4(\theta)\theta + M_0\ddot\phi = 0",
                        M2 * theta_dd - M3 * theta_d**2 - M4 * theta + M0 * phi_dd, "equation",
                        corrected=(sp.Eq(M_2 * theta_dd - M_3 * theta_d**2 - M_4 + M_0 * phi_dd, 0),),
                        erratum_reason="typesetting: the gravity term is -M_4(theta), not -M_4(theta)*theta "
                                       "(M_4 = mgl sin(theta) is already the gravity torque)"),
        PrintedEquation("phi_eliminated", "Section 2, after (2)",
                        r"Substituting (2) into eq:(3), we have M_0\ddot\theta - M_3\dot\theta^2 + "
                        r"\frac{M_1}{M_0}\{-M_2\ddot\theta + M_3\dot\theta^2 + M_4\} + c\dot\phi = au",
                        M0 * theta_dd - M3 * theta_d**2 + M1 / M0 * (-M2 * theta_dd + M3 * theta_d**2 + M4)
                        + c * phi_d - a * u, "equation",
                        text_erratum="wrong reference: the text says 'Substituting (2) into eq:(3)'; it is "
                                     "(2) solved for phi'' substituted into (1)"),
        PrintedEquation("input_substitution", "Section 2", r"u = u_0 + (c/a)\phi",
                        u - (u_0 + (c / a) * phi), "equation",
                        corrected=(sp.Eq(u, u_0 + (c / a) * phi_d),),
                        erratum_reason="typo: the friction term of (1) is c*phi', so the input change that "
                                       "cancels it is u = u0 + (c/a)*phi' (with phi it does not cancel)"),
        PrintedEquation("reduced_form", "Section 2", r"g(\theta)\ddot\theta = u_0 - h(\theta)",
                        (A_p / a) * theta_dd - (u_0 - (M3 * (M1 / M0 - 1) * theta_d**2 + M1 * M4 / M0) / a),
                        "equation",
                        note="holds with the corrected input change u = u0 + (c/a)phi'; h depends on "
                             "theta' as well, so 'h(theta)' is an abbreviation"),
        PrintedEquation("g", "Section 2", r"g(\theta) = A(\theta)/a", A_p / a),
        PrintedEquation("h", "Section 2", r"h(\theta) = \frac1a(B(\theta)\dot\theta^2 + C(\theta))",
                        (M3 * (M1 / M0 - 1) * theta_d**2 + M1 * M4 / M0) / a,
                        note="h is a function of (theta, theta'), not of theta alone"),
        PrintedEquation("A", "Section 2", r"A(\theta) = M_0(\theta) - \frac{M_1M_2(\theta)}{M_0(\theta)}", A_p),
        PrintedEquation("B", "Section 2", r"B(\theta) = M_3(\theta)\{\frac{M_1}{M_0(\theta)} - 1\}",
                        M3 * (M1 / M0 - 1)),
        PrintedEquation("C", "Section 2", r"C(\theta) = \frac{M_1M_4(\theta)}{M_0(\theta)}", M1 * M4 / M0),
        PrintedEquation("eq5", "(5)", r"e_1 = \theta_{ref} - \theta", bs.theta_ref - theta),
        PrintedEquation("eq6", "(6)", r"\alpha = c_1e_1 + \dot\theta_{ref} + \lambda_1x_1",
                        bs.c_1 * e1 + bs.theta_ref_d + bs.lambda_1 * x1),
        PrintedEquation("x1_dynamics", "Section 3.1, step 1",
                        r"\ddot x_1 + c_1\dot x_1 + \lambda_1x_1 = 0 (when \omega \equiv \alpha)",
                        sp.Symbol("x1_dd") + bs.c_1 * sp.Symbol("x1_d") + bs.lambda_1 * x1, "equation"),
        PrintedEquation("V1", "Section 3.1, step 1", r"V_1 = \frac{\dot\lambda_1}{2}x_1^2 + \frac12e_1^2",
                        sp.Symbol("lambda_1_dot") / 2 * x1**2 + e1**2 / 2,
                        corrected=(sp.Eq(V_1, bs.lambda_1 / 2 * x1**2 + e_1**2 / 2),),
                        erratum_reason="typo: the weight of x_1^2 is lambda_1/2, not the time derivative "
                                       "of lambda_1 (a constant); only lambda_1/2 gives the printed V1_dot"),
        PrintedEquation("V1_dot", "Section 3.1, step 1/2",
                        r"\dot V_1 = e_1(\lambda_1x_1 + \dot e_1) = -c_1e_1^2 + e_1e_2",
                        -bs.c_1 * e1**2 + e1 * e2),
        PrintedEquation("eq7", "(7)", r"e_2 = \alpha - \omega", base.alpha - bs.omega),
        PrintedEquation("e1_dot", "Section 3.1, step 2", r"\dot e_1 = -c_1e_1 - \lambda_1x_1 + e_2",
                        -bs.c_1 * e1 - bs.lambda_1 * x1 + e2,
                        note="the line before it prints '\\sigma = \\omega = \\alpha - e_2': sigma is a "
                             "typo for theta'"),
        PrintedEquation("g_e2_dot", "Section 3.1, step 2",
                        r"g\dot e_2 = g(-c_1^2e_1 - c_1\lambda_1x_1 + c_1e_2 + \ddot\theta_{ref} + \lambda_1e_1) - (u_0 - h)",
                        g_ * (-bs.c_1**2 * e1 - bs.c_1 * bs.lambda_1 * x1 + bs.c_1 * e2 + bs.theta_ref_dd
                              + bs.lambda_1 * e1) - (u_0 - h_)),
        PrintedEquation("V2_dot", "Section 3.1, step 2",
                        r"\dot V_2 = -c_1e_1^2 + e_1e_2 + e_2\dot e_2",
                        -bs.c_1 * e1**2 + e1 * e2 + e2 * sp.Symbol("e2_dot")),
        PrintedEquation("eq8", "(8)", r"\dot e_2 = -c_2e_2 - e_1 \Rightarrow \dot V_2 = -c_1e_1^2 - c_2e_2^2 < 0",
                        -bs.c_1 * e1**2 - bs.c_2 * e2**2,
                        note="V2 also contains lambda_1 x_1^2/2 and V2_dot has no x_1 term: V2_dot is only "
                             "negative semidefinite in (x_1, e_1, e_2); '< 0' holds for (e_1, e_2) != 0 and "
                             "convergence of x_1 follows from x_1'' + c_1 x_1' + lambda_1 x_1 = 0"),
        PrintedEquation("eq9", "(9)",
                        r"u_0 = g\{\xi + \Gamma\}, \xi = (1 - c_1^2 + \lambda_1)e_1 + (c_1 + c_2)e_2 "
                        r"- c_1\lambda_1x_1 + \ddot\theta_{ref}, \Gamma = h/g",
                        g_ * ((1 - bs.c_1**2 + bs.lambda_1) * e1 + (bs.c_1 + bs.c_2) * e2
                              - bs.c_1 * bs.lambda_1 * x1 + bs.theta_ref_dd + h_ / g_)),
        PrintedEquation("adaptive_e2_dot", "Section 3.2",
                        r"\dot e_2 = -e_1 - c_2e_2 + \frac{\tilde g}{g}(\xi + \hat\Gamma) + \tilde\Gamma",
                        -e1 - bs.c_2 * e2 + gt / g_ * (xi + bs.Gamma_hat) + Gt,
                        note="the print writes q for g in places (\\tilde q, \\frac1q): OCR/typesetting"),
        PrintedEquation("V3_dot", "Section 3.2",
                        r"\dot V_3 = -c_1e_1^2 - c_2e_2^2 + \tilde g\{\frac1g(\xi+\hat\Gamma)e_2 + "
                        r"\frac1{\gamma_1}\dot{\tilde g}\} + \tilde\Gamma(e_2 + \frac1{\gamma_2}\dot{\tilde\Gamma})",
                        -bs.c_1 * e1**2 - bs.c_2 * e2**2 + gt * ((xi + bs.Gamma_hat) * e2 / g_ + gtd / bs.gamma_1)
                        + Gt * (e2 + Gtd / bs.gamma_2)),
        PrintedEquation("update_law_exact", "Section 3.2",
                        r"\dot{\tilde g} = -\gamma_1\frac1a(\xi + \hat\Gamma)e_2, \dot{\tilde\Gamma} = -\gamma_2e_2",
                        sp.Matrix([-bs.gamma_1 / a * (xi + bs.Gamma_hat) * e2, -bs.gamma_2 * e2]),
                        corrected=(sp.Eq(gtilde_d, -bs.gamma_1 / g_ * (xi_s + bs.Gamma_hat) * e_2),
                                   sp.Eq(Gammatilde_d, -bs.gamma_2 * e_2)),
                        erratum_reason="typo: 1/a must be 1/g; only with 1/g does the g-tilde bracket of "
                                       "V3_dot vanish (with 1/a it leaves g~ e2 (xi+Gammahat)(1/g - 1/a))"),
        PrintedEquation("update_law_approx", "Section 3.2",
                        r"\dot{\hat g} \approx \gamma_3e_2(\xi+\hat\Gamma), \dot{\hat\Gamma} \approx \gamma_2e_2, "
                        r"\gamma_2, \gamma_3 positive", sp.Integer(1), "sign",
                        corrected=(sp.Eq(bs.gamma_3, bs.gamma_1 / g_),),
                        erratum_reason="sign: with g~' = -ghat' the exact law gives ghat' = (gamma_1/g) e2 "
                                       "(xi+Gammahat), so gamma_3 = gamma_1/g has the sign of g, which is "
                                       "negative at the paper's parameters; a positive gamma_3 makes the "
                                       "g~ term of V3_dot positive. Corrected: gamma_3 = gamma_1/g < 0 "
                                       "(enuvo-gen uses copysign(|gamma_3|, g(0)))",
                        note="the law also needs g and Gamma slowly varying; Gamma ~ -104 theta rad/s^2 "
                             "near the upright is not"),
        PrintedEquation("wheel_dynamics", "Section 4",
                        r"M_0(\theta)\ddot\phi = -M_2(\theta)\ddot\theta + M_3(\theta)\dot\theta^2 + M_4(\theta)",
                        M0 * phi_dd + M2 * theta_dd - M3 * theta_d**2 - M4, "equation",
                        note="this is the corrected (2) (with M_4, not M_4 theta)"),
        PrintedEquation("wheel_substituted", "Section 4",
                        r"Substituting (3): M_0\ddot\phi = -\frac{M_2(\theta)}{a(\theta)}(u_0 - h) + M_3\dot\theta^2 + M_4",
                        M0 * phi_dd - (-M2 / sp.Function("a")(theta) * (u_0 - h_) + M3 * theta_d**2 + M4),
                        "equation",
                        corrected=(sp.Eq(M_0 * phi_dd, -M_2 / g_ * (u_0 - h_) + M_3 * theta_d**2 + M_4),),
                        erratum_reason="typo and wrong reference: theta'' = (u0 - h)/g from (4), so the "
                                       "factor is M_2/g(theta), not M_2/a(theta); the substitution is of (4), "
                                       "not (3)"),
        PrintedEquation("eq10", "(10)", r"\ddot\phi \approx \delta u_0 (\theta \approx 0)",
                        sp.Symbol("delta") * u_0,
                        note="(10) keeps only the u0 term at the upright; the linearisation also has a "
                             "theta term (see derive --json: A_lin[3][0]), which (10) drops"),
        PrintedEquation("delta", "(10)", r"\delta = \frac{aM_2(0)}{M_0(0) - M_1(0)M_2(0)}", delta_printed,
                        corrected=(sp.Eq(delta_s, -a * M_20 / (M_00**2 - M_1 * M_20)),),
                        erratum_reason="dimension and sign: M_0 is an inertia and M_1 M_2 an inertia squared; "
                                       "the derivation gives delta = -a M_2(0)/(M_0(0)^2 - M_1 M_2(0)) "
                                       "= a M_2(0)/(M_1 M_2(0) - M_0(0)^2)"),
        PrintedEquation("delta_sign", "(10)", r"\delta = \ldots < 0", sp.Integer(-1), "sign",
                        corrected=(sp.StrictGreaterThan(delta_s, 0),),
                        erratum_reason="sign: delta > 0 for every physical parameter set (its denominator "
                                       "M_1 M_2(0) - M_0(0)^2 is the mass-matrix determinant); the printed "
                                       "formula is positive at the paper's values as well"),
        PrintedEquation("total_input", "Section 4",
                        r"u_0 = \hat g(\xi+\hat\Gamma) + (c/a)\dot\phi + q_1\phi + q_2\dot\phi + q_3\int\phi "
                        r"= \hat g(\xi+\hat\Gamma) + q_1\phi + q_2'\dot\phi + q_3\int\phi",
                        u_0 - (bs.g_hat * (xi + bs.Gamma_hat) + (c / a) * phi_d + bs.q_1 * phi
                               + bs.q_2 * phi_d + bs.q_3 * bs.phi_int), "equation",
                        corrected=(sp.Eq(u, bs.g_hat * (xi_s + bs.Gamma_hat) + (c / a) * phi_d + bs.q_1 * phi + bs.q_2 * phi_d
                                         + bs.q_3 * bs.phi_int),),
                        erratum_reason="notation: the left side is the motor current u (the sum includes the "
                                       "friction compensation (c/a)phi' of u = u0 + (c/a)phi'), not u0; "
                                       "q_2' = q_2 + c/a",
                        note="the text calls q_1 phi + q_2 phi' + q_3 int(phi) 'PD-type'; it is PID"),
        PrintedEquation("eq14", "Section 5 (unnumbered)",
                        r"\dot{\hat x} = -k(\hat x - x) + \hat\theta_1 - \hat\epsilon\,\mathrm{sgn}(\hat x - x)",
                        -df.k * (df.x_hat - df.x_meas) + df.theta1_hat - df.eps_hat * sp.sign(df.x_hat - df.x_meas)),
        PrintedEquation("eq15", "Section 5 (unnumbered)",
                        r"\dot{\hat\theta}_1 = -\gamma(\hat x - x), \dot{\hat\epsilon} = |\hat x - x|",
                        sp.Matrix([-df.gamma * (df.x_hat - df.x_meas), sp.Abs(df.x_hat - df.x_meas)])),
        PrintedEquation("eq16", "(16)", r"\hat\theta_1(t) = -\int_0^t\gamma(\hat x - x)d\tau",
                        -df.gamma * (df.x_hat - df.x_meas),
                        note="holds with theta1hat(0) = 0 (compared as a rate)"),
        PrintedEquation("eq17", "(17)",
                        r"\dot e = -ke + \tilde\theta_1(t) - \hat\epsilon(t)\mathrm{sgn}(e) - \epsilon(t)",
                        -df.k * (df.x_hat - df.x_meas) + (df.theta1_hat - df.theta_10)
                        - df.eps_hat * sp.sign(df.x_hat - df.x_meas) - df.epsilon),
        PrintedEquation("eq17_stability", "Section 5 (claim of [9], not printed)",
                        r"(convergence is claimed; no Lyapunov function is printed) "
                        r"W' = -ke^2 - \epsilon e - \epsilon_0|e| \le -ke^2",
                        -df.k * (df.x_hat - df.x_meas)**2 - df.epsilon * (df.x_hat - df.x_meas)
                        - df.epsilon_0 * sp.Abs(df.x_hat - df.x_meas),
                        note="with W = e^2/2 + (theta1hat-theta_10)^2/(2 gamma) + (epsilonhat-epsilon_0)^2/2, "
                             "W' = -k e^2 - epsilon e - epsilon_0 |e| <= -k e^2 when |epsilon| <= epsilon_0 "
                             "and theta_10 is constant"),
        PrintedEquation("lq_gain", "Section 6.3",
                        r"K = [19.0876\ 0.1732\ 2.25220\ 0.1991] (claimed: the LQ controller stabilises)",
                        sp.Integer(1), "sign",
                        note="neither the sign convention nor the state order is printed; only u = +K z "
                             "with z = (theta, phi, theta', phi') stabilises the derived linearisation"),
    ]
    return out
