"""ns per call of the generated C (plant rhs, controller step) vs CasADi's own Function.generate C.

One C harness, compiled with gcc -O2, calls each function 1e6 times cycling through 1024
precomputed input vectors and sums the outputs (so nothing is optimised away). The controller
step of CasADi's C is its controller_bs_est function plus the same forward-Euler loop, without
the input checks our step does. Operation counts: SymPy count_ops after our CSE, and CasADi's
instruction count of the same function.

Run: .venv/bin/python bench/bench_c.py
"""
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

N_CALLS = 1_000_000

HARNESS = r"""
#include <math.h>
#include <stdio.h>
#include <time.h>
#include "enuvo_model.h"
#include "enuvo_controller.h"
#include "ca_plant_ode.h"
#include "ca_controller_bs_est.h"

#define N 1024
static double X[N][4], U[N], Y[N][4];

static double now(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec + 1e-9 * t.tv_nsec; }

int main(void)
{
    long k, calls = NCALLS;
    int i;
    double sink = 0.0, t, xdot[4];
    for (i = 0; i < N; ++i) {
        X[i][0] = 0.5 * sin(0.37 * i); X[i][1] = 2.0 * cos(0.11 * i); X[i][2] = 0.1 * i; X[i][3] = sin(0.05 * i);
        U[i] = 0.3 * cos(0.21 * i);
        Y[i][0] = X[i][0]; Y[i][1] = X[i][2]; Y[i][2] = X[i][1]; Y[i][3] = X[i][3];
    }
    /* ours, baked parameters */
    t = now();
    for (k = 0; k < calls; ++k) { enuvo_plant_ode(X[k & (N - 1)], U[k & (N - 1)], xdot); sink += xdot[1] + xdot[3]; }
    printf("plant_ode enuvo (baked p)        %8.1f ns/call\n", 1e9 * (now() - t) / calls);
    /* ours, p as an input */
    t = now();
    for (k = 0; k < calls; ++k) { enuvo_plant_ode_p(X[k & (N - 1)], U[k & (N - 1)], enuvo_model_parameters, xdot); sink += xdot[1] + xdot[3]; }
    printf("plant_ode enuvo (p input)        %8.1f ns/call\n", 1e9 * (now() - t) / calls);
    /* CasADi's C, p as an input */
    {
        const double *arg[3]; double *res[1]; double w[CA_W]; casadi_int iw[CA_IW + 1];
        t = now();
        for (k = 0; k < calls; ++k) {
            arg[0] = X[k & (N - 1)]; arg[1] = &U[k & (N - 1)]; arg[2] = enuvo_model_parameters; res[0] = xdot;
            ca_plant_ode(arg, res, iw, w, 0); sink += xdot[1] + xdot[3];
        }
        printf("plant_ode CasADi codegen         %8.1f ns/call\n", 1e9 * (now() - t) / calls);
    }
    /* controller step, ours (bs_est) */
    {
        enuvo_controller_config_t cfg = enuvo_controller_default_config(ENUVO_MODE_BS_EST);
        enuvo_controller_state_t st;
        double u;
        enuvo_controller_init(&st, &cfg, 0.0, 0.0);
        t = now();
        for (k = 0; k < calls; ++k) {
            const double *y = Y[k & (N - 1)];
            if (enuvo_controller_step(&st, &cfg, y[0], y[1], y[2], y[3], 1e-3, &u) != 0) { return 1; }
            sink += u;
            if ((k & 4095) == 0) { enuvo_controller_init(&st, &cfg, y[0], y[1]); }
        }
        printf("controller step enuvo (bs_est)   %8.1f ns/call\n", 1e9 * (now() - t) / calls);
    }
    /* controller law by CasADi's C + the same Euler loop */
    {
        enuvo_controller_config_t cfg = enuvo_controller_default_config(ENUVO_MODE_BS_EST);
        enuvo_controller_state_t st;
        const double *arg[4]; double *res[2]; double w[CB_W]; casadi_int iw[CB_IW + 1];
        double u, sdot[10];
        enuvo_controller_init(&st, &cfg, 0.0, 0.0);
        t = now();
        for (k = 0; k < calls; ++k) {
            arg[0] = st.s; arg[1] = Y[k & (N - 1)]; arg[2] = cfg.gains; arg[3] = enuvo_model_parameters;
            res[0] = &u; res[1] = sdot;
            ca_controller_bs_est(arg, res, iw, w, 0);
            for (i = 0; i < 10; ++i) { st.s[i] = st.s[i] + 1e-3 * sdot[i]; }
            sink += u;
            if ((k & 4095) == 0) { enuvo_controller_init(&st, &cfg, Y[k & (N - 1)][0], Y[k & (N - 1)][1]); }
        }
        printf("controller step CasADi + Euler   %8.1f ns/call\n", 1e9 * (now() - t) / calls);
    }
    fprintf(stderr, "sink %g\n", sink);
    return 0;
}
"""


def _casadi_c(spec, folder, name):
    import casadi as ca

    from enuvo_gen.codegen.casadi_functions import casadi_function
    f = casadi_function(spec)
    g = ca.Function(name, f.sx_in(), f.call(f.sx_in()), f.name_in(), f.name_out())
    cg = ca.CodeGenerator(f"{name}.c", {"with_header": True})
    cg.add(g)
    cg.generate(str(folder) + "/")
    return g


def main():
    from enuvo_gen.derive.model import build_model
    from enuvo_gen.codegen.c_printer import DOUBLE, print_body
    from enuvo_gen.codegen.generate import render_all
    from enuvo_gen.codegen.specs import build_specs

    specs = {s.name: s for s in build_specs(build_model())}
    files = render_all()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for name, blob in files.items():
            if name.startswith("c/"):
                (folder / name[2:]).write_bytes(blob)
        ca_ode = _casadi_c(specs["plant_ode"], folder, "ca_plant_ode")
        ca_ctl = _casadi_c(specs["controller_bs_est"], folder, "ca_controller_bs_est")
        sizes = []
        for tag, g in (("CA", ca_ode), ("CB", ca_ctl)):
            sz_iw, sz_w = g.sz_iw(), g.sz_w()
            sizes += [f"-D{tag}_W={max(sz_w, 1)}", f"-D{tag}_IW={sz_iw}"]
        (folder / "harness.c").write_text(HARNESS)
        exe = folder / "bench"
        cmd = ["gcc", "-std=c99", "-O2", "-D_POSIX_C_SOURCE=199309L", f"-DNCALLS={N_CALLS}", *sizes,
               "-o", str(exe), "harness.c", "enuvo_model.c", "enuvo_controller.c", "ca_plant_ode.c",
               "ca_controller_bs_est.c", "-lm"]
        subprocess.run(cmd, cwd=folder, check=True)
        out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout
    print(f"gcc -O2, {N_CALLS:.0e} calls each, inputs cycling through 1024 vectors")
    print(out, end="")
    for name, g in (("plant_ode", ca_ode), ("controller_bs_est", ca_ctl)):
        ours = print_body(specs[name], DOUBLE)
        print(f"operations {name:<18} enuvo after CSE: {ours.operation_count:4d} (count_ops, "
              f"{len(ours.temporaries)} temporaries)   CasADi: {g.n_instructions():4d} instructions")


if __name__ == "__main__":
    main()
