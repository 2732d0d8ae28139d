"""The controller configuration every consumer shares: gains per mode, nominal plant, initial state.

Decisions taken here, once, from the derivation (README, "Decisions"):

* gamma_3: the update law needs gamma_3 = gamma_1/g (Section 3.2, V3_dot), so gamma_3 carries the
  sign of g. The file gives its magnitude; the controller uses copysign(|gamma_3|, g(0)).
* initial estimates: ghat(0) = g(0) of the nominal model, Gammahat(0) = Gamma(0, 0) = 0.
* differentiators start at the first measurement with zero rate and zero bound estimate.
"""
import json
import math

__all__ = ["MODE_GAIN_SET", "controller_config", "controller_config_json"]

MODE_GAIN_SET = {"bs_sf": "state_feedback", "bs_est": "output_feedback", "lq_est": "output_feedback"}


def controller_config(model, params):
    """Plain dict (JSON-ready) of the controller configuration at ``params``."""
    from derive.symbols import theta, theta_d

    values = dict(zip(model.parameters, params.plant_vector()))
    g0 = float(model.g.subs({theta: 0, theta_d: 0}).subs(values))
    gain_names = [s.name for s in model.gains]
    modes = {}
    for mode in sorted(MODE_GAIN_SET):
        gain_set = MODE_GAIN_SET[mode]
        gains = list(params.gain_vector(gain_set))
        j = gain_names.index("gamma_3")
        gains[j] = math.copysign(abs(gains[j]), g0)
        modes[mode] = {"gain_set": gain_set, "gains": gains}
    return {
        "plant_parameter_names": [s.name for s in model.parameters],
        "plant_parameters": list(params.plant_vector()),
        "g0": g0,
        "gain_names": gain_names,
        "controller_state_names": [s.name for s in model.controller_state],
        "initial_state": {
            "x_1": 0.0, "phi_int": 0.0, "ghat": g0, "Gammahat": 0.0,
            "xhat_theta": "theta(0)", "theta1hat_theta": 0.0, "epsilonhat_theta": 0.0,
            "xhat_phi": "phi(0)", "theta1hat_phi": 0.0, "epsilonhat_phi": 0.0,
        },
        "measurement_names": [s.name for s in model.measurement],
        "modes": modes,
        "update_rule": "forward Euler: s[k+1] = s[k] + dt * sdot(s[k], y[k]); u[k] from s[k] (zero-order hold)",
    }


def controller_config_json(model, params):
    return (json.dumps(controller_config(model, params), indent=2, sort_keys=True) + "\n").encode()
