"""ns per enuvo_controller_step of the exported controller on this machine, instructions per step on an emulated Cortex-M4F.

For each (precision, mode) in {double, float} x {bs_est, bs_sf, lq_est} the controller is exported with
``export_c`` into a temporary folder and one C harness is compiled against it:

* host: gcc -O2, 1e6 calls of ``enuvo_controller_step`` (dt = 1 ms) with the measurements cycling
  through 1024 precomputed smooth vectors (|theta| <= 0.1 rad), the returned current summed into a
  sink that is printed (so the calls are not optimised away). A non-OK status does not stop the loop
  (the loop measures the call); the number of non-OK statuses is printed. Best of 3 runs, wall clock
  (CLOCK_MONOTONIC); the machine is shared, so treat the figures as upper bounds.
* target: the same loop (N_TARGET calls) cross-compiled with arm-none-eabi-gcc -O2 -mcpu=cortex-m4
  -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard, run under ``qemu-system-arm -M mps2-an386 -icount
  shift=0`` with the export's start-up and linker script. With ``-icount shift=0`` every executed
  instruction advances the virtual clock by exactly 1 ns, and SysTick, clocked from the 25 MHz
  system clock, counts down once per 40 ns, i.e. once per 40 instructions. The harness reads SysTick
  before and after the loop, subtracts the same loop with the step call replaced by a no-inline stub
  (loop overhead, measurement loads, accumulation), and divides by the number of calls. A block of
  exactly 4000 ``nop`` instructions is timed first as a self-check (it must read 100 ticks). The DWT
  cycle counter is read as well: qemu 7.2 does not implement it (it reads 0), which is reported.
  TCG plugins (``-plugin``) are compiled into Debian's qemu 7.2, but no plugin (libinsn.so) and no
  ``qemu-plugin.h`` are shipped, so the icount route is used.

Run: .venv/bin/python bench/bench_export.py
"""
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from enuvo_gen.c_names import mode_constant  # noqa: E402
from enuvo_gen.conventions import packaged_conventions  # noqa: E402

N_HOST = 1_000_000
N_TARGET = 10_000
REPEATS = 3
CASES = [(precision, mode) for precision in ("double", "float")
         for mode in tuple(packaged_conventions().mode_enum) + ("lqg",)]
ARM_FLAGS = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]
#: SysTick ticks per instruction under -icount shift=0: 1 ns per instruction, 25 MHz SysTick clock.
INSNS_PER_TICK = 40

HARNESS = r"""
#include "enuvo_controller.h"
#include <stdint.h>
#include <stdio.h>
#include <math.h>

#define N_MEAS 1024
typedef REAL real_t;
static real_t Y[N_MEAS][4];
static volatile real_t sink;

/* The loop body without the controller: same loads, same accumulation (overhead baseline). */
__attribute__((noinline)) static enuvo_status_t stub_step(enuvo_controller_state_t *st, const enuvo_controller_config_t *cfg,
    real_t a, real_t b, real_t c, real_t d, real_t dt, real_t *u)
{
    (void)st; (void)cfg; (void)dt;
    (void)b; (void)c; (void)d;
    *u = a;
    __asm__ volatile("" : : : "memory");
    return ENUVO_STATUS_OK;
}

typedef enuvo_status_t (*step_fn)(enuvo_controller_state_t *, const enuvo_controller_config_t *,
    real_t, real_t, real_t, real_t, real_t, real_t *);

#ifdef LQG
/* the hardware-aware lqg controller behind the same signature: y = (theta, phi, theta') */
#include "enuvo_lqg.h"
static enuvo_lqg_state_t lqg_state;
__attribute__((noinline)) static enuvo_status_t lqg_step(enuvo_controller_state_t *st,
    const enuvo_controller_config_t *cfg, real_t a, real_t b, real_t c, real_t d, real_t dt, real_t *u)
{
    real_t y[3];
    (void)st; (void)cfg; (void)d; (void)dt;
    y[0] = a; y[1] = b; y[2] = c;
    return enuvo_lqg_step(&lqg_state, y, u);
}
#define STEP lqg_step
#else
#define STEP enuvo_controller_step
#endif

static long run(step_fn step, long n, real_t *acc)
{
    enuvo_controller_config_t cfg = enuvo_controller_default_config(MODE);
    enuvo_controller_state_t st;
    real_t u = 0, s = 0;
    long k, bad = 0;
    (void)enuvo_controller_init(&st, &cfg, Y[0][0], Y[0][1]);
#ifdef LQG
    (void)enuvo_lqg_init(&lqg_state, Y[0]);
#endif
    for (k = 0; k < n; ++k) {
        const real_t *y = Y[k & (N_MEAS - 1)];
        if (step(&st, &cfg, y[0], y[1], y[2], y[3], (real_t)1e-3, &u) != ENUVO_STATUS_OK) {
            ++bad;   /* keep going: the loop measures the call */
        }
        s += u;
    }
    *acc = s;
    return bad;
}

static void fill(void)
{
    int i;
    for (i = 0; i < N_MEAS; ++i) {
        const double a = 6.283185307179586 * (double)i / (double)N_MEAS;
        Y[i][0] = (real_t)(0.1 * sin(a));          /* theta [rad] */
        Y[i][1] = (real_t)(2.0 * sin(3.0 * a));    /* phi [rad] */
        Y[i][2] = (real_t)(0.1 * cos(a));          /* theta' [rad/s] */
        Y[i][3] = (real_t)(6.0 * cos(3.0 * a));    /* phi' [rad/s] */
    }
}

#ifdef ON_TARGET
#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define DEMCR (*(volatile uint32_t *)0xE000EDFCu)
#define DWT_CTRL (*(volatile uint32_t *)0xE0001000u)
#define DWT_CYCCNT (*(volatile uint32_t *)0xE0001004u)

static uint32_t ticks(void (*f)(void))
{
    uint32_t t0, t1;
    SYST_RVR = 0x00FFFFFFu;
    SYST_CVR = 0u;
    SYST_CSR = 5u;                /* processor clock, no interrupt, enabled */
    while (SYST_CVR == 0u) {      /* until the first reload from RVR */
    }
    (void)SYST_CSR;               /* reading clears COUNTFLAG */
    t0 = SYST_CVR;
    f();
    t1 = SYST_CVR;
    if (SYST_CSR & 0x10000u) {    /* COUNTFLAG: wrapped (more than 2^24 ticks) */
        return 0xFFFFFFFFu;
    }
    return t0 - t1;
}

static void nops(void) { __asm__ volatile(".rept 4000\n\tnop\n\t.endr"); }
static real_t acc_step, acc_stub;
static long bad_step;
static void loop_step(void) { bad_step = run(STEP, NCALLS, &acc_step); }
static void loop_stub(void) { (void)run(stub_step, NCALLS, &acc_stub); }

int main(void)
{
    uint32_t t_nop, t_step, t_stub, c0, c1;
    fill();
    DEMCR |= 1u << 24;            /* TRCENA */
    DWT_CYCCNT = 0u;
    DWT_CTRL |= 1u;               /* CYCCNTENA */
    c0 = DWT_CYCCNT;
    t_nop = ticks(nops);
    c1 = DWT_CYCCNT;
    t_step = ticks(loop_step);
    t_stub = ticks(loop_stub);
    sink = acc_step + acc_stub;
    printf("calls %ld nop4000_ticks %lu step_ticks %lu stub_ticks %lu non_ok %ld dwt_cyccnt_delta %lu sink %g\n",
           (long)NCALLS, (unsigned long)t_nop, (unsigned long)t_step, (unsigned long)t_stub, bad_step,
           (unsigned long)(c1 - c0), (double)sink);
    return 0;
}
#else
#include <time.h>
static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

int main(void)
{
    real_t acc = 0;
    long bad;
    double t0, t1;
    fill();
    t0 = now();
    bad = run(STEP, NCALLS, &acc);
    t1 = now();
    sink = acc;
    printf("calls %ld ns_per_step %.2f non_ok %ld sink %g\n", (long)NCALLS, 1e9 * (t1 - t0) / (double)NCALLS, bad,
           (double)sink);
    return 0;
}
#endif
"""



def _fields(line):
    words = line.split()
    return dict(zip(words[0::2], words[1::2]))


def _mode_flags(mode):
    """-D flags and extra sources: lqg runs behind the generated step's signature (the harness's LQG block)."""
    if mode == "lqg":
        return [f"-DMODE={mode_constant('lq_est')}", "-DLQG"], ["enuvo_lqg.c"]
    return [f"-DMODE={mode_constant(mode)}"], []


def _host(folder, precision, mode):
    exe = folder / "bench_host"
    flags, extra = _mode_flags(mode)
    cmd = ["gcc", "-std=c99", "-O2", "-D_POSIX_C_SOURCE=199309L", f"-DREAL={precision}",
           *flags, f"-DNCALLS={N_HOST}L", "-I.", "-o", str(exe), "bench.c",
           "enuvo_controller.c", *extra, "-lm"]
    subprocess.run(cmd, cwd=folder, check=True)
    runs = [_fields(subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout)
            for _ in range(REPEATS)]
    best = min(runs, key=lambda r: float(r["ns_per_step"]))
    return float(best["ns_per_step"]), int(best["non_ok"])


def m4_instructions(folder, precision, mode):
    if shutil.which("arm-none-eabi-gcc") is None or shutil.which("qemu-system-arm") is None:
        return None
    elf = folder / "bench.elf"
    flags, extra = _mode_flags(mode)
    cmd = ["arm-none-eabi-gcc", "-std=c99", "-O2", *ARM_FLAGS, "-DON_TARGET", f"-DREAL={precision}",
           *flags, f"-DNCALLS={N_TARGET}L", "--specs=rdimon.specs", "-nostartfiles",
           "-T", "qemu/mps2_an386.ld", "-I.", "-o", str(elf), "bench.c", "enuvo_controller.c", *extra,
           "qemu/startup_mps2.c", "-lm"]
    subprocess.run(cmd, cwd=folder, check=True)
    out = subprocess.run(["timeout", "300", "qemu-system-arm", "-M", "mps2-an386", "-icount", "shift=0",
                          "-nographic", "-semihosting-config", "enable=on,target=native", "-kernel", str(elf)],
                         check=True, capture_output=True, text=True).stdout
    r = _fields(out)
    nop = int(r["nop4000_ticks"])
    if abs(nop * INSNS_PER_TICK - 4000) > INSNS_PER_TICK:
        raise RuntimeError(f"SysTick self-check failed: 4000 nops read {nop} ticks (expected 100): {out}")
    step, stub = int(r["step_ticks"]), int(r["stub_ticks"])
    if 0xFFFFFFFF in (step, stub):
        raise RuntimeError(f"SysTick wrapped; lower N_TARGET: {out}")
    return {"gross": step * INSNS_PER_TICK / N_TARGET, "net": (step - stub) * INSNS_PER_TICK / N_TARGET,
            "non_ok": int(r["non_ok"]), "dwt": int(r["dwt_cyccnt_delta"])}


#: The result file the exported README quotes (package data: the README is rendered from a wheel too).
RESULTS = ROOT / "enuvo_gen" / "data" / "step_timing.json"


def _write_results(rows, gcc, arm):
    doc = {
        "what": "cost of one enuvo_controller_step, paper's parameters, written by bench/bench_export.py",
        "host": f"gcc {gcc} -O2, x86-64, {N_HOST:.0e} calls, best of {REPEATS}, shared 2-core machine "
                "(an upper bound, +-20 % noise)",
        "cortex_m4f": f"arm-none-eabi-gcc {arm} -O2 -mfpu=fpv4-sp-d16 -mfloat-abi=hard, qemu mps2-an386 -icount "
                      "shift=0, SysTick, loop overhead subtracted (deterministic; double is soft-float there)",
        "rows": [{"precision": precision, "mode": mode, "host_ns_per_step": round(ns, 1),
                  "m4_instructions_per_step": round(tgt["net"], 1)} for precision, mode, ns, _, tgt in rows],
    }
    RESULTS.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {RESULTS.relative_to(ROOT)}")


def main():
    from enuvo_gen.export.pipeline import export_c

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for precision, mode in CASES:
            gains = "design" if mode in ("lq_est", "lqg") else "file"
            folder = export_c(Path(tmp) / f"{precision}_{mode}", precision=precision, mode=mode, gains=gains,
                              allow_unstable=mode != "lqg")   # the paper's modes fail the hardware gate
            (folder / "bench.c").write_text(HARNESS)
            ns, bad = _host(folder, precision, mode)
            rows.append((precision, mode, ns, bad, m4_instructions(folder, precision, mode)))
        gcc = subprocess.run(["gcc", "-dumpversion"], capture_output=True, text=True).stdout.strip()
        arm = subprocess.run(["arm-none-eabi-gcc", "-dumpversion"], capture_output=True, text=True).stdout.strip() \
            if shutil.which("arm-none-eabi-gcc") else "-"
    print(f"host: gcc {gcc} -O2, {N_HOST:.0e} calls, best of {REPEATS}; "
          f"Cortex-M4F: arm-none-eabi-gcc {arm} -O2, qemu mps2-an386 -icount shift=0, {N_TARGET} calls")
    print(f"{'precision':<9} {'mode':<7} {'host ns/step':>12} {'host non-OK':>11} {'M4 insns/step':>13} "
          f"{'(incl. loop)':>12} {'M4 non-OK':>9}")
    dwt = set()
    for precision, mode, ns, bad, tgt in rows:
        if tgt is None:
            m4 = f"{'-':>13} {'-':>12} {'-':>9}"
        else:
            m4 = f"{tgt['net']:13.1f} {tgt['gross']:12.1f} {tgt['non_ok']:9d}"
            dwt.add(tgt["dwt"])
        print(f"{precision:<9} {mode:<7} {ns:12.1f} {bad:11d} {m4}")
    if all(tgt is not None for *_, tgt in rows):
        _write_results(rows, gcc, arm)
    else:
        print(f"no Cortex-M4F toolchain or qemu: {RESULTS} not updated")
    if dwt:
        print(f"SysTick self-check: 4000 nops = 100 ticks = 4000 instructions (ok); DWT CYCCNT over the same block: "
              f"{', '.join(map(str, sorted(dwt)))} (0: not implemented by qemu)")


if __name__ == "__main__":
    main()
