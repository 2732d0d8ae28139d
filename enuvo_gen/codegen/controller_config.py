"""The controller configuration every consumer shares: conventions, gains per mode, nominal plant.

The conventions (orders, sizes, the gain layout, the C enum order of the modes, which gains take the
sign of g(0)) are decided in ``derive/`` and carried by the :class:`~derive.model.Model`; this module
writes them, with the parameter file's numbers, into ``generated/controller_config.json``.

Decisions applied here, once (README, "Decisions"):

* gains signed by g(0): the update law needs gamma_3 = gamma_1/g (Section 3.2, V3_dot), so the file
  gives gamma_3's magnitude and the controller uses copysign(|gamma_3|, g(0))
  (``gains_signed_by_g0``; :func:`enuvo_gen.conventions.signed_gains` is the rule, also for a
  simulator given a file).
* modes (``derive/controller.py:MODE_TABLE``): each :class:`derive.controller.Mode` record is written
  into ``modes.<name>`` with its C enum value, the gains and measurements its law reads, and the
  parameter file's gains of its gain set.
* the parameter table (``derive/parameters.py``): every key of a parameter file with its unit, range and
  meaning (``parameter_table``), read by the runtime's parameter loader, template and TOML writer.
* initial state (``derive/controller.py:INITIAL_STATE``): each typed rule as ``{"kind": ...}``;
  the ``g0`` rule carries the number g(0) of the file's nominal model (the only place the file holds it;
  the runtime computes g(0) of any plant vector with ``EmittedModel.g0``).
"""
from __future__ import annotations

import json
from typing import Any

from enuvo_gen.derive.model import Model

from ..conventions import signed_gains
from ..params import Parameters

__all__ = ["controller_config", "controller_config_json"]


def _initial_rule(rule: Any, g0: float) -> dict[str, Any]:
    if rule.kind == "measurement":
        return {"kind": rule.kind, "measurement": rule.measurement}
    return {"kind": rule.kind, "value": g0 if rule.kind == "g0" else float(rule.value)}


def _names(symbols: Any) -> list[str]:
    """The names of ``symbols``, in order."""
    return [s.name for s in symbols]


def _mode_record(model: Model, mode: Any, params: Parameters, g0: float, gain_names: list[str],
                 signed_by_g0: list[str]) -> dict[str, Any]:
    """``modes.<name>`` of one mode: its table record, the file's gains of its gain set (signed by g(0)), and the
    gains and measurements its law reads."""
    law = model.controller_u[mode.name].free_symbols | model.controller_rate[mode.name].free_symbols
    return {
        "enum_value": mode.enum_value, "law": mode.law, "uses_estimates": mode.uses_estimates,
        "gain_set": mode.gain_set, "label": mode.label, "equations": mode.equations,
        "gains": signed_gains(gain_names, params.gain_vector(mode.gain_set), g0, signed_by_g0),
        "gains_used": [s.name for s in model.gains if s in law],
        "measurements_read": [s.name for s in model.measurement if s in law]}


def controller_config(model: Model, params: Parameters) -> dict[str, Any]:
    """Plain dict (JSON-ready) of the controller configuration at ``params``."""
    values = dict(zip(model.parameters, params.plant_vector()))
    g0 = model.g_at_upright(values)
    gain_names = _names(model.gains)
    signed_by_g0 = _names(model.gains_signed_by_g)
    modes = {mode.name: _mode_record(model, mode, params, g0, gain_names, signed_by_g0) for mode in model.mode_table}
    return {
        "parameter_table": model.parameter_table(),
        "plant_parameter_names": _names(model.parameters),
        "plant_parameters": list(params.plant_vector()),
        "plant_state_names": _names(model.state),
        "gain_names": gain_names,
        "gain_groups": {group: _names(syms) for group, syms in model.gain_groups.items()},
        "gains_signed_by_g0": signed_by_g0,
        "controller_state_names": _names(model.controller_state),
        "initial_state": {s.name: _initial_rule(rule, g0) for s, rule in model.initial_state.items()},
        "measurement_names": _names(model.measurement),
        "lq_state_names": _names(model.lq_state),
        "mode_enum": list(model.mode_enum),
        "mode_order": list(model.modes),
        "modes": modes,
        "sizes": {"plant_state": len(model.state), "input": 1, "plant_parameters": len(model.parameters),
                  "controller_state": len(model.controller_state), "measurement": len(model.measurement),
                  "gains": len(model.gains)},
        "update_rule": "forward Euler: s[k+1] = s[k] + dt * sdot(s[k], y[k]); u[k] from s[k] (zero-order hold)",
    }


def controller_config_json(model: Model, params: Parameters, config: dict[str, Any] | None = None) -> bytes:
    """:func:`controller_config` as the bytes of ``controller_config.json`` (sorted keys, newline).

    ``config``: the dict :func:`controller_config` already returned for ``model`` and ``params`` (default:
    built here; generate passes the one its C sources were rendered from, built once).
    """
    config = controller_config(model, params) if config is None else config
    return (json.dumps(config, indent=2, sort_keys=True) + "\n").encode()
