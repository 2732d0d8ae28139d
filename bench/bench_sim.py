"""Wall time of each Section 6 scenario and the sweep's two studies: in-process and whole-process.

The whole-process `sweep` and `rates` (issue 19's rows) are timed by bench/bench_rates_sweep.py.

Every `simulate` / `sweep` row includes the convergence check (each run repeated: sampled data at
half the plant substep; continuous time at tolerances / 100, with Radau and at sgn width / 10).
The continuous-time fig3 (both angles) whole process is paired with a floor measured in the same
run: `python -c "import casadi, scipy"` (interpreter start-up and the two heavy imports).

Usage: .venv/bin/python bench/bench_sim.py [--write]   (--write updates "## Simulation" in bench/README.md)
"""
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from enuvo_gen.sim.cli import simulate_scenario_checked  # noqa: E402
from enuvo_gen.sim.controllers import CONTROLLER_NAMES, controller  # noqa: E402
from enuvo_gen.sim.loader import load_model  # noqa: E402
from enuvo_gen.sim.scenarios import SCENARIOS, initial_state  # noqa: E402
from enuvo_gen.sim.simulate import SimOptions, Simulator  # noqa: E402
from enuvo_gen.sim.sweep import region_of_attraction, robustness  # noqa: E402

ENUVO = [str(ROOT / ".venv" / "bin" / "enuvo-gen")]


def best(f, repeat=5):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return min(times)


def whole_process(args):
    t = time.perf_counter()
    subprocess.run(ENUVO + args, check=True, capture_output=True)
    return time.perf_counter() - t


def floor():
    t = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import casadi, scipy.integrate"], check=True, capture_output=True)
    return time.perf_counter() - t


def fig3_continuous_pair(repeat=3):
    """(best whole-process seconds of `simulate fig3 --continuous --json`, best floor seconds)."""
    whole_process(["simulate", "fig3", "--continuous", "--json"])          # warm the compile cache
    sims = [whole_process(["simulate", "fig3", "--continuous", "--json"]) for _ in range(repeat)]
    floors = [floor() for _ in range(repeat)]
    return min(sims), min(floors)


def main():
    model = load_model()
    sim_s, floor_s = fig3_continuous_pair()
    head = (f"fig3 continuous time, both angles, convergence check included (LSODA, LSODA at tol/100, Radau per "
            f"angle): whole process {sim_s:.2f} s (target <= 2 s: {'met' if sim_s <= 2 else 'NOT met'}); "
            f"floor `python -c \"import casadi, scipy.integrate\"` {floor_s:.2f} s; difference {sim_s - floor_s:.2f} s")
    print(head)
    lines = ["| case (with convergence check) | simulated [s] | in-process [ms] | per simulated second [ms/s] | "
             "whole process [s] |",
             "|---|---|---|---|---|"]
    for mode, continuous in (("sampled 1 kHz", False), ("continuous", True)):
        opts = SimOptions(continuous=continuous)
        for name, sc in SCENARIOS.items():
            _, checked = simulate_scenario_checked(model, name, opts)          # also warms the compile cache
            simulated = sum(r.t_end for r, _ in checked)
            wall = best(lambda: simulate_scenario_checked(model, name, opts), 1 if continuous else 5)
            proc = whole_process(["simulate", name, "--json"] + (["--continuous"] if continuous else []))
            lines.append(f"| {name} ({mode}) | {simulated:.3f} | {1e3 * wall:.1f} | "
                         f"{1e3 * wall / max(simulated, 1e-9):.2f} | {proc:.2f} |")
    sim = Simulator(model)
    for name in ("bs_est", "lq_est"):
        spec = controller(model, name)
        sim.run(spec, initial_state(5.0), 10.0)
        wall = best(lambda: sim.run(spec, initial_state(5.0), 10.0), 10)
        run = sim.run(spec, initial_state(5.0), 10.0)
        lines.append(f"| 10 s {name} from 5 deg (1 kHz; ends at {run.t_end:.3f} s) | {run.t_end:.3f} | "
                     f"{1e3 * wall:.2f} | {1e3 * wall / run.t_end:.2f} | - |")
    # the target case: 10 s of the backstepping-with-estimators law at 1 kHz that does not fall
    spec = controller(model, "bs_est_nowheel")
    wall = best(lambda: sim.run(spec, [0.0, 0.0, 0.0, 0.0], 10.0), 10)
    lines.append(f"| 10 s bs_est law (no wheel term) from 0 deg, full 10 s at 1 kHz | 10.000 | {1e3 * wall:.2f} | "
                 f"{1e2 * wall:.2f} | - |")
    specs = [controller(model, n) for n in CONTROLLER_NAMES]
    region_of_attraction(sim, specs, progress=False)
    wall_roa = best(lambda: region_of_attraction(sim, specs, progress=False), 3)
    wall_rob = best(lambda: robustness(sim, model, specs, samples=200, progress=False), 1)
    lines.append(f"| ROA sweep (6 controllers x 89 angles, 10 s each) | - | {1e3 * wall_roa:.0f} | - | - |")
    lines.append(f"| robustness (6 controllers x 200 plants) | - | {1e3 * wall_rob:.0f} | - | - |")
    # whole-process `sweep` and `rates`, paired with their floor and a baseline: bench/bench_rates_sweep.py
    table = "\n".join(lines)
    print(table)
    if "--write" in sys.argv:
        write(head + "\n\n" + table)


def write(table):
    import platform

    path = ROOT / "bench" / "README.md"
    text = path.read_text() if path.exists() else "# Benchmarks\n"
    section = ("## Simulation\n\n"
               f"`.venv/bin/python bench/bench_sim.py --write` on {platform.machine()}, "
               f"Python {platform.python_version()}, compiled step functions cached (first run compiles, "
               "~0.3 s per mode). In-process: best of several runs; \"per simulated second\" divides by "
               "the simulated time until the run ended (a fall ends it early). Whole process: "
               "`enuvo-gen simulate ... --json` / `enuvo-gen sweep --json` including interpreter start-up. "
               "Every simulate/sweep row includes the convergence check (sampled: the run again at half "
               "the plant substep; continuous: again at tolerances / 100, with Radau, and for the "
               "estimator laws at sgn width / 10).\n\n"
               + table + "\n")
    pattern = re.compile(r"## Simulation\n.*?(?=\n## |\Z)", re.S)
    text = pattern.sub(section, text) if pattern.search(text) else text.rstrip("\n") + "\n\n" + section
    path.write_text(text)


if __name__ == "__main__":
    main()
