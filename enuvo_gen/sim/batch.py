r"""Many sampled-data runs in one compiled C loop, each reduced to the numbers its verdict reads.

``rates`` and ``sweep`` ask of every run only: did it fall (and why), when did it end, its settling
time and its max |u| (:func:`~enuvo_gen.sim.metrics.recovered` follows from these). A :class:`BatchRunner`
answers that without building trajectories: the parts of the sampled-data step function of
:meth:`~enuvo_gen.sim.simulate.Simulator.step` (the function the chunked rollout of
``Simulator.sampled_batch`` maps: the controller law, the plant's RK4 step, and the one-substep step; the
same CasADi functions compiled by the same ``cc -O2``, so the same floating-point operations in the same
order) are compiled, once per controller mode for every substep count, with a small C driver
(:data:`DRIVER_C`) that loops over the runs, the samples and the substeps, stops each run at its first fall or non-finite state (``simulate._truncate``'s rule, sample by
sample rather than at a chunk's end) and keeps, per run, the sample it ended at, the last sample outside
the settling band with the one after it, and the running max |u| (with the fall sample's current left
out, as :func:`~enuvo_gen.sim.metrics.max_abs_u` does). The settling time is then computed by
:func:`~enuvo_gen.sim.metrics.settling_time` itself on those two samples, so its interpolation is not
written twice.

A runner memoises every run by its exact inputs (mode, gains, nominal and plant vectors, initial
loop state, rate, substeps, saturation, horizon): within one command a simulation is never run twice
(``rates``' bisection, its checks and its re-checks above the found rate share runs). Without a C
compiler (``backend`` "vm"), or with ``batched=False``, the runner reduces the full runs of
``Simulator.sampled_batch`` with the metrics functions: the reference the batched path is tested against
(tests/test_sim_batch.py).
"""
import ctypes
import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from typing import TYPE_CHECKING, Any, Callable, Sequence, TypeVar

import numpy as np

from enuvo_gen.conventions import packaged_conventions

from ..io.compile import compiled_library
from .controllers import law_function, plant_substep, step_function
from .convergence import FULL, check, refinements
from .errors import SimulationError
from .metrics import SETTLE_BAND, settling_time
from .plant import FALL_ANGLE
from .summary import RunSummary, summary_of

if TYPE_CHECKING:
    from .controllers import ControllerSpec
    from .simulate import SimOptions, Simulator

__all__ = ["RunSummary", "BatchRunner", "summary_of", "available_cpus", "DRIVER_C"]

T = TypeVar("T")
R = TypeVar("R")

_CONVENTIONS = packaged_conventions()
#: Index of theta in the loop state w = (s, x).
_W_THETA = _CONVENTIONS.sizes["controller_state"] + _CONVENTIONS.plant_state_names.index("theta")
#: Numbers the driver writes per run (see DRIVER_C).
_OUT = 6
#: Plant states: the last entries of the loop state w = (s, x).
_NX = len(_CONVENTIONS.plant_state_names)
_STATUS = {0: (False, "none"), 1: (True, "fell"), 2: (True, "diverged")}

#: The C loop over runs and samples, appended to the CasADi source of the law LAW (``controllers.law_function``),
#: the plant's RK4 step RK4 (``controllers.plant_substep``) and the one-substep step STEP1 (``step_function(...,
#: 1)``; #defines before it name the three). One sample is Simulator.step's interval: with one substep STEP1
#: (the law and the RK4 step inlined: 5 % faster than as two calls); with more (s_next, u) = LAW(w, gains,
#: p_nom, dt, u_max), then n_sub calls of RK4 with h = dt / n_sub and u held, in a C loop (as fast as inlined),
#: so one library serves every substep count. Per run r it writes
#: out[r*6 ...] = (status: 0 up, 1 fell, 2 diverged;
#: k_end, the last sample kept; max |u| over the kept currents (NaN propagates, as in np.max); the last
#: sample with !(|theta| <= band), -1 for none; |theta| there; |theta| at the sample after it). It returns 0, or
#: 1 (no work sizes), 2 (out of memory), 3 (a CasADi function failed): then no result counts.
DRIVER_C = r"""
/* enuvo-gen sim/batch.py: runs of the step STEP1 or the law LAW and the plant's RK4 step RK4, one loop in C. */
#include <stdlib.h>
static casadi_real enuvo_nanmax(casadi_real m, casadi_real v) {
  if (m != m) return m;
  return (v != v || v > m) ? v : m;
}
CASADI_SYMBOL_EXPORT int enuvo_batch(casadi_int n_runs, casadi_int n_steps, casadi_int n_sub, casadi_int nw,
    casadi_int nx, casadi_int i_theta, casadi_int n_p, const casadi_real* w0s, const casadi_real* gains,
    const casadi_real* p_nom, const casadi_real* p_plants, casadi_real dt, casadi_real u_max, casadi_real fall,
    casadi_real band, casadi_real* out) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w, a_arg, a_res, a_iw, a_w, r, k, j, kk, last, i;
  const casadi_real** arg;
  casadi_real **res, *work, *buf, *cur, *nxt, *tmp, *xa, *xb, u, uk, u0, m, m_prev, th, a_last, a_next, mx, h;
  casadi_int* iw;
  int status, need_next, finite;
  if (LAW_work(&sz_arg, &sz_res, &sz_iw, &sz_w)) return 1;
  if (RK4_work(&a_arg, &a_res, &a_iw, &a_w)) return 1;
  if (a_arg > sz_arg) sz_arg = a_arg;
  if (a_res > sz_res) sz_res = a_res;
  if (a_iw > sz_iw) sz_iw = a_iw;
  if (a_w > sz_w) sz_w = a_w;
  if (STEP1_work(&a_arg, &a_res, &a_iw, &a_w)) return 1;
  if (a_arg > sz_arg) sz_arg = a_arg;
  if (a_res > sz_res) sz_res = a_res;
  if (a_iw > sz_iw) sz_iw = a_iw;
  if (a_w > sz_w) sz_w = a_w;
  arg = (const casadi_real**)malloc(sizeof(casadi_real*) * (sz_arg > 6 ? sz_arg : 6));
  res = (casadi_real**)malloc(sizeof(casadi_real*) * (sz_res > 2 ? sz_res : 2));
  iw = (casadi_int*)malloc(sizeof(casadi_int) * (sz_iw > 0 ? sz_iw : 1));
  work = (casadi_real*)malloc(sizeof(casadi_real) * (sz_w > 0 ? sz_w : 1));
  buf = (casadi_real*)malloc(sizeof(casadi_real) * (2 * nw + 2 * nx));
  if (!arg || !res || !iw || !work || !buf) {
    free(arg); free(res); free(iw); free(work); free(buf);
    return 2;
  }
  xa = buf + 2 * nw; xb = xa + nx;
  h = dt / n_sub;                         /* the substep, as Simulator.step's dt / substeps */
  for (r = 0; r < n_runs; ++r) {
    cur = buf; nxt = buf + nw;
    for (j = 0; j < nw; ++j) cur[j] = w0s[r * nw + j];
    status = 0; kk = n_steps; m = -1.0; m_prev = -1.0; u0 = 0.0; mx = 0.0;
    last = -1; a_last = 0.0; a_next = 0.0; need_next = 0; uk = 0.0;
    for (k = 0; ; ++k) {
      if (k < n_steps && n_sub == 1) {      /* u_k and the state after the hold (discarded on a fall) */
        arg[0] = cur; arg[1] = gains; arg[2] = p_nom; arg[3] = p_plants + r * n_p; arg[4] = &dt; arg[5] = &u_max;
        res[0] = nxt; res[1] = &u;
        if (STEP1(arg, res, iw, work, 0)) { free(arg); free(res); free(iw); free(work); free(buf); return 3; }
        uk = fabs(u);
        if (k == 0) u0 = uk;
      } else if (k < n_steps) {
        arg[0] = cur; arg[1] = gains; arg[2] = p_nom; arg[3] = &dt; arg[4] = &u_max;
        res[0] = nxt; res[1] = &u;          /* s_next into the controller states of nxt */
        if (LAW(arg, res, iw, work, 0)) { free(arg); free(res); free(iw); free(work); free(buf); return 3; }
        for (j = 0; j < nx; ++j) xa[j] = cur[nw - nx + j];
        for (i = 0; i < n_sub; ++i) {
          arg[0] = xa; arg[1] = &h; arg[2] = &u; arg[3] = p_plants + r * n_p;
          res[0] = xb;
          if (RK4(arg, res, iw, work, 0)) { free(arg); free(res); free(iw); free(work); free(buf); return 3; }
          tmp = xa; xa = xb; xb = tmp;
        }
        for (j = 0; j < nx; ++j) nxt[nw - nx + j] = xa[j];
        uk = fabs(u);
        if (k == 0) u0 = uk;
      }
      finite = 1;
      for (j = 0; j < nw; ++j) if (!isfinite(cur[j])) finite = 0;
      th = fabs(cur[i_theta]);
      if (!finite || th >= fall) {          /* simulate._truncate: cut at the first bad sample */
        status = finite ? 1 : 2;
        kk = finite ? k : (k > 0 ? k - 1 : 0);
        /* metrics.max_abs_u: the currents u[0..kk-1] (u[0] alone when kk = 0) */
        mx = kk >= 1 ? (kk == k ? m : m_prev) : u0;
        break;
      }
      if (!(th <= band)) { last = k; a_last = th; need_next = 1; }
      else if (need_next) { a_next = th; need_next = 0; }
      if (k == n_steps) { mx = m; break; }
      m_prev = m;
      m = enuvo_nanmax(m, uk);
      tmp = cur; cur = nxt; nxt = tmp;
    }
    out[r * 6 + 0] = status; out[r * 6 + 1] = (casadi_real)kk; out[r * 6 + 2] = mx;
    out[r * 6 + 3] = (casadi_real)last; out[r * 6 + 4] = a_last; out[r * 6 + 5] = a_next;
  }
  free(arg); free(res); free(iw); free(work); free(buf);
  return 0;
}
"""


def _settling(last: int, a_last: float, a_next: float, n: int, dt: float) -> float | None:
    """settling_time of the full run from the driver's last sample outside the band and the one after it."""
    if last < 0:
        return 0.0                                       # never outside: t[0]
    if last == n:
        return None                                      # outside at the end
    return settling_time(np.array([last, last + 1]) * dt, np.array([a_last, a_next]))


class _Driver:
    """The compiled driver of one controller mode (its law and the plant's RK4 step), loaded with ctypes from the
    checked cache: every substep count runs on the one library."""

    def __init__(self, law: Any, substep: Any, step1: Any, cache_dir: str | None) -> None:
        names = {"LAW": law.name(), "RK4": substep.name(), "STEP1": step1.name()}
        source = "\n" + "".join(f"#define {macro} {name}\n#define {macro}_work {name}_work\n"
                                 for macro, name in names.items()) + DRIVER_C
        lib = ctypes.CDLL(str(compiled_library(law, cache_dir, extra_source=source, also=[substep, step1])))
        self.function = lib.enuvo_batch
        ll, dbl, ptr = ctypes.c_longlong, ctypes.c_double, ctypes.POINTER(ctypes.c_double)
        self.function.argtypes = [ll, ll, ll, ll, ll, ll, ll, ptr, ptr, ptr, ptr, dbl, dbl, dbl, dbl, ptr]
        self.function.restype = ctypes.c_int

    def __call__(self, n: int, substeps: int, w0s: np.ndarray, gains: np.ndarray, p_nom: np.ndarray,
                 p_plants: np.ndarray, dt: float, u_max: float, jobs: int = 1) -> np.ndarray:
        """The driver's rows for the runs (w0s[r], p_plants[r]) of n samples of ``substeps`` RK4 steps each; with
        ``jobs`` > 1 the runs are dealt out round-robin (falls cluster at large angles) to that many threads
        (ctypes releases the GIL)."""
        ptr = ctypes.POINTER(ctypes.c_double)

        def part(rows: slice) -> np.ndarray:
            w, pp = np.ascontiguousarray(w0s[rows]), np.ascontiguousarray(p_plants[rows])
            out = np.empty((len(w), _OUT))
            code = self.function(len(w), n, substeps, w.shape[1], _NX, _W_THETA, pp.shape[1],
                                 w.ctypes.data_as(ptr), gains.ctypes.data_as(ptr), p_nom.ctypes.data_as(ptr),
                                 pp.ctypes.data_as(ptr), dt, u_max, FALL_ANGLE, SETTLE_BAND,
                                 out.ctypes.data_as(ptr))
            if code != 0:
                raise SimulationError(f"the batched simulation failed (driver code {code})")
            return out

        jobs = max(1, min(jobs, len(w0s)))
        if jobs == 1:
            return part(slice(None))
        out = np.empty((len(w0s), _OUT))
        with ThreadPoolExecutor(jobs) as pool:
            for j, rows in enumerate(pool.map(part, [slice(j, None, jobs) for j in range(jobs)])):
                out[j::jobs] = rows
        return out


def available_cpus() -> int:
    """The CPUs this process may run on (the default number of threads of a :class:`BatchRunner`)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:                   # (not on every platform)
        return max(1, os.cpu_count() or 1)


_DRIVERS: dict[Any, tuple[Any, _Driver]] = {}
_DRIVER_LOCKS: dict[Any, threading.Lock] = {}


class BatchRunner:
    """Sampled-data runs of a :class:`~enuvo_gen.sim.simulate.Simulator`'s model as :class:`RunSummary`,
    batched through the compiled driver and memoised by their exact inputs (see the module doc)."""

    def __init__(self, sim: "Simulator", jobs: int | None = None, batched: bool = True) -> None:
        if sim.options.continuous:
            raise SimulationError("the batch runner runs sampled data only")
        if jobs is not None and not (isinstance(jobs, int) and 1 <= jobs <= 256):
            raise SimulationError(f"jobs must be a whole number from 1 to 256, got {jobs!r}")
        self.sim = sim
        #: Threads the runs of one call (and the tasks of :meth:`map`) are spread over.
        self.jobs = available_cpus() if jobs is None else jobs
        #: False: every run through ``Simulator.sampled_batch`` and the metrics (the unbatched reference).
        self.batched = batched
        self._memo: dict[Any, RunSummary] = {}
        self._w0: dict[Any, np.ndarray] = {}
        self._sims: dict[Any, "Simulator"] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.runs_done = 0

    def _driver(self, sim: "Simulator", mode: str) -> _Driver:
        key = (mode, sim.options.cache_dir, id(sim.model))
        with self._lock:
            lock = _DRIVER_LOCKS.setdefault(key, threading.Lock())
        with lock:                           # one build of each library however many threads ask; others in parallel
            if key not in _DRIVERS:
                # the entry holds the model, so its id cannot be reused by another model while the entry lives
                _DRIVERS[key] = (sim.model, _Driver(law_function(sim.model, mode), plant_substep(sim.model),
                                                    step_function(sim.model, mode, 1), sim.options.cache_dir))
            return _DRIVERS[key][1]

    def map(self, task: Callable[[T], R], items: Sequence[T]) -> list[R]:
        """``[task(item) for item in items]`` on :attr:`jobs` threads (tasks that call this runner, e.g. one
        bisection each); the results in the order of ``items``. An error (or Ctrl-C) in one stops the rest at
        their next run."""
        if self.jobs == 1 or len(items) < 2:
            return [task(item) for item in items]
        pool = ThreadPoolExecutor(min(self.jobs, len(items)))
        try:
            futures = [pool.submit(task, item) for item in items]
            return [f.result() for f in futures]
        except BaseException:
            self._stop.set()
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    def summaries(self, spec: "ControllerSpec", x0s: Sequence[Sequence[float]], duration: float,
                  p_plants: Sequence[Sequence[float]] | None = None, rate: float | None = None,
                  max_substep: float | None = None) -> list[RunSummary]:
        """One summary per initial plant state (and plant vector: default the controller's nominal model), at
        ``rate`` and ``max_substep`` (default: the simulator's); runs not done before go through one C call."""
        opts = self.sim.options
        opts = replace(opts, rate=opts.rate if rate is None else rate,
                       max_substep=opts.max_substep if max_substep is None else max_substep)
        sim = self._simulator(opts)
        if p_plants is None:
            p_plants = [spec.nominal] * len(x0s)
        if len(p_plants) != len(x0s):
            raise SimulationError("need one plant parameter vector per initial state")
        n = sim._horizon(duration)
        gains = np.ascontiguousarray(spec.gains, dtype=float)
        p_nom = np.ascontiguousarray(spec.nominal, dtype=float)
        base = (spec.name, spec.mode, gains.tobytes(), p_nom.tobytes(), opts.rate, opts.substeps, opts.u_max,
                n, sim.backend)
        keys, todo = [], {}
        for start, plant in zip(x0s, p_plants):
            x0 = np.asarray(start, dtype=float)
            w0 = self._initial(spec, x0)
            pp = np.asarray(plant, dtype=float)
            key = (*base, w0.tobytes(), pp.tobytes())
            keys.append(key)
            if key not in self._memo and key not in todo:
                todo[key] = (x0, w0, pp)
        if todo:
            if self._stop.is_set():
                raise SimulationError("stopped: another task of the batch failed")
            done = self._run(sim, spec, list(todo.values()), duration, n, gains, p_nom)
            with self._lock:
                self.runs_done += len(todo)
                self._memo.update(zip(todo, done))
        return [self._memo[k] for k in keys]

    def _simulator(self, options: "SimOptions") -> "Simulator":
        """The runner's simulator under ``options`` (one per options: Simulator() looks for a compiler on PATH)."""
        if options == self.sim.options:
            return self.sim
        with self._lock:
            if options not in self._sims:
                self._sims[options] = self.sim.with_options(options)
            return self._sims[options]

    def _initial(self, spec: "ControllerSpec", x0: np.ndarray) -> np.ndarray:
        """The loop state w0 = (s0, x0) of ``spec`` from ``x0`` (s0 evaluates g(0): once per controller and x0)."""
        key = (spec, x0.tobytes())
        if key not in self._w0:
            self._w0[key] = np.concatenate([spec.initial_state(self.sim.model, x0), x0])
        return self._w0[key]

    def _run(self, sim: "Simulator", spec: "ControllerSpec", cases: list, duration: float, n: int,
             gains: np.ndarray, p_nom: np.ndarray) -> list[RunSummary]:
        if sim.backend != "compiled" or not self.batched:
            runs = sim.sampled_batch(spec, [c[0] for c in cases], duration, [c[2] for c in cases])
            return [summary_of(r) for r in runs]
        opts = sim.options
        w0s = np.ascontiguousarray([c[1] for c in cases], dtype=float)
        pps = np.ascontiguousarray([c[2] for c in cases], dtype=float)
        u_max = opts.u_max if opts.u_max is not None else math.inf
        with np.errstate(all="ignore"):
            out = self._driver(sim, spec.mode)(n, opts.substeps, w0s, gains, p_nom, pps, opts.dt, u_max, self.jobs)
        extra = {"integrator": "rk4-zoh", "substep_s": opts.substep}
        result = []
        for (x0, _, _), row in zip(cases, out):
            fell, reason = _STATUS[int(row[0])]
            k_end = int(row[1])
            ts = None if fell else _settling(int(row[3]), float(row[4]), float(row[5]), n, opts.dt)
            result.append(RunSummary(spec.name, float(x0[0]), fell, reason, k_end * opts.dt,
                                     ts, float(row[2]), opts.rate, dict(extra)))
        return result

    def checked(self, spec: "ControllerSpec", x0s: Sequence[Sequence[float]], duration: float,
                p_plants: Sequence[Sequence[float]] | None = None, rate: float | None = None,
                criterion: tuple[str, ...] = FULL) -> list[tuple[RunSummary, dict]]:
        """[(summary, convergence record)] per initial state: ``convergence.checked_batch`` on summaries (each
        run repeated under ``convergence.refinements``: the plant substep halved)."""
        runs = self.summaries(spec, x0s, duration, p_plants, rate)
        opts = self.sim.options if rate is None else replace(self.sim.options, rate=rate)
        others = [(label, self.summaries(spec, x0s, duration, p_plants, o.rate, o.max_substep))
                  for label, o in refinements(self.sim.model, spec, opts)]
        return [(run, check(run, [(label, rs[j]) for label, rs in others], criterion))
                for j, run in enumerate(runs)]

