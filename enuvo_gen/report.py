"""The derivation report (Markdown with LaTeX from SymPy's printer): its inputs and its text.

The report reads the :class:`~derive.model.Model` (equations), the verdicts and self-checks of
:mod:`derive.verify` and the numbers of :mod:`enuvo_gen.numbers`; ``report`` and ``generate`` both
call :func:`report_text`.
"""
from __future__ import annotations

import functools
from pathlib import Path
from typing import Any, Sequence

import sympy as sp

from enuvo_gen.derive.model import Model
from enuvo_gen.derive.paper import latex_names, printed_equations
from enuvo_gen.derive.verify import Verdict, self_checks, self_checks_symbolic, verify_all, verify_symbolic

from . import __version__
from .errors import ParameterError
from .cache import SymbolicCache, cached
from .numbers import checked_model, load_derive_side, model_numbers
from .params import Parameters
from .quoting import shown_name

__all__ = ["verification", "render_report", "report_text", "symbolic_sections", "Check"]

#: One self-check of the derivation: (name, passed, detail).
Check = tuple[str, bool, str]


def _symbolic_verification() -> tuple[dict[str, Any], list[Check]]:
    return verify_symbolic(), self_checks_symbolic()


def verification(model: Model, params: Parameters,
                 cache: SymbolicCache | None = None) -> tuple[list[Verdict], list[Check]]:
    """(verdicts, self-checks) at the file's plant parameters.

    The parameter-independent verdicts and checks come from ``cache`` when given; the sign claims and
    the mass-matrix check are evaluated at the parameters every time.
    """
    symbolic_verdicts, symbolic_checks = cached(cache, "verification", _symbolic_verification)
    values = dict(zip(model.parameters, params.plant_vector()))
    try:
        return (verify_all(values, symbolic=symbolic_verdicts, model=model),
                self_checks(values, symbolic=symbolic_checks, model=model))
    except (ArithmeticError, ValueError) as exc:  # e.g. mpmath's PrecisionExhausted at extreme magnitudes
        raise ParameterError(f"{params.path}: plant: the verification cannot evaluate the derivation at these "
                             f"values ({type(exc).__name__}); they are too extreme for it") from None


@functools.lru_cache(maxsize=4)
def _report_text(params: Parameters, cache: SymbolicCache | None) -> str:
    model = checked_model(params, cache)
    verdicts, checks = verification(model, params, cache)
    sections = cached(cache, "report-sections", lambda: symbolic_sections(model))
    return render_report(model, params, verdicts, checks, model_numbers(model, params, cache), sections)


def report_text(params: "Parameters | str | Path | None" = None, cache: SymbolicCache | None = None) -> str:
    """The derivation report for loaded parameters, or for a parameter file read here (cached per content
    within a process: :class:`Parameters` hash by their bytes).

    ``cache``: a :class:`SymbolicCache` for the parameter-independent parts (default: none).
    """
    loaded = params if isinstance(params, Parameters) else load_derive_side(params)
    return _report_text(loaded, cache)


def _eq(lhs: str, rhs: Any) -> str:
    return f"$$\n{lhs} = {sp.latex(rhs, symbol_names=latex_names())}\n$$\n"


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def _matrix(rows: Sequence[Sequence[float]]) -> str:
    body = r" \\ ".join(" & ".join(_fmt(v) for v in row) for row in rows)
    return r"\begin{bmatrix}" + body + r"\end{bmatrix}"


def _cell(text: str) -> str:
    return text.replace("|", r"\|").replace("\n", " ")


def symbolic_sections(model: Model) -> dict[str, Any]:
    """The report's LaTeX blocks and quotes that depend on the derivation only (cacheable)."""
    out: dict[str, Any] = {
        # factor gives what simplify gave for T_wheel, in a hundredth of its time; T_body is printed as
        # derived: simplify (and trigsimp) return it unchanged, after most of a second.
        "T_wheel": _eq(r"T_\mathrm{wheel}", sp.factor(model.kinetic_wheel)),
        "T_body": _eq(r"T_\mathrm{body}", model.kinetic_body),
        "T_rotor": _eq(r"T_\mathrm{rotor}", model.kinetic_rotor),
        "V": _eq("V", model.potential),
        "mass_matrix": _eq(r"\mathcal M(\theta)", model.mass_matrix),
        "forcing": _eq("f", model.forcing),
        "delta": _eq(r"\delta", model.delta),
        "quotes": {e.id: e.quote for e in printed_equations()},
    }
    for name in ("M0", "M1", "M2", "M3", "M4"):
        out[name] = _eq(f"M_{name[1]}", getattr(model, name))
    return out


def render_report(model: Model, params: Parameters, verdicts: Sequence[Verdict], checks: Sequence[Check],
                  numbers: dict[str, Any], sections: dict[str, Any] | None = None) -> str:
    """The report as one string; deterministic for the same inputs.

    ``sections``: a result of :func:`symbolic_sections` to reuse (default: computed here).
    """
    sec = symbolic_sections(model) if sections is None else sections
    errata = [v for v in verdicts if v.verdict == "erratum"]
    out: list[str] = []
    w = out.append
    w("<!-- generated by enuvo-gen " + __version__ + " (enuvo-gen report); do not edit -->\n\n")
    w("# Derivation report: e-nuvo-wheel adaptive backstepping\n\n")
    w(f"Parameter file: `{shown_name(params.path.rsplit('/', 1)[-1])}` (sha256 `{params.sha256[:16]}`). "
      f"{len(verdicts)} printed equations checked: {len(verdicts) - len(errata)} hold, "
      f"{len(errata)} are errata.\n\n")
    w("## 1. Assumptions\n\n")
    w("- Planar motion; the wheel (the paper's *cart*) rolls without slipping; the axle moves by "
      r"$x = r_t(\theta+\phi)$." "\n\n")
    w(r"- $\theta$ is the body angle from the vertical, $\phi$ the wheel angle **relative to the body**." "\n\n")
    w(r"- The motor stator is fixed to the body; its rotor turns at $\dot\theta + i\dot\phi$." "\n\n")
    w(r"- The current $u$ gives the torque $a u$ between body and wheel, referred to the wheel; the axle "
      r"friction is $c\dot\phi$. Both act on $\phi$ only: $Q = (0,\ a u - c\dot\phi)$." "\n\n")
    w("- Gravity $g$ = " + _fmt(params.plant["g"]) + " m/s² (the paper uses $g$ in $M_4$ without a value).\n\n")
    w("## 2. Energies\n\n")
    for name in ("T_wheel", "T_body", "T_rotor", "V"):
        w(sec[name])
    w("## 3. Euler–Lagrange equations (1), (2)\n\n")
    w(r"With $\mathcal M(\theta)\ddot q = f$, $q = (\theta, \phi)$:" "\n\n")
    w(sec["mass_matrix"])
    w(sec["forcing"])
    w("which identifies the paper's coefficients\n\n")
    for name in ("M0", "M1", "M2", "M3", "M4"):
        w(sec[name])
    w("## 4. Reduced form\n\n")
    w(r"Eliminating $\ddot\phi$ with (2) and changing the input to $u = u_0 + (c/a)\dot\phi$ gives "
      r"$g(\theta)\ddot\theta = u_0 - h(\theta,\dot\theta)$ with" "\n\n")
    w(r"$$ A = M_0 - \frac{M_1M_2}{M_0},\quad B = M_3\left(\frac{M_1}{M_0}-1\right),\quad "
      r"C = \frac{M_1M_4}{M_0},\quad g = \frac Aa,\quad h = \frac{B\dot\theta^2 + C}{a},\quad "
      r"\Gamma = \frac hg $$" "\n\n")
    w(f"At the upright $g(0)$ = {_fmt(numbers['g_0'])} A s²/rad: **negative**, since "
      r"$M_1M_2(0) > M_0(0)^2$ (the mass matrix is positive definite)." "\n\n")
    w("## 5. Wheel gain (10)\n\n")
    w(sec["delta"])
    w(f"$\\delta$ = {_fmt(numbers['delta'])} rad/(s² A) > 0 (the paper prints $\\delta < 0$).\n\n")
    w("## 6. Linearisation at the upright\n\n")
    w(r"State $x = (\theta, \dot\theta, \phi, \dot\phi)$, input $u$:" "\n\n")
    w(f"$$ A_\\mathrm{{lin}} = {_matrix(numbers['A_lin'])},\\quad "
      f"B_\\mathrm{{lin}} = {_matrix([[v] for v in numbers['B_lin']])} $$\n\n")
    eig = ", ".join(f"{re:.5g}" + (f"{im:+.5g}j" if im else "") for re, im in numbers["eigenvalues"])
    w(f"Eigenvalues: {eig}. Controllable: {'yes' if numbers['controllable'] else 'no'}.\n\n")
    lq = ", ".join(f"{re:.4g}" + (f"{im:+.4g}j" if im else "") for re, im in numbers["lq_closed_loop_eigenvalues"])
    w(f"The paper's LQ gain as $u = +Kz$, $z = (\\theta, \\phi, \\dot\\theta, \\dot\\phi)$, "
      f"places the closed-loop eigenvalues at {lq}.\n\n")
    w("## 7. Verdicts on the printed equations\n\n")
    w("Decided by: *exact* = common denominator and expansion give 0; *numeric* = 30-digit evaluation "
      "at 12 seeded random points (an equality exact algebra did not show, or a difference); *sign* = "
      "evaluated at the parameters.\n\n")
    w("| id | where | verdict | decided by | note |\n|---|---|---|---|---|\n")
    for v in verdicts:
        w(f"| `{v.id}` | {_cell(v.where)} | {'**erratum**' if v.verdict == 'erratum' else 'holds'} | "
          f"{v.method} | {_cell(v.note)} |\n")
    w("\n### Corrected forms\n\n")
    w("Each corrected form below is written in the paper's symbols and checked against the derivation "
      "(✔); sign claims are evaluated at the parameters. The print is quoted as extracted.\n\n")
    quotes = sec["quotes"]
    for v in errata:
        mark = {True: " ✔", False: " ✘ does not match the derivation", None: ""}[v.corrected_checked]
        w(f"- **`{v.id}`** ({v.where}). Printed: `{quotes[v.id]}`\n")
        if v.corrected_latex:
            w(f"  Corrected:{mark} ${v.corrected_latex}$\n")
        w(f"  Why: {_cell(v.note)}\n")
    w("\n## 8. Self-checks of the derivation\n\n")
    for name, ok, detail in checks:
        w(f"- {'✔' if ok else '✘ FAILED'} {name}" + (f" ({detail})" if detail else "") + "\n")
    w("\n## 9. Numbers\n\n")
    w("| key | value |\n|---|---|\n")
    for key in ("M0_0", "M1", "M2_0", "A_0", "B_0", "C_theta_0", "g_0", "delta"):
        w(f"| `{key}` | {_fmt(numbers[key])} |\n")
    return "".join(out)
