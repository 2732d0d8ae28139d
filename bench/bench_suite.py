"""Whole-process times of the test suite (issue 19, item 4), each paired with the collection floor in the same round.

Each round runs, back to back (so machine load hits all alike), from the checkout, with pytest-xdist on every
core as scripts/test.sh does:
  * the floor: ``pytest -n auto --collect-only`` (starting the workers and collecting every test, which any run
    pays before its first test);
  * the pre-commit run (``-m "not slow"``) and the whole suite, each twice:
    - with ``--fresh-cache``: an empty cache of the run's own, as on a clean checkout (CI's condition);
    - with the cache kept between runs (tests/conftest.py), primed by an uncounted run before the first round:
      a second run on an unchanged checkout, as before each commit;
  * with ``--clean-clone``, the whole suite in a clone of the checkout's HEAD that holds nothing but the
    committed files and its venv (``git clean -xdf`` before each round: no cache, no bytecode, no pytest cache),
    set up once by scripts/setup.sh: CI's condition exactly (``.ci/run`` without the set-up).
The kept cache of these runs lives in a temporary pytest cache folder (``-o cache_dir=``), so a developer's own
``.pytest_cache`` is neither read nor changed. Medians of ``--rounds``; CPU is user + system of the process
and its children.

Run: .venv/bin/python bench/bench_suite.py [--rounds 1] [--quick] [--clean-clone]   (--quick: the pre-commit rows only)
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

from host_speed import loop_seconds

ROOT = Path(__file__).resolve().parent.parent
PYTEST = [sys.executable, "-m", "pytest", "-q", "-n", "auto", "--dist", "loadgroup"]
PRE_COMMIT = ["-m", "not slow"]
FLOOR_NAME = "collect only (floor)"
CLEAN_CLONE_NAME = "whole suite, clean clone (CI)"
#: row -> its goal in seconds of wall time (issue 19), or None.
GOALS = {
    "pre-commit run, fresh cache": 20.0,
    "pre-commit run, kept cache": 20.0,
    "whole suite, fresh cache (CI)": 120.0,
    "whole suite, kept cache": 120.0,
    CLEAN_CLONE_NAME: 120.0,
}


def _timed(cmd, cwd=ROOT):
    """(wall seconds, CPU seconds user + system) of one whole process; fails loudly when a test fails."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    done = subprocess.run(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {done.returncode}:\n{done.stdout[-3000:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _clean_clone(tmp):
    """A clone of the checkout's HEAD with its own venv (scripts/setup.sh, not timed); returns its folder."""
    clone = Path(tmp) / "clone"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    print("setting up the clean clone (scripts/setup.sh) ...", file=sys.stderr, flush=True)
    subprocess.run([str(clone / "scripts" / "setup.sh")], check=True, stdout=subprocess.DEVNULL)
    return clone


def _clean_clone_run(clone):
    """The whole suite as .ci/run runs it, in ``clone`` emptied of everything but the committed files and the venv."""
    subprocess.run(["git", "clean", "-xdfq", "-e", ".venv", "-e", "*.egg-info"], cwd=clone, check=True)
    return _timed([str(clone / ".venv" / "bin" / "python"), *PYTEST[1:]], cwd=clone)


def measure(rounds, quick, clean_clone=False):
    times = {}
    with tempfile.TemporaryDirectory() as tmp:
        clone = _clean_clone(tmp) if clean_clone else None
        kept = PYTEST + ["-o", f"cache_dir={Path(tmp) / 'pytest-cache'}"]
        rows = {FLOOR_NAME: PYTEST + ["--collect-only"],
                "pre-commit run, fresh cache": PYTEST + PRE_COMMIT + ["--fresh-cache"],
                "pre-commit run, kept cache": kept + PRE_COMMIT}
        if not quick:
            rows.update({"whole suite, fresh cache (CI)": PYTEST + ["--fresh-cache"], "whole suite, kept cache": kept})
        _timed(kept if not quick else kept + PRE_COMMIT)    # primes the kept cache; not counted
        for k in range(rounds):
            for name, cmd in rows.items():
                print(f"round {k + 1}/{rounds}: {name} ...", file=sys.stderr, flush=True)
                times.setdefault(name, []).append(_timed(cmd))
            if clone is not None:
                print(f"round {k + 1}/{rounds}: {CLEAN_CLONE_NAME} ...", file=sys.stderr, flush=True)
                times.setdefault(CLEAN_CLONE_NAME, []).append(_clean_clone_run(clone))
    return times


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=1, choices=range(1, 11), metavar="1..10",
                        help="paired rounds (default: 1)")
    parser.add_argument("--quick", action="store_true", help="the pre-commit rows only")
    parser.add_argument("--clean-clone", action="store_true",
                        help="also the whole suite in a clean clone of HEAD, as CI runs it (default: off)")
    args = parser.parse_args()
    load, speed = os.getloadavg()[0], loop_seconds()
    times = measure(args.rounds, args.quick, args.clean_clone)
    floor = statistics.median(w for w, _ in times[FLOOR_NAME])
    print(f"whole process, median of {args.rounds} paired round(s), {os.cpu_count()} cores, load average before: "
          f"{load:.1f}, after: {os.getloadavg()[0]:.1f}; host speed (bench/host_speed.py) before: {speed:.2f} s, "
          f"after: {loop_seconds():.2f} s")
    print("| run | wall median [s] | wall min-max [s] | CPU median [s] | wall / floor | goal (issue 19) |")
    print("|---|---|---|---|---|---|")
    for name, values in times.items():
        walls = [w for w, _ in values]
        wall = statistics.median(walls)
        goal = GOALS.get(name)
        verdict = "" if goal is None else f"<= {goal:g} s: {'met' if wall <= goal else 'NOT met'}"
        print(f"| {name} | {wall:.1f} | {min(walls):.1f}-{max(walls):.1f} | "
              f"{statistics.median(c for _, c in values):.1f} | {wall / floor:.2f} | {verdict} |")


if __name__ == "__main__":
    main()
