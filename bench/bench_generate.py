"""Whole-process times of generate, check, verify and derive, cold and warm cache, paired with the import floor.

Each round runs, back to back in one loop (so machine load hits all alike):
  * the import floor: ``python -c "import sympy, casadi, jinja2, numpy, scipy"``;
  * ``generate`` cold: an empty cache folder (what a first run costs; it fills the cache);
  * ``generate --no-cache`` (no cache read or written: today's path without the cache);
  * ``generate`` warm **after a parameter change**: every round uses a parameter file with a new value
    of m, so only the symbolic (parameter-independent) work can come from the cache;
  * ``check``, ``verify`` and ``derive --json`` warm, with the same changed file;
  * optionally the same ``generate`` of another installation (``--baseline PATH/TO/enuvo-gen``, e.g. the
    main checkout before the cache) with ``PYTHONDONTWRITEBYTECODE=1``, so it writes nothing there.
All commands run from a temporary folder, as a user outside the checkout would. Medians of ``--rounds``.

Run: .venv/bin/python bench/bench_generate.py [--rounds 5] [--baseline /work/main/.venv/bin/enuvo-gen]
"""
import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TOOL = [sys.executable, "-m", "enuvo_gen"]
FLOOR = [sys.executable, "-c", "import sympy, casadi, jinja2, numpy, scipy"]
TARGETS = {"generate warm (parameter changed)": 1.5, "check warm": 1.5, "verify warm": 1.5}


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


def measure(rounds, baseline=None):
    times = {}
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as tmp:
        warm_cache = Path(tmp) / "warm-cache"
        subprocess.run(TOOL + ["generate", "--out", "prime", "--cache-dir", str(warm_cache)], cwd=tmp, env=env,
                       check=True, capture_output=True)
        for k in range(rounds):
            robot = str(_robot_file(tmp, k))
            cold_cache = Path(tmp) / f"cold-{k}"
            runs = {
                "import floor (sympy, casadi, jinja2, numpy, scipy)": FLOOR,
                "generate cold (empty cache)": TOOL + ["generate", "--out", f"c{k}", "--cache-dir", str(cold_cache)],
                "generate --no-cache": TOOL + ["generate", "--out", f"n{k}", "--no-cache"],
                "generate warm (parameter changed)": TOOL + ["generate", "--params", robot, "--out", f"w{k}",
                                                             "--cache-dir", str(warm_cache)],
                "check warm": TOOL + ["check", "--params", robot, "--out", f"w{k}", "--cache-dir", str(warm_cache)],
                "verify warm": TOOL + ["verify", "--params", robot, "--cache-dir", str(warm_cache)],
                "derive --json warm": TOOL + ["derive", "--json", "--params", robot, "--cache-dir", str(warm_cache)],
            }
            if baseline:
                runs["baseline generate (--baseline)"] = [baseline, "generate", "--out", f"b{k}", "--params", robot]
            for name, cmd in runs.items():
                run_env = {**env, "PYTHONDONTWRITEBYTECODE": "1"} if name.startswith("baseline") else env
                times.setdefault(name, []).append(_timed(cmd, tmp, run_env))
    return times


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5, help="paired rounds (default: 5)")
    parser.add_argument("--baseline", default=None, help="another enuvo-gen executable to pair with (default: none)")
    args = parser.parse_args()
    times = measure(args.rounds, args.baseline)
    floor = statistics.median(w for w, _ in times["import floor (sympy, casadi, jinja2, numpy, scipy)"])
    print(f"whole process, median of {args.rounds} paired rounds, {os.cpu_count()} cores, Python "
          f"{sys.version.split()[0]}, load average before: {os.getloadavg()[0]:.1f}")
    print("| run | wall median [s] | wall min-max [s] | CPU median [s] | wall / import floor | target (wall median) |")
    print("|---|---|---|---|---|---|")
    for name, values in times.items():
        walls = [w for w, _ in values]
        med = statistics.median(walls)
        cpu = statistics.median(c for _, c in values)
        target = TARGETS.get(name)
        verdict = "" if target is None else f"<= {target} s: {'met' if med <= target else 'NOT met'}"
        print(f"| {name} | {med:.2f} | {min(walls):.2f}-{max(walls):.2f} | {cpu:.2f} | {med / floor:.1f} | {verdict} |")


if __name__ == "__main__":
    main()
