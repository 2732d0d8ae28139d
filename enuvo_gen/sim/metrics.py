"""Metrics of one run: the table ``simulate`` prints and ``--json`` emits."""
import math

import numpy as np

__all__ = ["SETTLE_BAND", "settling_time", "metrics", "METRIC_KEYS"]

#: Band of the settling time of theta [rad] (0.5 deg).
SETTLE_BAND = math.radians(0.5)

#: JSON keys of :func:`metrics`, with units (documented in docs/simulation.md).
METRIC_KEYS = {
    "controller": "controller name (bs_sf, bs_est, lq_est, or a labelled variant)",
    "label": "human-readable controller description",
    "theta0_deg": "initial body angle [deg]",
    "mode": "'sampled' or 'continuous'",
    "rate_hz": "controller rate [Hz] (null when continuous)",
    "duration_s": "requested duration [s]",
    "t_end_s": "time the run ended [s] (< duration when it fell)",
    "fell": "true when |theta| reached 90 deg or the state diverged",
    "reason": "'none', 'fell' (|theta| >= 90 deg) or 'diverged' (non-finite state)",
    "max_abs_theta_deg": "max |theta| over the run [deg]",
    "final_abs_theta_deg": "|theta| at the end of the run [deg]",
    "settling_time_s": "first time after which |theta| <= 0.5 deg to the end (null: never)",
    "final_phi_rad": "wheel angle at the end [rad]",
    "max_abs_u_A": "max |u| of the applied current [A]",
}


def settling_time(t, theta, band=SETTLE_BAND):
    """First time after which |theta| stays within ``band`` to the end; None if it never does."""
    outside = np.nonzero(~(np.abs(theta) <= band))[0]
    if len(outside) == 0:
        return float(t[0])
    k = outside[-1]
    if k == len(t) - 1:
        return None
    return float(t[k + 1])


def _f(v):
    v = float(v)
    return v if math.isfinite(v) else None


def metrics(run):
    """Dict with the keys of :data:`METRIC_KEYS` (JSON-ready: non-finite numbers become null)."""
    theta = run.x[:, 0]
    settle = None if run.fell else settling_time(run.t, theta)
    return {
        "controller": run.controller,
        "label": run.label,
        "theta0_deg": _f(math.degrees(run.theta0)),
        "mode": "continuous" if run.continuous else "sampled",
        "rate_hz": None if run.continuous else run.rate,
        "duration_s": run.duration,
        "t_end_s": _f(run.t_end),
        "fell": bool(run.fell),
        "reason": run.reason,
        "max_abs_theta_deg": _f(np.degrees(np.max(np.abs(theta)))),
        "final_abs_theta_deg": _f(np.degrees(abs(theta[-1]))),
        "settling_time_s": settle,
        "final_phi_rad": _f(run.x[-1, 2]),
        "max_abs_u_A": _f(np.max(np.abs(run.u))),
    }
