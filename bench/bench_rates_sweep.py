"""Whole-process times of `rates` and `sweep` (issue 19, item 3: <= 5 s and <= 3 s), paired in each round.

Each round runs, back to back (so machine load hits all alike), from a temporary folder:
  * the floor: ``python -c "import casadi, numpy, scipy.integrate, tqdm"`` (interpreter start-up and the
    heavy imports the two commands need);
  * ``rates --json`` and ``sweep --json``, as a user runs them (every usable CPU: ``BatchRunner.jobs``);
  * the same two on one thread (``--one rates|sweep --jobs 1`` of this script: the same functions, the same
    JSON on stdout, in a process of its own), so the CPU time they need shows apart from the threads;
  * ``rates --json`` with an empty cache folder (a new ``XDG_CACHE_HOME`` each round: a newcomer's or a CI
    run's first ``rates``, which builds every compiled-simulator library it needs), paired against the warm
    ``rates``;
  * with ``--baseline PATH/TO/enuvo-gen`` (e.g. /work/main/.venv/bin/enuvo-gen, the code before the batch
    runner): its ``rates --json`` and ``sweep --json`` (and its ``rates`` with an empty cache), and whether
    their JSON equals this tree's.
The compiled libraries are built before the first round (a cold cache compiles each step function once), except
in the empty-cache rows.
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
#: The row of a first `rates` (every compiled-simulator library built in the run), paired against `rates` warm.
COLD = "rates, empty cache"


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


def _json(cmd, cwd, env=None):
    return json.loads(subprocess.run(cmd, cwd=cwd, env=env, check=True, capture_output=True, text=True).stdout)


def _empty_cache(tmp):
    """The environment of a run with an empty cache folder (a new XDG_CACHE_HOME: no compiled libraries)."""
    return {**os.environ, "XDG_CACHE_HOME": tempfile.mkdtemp(prefix="xdg-", dir=tmp)}


def measure(rounds, baseline=None):
    me = [sys.executable, str(Path(__file__).resolve())]
    runs = {FLOOR_NAME: FLOOR}
    for command in ("rates", "sweep"):
        runs[command] = TOOL + [command, "--json"]
        runs[f"{command}, 1 thread"] = me + ["--one", command, "--jobs", "1"]
        if baseline:
            runs[f"baseline {command}"] = [baseline, command, "--json"]
    runs[COLD] = TOOL + ["rates", "--json"]
    if baseline:
        runs[f"baseline {COLD}"] = [baseline, "rates", "--json"]
    times: dict = {}
    same = {}
    with tempfile.TemporaryDirectory() as tmp:
        outputs = {command: _json(runs[command], tmp) for command in ("rates", "sweep")}   # (builds the libraries)
        for name, cmd in runs.items():                  # the JSON of every other row, compared with its command's
            command = name.replace("baseline ", "").split(",")[0]
            if name not in (FLOOR_NAME, command):
                same[name] = outputs[command] == _json(cmd, tmp, _environment(name, tmp))
        for _ in range(rounds):
            for name, cmd in runs.items():
                times.setdefault(name, []).append(_timed(cmd, tmp, _environment(name, tmp)))
    return times, same


def _environment(name, tmp):
    """A row's environment: the cold rows start from an empty cache; the baseline compiles from source (its
    measurements' condition)."""
    env = _empty_cache(tmp) if name.endswith(COLD) else None
    if name.startswith("baseline"):
        env = {**(env or os.environ), "PYTHONDONTWRITEBYTECODE": "1"}
    return env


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
    equal = "" if name not in same else ("yes" if same[name] else "NO")
    goal = f"<= {GOALS[name]:g} s: {'met' if wall <= GOALS[name] else 'NOT met'}" if name in GOALS else ""
    return f"| {name} | {wall:.2f} | {walls[0]:.2f}-{walls[-1]:.2f} | {cpu:.2f} | {equal} | {goal} |"


if __name__ == "__main__":
    main()
