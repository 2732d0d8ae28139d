"""The parameter table: every number of a parameter file, with its unit, allowed range and meaning, once.

Plain Python (no SymPy), so that it can be written into ``generated/controller_config.json`` as data:
``derive/symbols.py`` makes the plant Symbols from :data:`PLANT_TABLE` (their order is the plant vector
``p`` everywhere, their assumptions follow the range), the model orders the gains
(``derive/controller.py:GAIN_GROUPS``) and :data:`GAIN_TABLE` gives each one its unit and range. The
runtime (parameter files, ``params --template``, the TOML writer, the C comments) reads the table from the
config, :func:`parameter_table` is that JSON form.
"""
from dataclasses import dataclass
from typing import Any, Sequence

__all__ = ["ParameterEntry", "PLANT_TABLE", "GAIN_TABLE", "LQ_GAIN_ENTRY", "RANGES", "parameter_table"]

#: The ranges a parameter may be declared with, and how the runtime checks them.
RANGES = ("positive", "nonnegative", "any")


@dataclass(frozen=True)
class ParameterEntry:
    """One number of a parameter file.

    key : the file's key, the paper's symbol (``J_p``, ``lambda_1``); unit : the SI unit the file must
    state; range : ``"positive"`` (> 0), ``"nonnegative"`` (>= 0) or ``"any"``; meaning : what it is and
    where the paper defines it.
    """

    key: str
    unit: str
    range: str
    meaning: str

    def __post_init__(self) -> None:
        if self.range not in RANGES:
            raise ValueError(f"{self.key}: range must be one of {RANGES}, not {self.range!r}")

    def to_config(self) -> dict[str, str]:
        return {"key": self.key, "unit": self.unit, "range": self.range, "meaning": self.meaning}


#: The plant parameters of Section 2 (plus gravity g, which the paper uses in M4 but does not list), in the
#: order of the plant vector ``p`` (CasADi inputs, C arrays, the parameter file).
PLANT_TABLE = (
    ParameterEntry("m", "kg", "positive", "mass of the body (Section 2)"),
    ParameterEntry("M", "kg", "positive", "mass of the cart/wheel (Section 2)"),
    ParameterEntry("J_p", "kg m^2", "positive", "body inertia about its centre of gravity (Section 2)"),
    ParameterEntry("J_t", "kg m^2", "positive", "wheel inertia about the axle (Section 2)"),
    ParameterEntry("J_m", "kg m^2", "positive", "motor rotor inertia (Section 2)"),
    ParameterEntry("l", "m", "positive", "axle to body centre of gravity (Section 2)"),
    ParameterEntry("r_t", "m", "positive", "wheel radius (Section 2)"),
    ParameterEntry("c", "N m s/rad", "nonnegative", "axle friction (Section 2)"),
    ParameterEntry("i", "1", "positive", "gear reduction ratio (Section 2)"),
    ParameterEntry("a", "N m/A", "positive", "torque gain referred to the wheel (Section 2)"),
    ParameterEntry("g", "m/s^2", "positive", "gravity (used in M4, not listed by the paper)"),
)

#: The controller gains a parameter file gives per gain set, by name (their order is the model's gain
#: vector, ``derive/controller.py:GAINS``). gamma_3 is a magnitude: g(0) gives its sign.
GAIN_TABLE = {entry.key: entry for entry in (
    ParameterEntry("c_1", "1/s", "positive", "backstepping gain of e_1 (Section 3)"),
    ParameterEntry("c_2", "1/s", "positive", "backstepping gain of e_2 (Section 3)"),
    ParameterEntry("lambda_1", "1/s^2", "positive", "integral gain of x_1 (Section 3)"),
    ParameterEntry("gamma_2", "1", "positive", "adaptation gain of Gammahat (Section 3.2)"),
    ParameterEntry("gamma_3", "1", "positive", "adaptation gain of ghat, magnitude; sign from g(0) (Section 3.2)"),
    ParameterEntry("q_1", "A/rad", "positive", "wheel term gain of phi (Section 4)"),
    ParameterEntry("q_2", "A s/rad", "positive", "wheel term gain of phi' (Section 4)"),
    ParameterEntry("q_3", "A/(rad s)", "positive", "wheel term gain of the integral of phi (Section 4)"),
    ParameterEntry("k", "1/s", "positive", "differentiator gain k (Section 5)"),
    ParameterEntry("gamma", "1/s^2", "positive", "differentiator gain gamma (Section 5)"),
)}

#: The LQ gain K = (K_1, .., K_4) of Section 6.3, one list in the file (its z order is the model's).
LQ_GAIN_ENTRY = ParameterEntry("K", "A/rad, A/rad, A s/rad, A s/rad", "any",
                               "LQ gain, u = K z with z = (theta, phi, theta', phi') (Section 6.3)")


def parameter_table(gain_names: Sequence[str], gain_sets: Sequence[str]) -> dict[str, Any]:
    """The table as ``controller_config.json`` carries it: ``plant`` in the order of ``p``, ``controller``
    in the order ``gain_names`` (the model's gains of the file's gain sets), ``lq`` the LQ gain and
    ``gain_sets`` the file's ``[controller.<set>]`` tables (the modes' sets, in the paper's order)."""
    return {"plant": [e.to_config() for e in PLANT_TABLE],
            "controller": [GAIN_TABLE[name].to_config() for name in gain_names],
            "lq": LQ_GAIN_ENTRY.to_config(),
            "gain_sets": list(dict.fromkeys(gain_sets))}
