"""Whole-process time of `enuvo-gen design` (and of the default `export-c`, lqg: designs, proves for 10 minutes
per condition in C and writes; with a warm cache: the weight search and the bound are cached), paired in the
same run with the import floor (a process that only imports what design needs) and the former default
(`export-c --mode lq_est`: refused by its hardware gate, and with --allow-unstable).

Run: .venv/bin/python bench/bench_design.py
"""
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EXE = str(ROOT / ".venv" / "bin" / "enuvo-gen")
FLOOR = "import numpy, scipy.linalg, casadi, enuvo_gen.cli, enuvo_gen.design, enuvo_gen.sim.loader"


def best_of(cmd, repeats, status=0):
    """(best wall time, CPU time of that run) [s]: CPU = the child's user + system time, which a loaded shared
    machine inflates far less than the wall time."""
    best = (float("inf"), float("inf"))
    for _ in range(repeats):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, cwd=ROOT)
        if done.returncode != status:
            raise SystemExit(f"{' '.join(cmd)}: exit {done.returncode}, expected {status}: {done.stderr[-500:]!r}")
        wall = time.perf_counter() - t
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        best = min(best, (wall, cpu))
    return best


def breakdown():
    """Seconds per stage of design in one fresh process."""
    code = r"""
import json, time
t0 = time.perf_counter()
from enuvo_gen.design.lqr import design, design_toml
from enuvo_gen.sim.loader import load_model
t1 = time.perf_counter()
m = load_model()
t2 = time.perf_counter()
d = design(model=m)
t3 = time.perf_counter()
design_toml(d)
t4 = time.perf_counter()
print(json.dumps({"imports": t1 - t0, "load_model (generated/casadi)": t2 - t1,
                  "design (ZOH, DARE, placement, loop eigenvalues)": t3 - t2, "TOML": t4 - t3}))
"""
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, cwd=ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    with tempfile.TemporaryDirectory() as tmp:
        floor = best_of([sys.executable, "-c", FLOOR], 5)
        total = best_of([EXE, "design", "--out", f"{tmp}/d.toml"], 5)
        subprocess.run([EXE, "export-c", "--out", f"{tmp}/warm"], check=True, capture_output=True, cwd=ROOT)
        export = best_of([EXE, "export-c", "--out", f"{tmp}/pkg"], 3)      # warm: weight search, bound cached
        refused = best_of([EXE, "export-c", "--mode", "lq_est", "--out", f"{tmp}/old"], 3, status=3)
        former = best_of([EXE, "export-c", "--mode", "lq_est", "--allow-unstable", "--out", f"{tmp}/old"], 3)
    print(f"load average {' '.join(f'{v:.1f}' for v in __import__('os').getloadavg())} (2 cores)")
    print(f"{'command':<76} {'wall':>7} {'CPU':>7}")
    print(f"{'import floor: python -c ' + repr(FLOOR)[:50] + '...':<76} {floor[0]:6.2f}s {floor[1]:6.2f}s  best of 5")
    print(f"{'enuvo-gen design --out FILE':<76} {total[0]:6.2f}s {total[1]:6.2f}s  best of 5; "
          f"{total[0] - floor[0]:+.2f} s wall over the floor")
    print(f"{'enuvo-gen export-c --out DIR (lqg: design, 13 ten-minute C runs + 26 one-minute, write)':<76} "
          f"{export[0]:6.2f}s {export[1]:6.2f}s  best of 3, warm cache")
    print(f"{'enuvo-gen export-c --mode lq_est --out DIR (refused: the base 10-minute condition drifts)':<76} "
          f"{refused[0]:6.2f}s {refused[1]:6.2f}s  best of 3, exit 3")
    print(f"{'enuvo-gen export-c --mode lq_est --allow-unstable (the former default; the whole table)':<76} "
          f"{former[0]:6.2f}s {former[1]:6.2f}s  best of 3")
    for stage, seconds in breakdown().items():
        print(f"  {stage:<60} {seconds:6.3f} s")


if __name__ == "__main__":
    main()
