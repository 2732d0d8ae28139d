"""Whole-process times of `rates` and `sweep` (issue 19, item 3: <= 5 s and <= 3 s), paired in each round.

Each round runs, back to back (so machine load hits all alike), from a temporary folder:
  * the floor: ``python -c "import casadi, numpy, scipy.integrate, tqdm"`` (interpreter start-up and the
    heavy imports the two commands need);
  * ``rates --json`` and ``sweep --json``, as a user runs them (every usable CPU: ``BatchRunner.jobs``);
  * the same two on one thread (``--one rates|sweep --jobs 1`` of this script: the same functions, the same
    JSON on stdout, in a process of its own), so the CPU time they need shows apart from the threads;
  * with ``--baseline PATH/TO/enuvo-gen`` (e.g. /work/main/.venv/bin/enuvo-gen, the code before the batch
    runner): its ``rates --json`` and ``sweep --json``, and whether their JSON equals this tree's.
The compiled libraries are built before the first round (a cold cache compiles each step function once).
Medians of ``--rounds``, wall and CPU (user + system of the child).

Run: .venv/bin/python bench/bench_rates_sweep.py [--rounds 5] [--baseline /work/main/.venv/bin/enuvo-gen]
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_generate import _timed  # noqa: E402

TOOL = [sys.executable, "-m", "enuvo_gen"]
FLOOR_NAME = "floor (import casadi, numpy, scipy.integrate, tqdm)"
FLOOR = [sys.executable, "-c", "import casadi, numpy, scipy.integrate, tqdm"]
GOALS = {"rates": 5.0, "sweep": 3.0}


def one(command: str, jobs: int) -> None:
    """``rates --json`` / ``sweep --json`` on ``jobs`` threads (what the command prints)."""
    from enuvo_gen.sim.loader import load_model
    from enuvo_gen.sim.rates import rates
    from enuvo_gen.sim.simulate import Simulator
    from enuvo_gen.sim.sweep import sweep

    model = load_model()
    if command == "rates":
        result = rates(model, progress=False, jobs=jobs)
    else:
        result = sweep(Simulator(model), model, progress=False, jobs=jobs)
    print(json.dumps(result, indent=2))


def _json(cmd, cwd):
    return json.loads(subprocess.run(cmd, cwd=cwd, check=True, capture_output=True, text=True).stdout)


def measure(rounds, baseline=None):
    me = [sys.executable, str(Path(__file__).resolve())]
    runs = {FLOOR_NAME: FLOOR}
    for command in ("rates", "sweep"):
        runs[command] = TOOL + [command, "--json"]
        runs[f"{command}, 1 thread"] = me + ["--one", command, "--jobs", "1"]
        if baseline:
            runs[f"baseline {command}"] = [baseline, command, "--json"]
    times: dict = {}
    same = {}
    with tempfile.TemporaryDirectory() as tmp:
        for command in ("rates", "sweep"):              # build the libraries; the outputs to compare
            ours = _json(runs[command], tmp)
            same[command] = ours == _json(runs[f"{command}, 1 thread"], tmp)
            if baseline:
                same[f"baseline {command}"] = ours == _json(runs[f"baseline {command}"], tmp)
        for _ in range(rounds):
            for name, cmd in runs.items():
                env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"} if name.startswith("baseline") else None
                times.setdefault(name, []).append(_timed(cmd, tmp, env))
    return times, same


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5, help="paired rounds (default: 5)")
    parser.add_argument("--baseline", default=None, help="another enuvo-gen executable to pair with")
    parser.add_argument("--one", choices=("rates", "sweep"), help=argparse.SUPPRESS)
    parser.add_argument("--jobs", type=int, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        one(args.one, args.jobs)
        return
    load = os.getloadavg()[0]
    times, same = measure(args.rounds, args.baseline)
    rows = [_row(name, values, same) for name, values in times.items()]
    machine = (f"{os.cpu_count()} cores, Python {sys.version.split()[0]}, load average before: {load:.1f}, "
               f"after: {os.getloadavg()[0]:.1f}")
    print("\n".join([f"whole process, median of {args.rounds} paired rounds, {machine}",
                     "| run | wall median [s] | wall min-max [s] | CPU median [s] | JSON equals `rates`/`sweep`'s "
                     "| goal |", "|---|---|---|---|---|---|", *rows]))


def _row(name, values, same):
    """One table row: medians of (wall, CPU), the range of wall, whether the JSON matched, the goal."""
    walls = sorted(w for w, _ in values)
    wall, cpu = statistics.median(walls), statistics.median(c for _, c in values)
    command = name.split(",")[0].replace("baseline ", "")
    key = name if name.startswith("baseline") else command
    equal = "" if name in (FLOOR_NAME, command) else ("yes" if same.get(key) else "NO")
    goal = f"<= {GOALS[name]:g} s: {'met' if wall <= GOALS[name] else 'NOT met'}" if name in GOALS else ""
    return f"| {name} | {wall:.2f} | {walls[0]:.2f}-{walls[-1]:.2f} | {cpu:.2f} | {equal} | {goal} |"

if __name__ == "__main__":
    main()
