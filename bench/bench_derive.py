"""Wall time of derive + verify (whole process and in-process phases). Run: .venv/bin/python bench/bench_derive.py"""
import subprocess
import sys
import time


def whole_process(args, repeats=3):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "enuvo_gen", *args], check=True, capture_output=True)
        times.append(time.perf_counter() - t0)
    return min(times)


def main():
    t0 = time.perf_counter()
    from enuvo_gen.derive.model import build_model
    model = build_model()
    t1 = time.perf_counter()
    from enuvo_gen.derive.verify import self_checks, verify_all
    verdicts = verify_all()
    t2 = time.perf_counter()
    self_checks()
    t3 = time.perf_counter()
    print(f"build_model (derivation)     {t1 - t0:7.2f} s")
    print(f"verify_all ({len(verdicts)} entries)      {t2 - t1:7.2f} s")
    print(f"self_checks                  {t3 - t2:7.2f} s")
    print(f"enuvo-gen derive --json      {whole_process(['derive', '--json']):7.2f} s (whole process, best of 3)")
    print(f"enuvo-gen verify             {whole_process(['verify']):7.2f} s (whole process, best of 3)")
    del model


if __name__ == "__main__":
    main()
