"""Whole-process time of `enuvo-gen generate` (target < 1.5 s), with an in-process breakdown.

Run: .venv/bin/python bench/bench_generate.py
"""
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def whole_process(repeats=3):
    best = float("inf")
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(repeats):
            t = time.perf_counter()
            subprocess.run([str(ROOT / ".venv/bin/enuvo-gen"), "generate", "--out", f"{tmp}/g{k}"],
                           check=True, capture_output=True)
            best = min(best, time.perf_counter() - t)
    return best


def breakdown():
    """Seconds per stage in one fresh process (derivation first, since it is cached)."""
    code = r"""
import time, tempfile, json
t0 = time.perf_counter()
import casadi, sympy
from enuvo_gen.codegen.generate import render_all
t1 = time.perf_counter()
from derive.model import build_model
build_model()
t2 = time.perf_counter()
from enuvo_gen.params import load_parameters
from enuvo_gen.codegen.specs import build_specs
from enuvo_gen.codegen.controller_config import controller_config
from enuvo_gen.codegen.c_sources import render_c_sources
m, p = build_model(), load_parameters()
render_c_sources(build_specs(m), m, p, controller_config(m, p))
t3 = time.perf_counter()
from enuvo_gen.codegen.casadi_functions import casadi_function
with tempfile.TemporaryDirectory() as d:
    for s in build_specs(m):
        casadi_function(s).save(d + "/" + s.name + ".casadi")
t4 = time.perf_counter()
render_all()
t5 = time.perf_counter()
print(json.dumps({"imports": t1 - t0, "derive (build_model)": t2 - t1, "C sources (CSE + print + render, 2 precisions)": t3 - t2,
                  "CasADi functions": t4 - t3, "render_all after the above (report, config, manifest; cached model)": t5 - t4}))
"""
    import json
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, cwd=ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    total = whole_process()
    print(f"enuvo-gen generate (whole process, best of 3)   {total:6.2f} s   target < 1.5 s: "
          f"{'met' if total < 1.5 else 'NOT met'}")
    for stage, seconds in breakdown().items():
        print(f"  {stage:<70} {seconds:6.2f} s")


if __name__ == "__main__":
    main()
