"""Read and validate a parameter file (TOML): numbers are parsed as numbers, never evaluated."""
import difflib
import hashlib
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from .errors import ParameterError

__all__ = ["PLANT_KEYS", "GAIN_KEYS", "GAIN_SETS", "Parameters", "load_parameters",
           "default_parameter_file", "check_mass_matrix"]

# (key, unit, rule): rule "positive" or "nonnegative". Order = the plant vector p everywhere.
PLANT_KEYS = (
    ("m", "kg", "positive"), ("M", "kg", "positive"), ("J_p", "kg m^2", "positive"),
    ("J_t", "kg m^2", "positive"), ("J_m", "kg m^2", "positive"), ("l", "m", "positive"),
    ("r_t", "m", "positive"), ("c", "N m s/rad", "nonnegative"), ("i", "1", "positive"),
    ("a", "N m/A", "positive"), ("g", "m/s^2", "positive"),
)
# Order = the controller gain vector (the LQ K follows as K_1..K_4).
GAIN_KEYS = (
    ("c_1", "1/s", "positive"), ("c_2", "1/s", "positive"), ("lambda_1", "1/s^2", "positive"),
    ("gamma_2", "1", "positive"), ("gamma_3", "1", "positive"), ("q_1", "A/rad", "positive"),
    ("q_2", "A s/rad", "positive"), ("q_3", "A/(rad s)", "positive"), ("k", "1/s", "positive"),
    ("gamma", "1/s^2", "positive"),
)
GAIN_SETS = ("state_feedback", "output_feedback")
_SECTIONS = {"plant", "controller", "lq"}


def default_parameter_file():
    """The paper's parameters, shipped with the package."""
    return Path(__file__).with_name("data") / "paper.toml"


@dataclass(frozen=True)
class Parameters:
    """A validated parameter file. Dicts keep the documented key order."""

    path: str
    sha256: str
    plant: dict
    gains: dict          # gain set name -> {key: value}
    K: tuple

    def plant_vector(self):
        return tuple(self.plant[k] for k, _, _ in PLANT_KEYS)

    def gain_vector(self, gain_set):
        """Gains in controller order, followed by K_1..K_4."""
        return tuple(self.gains[gain_set][k] for k, _, _ in GAIN_KEYS) + tuple(self.K)


def _fail(path, key, problem):
    raise ParameterError(f"{path}: {key}: {problem}")


def _suggest(key, known):
    """The closest known key, exact case first (m and M are different parameters)."""
    close = difflib.get_close_matches(key, list(known), n=1, cutoff=0.3)
    if not close:
        lowered = {k.lower(): k for k in reversed(list(known))}
        close = [lowered[k] for k in difflib.get_close_matches(key.lower(), list(lowered), n=1, cutoff=0.3)]
    return f" (did you mean '{close[0]}'?)" if close else ""


def _number(path, key, raw, unit):
    """A finite float from a number or from {value = number, unit = ..., source = ...}."""
    if isinstance(raw, dict):
        extra = set(raw) - {"value", "unit", "source"}
        if extra:
            _fail(path, key, f"unknown field(s) {sorted(extra)}; allowed: value, unit, source")
        if "value" not in raw:
            _fail(path, key, "table has no 'value'")
        if "unit" in raw and unit is not None and raw["unit"] != unit:
            _fail(path, key, f"unit is '{raw['unit']}' but enuvo-gen expects '{unit}'")
        raw = raw["value"]
    if isinstance(raw, bool) or not isinstance(raw, (int, float)):
        _fail(path, key, f"not a number: {raw!r}")
    value = float(raw)
    if math.isnan(value):
        _fail(path, key, "is NaN")
    if math.isinf(value):
        _fail(path, key, "is infinite")
    return value


def _check_rule(path, key, value, rule):
    if rule == "positive" and value <= 0:
        _fail(path, key, f"must be positive, got {value!r}")
    if rule == "nonnegative" and value < 0:
        _fail(path, key, f"must be zero or positive, got {value!r}")


def _table(path, data, name):
    if name not in data:
        _fail(path, name, "missing section")
    if not isinstance(data[name], dict):
        _fail(path, name, "must be a table")
    return data[name]


def _read_keys(path, table, prefix, spec):
    known = [k for k, _, _ in spec]
    for key in table:
        if key not in known:
            _fail(path, f"{prefix}.{key}", "unknown key" + _suggest(key, known))
    out = {}
    for key, unit, rule in spec:
        if key not in table:
            _fail(path, f"{prefix}.{key}", "missing key")
        value = _number(path, f"{prefix}.{key}", table[key], unit)
        _check_rule(path, f"{prefix}.{key}", value, rule)
        out[key] = value
    return out


def load_parameters(path=None):
    """Parse and validate ``path`` (default: the paper's file). Raises :class:`ParameterError`."""
    path = Path(path) if path is not None else default_parameter_file()
    try:
        blob = path.read_bytes()
    except OSError as exc:
        raise ParameterError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        data = tomllib.loads(blob.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ParameterError(f"{path}: not valid TOML: {exc}") from None
    for key in data:
        if key not in _SECTIONS:
            _fail(path, key, "unknown section" + _suggest(key, sorted(_SECTIONS)))
    plant = _read_keys(path, _table(path, data, "plant"), "plant", PLANT_KEYS)
    controller = _table(path, data, "controller")
    for key in controller:
        if key not in GAIN_SETS:
            _fail(path, f"controller.{key}", "unknown gain set" + _suggest(key, GAIN_SETS))
    gains = {}
    for name in GAIN_SETS:
        table = controller.get(name)
        if not isinstance(table, dict):
            _fail(path, f"controller.{name}", "missing section")
        gains[name] = _read_keys(path, table, f"controller.{name}", GAIN_KEYS)
    lq = _table(path, data, "lq")
    for key in lq:
        if key != "K":
            _fail(path, f"lq.{key}", "unknown key" + _suggest(key, ["K"]))
    if "K" not in lq:
        _fail(path, "lq.K", "missing key")
    raw_K = lq["K"]["value"] if isinstance(lq["K"], dict) and "value" in lq["K"] else lq["K"]
    if not isinstance(raw_K, list) or len(raw_K) != 4:
        _fail(path, "lq.K", f"must be a list of 4 numbers (theta, phi, theta', phi'), got {raw_K!r}")
    K = tuple(_number(path, f"lq.K[{j}]", v, None) for j, v in enumerate(raw_K))
    return Parameters(path=str(path), sha256=hashlib.sha256(blob).hexdigest(),
                      plant=plant, gains=gains, K=K)


def check_mass_matrix(params, mass_matrix, samples=181):
    """Require the mass matrix to be positive definite for |theta| < 90 deg.

    ``mass_matrix(theta, p)`` returns the 2x2 matrix (from the derived model). With positive
    inertias it is positive definite by construction; this catches sets so degenerate that it is
    singular to working precision (smallest eigenvalue below 1e-12 of the largest).
    """
    import numpy as np

    p = params.plant_vector()
    for theta in np.linspace(-0.999 * math.pi / 2, 0.999 * math.pi / 2, samples):
        eig = np.linalg.eigvalsh(np.asarray(mass_matrix(theta, p), dtype=float))
        if not (eig[0] > 1e-12 * abs(eig[-1])):
            _fail(params.path, "plant",
                  f"mass matrix is not positive definite at theta = {math.degrees(theta):.1f} deg "
                  f"(eigenvalues {eig[0]:.3g}, {eig[-1]:.3g})")
