"""Cost of `enuvo-gen certify` (issue 29, "Done when"): one 10-minute condition in the exported C per core, the
speed-up from 1 to 2 local workers, the scheduling overhead, and the projected wall time of 10,000 robots x the
gate's conditions on 64 cores from the measured per-run cost.

CPU times are the child processes' user + system time (a loaded shared machine inflates them far less than the
wall time). Run: .venv/bin/python bench/bench_certify.py [SAMPLES] [DURATION_S]
"""
import os
import resource
import sys
import time

from enuvo_gen.certify.command import CertifyRequest, certify, prepare
from enuvo_gen.certify.runner import program_path
from enuvo_gen.design.lqg import gate_conditions, plant_substeps
from enuvo_gen.export.gate import run_example


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main() -> None:
    samples = int(sys.argv[1]) if len(sys.argv) > 1 else 16
    duration = float(sys.argv[2]) if len(sys.argv) > 2 else 60.0
    print(f"load average {' '.join(f'{v:.1f}' for v in os.getloadavg())} ({os.cpu_count()} cores)")
    config, _ = prepare(CertifyRequest(duration=duration, samples=samples))
    exe = program_path(config.program)
    base = gate_conditions()[0]
    n = plant_substeps(config.rate)
    costs = []
    for _ in range(3):
        before = _children_cpu()
        run_example(exe, exe.parent, base, n, None)
        costs.append(_children_cpu() - before)
    per_condition = min(costs)
    print(f"one 10-minute condition in the exported C: {per_condition:.3f} s CPU (best of 3; goal <= 0.1 s)")
    per_robot = 13 * per_condition * (1 + 2 * 60.0 / 600.0)       # the full run + the two 60 s convergence runs
    print(f"one robot (13 conditions, each with its two 60 s convergence runs): {per_robot:.2f} s CPU")
    print(f"projected: 10,000 robots x 13 conditions on 64 cores: {10_000 * per_robot / 64 / 60:.1f} min "
          f"(goal <= 5 min)")
    walls = {}
    for workers in (1, 2):
        start = time.monotonic()
        _, _, _, wall, busy = certify(CertifyRequest(duration=duration, samples=samples, workers=workers, out=None),
                                      config=config)
        walls[workers] = wall
        print(f"{samples} robots x 13 conditions of {duration:g} s on {workers} worker(s): wall {wall:.1f} s "
              f"(with the cluster's start {time.monotonic() - start:.1f} s), runs {busy:.1f} s, "
              f"idle/scheduling {100 * (1 - busy / (workers * wall)):.1f} % of workers x wall (goal <= 5 %)")
    print(f"speed-up 1 -> 2 workers: {walls[1] / walls[2]:.2f}x (goal >= 1.8x)")


if __name__ == "__main__":
    main()
