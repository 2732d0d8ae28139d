"""The `derive`, `verify` and `report` commands (the report itself is built in :mod:`enuvo_gen.report`)."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from derive.verify import Verdict

from . import REPO_ROOT
from .numbers import load_checked, model_numbers
from .report import report_text, verification

# verification and report_text are re-exported for callers of the earlier location.
__all__ = ["run_derive", "run_verify", "run_report", "verification", "report_text", "REPORT_PATH"]

REPORT_PATH = REPO_ROOT / "generated" / "derivation_report.md"


def run_derive(args: argparse.Namespace) -> int:
    model, params = load_checked(args.params)
    numbers = model_numbers(model, params)
    if args.json:
        print(json.dumps(numbers, indent=2))
        return 0
    for key, value in numbers.items():
        print(f"{key:28s} {value}")
    return 0


def _table(verdicts: Sequence[Verdict]) -> str:
    rows = [("id", "where", "verdict", "corrected form / note")]
    for v in verdicts:
        rows.append((v.id, v.where, v.verdict, v.corrected if v.corrected else v.note))
    widths = [max(len(r[k]) for r in rows) for k in range(3)]
    lines = []
    for r in rows:
        lines.append("  ".join(r[k].ljust(widths[k]) for k in range(3)) + "  " + r[3])
    return "\n".join(lines)


def run_verify(args: argparse.Namespace) -> int:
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


def run_report(args: argparse.Namespace) -> int:
    text = report_text(args.params)
    out = Path(args.out) if args.out else REPORT_PATH
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(out)
    print(f"wrote {out}")
    return 0
