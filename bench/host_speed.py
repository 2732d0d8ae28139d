"""The host's speed at the moment of a bench: this machine is a VM whose speed drifts by 40 % or more within an hour
(another tenant's load), so every bench prints it before and after its rows.

The measure is the wall time of a fixed pure-Python loop (20 million additions) in a fresh interpreter, the
median of three; on this machine it took 0.89-0.96 s at its fastest and up to 2.4 s at its slowest
(2026-12-24, sessions 7 and 8).
"""
import statistics
import subprocess
import sys
import time

LOOP = "s = 0\nfor i in range(20_000_000):\n    s += i\n"


def loop_seconds(repeat: int = 3) -> float:
    """Median wall seconds of :data:`LOOP` in a new interpreter (start-up included, about 0.02 s)."""
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", LOOP], check=True)
        times.append(time.perf_counter() - t)
    return statistics.median(times)
