"""Whole-process times of the rows of issue 19's table, each paired with its peer or floor in the same round.

Each round runs, back to back in one loop (so machine load hits all alike):
  * the import floor: ``python -c "import sympy, casadi, jinja2, numpy, scipy"``;
  * the peer of a cold generate: PyDy deriving the same plant and building its Cython ODE
    (bench/pydy_peer.py; skipped when pydy or cython is not installed: pip install pydy cython);
  * ``generate`` cold: an empty cache folder (what a first run costs; it fills the cache);
  * ``generate --no-cache`` (no cache read or written: today's path without the cache);
  * ``generate`` warm **after a parameter change**: every round uses a parameter file with a new value
    of m, so only the symbolic (parameter-independent) work can come from the cache;
  * ``check``, ``verify`` and ``derive --json`` warm, with the same changed file;
  * ``export-c`` warm (the default export into a new folder), ``sweep --json`` and ``rates --json``;
  * with ``--suite``: the whole test suite as scripts/test.sh runs it (pytest -n auto), once per round;
  * optionally the same ``generate`` of another installation (``--baseline PATH/TO/enuvo-gen``, e.g. the
    main checkout before the cache).
All commands run from a temporary folder, as a user outside the checkout would, with Python's bytecode
cached in a temporary folder (``PYTHONPYCACHEPREFIX``; ``PYTHONDONTWRITEBYTECODE`` removed), so that nothing
is written into an installation and every row, the floor included, loads compiled modules as an installed
wheel does (pip compiles a wheel's modules at install; an editable checkout writes ``__pycache__``). A first
round, not counted, fills that folder and the warm cache. Medians of ``--rounds``.

Run: .venv/bin/python bench/bench_generate.py [--rounds 5] [--suite] [--baseline /work/main/.venv/bin/enuvo-gen]
"""
import argparse
import importlib.util
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from host_speed import loop_seconds

TOOL = [sys.executable, "-m", "enuvo_gen"]
ROOT = Path(__file__).resolve().parent.parent
FLOOR_NAME = "import floor (sympy, casadi, jinja2, numpy, scipy)"
FLOOR = [sys.executable, "-c", "import sympy, casadi, jinja2, numpy, scipy"]
PYDY_NAME = "PyDy derive + cython build (peer)"
PYDY = [sys.executable, str(ROOT / "bench" / "pydy_peer.py")]
SUITE = [sys.executable, "-m", "pytest", "-q", "-n", "auto", "--dist", "loadgroup", "-p", "no:cacheprovider"]
#: row -> (the goal of issue 19, as (reference row or None for seconds, factor)).
GOALS = {
    "generate cold (empty cache)": (PYDY_NAME, 1.0),
    "generate warm (parameter changed)": (FLOOR_NAME, 1.5),
    "export-c warm": (FLOOR_NAME, None),
    "rates": (None, 5.0),
    "sweep": (None, 3.0),
    "pytest, whole suite (-n auto)": (None, 120.0),
}


def _have_pydy() -> bool:
    return all(importlib.util.find_spec(name) is not None for name in ("pydy", "Cython"))


def _timed(cmd, cwd, env):
    """(wall seconds, CPU seconds user + system) of one whole process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run(cmd, cwd=cwd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _robot_file(folder, k):
    from enuvo_gen.params_cmd import parameter_template

    path = Path(folder) / f"robot{k}.toml"
    path.write_text(parameter_template().replace("m   = { value = 0.5392,", f"m   = {{ value = {0.5 + 0.01 * k},"))
    return path


def measure(rounds, baseline=None, suite=False):
    times = {}
    with tempfile.TemporaryDirectory() as tmp:
        env = {name: value for name, value in os.environ.items() if name != "PYTHONDONTWRITEBYTECODE"}
        env["PYTHONPYCACHEPREFIX"] = str(Path(tmp) / "bytecode")
        warm_cache = Path(tmp) / "warm-cache"
        subprocess.run(TOOL + ["generate", "--out", "prime", "--cache-dir", str(warm_cache)], cwd=tmp, env=env,
                       check=True, capture_output=True)
        for k in range(-1, rounds):   # round -1 is not counted: it compiles the bytecode of every command
            robot = str(_robot_file(tmp, k))
            cold_cache = Path(tmp) / f"cold-{k}"
            runs = {FLOOR_NAME: FLOOR}
            if _have_pydy():
                runs[PYDY_NAME] = PYDY
            runs.update({
                "generate cold (empty cache)": TOOL + ["generate", "--out", f"c{k}", "--cache-dir", str(cold_cache)],
                "generate --no-cache": TOOL + ["generate", "--out", f"n{k}", "--no-cache"],
                "generate warm (parameter changed)": TOOL + ["generate", "--params", robot, "--out", f"w{k}",
                                                             "--cache-dir", str(warm_cache)],
                "check warm": TOOL + ["check", "--params", robot, "--out", f"w{k}", "--cache-dir", str(warm_cache)],
                "verify warm": TOOL + ["verify", "--params", robot, "--cache-dir", str(warm_cache)],
                "derive --json warm": TOOL + ["derive", "--json", "--params", robot, "--cache-dir", str(warm_cache)],
                "export-c warm": TOOL + ["export-c", "--out", f"e{k}", "--cache-dir", str(warm_cache)],
                "sweep": TOOL + ["sweep", "--json"],
                "rates": TOOL + ["rates", "--json"],
            })
            if suite:
                runs["pytest, whole suite (-n auto)"] = SUITE
            if baseline:
                runs["baseline generate (--baseline)"] = [baseline, "generate", "--out", f"b{k}", "--params", robot]
            for name, cmd in runs.items():
                timed = _timed(cmd, ROOT if name.startswith("pytest") else tmp, env)
                if k >= 0:
                    times.setdefault(name, []).append(timed)
    return times


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5, help="paired rounds (default: 5)")
    parser.add_argument("--baseline", default=None, help="another enuvo-gen executable to pair with (default: none)")
    parser.add_argument("--suite", action="store_true", help="also time the whole test suite (default: off)")
    args = parser.parse_args()
    load, speed = os.getloadavg()[0], loop_seconds()
    times = measure(args.rounds, args.baseline, args.suite)
    medians = {name: statistics.median(w for w, _ in values) for name, values in times.items()}
    floor = medians[FLOOR_NAME]
    print(f"whole process, median of {args.rounds} paired rounds, {os.cpu_count()} cores, Python "
          f"{sys.version.split()[0]}, load average before: {load:.1f}, after: {os.getloadavg()[0]:.1f}; host speed "
          f"(bench/host_speed.py) before: {speed:.2f} s, after: {loop_seconds():.2f} s")
    print("| run | wall median [s] | wall min-max [s] | CPU median [s] | wall / import floor | goal (issue 19) |")
    print("|---|---|---|---|---|---|")
    for name, values in times.items():
        walls = [w for w, _ in values]
        cpu = statistics.median(c for _, c in values)
        print(f"| {name} | {medians[name]:.2f} | {min(walls):.2f}-{max(walls):.2f} | {cpu:.2f} | "
              f"{medians[name] / floor:.2f} | {_goal(name, medians)} |")


def _goal(name, medians):
    """The goal of a row and whether its median meets it ("" for rows without one)."""
    if name not in GOALS:
        return ""
    reference, factor = GOALS[name]
    if factor is None:
        return ""
    if reference is None:
        return f"<= {factor:g} s: {'met' if medians[name] <= factor else 'NOT met'}"
    if reference not in medians:
        return f"<= {factor:g} x {reference}: not measured"
    ratio = medians[name] / medians[reference]
    return f"<= {factor:g} x {reference.split(' (')[0]}: {ratio:.2f} x, {'met' if ratio <= factor else 'NOT met'}"


if __name__ == "__main__":
    main()
