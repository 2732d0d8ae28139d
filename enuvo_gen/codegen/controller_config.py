"""The controller configuration every consumer shares: conventions, gains per mode, nominal plant.

The conventions (orders, sizes, the gain layout, the C enum order of the modes, which gains take the
sign of g(0)) are decided in ``derive/`` and carried by the :class:`~derive.model.Model`; this module
writes them, with the parameter file's numbers, into ``generated/controller_config.json``.

Decisions applied here, once (README, "Decisions"):

* gains signed by g(0): the update law needs gamma_3 = gamma_1/g (Section 3.2, V3_dot), so the file
  gives gamma_3's magnitude and the controller uses copysign(|gamma_3|, g(0))
  (``gains_signed_by_g0``; :func:`signed_gains` is the rule, also for a simulator given a file).
* initial state (``derive/controller.py:INITIAL_STATE``): ghat(0) = g(0) of the nominal model,
  Gammahat(0) = Gamma(0, 0) = 0; the differentiators start at the first measurement with zero rate
  and zero bound estimate. The file gives ghat(0) as the number g(0).
"""
from __future__ import annotations

import json
import math
from typing import Any, Sequence

from derive.model import Model

from ..params import Parameters

__all__ = ["MODE_GAIN_SET", "controller_config", "controller_config_json", "signed_gains"]

#: Which gain section of the parameter file each mode uses (Section 6: state vs output feedback).
MODE_GAIN_SET = {"bs_sf": "state_feedback", "bs_est": "output_feedback", "lq_est": "output_feedback"}


def signed_gains(gain_names: Sequence[str], gains: Sequence[float], g0: float,
                 signed_by_g0: Sequence[str]) -> list[float]:
    """``gains`` with each gain named in ``signed_by_g0`` set to copysign(|value|, g0)."""
    out = [float(v) for v in gains]
    for name in signed_by_g0:
        j = list(gain_names).index(name)
        out[j] = math.copysign(abs(out[j]), g0)
    return out


def controller_config(model: Model, params: Parameters) -> dict[str, Any]:
    """Plain dict (JSON-ready) of the controller configuration at ``params``."""
    values = dict(zip(model.parameters, params.plant_vector()))
    g0 = model.g_at_upright(values)
    gain_names = [s.name for s in model.gains]
    signed_by_g0 = [s.name for s in model.gains_signed_by_g]
    modes = {}
    for mode in model.mode_enum:
        gain_set = MODE_GAIN_SET[mode]
        gains = signed_gains(gain_names, params.gain_vector(gain_set), g0, signed_by_g0)
        law = model.controller_u[mode].free_symbols | model.controller_rate[mode].free_symbols
        modes[mode] = {"gain_set": gain_set, "gains": gains,
                       "gains_used": [s.name for s in model.gains if s in law]}
    return {
        "plant_parameter_names": [s.name for s in model.parameters],
        "plant_parameters": list(params.plant_vector()),
        "plant_state_names": [s.name for s in model.state],
        "g0": g0,
        "gain_names": gain_names,
        "gain_groups": {group: [s.name for s in syms] for group, syms in model.gain_groups.items()},
        "gains_signed_by_g0": signed_by_g0,
        "controller_state_names": [s.name for s in model.controller_state],
        "initial_state": {s.name: (g0 if rule == "g(0)" else rule) for s, rule in model.initial_state.items()},
        "measurement_names": [s.name for s in model.measurement],
        "lq_state_names": [s.name for s in model.lq_state],
        "mode_enum": list(model.mode_enum),
        "mode_order": list(model.modes),
        "modes": modes,
        "sizes": {"plant_state": len(model.state), "input": 1, "plant_parameters": len(model.parameters),
                  "controller_state": len(model.controller_state), "measurement": len(model.measurement),
                  "gains": len(model.gains)},
        "update_rule": "forward Euler: s[k+1] = s[k] + dt * sdot(s[k], y[k]); u[k] from s[k] (zero-order hold)",
    }


def controller_config_json(model: Model, params: Parameters) -> bytes:
    """:func:`controller_config` as the bytes of ``controller_config.json`` (sorted keys, newline)."""
    return (json.dumps(controller_config(model, params), indent=2, sort_keys=True) + "\n").encode()
