r"""Verdicts: each printed equation of :mod:`derive.paper` against the derivation.

A comparison is ``simplify(derived - printed) == 0``; when simplify cannot decide, both sides are
evaluated at seeded random points (parameters near the paper's values, other symbols in
[-1, 1]). Lyapunov claims are checked by differentiating along the closed loop
(:class:`derive.backstepping.TimeDerivative`). Sign claims are evaluated at the given parameters.
"""
import keyword
import random
from dataclasses import dataclass
from functools import lru_cache

from typing import Any, Mapping

import sympy as sp

from . import backstepping as bs
from . import differentiator as df
from .model import build_model, derivation
from .paper import PRINTED_K, PRINTED_PLANT, PrintedEquation, concrete, latex_names, printed_equations
from .symbols import a, phi_d, phi_dd, theta, theta_d, theta_dd, to_plain, u, u_0

__all__ = ["Verdict", "compare", "equivalent", "derived_forms", "symbolic_forms", "sign_forms", "prepared_print",
           "corrected_form", "verify_symbolic", "verify_all", "self_checks_symbolic", "self_checks", "SIGN_IDS"]

#: Entries whose verdict depends on the parameter values (sign claims evaluated at them); every other
#: verdict is a property of the symbolic derivation alone (the numeric test samples near PRINTED_PLANT).
SIGN_IDS = ("update_law_approx", "delta_sign", "lq_gain")



@dataclass(frozen=True)
class Verdict:
    id: str
    where: str
    verdict: str        # "holds" or "erratum"
    printed: str
    derived: str
    note: str
    method: str = ""    # how it was decided: "exact", "numeric" (30-digit sampling), "sign", or ""
    corrected: str = ""          # corrected form in the paper's symbols (SymPy syntax), errata only
    corrected_latex: str = ""
    corrected_checked: bool | None = None   # True/False: the corrected form equals the derivation; None: n/a

    def as_dict(self) -> dict[str, str]:
        return {"id": self.id, "where": self.where, "verdict": self.verdict,
                "printed": self.printed, "derived": self.derived, "note": self.note,
                "corrected": self.corrected}


def _flat(expr: Any) -> list[Any]:
    if isinstance(expr, sp.MatrixBase):
        return list(expr)
    return [sp.sympify(expr)]


def compare(derived: Any, printed: Any, points: int = 12, seed: int = 20261213) -> str | None:
    """``None`` when the two expressions (or matrices) differ, else how equality was shown.

    A seeded numeric evaluation at 30 digits (relative tolerance 1e-20) rejects differences
    cheaply. What it calls equal is then tried exactly (common denominator and expansion, with
    sin and cos as independent symbols): ``"exact"`` if that gives 0, ``"numeric"`` where it
    cannot decide (trigonometric identities such as sin^2 + cos^2 = 1). Full ``simplify`` per entry
    was the first design; it took over a minute for the paper and never changed a verdict.
    """
    d, p = _flat(derived), _flat(printed)
    if len(d) != len(p):
        return None
    if not all(_numerically_zero(de, pe, points, seed) for de, pe in zip(d, p)):
        return None
    exact = all(_rationally_zero(sp.sympify(de) - sp.sympify(pe)) for de, pe in zip(d, p))
    return "exact" if exact else "numeric"


def _rationally_zero(difference: sp.Expr) -> bool:
    """``difference`` is 0 as a rational function of its atoms (sin and cos independent symbols).

    Over one common denominator (``together``) a rational function is zero exactly when its expanded
    numerator is: the same decision as ``expand(cancel(...)) == 0``, without cancel's polynomial gcds
    (three times faster for the paper; the verdicts and their methods are the same).
    """
    numerator, _ = sp.fraction(sp.together(difference))
    return sp.expand(numerator) == 0


def equivalent(derived: Any, printed: Any, points: int = 12, seed: int = 20261213) -> bool:
    """True when the two expressions (or matrices) are identical as functions (see :func:`compare`)."""
    return compare(derived, printed, points, seed) is not None


def _numerically_zero(de: Any, pe: Any, points: int, seed: int) -> bool:
    """Both sides agree at seeded random points, to 30-digit working precision.

    The difference is compared with the size of the terms it is made of (the top-level terms of
    both sides), not with the sides' values: that also decides a side that is exactly 0, such as
    ``sin^2 + cos^2 - 1`` against 0, where only rounding noise of the terms remains.
    """
    import mpmath

    rng = random.Random(seed)
    de, pe = sp.sympify(de), sp.sympify(pe)
    terms_d, terms_p = sp.Add.make_args(de), sp.Add.make_args(pe)
    free = sorted((de.free_symbols | pe.free_symbols), key=lambda s: s.name)
    # Replacing every symbol by a Dummy rebuilds the expressions (two thirds of the time here); it is
    # only needed when two symbols share a name or a name is no Python identifier.
    names = [s.name for s in free]
    plain = len(set(names)) == len(names) and all(n.isidentifier() and not keyword.iskeyword(n) for n in names)
    f = sp.lambdify(free, list(terms_d) + list(terms_p), modules="mpmath", dummify=not plain, docstring_limit=0)
    n_d = len(terms_d)
    with mpmath.workdps(30):
        for _ in range(points):
            args = []
            for s in free:
                if s in PRINTED_PLANT:
                    args.append(mpmath.mpf(PRINTED_PLANT[s] * rng.uniform(0.5, 1.5)))
                elif s.is_positive:
                    args.append(mpmath.mpf(rng.uniform(0.1, 2.0)))
                else:
                    args.append(mpmath.mpf(rng.uniform(-1.0, 1.0)))
            values = f(*args)
            difference = mpmath.fsum(values[:n_d]) - mpmath.fsum(values[n_d:])
            size = mpmath.fsum(abs(v) for v in values)
            if abs(difference) > mpmath.mpf("1e-20") * size:
                return False
    return True


def _solve_for(eq: sp.Expr, var: sp.Symbol) -> sp.Expr:
    sols = sp.solve(sp.Eq(eq, 0), var)
    if len(sols) != 1:
        raise ArithmeticError(f"expected one solution for {var}, got {sols}")
    return sols[0]


def _solve_linear(eq: sp.Expr, var: sp.Symbol) -> sp.Expr:
    r"""The solution of ``eq = 0`` for ``var``, which must enter linearly: over one denominator,
    :math:`-eq|_{var=0} / \partial_{var} eq`.

    For the brackets of the exact update laws this is the very expression :func:`_solve_for` gives
    (solve simplifies its solution), in a twentieth of the time; for (8) and (9) it is not.
    """
    slope = sp.diff(eq, var)
    if slope == 0 or slope.has(var):
        raise ArithmeticError(f"expected an equation linear in {var}, got {eq}")
    return sp.together(-eq.subs(var, 0) / slope)


def derived_forms(values: Mapping[sp.Symbol, float]) -> dict[str, Any]:
    """The derivation's form of each entry, keyed by id (numbers for sign entries)."""
    return {**symbolic_forms(), **sign_forms(values)}


def sign_forms(values: Mapping[sp.Symbol, float], model: Any = None) -> dict[str, sp.Integer]:
    """The sign entries (``SIGN_IDS``) at the parameter ``values``: +1 or -1 each.

    Uses only g, delta and the linearisation of ``model`` (default: the derived :class:`Model`), so it
    is cheap with a model from a cache.
    """
    if model is None:
        model = build_model()
    # Only signs are needed: substitute 15-digit Floats (xreplace, ten times faster than subs).
    floats = {s: sp.Float(v) for s, v in values.items()}
    A_lin, B_lin = model.A_lin.xreplace(floats), model.B_lin.xreplace(floats)
    # u = +K z with z = model.lq_state, reordered to the plant state x = model.state.
    K_x = sp.Matrix([[PRINTED_K[list(model.lq_state).index(x)] for x in model.state]])
    poles = (A_lin + B_lin * K_x).charpoly().nroots()
    lq_stable = max(sp.re(p) for p in poles) < 0
    g0 = float(model.g.xreplace({theta: sp.Integer(0), theta_d: sp.Integer(0)}).xreplace(floats))
    delta_value = float(model.delta.xreplace(floats))
    return {
        "update_law_approx": sp.Integer(1 if g0 > 0 else -1),
        "delta_sign": sp.Integer(1 if delta_value > 0 else -1),
        "lq_gain": sp.Integer(1 if lq_stable else -1),
    }


def symbolic_forms() -> dict[str, Any]:
    """The derivation's form of every entry except the sign entries; independent of parameter values."""
    return dict(_symbolic_forms())


# The parameter-independent results below are pure functions of derive/'s code: computed once per process
# (like build_model), so a process that verifies twice (a second parameter file, the tests) pays once.
# The public functions hand out copies; the Verdicts in them are frozen.
@lru_cache(maxsize=1)
def _symbolic_forms() -> dict[str, Any]:
    steps = derivation()
    me, red, wheel = steps.motion, steps.reduced, steps.wheel
    res = me.euler_lagrange.residuals
    base = bs.Backstepping()
    adaptive = bs.AdaptiveBackstepping(base)
    e1, e2 = base.e1, base.e2
    gtd, Gtd = sp.symbols("gtildedot Gammatildedot", real=True)

    # Lyapunov and error-rate claims, by differentiation along the loop.
    open_loop = base.open_loop
    e2_dot_open = open_loop(e2)
    omega_d_for_eq8 = _solve_for(e2_dot_open - (-bs.c_2 * e2 - e1), bs.omega_d)
    u0_for_eq8 = _solve_for(bs.g_s * base.closed_loop(u_0)(e2) - bs.g_s * (-bs.c_2 * e2 - e1), u_0)
    V3_rate = adaptive.closed_loop(gtd, Gtd)(adaptive.V3)
    # V3_dot + c1 e1^2 + c2 e2^2 = g~ P + Gamma~ Q with P free of ghat and Q free of Gamma, so
    # P = -dR/dghat and Q = dR/dGamma; the exact law sets both brackets to zero.
    R = V3_rate + bs.c_1 * e1**2 + bs.c_2 * e2**2
    exact_gtd = _solve_linear(-sp.diff(R, bs.g_hat), gtd)
    exact_Gtd = _solve_linear(sp.diff(R, bs.Gamma_s), Gtd)
    W = df.Differentiator().lyapunov()
    W_rate = bs.TimeDerivative({
        df.x_hat: df.Differentiator().x_hat_rate, df.x_meas: df.theta_10 + df.epsilon,
        df.theta1_hat: df.Differentiator().theta1_hat_rate, df.eps_hat: df.Differentiator().eps_hat_rate,
    })(W)
    return {
        "M0": me.M0, "M1": me.M1, "M2": me.M2, "M3": me.M3, "M4": me.M4,
        "eq1": res[1], "eq2": res[0],
        "phi_eliminated": red.eq1_with_phi_dd_eliminated,
        "input_substitution": u - red.input_substitution,
        "reduced_form": red.residual,
        "g": red.g, "h": red.h, "A": red.A, "B": red.B, "C": red.C,
        "eq5": e1, "eq6": base.alpha,
        "x1_dynamics": sp.Integer(0),
        "V1": base.V1,
        "V1_dot": open_loop(base.V1),
        "eq7": e2,
        "e1_dot": open_loop(e1),
        "g_e2_dot": bs.g_s * base.closed_loop(u_0)(e2),
        "V2_dot": open_loop(base.V2),
        "eq8": open_loop(base.V2).subs(bs.omega_d, omega_d_for_eq8),
        "eq9": u0_for_eq8,
        "adaptive_e2_dot": adaptive.closed_loop(gtd, Gtd)(e2),
        "V3_dot": V3_rate,
        "update_law_exact": sp.Matrix([exact_gtd, exact_Gtd]),
        "wheel_dynamics": res[0],
        "wheel_substituted": me.M0 * phi_dd - (-me.M2 / bs.g_s * (u_0 - bs.h_s) + me.M3 * theta_d**2 + me.M4),
        "eq10": wheel.phi_dd.subs({theta: 0, theta_d: 0}),
        "delta": wheel.delta,
        "total_input": u - (adaptive.u_a + bs.WheelTerm().u_w),
        "eq14": df.Differentiator().x_hat_rate,
        "eq15": sp.Matrix([df.Differentiator().theta1_hat_rate, df.Differentiator().eps_hat_rate]),
        "eq16": df.Differentiator().theta1_hat_rate,
        "eq17": df.Differentiator().error_rate(),
        "eq17_stability": W_rate,
    }


def prepared_print(entry: PrintedEquation, forms: dict) -> sp.Expr:
    """Printed expression with the substitutions its comparison needs."""
    expr = entry.expr
    base = bs.Backstepping()
    if entry.id == "x1_dynamics":
        # omega == alpha: x1' = e1 and x1'' = e1' = theta_ref' - alpha.
        expr = expr.subs({sp.Symbol("x1_dd"): bs.theta_ref_d - base.alpha, sp.Symbol("x1_d"): base.e1})
    elif entry.id == "V2_dot":
        expr = expr.subs(sp.Symbol("e2_dot"), base.open_loop(base.e2))
    elif entry.id == "wheel_substituted":
        expr = expr.subs(sp.Function("a")(theta), a)   # read the print's a(theta) as the torque gain
    elif entry.id == "eq10":
        expr = expr.subs(sp.Symbol("delta"), forms["delta"])
    return expr


def _verdict(entry: PrintedEquation, forms: dict, substitutions: dict | None) -> Verdict:
    derived = forms[entry.id]
    printed = prepared_print(entry, forms)
    method: str | None
    if entry.kind == "sign":
        holds = sp.sign(printed) == sp.sign(derived)   # entry.expr is the claimed sign
        method = "sign"
    else:
        method = compare(derived, printed)
        holds = method is not None
    if holds and entry.text_erratum:
        verdict, note = "erratum", f"the equation holds, but {entry.text_erratum}"
    elif holds:
        verdict, note = "holds", entry.note
    else:
        reason = entry.erratum_reason or "differs from the derivation (no explanation recorded)"
        verdict, note = "erratum", reason + (f"; {entry.note}" if entry.note else "")
    corrected, latex, checked = corrected_form(entry, derived, substitutions or {})
    return Verdict(entry.id, entry.where, verdict, sp.sstr(entry.expr),
                   sp.sstr(derived), note, method or "numeric", corrected, latex, checked)


def verify_symbolic() -> dict[str, Any]:
    """Every entry in the paper's order, id -> its :class:`Verdict`, independent of the parameter values;
    a sign entry (``SIGN_IDS``) maps to its printed entry instead, to be evaluated at the parameters.

    This is the expensive part of :func:`verify_all` (seconds, once per process); callers may cache it
    (it pickles).
    """
    return dict(_verify_symbolic())


@lru_cache(maxsize=1)
def _verify_symbolic() -> dict[str, Any]:
    forms = _symbolic_forms()
    substitutions = concrete()
    return {entry.id: entry if entry.id in SIGN_IDS else _verdict(entry, forms, substitutions)
            for entry in printed_equations()}


def verify_all(values: Mapping[sp.Symbol, float] | None = None, symbolic: dict[str, Any] | None = None,
               model: Any = None) -> list[Verdict]:
    """One :class:`Verdict` per printed entry, in the paper's order.

    ``symbolic``: a result of :func:`verify_symbolic` to reuse; ``model``: the :class:`Model` the sign
    entries are evaluated on (default: derived here). Sign entries are always evaluated at ``values``.
    """
    values = dict(PRINTED_PLANT if values is None else values)
    symbolic = verify_symbolic() if symbolic is None else symbolic
    signs = sign_forms(values, model)
    return [_verdict(entry, signs, None) if entry_id in SIGN_IDS else entry
            for entry_id, entry in symbolic.items()]


def corrected_form(entry: PrintedEquation, derived: object, substitutions: dict) -> tuple[str, str, bool | None]:
    """(SymPy text, LaTeX, checked) of an entry's corrected form; checked against the derivation.

    For an equation entry the check compares lhs - rhs with the derived residual, otherwise the
    right-hand sides with the derived expression(s). Sign entries are shown, not checked here:
    their verdict already is the check.
    """
    if not entry.corrected:
        return "", "", None
    text = ", ".join(sp.sstr(c) for c in entry.corrected)
    names = latex_names()
    latex = r",\quad ".join(sp.latex(c, symbol_names=names) for c in entry.corrected)
    if entry.kind == "sign":
        return text, latex, None
    if entry.kind == "equation":
        sides = [c.lhs - c.rhs for c in entry.corrected]
    else:
        sides = [c.rhs for c in entry.corrected]
    concrete_sides = sp.Matrix([sp.sympify(e).subs(substitutions) for e in sides])
    target = derived if isinstance(derived, sp.MatrixBase) else sp.Matrix([derived])
    return text, latex, equivalent(target, concrete_sides)


def self_checks(values: Mapping[sp.Symbol, float] | None = None, symbolic: list | None = None,
                model: Any = None) -> list[tuple[str, bool, str]]:
    """The derivation's own identities: (name, passed, detail). verify exits 1 if one fails.

    ``symbolic``: a result of :func:`self_checks_symbolic` to reuse; the mass-matrix check is always
    evaluated at ``values`` on ``model`` (default: derived here).
    """
    values = dict(PRINTED_PLANT if values is None else values)
    symbolic = self_checks_symbolic() if symbolic is None else symbolic
    if model is None:
        model = build_model()
    # 4. The mass matrix is symmetric, with determinant M1 M2 - M0^2 > 0 at the parameters.
    Mq = model.mass_matrix
    floats = {s: sp.Float(v) for s, v in values.items()}   # xreplace: ten times faster than subs
    det0 = float(Mq.det().xreplace({theta: sp.Integer(0)}).xreplace(floats))
    mass = ("mass matrix symmetric and positive definite at theta = 0",
            Mq == Mq.T and det0 > 0 and float(Mq[1, 1].xreplace(floats)) > 0, f"det = {det0:.4g}")
    return [*symbolic[:3], mass, *symbolic[3:]]


def self_checks_symbolic() -> list[tuple[str, bool, str]]:
    """The identities of :func:`self_checks` that hold or fail independently of parameter values."""
    return list(_self_checks_symbolic())


@lru_cache(maxsize=1)
def _self_checks_symbolic() -> tuple[tuple[str, bool, str], ...]:
    steps = derivation()
    me, red, ode, lin = steps.motion, steps.reduced, steps.ode, steps.lin
    checks = []
    # 1. The reduced form is an exact consequence of (1)-(2) under u = u0 + (c/a) phi'.
    acc = ode.rhs.subs(u, red.input_substitution)
    residual = red.residual.subs(theta_dd, acc[1])
    checks.append(("reduced form follows from (1)-(2)", equivalent(residual, 0), "g*theta''(x, u) - (u0 - h) == 0"))
    # 2. delta is the phi'' row of B_lin (at the upright u and u0 differ only by (c/a) phi' = 0).
    checks.append(("delta equals B_lin[3]", equivalent(steps.wheel.delta, lin.B_lin[3]), "d phi''/du at 0"))
    # 3. The corrected update law makes V3_dot = -c1 e1^2 - c2 e2^2.
    adaptive = bs.AdaptiveBackstepping()
    V3_rate = adaptive.closed_loop(adaptive.g_tilde_rate_exact, adaptive.Gamma_tilde_rate_exact)(adaptive.V3)
    base = adaptive.base
    checks.append(("corrected update law gives V3_dot = -c1 e1^2 - c2 e2^2",
                   equivalent(V3_rate, -bs.c_1 * base.e1**2 - bs.c_2 * base.e2**2), ""))
    # 5. (4 is the mass-matrix check of self_checks, evaluated at the parameters.) Kinetic energy = 1/2 qdot^T Mq qdot.
    qd = sp.Matrix([theta_d, phi_d])
    T = to_plain(me.euler_lagrange.energies.kinetic)
    checks.append(("T = 1/2 qdot^T M(theta) qdot", equivalent(T, (qd.T * me.mass_matrix * qd)[0] / 2), ""))
    return tuple(checks)
