"""The `derive`, `verify` and `report` commands."""
import functools
import json
import sys
from pathlib import Path

from . import REPO_ROOT
from .numbers import load_checked, model_numbers

__all__ = ["run_derive", "run_verify", "run_report", "verification", "report_text", "REPORT_PATH"]

REPORT_PATH = REPO_ROOT / "generated" / "derivation_report.md"


def verification(model, params):
    """(verdicts, self-checks) at the file's plant parameters."""
    from derive.verify import self_checks, verify_all

    values = dict(zip(model.parameters, params.plant_vector()))
    return verify_all(values), self_checks(values)


@functools.lru_cache(maxsize=4)
def _report_text(params_path, params_sha256):
    from .report import render_report

    model, params = load_checked(params_path)
    verdicts, checks = verification(model, params)
    return render_report(model, params, verdicts, checks, model_numbers(model, params))


def report_text(params_path=None):
    """The derivation report for a parameter file (cached per file content within a process)."""
    from .params import load_parameters

    return _report_text(params_path, load_parameters(params_path).sha256)


def run_derive(args):
    model, params = load_checked(args.params)
    numbers = model_numbers(model, params)
    if args.json:
        print(json.dumps(numbers, indent=2))
        return 0
    for key, value in numbers.items():
        print(f"{key:28s} {value}")
    return 0


def _table(verdicts):
    rows = [("id", "where", "verdict", "corrected form / note")]
    for v in verdicts:
        rows.append((v.id, v.where, v.verdict, v.corrected if v.corrected else v.note))
    widths = [max(len(r[k]) for r in rows) for k in range(3)]
    lines = []
    for r in rows:
        lines.append("  ".join(r[k].ljust(widths[k]) for k in range(3)) + "  " + r[3])
    return "\n".join(lines)


def run_verify(args):
    model, params = load_checked(args.params)
    verdicts, checks = verification(model, params)
    if args.json:
        print(json.dumps([v.as_dict() for v in verdicts], indent=2))
    else:
        print(_table(verdicts))
        errata = sum(v.verdict == "erratum" for v in verdicts)
        print(f"\n{len(verdicts)} printed equations: {len(verdicts) - errata} hold, {errata} errata")
        for name, ok, detail in checks:
            print(f"self-check {'ok  ' if ok else 'FAIL'} {name} {detail}".rstrip())
    failed = [name for name, ok, _ in checks if not ok]
    failed += [f"corrected form of {v.id}" for v in verdicts if v.corrected_checked is False]
    if failed:
        print(f"derivation identities failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


def run_report(args):
    text = report_text(args.params)
    out = Path(args.out) if args.out else REPORT_PATH
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(out)
    print(f"wrote {out}")
    return 0
