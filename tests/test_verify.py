"""Each verdict on the paper's printed equations, and each check's ability to fail.

The expected verdicts are the lead engineer's hand derivation (README, "Errata"), not output copied
from the checker: e.g. (2) prints -M_4(theta)*theta where the Lagrangian gives -M_4(theta).
"""
import json
import subprocess
import sys

import pytest
import sympy as sp

from enuvo_gen.derive.paper import printed_equations
from enuvo_gen.derive.verify import corrected_form, equivalent, prepared_print

EXPECTED_ERRATA = {
    "eq2": "typesetting", "phi_eliminated": "wrong reference", "input_substitution": "typo",
    "V1": "typo", "update_law_exact": "1/a must be 1/g", "update_law_approx": "sign",
    "wheel_substituted": "M_2/g", "delta": "dimension", "delta_sign": "delta > 0",
    "total_input": "motor current u",
}
ALL_IDS = [e.id for e in printed_equations()]


def test_ids_are_unique_snake_case_and_cover_the_issue_list():
    assert len(ALL_IDS) == len(set(ALL_IDS))
    required = {"M0", "M1", "M2", "M3", "M4", "eq1", "eq2", "input_substitution", "reduced_form", "g",
                "h", "A", "B", "C", "wheel_dynamics", "delta", "delta_sign", "eq5", "eq6", "eq7", "eq8",
                "eq9", "V1_dot", "V2_dot", "adaptive_e2_dot", "V3_dot", "update_law_exact",
                "update_law_approx", "eq17"}
    assert required <= set(ALL_IDS)


@pytest.mark.parametrize("eq_id", ALL_IDS)
def test_verdict(eq_id, verdicts):
    v = verdicts[eq_id]
    if eq_id in EXPECTED_ERRATA:
        assert v.verdict == "erratum"
        assert EXPECTED_ERRATA[eq_id] in v.note
    else:
        assert v.verdict == "holds", v.note


@pytest.mark.parametrize("entry", [e for e in printed_equations() if e.kind != "sign"],
                         ids=lambda e: e.id)
def test_checker_rejects_a_perturbed_print(entry, forms):
    """Add a small wrong term to each printed expression: the checker must call it different."""
    printed = prepared_print(entry, forms)
    wrong = sp.Symbol("theta") ** 3 / 7 + sp.Rational(1, 3)
    if isinstance(printed, sp.MatrixBase):
        perturbed = printed + sp.ones(*printed.shape) * wrong
    else:
        perturbed = printed + wrong
    assert not equivalent(forms[entry.id], perturbed)


@pytest.mark.slow
def test_sign_claims_are_evaluated_at_the_parameters(paper_values):
    """delta < 0 is false at the paper's values; with a hypothetical negative a the sign flips."""
    from enuvo_gen.derive.verify import verify_all
    from enuvo_gen.derive.symbols import a
    values = dict(paper_values)
    values[a] = -values[a]
    flipped = {v.id: v for v in verify_all(values)}
    assert flipped["delta_sign"].verdict == "holds"


def test_equivalent_uses_numeric_fallback_for_trig_identities():
    from enuvo_gen.derive.verify import compare
    th = sp.Symbol("theta", real=True)
    assert compare(sp.sin(th) ** 2, 1 - sp.cos(th) ** 2) == "numeric"
    assert compare((th + 1) ** 2, th**2 + 2 * th + 1) == "exact"
    assert not equivalent(sp.sin(th) ** 2, 1 + sp.cos(th) ** 2)


def test_equivalent_decides_against_an_exact_zero():
    """Only rounding noise of the terms is left: still an identity. A small real term is not."""
    th = sp.Symbol("theta", real=True)
    assert equivalent(sp.sin(th) ** 2 + sp.cos(th) ** 2 - 1, 0)
    assert not equivalent(sp.Rational(1, 10**12) * th, 0)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "enuvo_gen", *args], capture_output=True, text=True)


@pytest.mark.slow
def test_verify_json_cli(verdicts, forms):
    r = _cli("verify", "--json")
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)
    assert [row["id"] for row in rows] == ALL_IDS
    for row in rows:
        assert set(row) == {"id", "where", "verdict", "printed", "derived", "note", "corrected"}
        assert row["verdict"] in ("holds", "erratum")
    # derived strings are SymPy syntax: they parse back to the derivation's expression
    row = next(r for r in rows if r["id"] == "delta")
    names = {s.name: s for s in forms["delta"].free_symbols}
    parsed = sp.parse_expr(row["derived"], local_dict=names)
    assert equivalent(parsed, forms["delta"])
    assert not equivalent(parsed, -forms["delta"])


def test_every_corrected_form_matches_the_derivation(verdicts):
    checked = [v for v in verdicts.values() if v.corrected_checked is not None]
    assert len(checked) >= 7
    assert all(v.corrected_checked for v in checked)
    assert all(v.corrected for v in verdicts.values() if v.verdict == "erratum" and v.id != "phi_eliminated")


def test_a_wrong_corrected_form_is_caught(forms):
    """Drop the 1/g in the corrected wheel equation: the check must say it does not match."""
    import dataclasses

    from enuvo_gen.derive.paper import M_0, M_2, M_3, M_4, concrete
    from enuvo_gen.derive.symbols import phi_dd, theta_d, u_0
    from enuvo_gen.derive.backstepping import h_s
    entry = next(e for e in printed_equations() if e.id == "wheel_substituted")
    wrong = dataclasses.replace(entry, corrected=(sp.Eq(M_0 * phi_dd, -M_2 * (u_0 - h_s) + M_3 * theta_d**2 + M_4),))
    assert corrected_form(entry, forms[entry.id], concrete())[2] is True
    assert corrected_form(wrong, forms[entry.id], concrete())[2] is False
