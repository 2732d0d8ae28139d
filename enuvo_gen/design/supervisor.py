r"""The supervisor's design around the lqg controller: speed command, fall cut-off, soft start, rate check.

Beyond the paper (docs/design.md, "Supervisor"; docs/export.md). One record, :class:`SupervisorDesign`,
is derived from the lqg design here; the Python twin (``sim/supervisor.Supervisor``) and the C module
``enuvo_supervisor.c/.h`` (``export/supervisor.py``: ``templates/export/supervisor.{c,h}.jinja``, numbers
printed by ``c_names.c_literal_text``) both follow it, sample by sample, as follows. At every step :math:`k`
(period :math:`T = 1/f` of the design):

1. **Rate check.** :math:`|dt - T| > \epsilon T` (:data:`~enuvo_gen.sim.supervisor.DT_TOLERANCE`), or :math:`dt` not finite:
   ``BAD_DT``, zero current, nothing changes (the gains hold for :math:`T` only).
2. **Fall cut-off.** Once the measured tilt :math:`|\theta_m| > \theta_\mathrm{fall}` (default: the
   design's region of attraction at the current limit, from rest), the status is ``FALLEN`` and the
   current 0 at this and every later step until ``init``. A tilt that is not finite (NaN, infinite) is a bad
   measurement, not a fall: ``BAD_MEASUREMENT``, zero current, nothing latched (as the status table says).
3. **Speed reference** (two degrees of freedom). The command passes a rate limiter,
   :math:`v_{k+1} = v_k + \mathrm{clamp}(v^\mathrm{cmd} - v_k, \pm a_\max T)`, into a *reference model*
   (:class:`ReferenceModel`): the derived linear plant (ZOH at :math:`T`, with the declared delay
   :math:`d`), noise-free, run inside the supervisor under its own LQ speed loop
   :math:`u^\mathrm{ref}_k = K_r r_k + K_\ell \ell_k + k_v v_k` (:math:`r` = :math:`(\theta, \dot\theta, \phi,
   \dot\phi)^\mathrm{ref}`, :math:`\ell` its :math:`d` last :math:`u^\mathrm{ref}`),
   :math:`r_{k+1} = A_d r_k + B_d u^\mathrm{ref}_{k-d}`. It gives a trajectory the plant can follow and the
   current that follows it. The lqg regulates the error to it: it is fed :math:`y - C r_k`
   (:math:`\theta_m - \theta^\mathrm{ref}`, :math:`\phi_m - \phi^\mathrm{ref}`, gyro :math:`-\,\dot\theta^\mathrm{ref}`)
   and the current is :math:`u = u^\mathrm{lqg} + u^\mathrm{ref}`; its filter is corrected by
   :math:`B_u(u - u^\mathrm{ref} - u^\mathrm{lqg})` so that it sees its own share of the current
   (the error obeys the plant's linear dynamics with input :math:`u - u^\mathrm{ref}`). At zero command
   :math:`r` stays at :math:`(0, 0, \phi_m(0), 0)` and :math:`u^\mathrm{ref} = 0`: the regulator's closed
   loop is exactly the lqg's. When the command returns to 0 the reference model stops and the robot holds
   where it stopped (the origin is not restored).
4. **Soft start.** The current is clamped to :math:`u_\max\min(1, (k+1)/N_s)`,
   :math:`N_s = \lfloor t_s f + 1/2\rfloor`; when this clamp acts, the filter's state is corrected by
   :math:`B_u(u - u^\mathrm{ref} - u^\mathrm{lqg})` (its update is linear in :math:`u`), so the filter sees
   its share of the current actually commanded, as the lqg's own clamp guarantees.
5. **Position re-zero** (``shift_phi``). Only :math:`\phi - \phi^\mathrm{ref}` enters the law, so a caller
   that subtracts :math:`s` from its :math:`\phi` (a whole number of wheel turns of its integer encoder count)
   and calls ``shift_phi(s)`` changes nothing but the rounding: :math:`\phi^\mathrm{ref} \mathrel{-}= s`. In
   float this keeps both small: at :math:`|\phi|` the float step is :math:`\mathrm{ulp}(\phi) \approx
   |\phi|\,2^{-23}`, and the reference advances by :math:`vT` per period, rounded to it: a speed error of up
   to :math:`\mathrm{ulp}/(2vT)`; at 0.3 m/s and 1 kHz it is 0.02 % at 100 rad, 0.1 % at 1000 rad, -3 % from
   16384 rad and +29 % from 65536 rad (1.6 km, where one float step also exceeds an encoder count of 1000 per
   turn). Shifting whenever :math:`|\phi|` passes a few hundred rad keeps it below 0.1 %. A shift that would
   leave :math:`|\phi^\mathrm{ref}|` above :data:`~enuvo_gen.sim.supervisor.PHI_REF_LIMIT_RAD` (:math:`2^{24}` rad) and farther from 0
   than it was, or not finite, is refused with ``BAD_CONFIG`` and changes nothing (``shift_phi(FLT_MAX)``
   would overflow the reference and the law's error, and every later step would fail).
6. **Voltage-mode driver** (docs/design.md, "Voltage-mode driver"; the twin's ``law.voltage_step``, the C's
   ``enuvo_lqg_step`` then ``enuvo_lqg_set_current``), in this order, identically in both: (a) the law's speed
   offset is the reference model's :math:`\dot\phi^\mathrm{ref}_k` (its filter estimates the error
   :math:`\dot\phi - \dot\phi^\mathrm{ref}`), so its estimate :math:`\hat v = C_v\xi + D_v e +
   \dot\phi^\mathrm{ref}_k` is the robot's own wheel speed, at which the back-EMF is compensated; the law
   clamps its share into the supply's window :math:`W(\hat v) \cap [\pm u_\max]` (as it clamps it to
   :math:`\pm u_\max` in current mode); (b) :math:`u = \mathrm{clamp}(u^\mathrm{lqg} + u^\mathrm{ref},
   W(\hat v) \cap [\pm \ell_k])`, :math:`\ell_k` the soft start's limit: the window bounds the *total*
   current; (c) the duty is that of :math:`u` at :math:`\hat v`, :math:`d = \mathrm{clamp}((R u + k_e
   i\hat v)/V_s, \pm 1)`; (d) the filter correction :math:`B_u(u - u^\mathrm{ref} - u^\mathrm{lqg})` of
   item 4 when (b) clamped. ``run_supervised`` then drives the plant by the duty of ``delay`` samples earlier
   times :math:`V_s`, the back-EMF at the true speed (as ``sim/hardware_loop.py``).

**The reference model's loop** (:func:`design_reference`): the wheel's ground speed is
:math:`r_t\dot\psi`, :math:`\psi = \theta + \phi`; :math:`\phi` does not enter the dynamics, so the LQ is
designed on :math:`(\theta, \dot\theta, \dot\psi)` with the delay line, weights
:math:`(q_\theta, q_{\dot\theta})` of the lqg and :math:`q_v` on :math:`\dot\psi - v`, :math:`R = 1`, and a
feed-forward of the steady state of speed :math:`v` (:math:`\theta_{ss}v`, :math:`u_{ss}v` from
:math:`Ax + Bu = 0`). Without a position term the reference speed never passes the command while it
rises: a speed command is tracked without overshoot on the linear model. What remains is physics: the
body must tilt before the wheel accelerates, so the wheel first turns the other way (a start dips, a stop
speeds up by about :math:`a_\max \times 40` ms) and the reference lags the profile by
:math:`\tau_\mathrm{lag}(q_v)` seconds. :math:`q_v` is the point of :data:`SPEED_WEIGHT_GRID` that
minimises the linear stopping distance from the drive speed :math:`V` (0.3 m/s),
:math:`D = V^2/(2a_\max) + V\tau_\mathrm{lag}` (a larger :math:`q_v` shortens the lag but needs more current per
acceleration, so a smaller :math:`a_\max`).

**The largest reference acceleration** :math:`a_\max`: on the linear loop the error stays 0 and the
current is :math:`u^\mathrm{ref}`, linear in the reference acceleration. For a unit acceleration
starting at :math:`t = 0` its part beyond the friction current :math:`u_{ss}v` of the speed reached is
:math:`g(t)`; any step command makes a pulse of acceleration :math:`\pm a`
of some length :math:`\tau`, whose current is :math:`a(g(t) - g(t - \tau))`, so its peak over every
:math:`\tau` and :math:`t` is :math:`a\,G`, :math:`G = \max(\max g, 0) - \min(\min g, 0)`. Then
:math:`a_\max = \beta u_\max / G`, :math:`\beta` = :data:`CURRENT_FRACTION` of the limit (the rest is
left for the regulator: noise, the nonlinearity and pushes). A speed command therefore never needs more
than that, plus the friction current of the speed commanded, on the linear loop, whatever its size.
"""
import dataclasses
import json
import math
from dataclasses import replace
from typing import Any, Sequence

import numpy as np

from ..params import load_parameters
from ..sim import law as law_module
from ..sim import linear
from ..sim.law import DiscreteLaw
from ..sim.linear import zoh
from ..sim.loader import EmittedModel, load_model
from ..sim.supervised import drive_run
from ..sim.supervisor import DRIVE_SPEED_MS, ReferenceModel, SupervisorConfig, SupervisorDesign
from . import observer
from .lqg import LqgDesign, design_lqg
from .observer import delayed_lqr
from ..io.store import cached_json, sources

__all__ = ["CURRENT_FRACTION", "SOFT_START_S", "MIN_FALL_TILT_DEG", "SPEED_WEIGHT_GRID", "design_reference",
           "design_supervisor", "drive_plot"]

#: Fraction of the current limit a speed command may use on the linear loop (module doc, a_max).
CURRENT_FRACTION = 0.5
#: Default soft-start time [s]: the current limit ramps from 0 to u_max over it after init.
SOFT_START_S = 0.05
#: Smallest default fall tilt [deg] (a design without a region at the limit, exported with --allow-unstable, still
#: gets a valid configuration).
MIN_FALL_TILT_DEG = 1.0
#: Length of the linear responses over which G and the lag are taken [s] (the slowest candidate's lag is ~3 s).
RESPONSE_S = 15.0
#: log10 of the reference model's ground-speed weights q_v tried by design_reference (R = 1 [1/A^2]).
SPEED_WEIGHT_GRID = tuple(-5.0 + 0.5 * j for j in range(15))


def _speed_loop(Ad: np.ndarray, Bd: np.ndarray, delay: int, q_theta: float, q_theta_d: float,
                q_v: float) -> tuple[np.ndarray, np.ndarray]:
    """(K on (theta, theta', phi, phi') with 0 on phi, K_line) of the LQ on (theta, theta', psi') (module doc)."""
    keep = [0, 1, 3]                                   # phi does not enter the dynamics
    T = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 1.0]])    # (theta, theta', phi') -> (.., psi')
    K = delayed_lqr(T @ Ad[np.ix_(keep, keep)] @ np.linalg.inv(T), T @ Bd[keep], delay, [q_theta, q_theta_d, q_v])[0]
    Kz = K[:3] @ T
    return np.array([Kz[0], Kz[1], 0.0, Kz[2]]), K[3:]


def design_reference(model: EmittedModel, p: Sequence[float], law: DiscreteLaw,
                     design_speed: float) -> tuple[ReferenceModel, float, float, float]:
    """(reference model, a_max [rad/s^2], G [A s^2/rad], stopping distance [rad of psi]) of the module doc:
    the q_v of SPEED_WEIGHT_GRID with the shortest linear stop from ``design_speed`` [rad/s].

    The search runs 15 linear ramp responses of RESPONSE_S seconds, period by period (a few seconds): its
    result is kept in the design store (``io/store.py``) by everything it reads (the linearisation's
    numbers, the law's period, delay, weights and limit, the speed, and the sources that compute it), so a
    second design of the same robot does not repeat it."""
    A, B = model.linearization(p)
    if np.any(A[:, 2] != 0.0):
        raise ValueError("the reference model assumes phi does not enter the linearised dynamics")
    inputs = {"A": A.tolist(), "B": B.tolist(), "dt": law.dt, "delay": law.delay, "u_max": law.u_max,
              "q": [law.weights.theta, law.weights.theta_d], "speed": design_speed}
    key = b"\0".join([json.dumps(inputs, sort_keys=True).encode(), sources(observer, law_module, linear, __file__)])
    doc = cached_json("reference", key, lambda: _search_reference(A, B, law, design_speed))
    r = doc["reference"]
    ref = ReferenceModel(A=tuple(tuple(row) for row in r["A"]), B=tuple(r["B"]), K=tuple(r["K"]),
                         K_line=tuple(r["K_line"]), k_speed=r["k_speed"], delay=r["delay"], dt=r["dt"],
                         speed_weight=r["speed_weight"], lag=r["lag"], current_per_speed=r["current_per_speed"])
    return ref, doc["a_max"], doc["G"], doc["stop"]


def _search_reference(A: np.ndarray, B: np.ndarray, law: DiscreteLaw, design_speed: float) -> dict[str, Any]:
    """:func:`design_reference`'s search, as JSON data (the reference model's fields, a_max, G, stop)."""
    Ad, Bd = zoh(A, B, law.dt)
    # steady state of unit speed: theta' = 0, phi' = 1: rows theta'' and phi'' of A x + B u = 0
    theta_ss, u_ss = np.linalg.solve(np.array([[A[1, 0], B[1, 0]], [A[3, 0], B[3, 0]]]), -A[[1, 3], 3])
    x_ss = np.array([theta_ss, 0.0, 0.0, 1.0])
    n = int(round(RESPONSE_S * law.rate))
    best = None
    for log_q in SPEED_WEIGHT_GRID:
        K, Kl = _speed_loop(Ad, Bd, law.delay, law.weights.theta, law.weights.theta_d, 10.0 ** log_q)
        # u_ref = u_ss v + K (r - x_ss v) + K_line (line - u_ss v)
        k_speed = float(u_ss - K @ x_ss - u_ss * Kl.sum())
        ref = ReferenceModel(A=_rows(Ad), B=tuple(float(b) for b in Bd[:, 0]), K=tuple(float(k) for k in K),
                             K_line=tuple(float(k) for k in Kl), k_speed=k_speed, delay=law.delay, dt=law.dt,
                             speed_weight=10.0 ** log_q, lag=0.0, current_per_speed=float(u_ss))
        speed, current, _ = ref.ramp_response(1.0, n)
        lag = n * law.dt - float(speed[-1])           # psi' lags the unit ramp by lag seconds
        accel_current = current - u_ss * law.dt * np.arange(n)    # less the friction current of the speed
        G = max(float(accel_current.max()), 0.0) - min(float(accel_current.min()), 0.0)
        a_max = CURRENT_FRACTION * law.u_max / G
        stop = design_speed ** 2 / (2.0 * a_max) + design_speed * lag
        if best is None or stop < best[3]:
            best = (replace(ref, lag=lag), a_max, G, stop)
    assert best is not None
    return {"reference": dataclasses.asdict(best[0]), "a_max": best[1], "G": best[2], "stop": best[3]}


def _rows(a: np.ndarray) -> tuple:
    return tuple(tuple(float(v) for v in row) for row in a)


def design_supervisor(model: EmittedModel, p: Sequence[float], d: LqgDesign) -> SupervisorDesign:
    """The supervisor of the lqg design ``d``: the reference model and a_max (module doc), the fall tilt from
    its region."""
    names = list(model.config["plant_parameter_names"])
    r_t = float(p[names.index("r_t")])
    ref, a_max, G, stop = design_reference(model, p, d.law, DRIVE_SPEED_MS / r_t)
    return SupervisorDesign(rate=d.law.rate, u_max=d.law.u_max,
                            default=SupervisorConfig(math.radians(max(d.roa_deg, MIN_FALL_TILT_DEG)), SOFT_START_S,
                                                     a_max),
                            current_per_accel=G, wheel_radius=r_t, phi_index=d.law.measurements.index("phi"),
                            theta_index=d.law.measurements.index("theta"), bu=d.law.Bu, reference=ref,
                            stop_distance=stop * r_t, design_speed_ms=DRIVE_SPEED_MS,
                            measurements=tuple(d.law.measurements))


def drive_plot(path: str) -> dict[str, float]:
    """docs/drive.png: ``sim/supervised.py:drive_run`` of the default design (the shipped parameter file)."""
    params = load_parameters()
    model, p = load_model(), params.plant_vector()
    d = design_lqg(model, p, params.hardware)
    return drive_run(model, p, d.law, d.hardware, design_supervisor(model, p, d), path,
                     "the paper's values shipped with enuvo-gen")
