"""Metrics of one run: the table ``simulate`` prints and ``--json`` emits."""
import math
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .simulate import Run

__all__ = ["ranges_text", "SETTLE_BAND_DEG", "SETTLE_BAND", "SETTLE_DWELL", "settling_time", "recovered", "max_abs_u", "metrics",
           "METRIC_KEYS"]

#: Band of the settling time of theta [deg]: the one "settling time" of enuvo-gen (simulate, sweep, rates,
#: design's verdicts, the exported README) is the last entry of |theta| into it (:func:`settling_time`).
SETTLE_BAND_DEG = 0.5
#: The same band [rad].
SETTLE_BAND = math.radians(SETTLE_BAND_DEG)
#: A recovered run stays in the band at least this long before the end of its horizon [s], so a
#: slow oscillation that merely passes through the band at the end does not count.
SETTLE_DWELL = 2.0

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
    "reason": "'none', 'fell' (|theta| >= 90 deg), 'diverged' (non-finite state) or 'failed' "
              "(the continuous-time integrator gave up; never a verdict)",
    "max_abs_theta_deg": "max |theta| over the run [deg]",
    "final_abs_theta_deg": "|theta| at the end of the run [deg]",
    "settling_time_s": "time of the last entry of |theta| into the 0.5 deg band, linearly interpolated "
                       "between output samples (null: never, or fell)",
    "recovered": "did not fall, ran to the end of the horizon and settled at least 2 s before it",
    "final_phi_rad": "wheel angle at the end [rad]",
    "max_abs_u_A": "max |u| of the current applied while the robot was up [A] (continuous time: "
                   "also over every accepted solver step)",
}


def settling_time(t: np.ndarray, theta: np.ndarray, band: float = SETTLE_BAND) -> float | None:
    """Time after which |theta| stays within ``band`` to the end, None if it is outside at the end: the settling
    time, one definition for every command and document (an absolute band, not a fraction of theta(0)).

    The last entry into the band is linearly interpolated between the samples around it, so the
    number does not move with the output grid (needed to compare integrations within 1 %).
    """
    a = np.abs(theta)
    outside = np.nonzero(~(a <= band))[0]
    if len(outside) == 0:
        return float(t[0])
    k = outside[-1]
    if k == len(t) - 1:
        return None
    frac = (a[k] - band) / (a[k] - a[k + 1]) if math.isfinite(a[k]) and a[k] > a[k + 1] else 1.0
    return float(t[k] + frac * (t[k + 1] - t[k]))


def recovered(run: "Run", dwell: float = SETTLE_DWELL) -> bool:
    """Did not fall (ran to the end of its horizon) and entered the SETTLE_BAND for good at least ``dwell``
    before the end: *recovery* on the ideal plant (``sweep``, plain ``rates``), not the one verdict "balanced"
    of ``design.verdict.settled``."""
    if run.fell or run.reason == "failed":
        return False
    ts = settling_time(run.t, run.plant("theta"))
    return ts is not None and ts <= run.t_end - dwell


def max_abs_u(run: "Run") -> float:
    """max |u| of the current applied while the robot was up: over the output samples (sampled
    data: without the sample at which the fall was detected, whose current is never applied to a
    standing robot), and for continuous time also over every accepted solver step."""
    u = run.u[:-1] if (run.fell and not run.continuous and len(run.u) > 1) else run.u
    m = float(np.max(np.abs(u)))
    extra = run.extra.get("max_abs_u") if run.extra else None
    return m if extra is None or not math.isfinite(extra) else max(m, float(extra))


def _f(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def metrics(run: "Run") -> dict[str, Any]:
    """Dict with the keys of :data:`METRIC_KEYS` (JSON-ready: non-finite numbers become null)."""
    theta = run.plant("theta")
    settle = None if run.fell else settling_time(run.t, theta)
    return {
        "controller": run.controller,
        "label": run.label,
        "theta0_deg": _f(round(math.degrees(run.theta0), 9)),
        "mode": "continuous" if run.continuous else "sampled",
        "rate_hz": None if run.continuous else run.rate,
        "duration_s": run.duration,
        "t_end_s": _f(run.t_end),
        "fell": bool(run.fell),
        "reason": run.reason,
        "max_abs_theta_deg": _f(np.degrees(np.max(np.abs(theta)))),
        "final_abs_theta_deg": _f(np.degrees(abs(theta[-1]))),
        "settling_time_s": settle,
        "recovered": recovered(run),
        "final_phi_rad": _f(run.plant("phi")[-1]),
        "max_abs_u_A": _f(max_abs_u(run)),
    }


def ranges_text(values: "list[int] | tuple[int, ...]") -> str:
    """Consecutive integers as ranges: [1, 2, 3, 5] -> "1-3, 5"; "none" if there are none."""
    out: list[str] = []
    start: int | None = None
    prev: int | None = None
    for v in values:
        if start is not None and prev is not None and v == prev + 1:
            prev = v
            continue
        if start is not None:
            out.append(f"{start}-{prev}" if start != prev else f"{start}")
        start = prev = v
    if start is not None:
        out.append(f"{start}-{prev}" if start != prev else f"{start}")
    return ", ".join(out) or "none"
