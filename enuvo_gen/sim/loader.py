"""Load the emitted model (CasADi functions + controller_config.json) from a generated/ folder.

A model folder is what ``enuvo-gen generate`` wrote, or it is refused: every file the runtime reads must be
listed in the folder's ``manifest.json`` and have the SHA-256 recorded there (a hand-edited
``controller_config.json`` or a swapped ``.casadi`` file is refused with one line naming it), and must be a
regular file within a size limit (:mod:`enuvo_gen.io.trusted`). Because a ``.casadi`` file can make CasADi load
a library, the folder, its ``casadi/`` folder and every file read must be the user's (or root's) and not
writable by everyone: otherwise the model is refused.
"""
import hashlib
import json
import os
import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, Sequence

import casadi as ca
import numpy as np

from enuvo_gen.conventions import Conventions, packaged_conventions
from enuvo_gen.io.resources import packaged_model_dir
from enuvo_gen.io.trusted import UnreadableInput, foreign_write_problem, read_bounded

from enuvo_gen.params import DerivedFunctions

from .errors import SimulationError

__all__ = ["FUNCTION_NAMES", "MODES", "MANIFEST", "EXPORT_MARKER", "MAX_MODEL_FILE_BYTES", "EmittedModel", "load_model",
           "default_model_dir"]

#: The CasADi functions the runtime uses, by file stem (``<dir>/casadi/<name>.casadi``).
FUNCTION_NAMES = (
    "plant_ode", "mass_matrix", "reduced", "wheel_gain", "linearization", "backstepping_u0",
    "wheel_term", "controller_bs_sf", "controller_bs_est", "controller_lq_est",
    "motor_window", "motor_voltage", "motor_current",
    "floor_plant_ode", "floor_accelerometer",
)
#: The generation's manifest: ``files`` maps every file's relative path to its SHA-256.
MANIFEST = "manifest.json"
#: Largest file of a model folder that is read (the real ones are at most tens of kB).
MAX_MODEL_FILE_BYTES = 16 << 20
#: The controller modes in the paper's order (``controller_config.json``: ``mode_order``).
MODES = packaged_conventions().modes


def default_model_dir() -> Path:
    """The model shipped with enuvo-gen, generated from the paper's parameters (package data)."""
    return packaged_model_dir()


@dataclass(frozen=True, eq=False)
class EmittedModel:
    """The emitted model: CasADi functions by name and the parsed controller configuration.

    The runtime's view of what ``generate`` wrote (NumPy/CasADi, no SymPy); the symbolic model it was
    emitted from is :class:`derive.model.Model`. Compared and hashed by identity (``eq=False``), so that what is
    built from one loaded model is memoised with ``functools.cache`` on the model itself.

    ``config`` is ``controller_config.json`` as written by ``enuvo-gen generate``: plant parameter
    names/values, ``gain_names``, ``controller_state_names``, ``initial_state``,
    ``modes[mode] = {gain_set, gains}`` (gamma_3 already signed by g(0)) and ``update_rule``.
    """

    directory: Path
    functions: dict[str, ca.Function]
    config: dict[str, Any]

    def __getitem__(self, name: str) -> ca.Function:
        return self.functions[name]

    @cached_property
    def conventions(self) -> Conventions:
        """Orders, sizes, gain layout and modes of this model (derive's decisions)."""
        return Conventions.from_config(self.config)

    @property
    def sizes(self) -> dict[str, int]:
        return dict(self.conventions.sizes)

    @property
    def plant_parameters(self) -> tuple[float, ...]:
        return tuple(float(v) for v in self.config["plant_parameters"])

    @property
    def gain_names(self) -> tuple[str, ...]:
        return tuple(self.config["gain_names"])

    @property
    def controller_state_names(self) -> tuple[str, ...]:
        return tuple(self.config["controller_state_names"])

    def gains(self, mode: str) -> tuple[float, ...]:
        return tuple(float(v) for v in self.config["modes"][mode]["gains"])

    def gain_set(self, mode: str) -> str:
        return str(self.config["modes"][mode]["gain_set"])

    def g0(self, p: Sequence[float]) -> float:
        """g(theta=0) of the reduced form (Section 2) at plant vector ``p``."""
        return float(self.functions["reduced"](0.0, 0.0, list(p))[0])

    def linearization(self, p: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) of the derived linearisation at x = 0, x in ``plant_state_names`` order."""
        A, B = self.functions["linearization"](list(p))
        n = self.conventions.sizes["plant_state"]
        return np.array(A, dtype=float), np.array(B, dtype=float).reshape(n, 1)

    def derived_functions(self) -> DerivedFunctions:
        """The numbers :func:`enuvo_gen.params.check_derived` checks, from these CasADi functions: the runtime
        commands (simulate, sweep, rates, design, params) run the checks generate runs on the SymPy model."""
        f = self.functions
        return DerivedFunctions(
            mass_matrix=lambda th, p: np.array(f["mass_matrix"]([th, 0.0, 0.0, 0.0], list(p)), dtype=float),
            g=lambda th, p: float(f["reduced"](th, 0.0, list(p))[0]),
            delta=lambda p: float(f["wheel_gain"](list(p))),
            linearization=lambda p: self.linearization(p))


#: The file that marks an export of ``export-c`` (export/config.EXPORT_MARKER; sim/ does not import export/, and a
#: test holds the two equal).
EXPORT_MARKER = "enuvo_export.json"


def _not_a_model_folder(directory: Path) -> None:
    """Refuse a folder without manifest.json and without casadi/ saying so: the CasADi files are what a model
    folder holds, and an export (``export-c --out``) holds C sources only."""
    if os.path.lexists(directory / MANIFEST) or os.path.lexists(directory / "casadi"):
        return
    if os.path.lexists(directory / EXPORT_MARKER):
        raise SimulationError(f"{directory}: is an export of enuvo-gen export-c (C sources), not a model folder: "
                              f"its CasADi files (casadi/*.casadi) and {MANIFEST} are missing; give a folder "
                              f"written by `enuvo-gen generate --out DIR`, or no --model")
    raise SimulationError(f"{directory / MANIFEST}: missing, and so are the CasADi files (casadi/*.casadi): not a "
                          f"model folder ({_regenerate(directory)})")


def _regenerate(directory: Path) -> str:
    return f"run `enuvo-gen generate --out {directory}`"


def _read(path: Path, directory: Path) -> bytes:
    problem = foreign_write_problem(path) if os.path.lexists(path) else None
    if problem is not None:
        raise SimulationError(f"{path}: {problem}; a model others can change is not loaded")
    try:
        return read_bounded(path, MAX_MODEL_FILE_BYTES)
    except FileNotFoundError:
        raise SimulationError(f"{path}: missing ({_regenerate(directory)})") from None
    except UnreadableInput as exc:
        raise SimulationError(f"{path}: {exc}") from None
    except OSError as exc:
        raise SimulationError(f"{path}: cannot read: {exc.strerror}") from None


def _manifest_files(directory: Path) -> dict[str, str]:
    """{relative path: sha256} from the folder's manifest.json (refused unless enuvo-gen wrote it)."""
    path = directory / MANIFEST
    blob = _read(path, directory)
    try:
        manifest = json.loads(blob)
    except (ValueError, RecursionError):
        raise SimulationError(f"{path}: not valid JSON ({_regenerate(directory)})") from None
    files = manifest.get("files") if isinstance(manifest, dict) else None
    if not isinstance(manifest, dict) or manifest.get("generator") != "enuvo-gen" or not isinstance(files, dict) \
            or not all(isinstance(k, str) and isinstance(v, str) for k, v in files.items()):
        raise SimulationError(f"{path}: not a manifest written by enuvo-gen generate ({_regenerate(directory)})")
    return files


def _verified(directory: Path, rel: str, files: dict[str, str]) -> bytes:
    """The bytes of ``directory/rel``, refused unless they are what the manifest records."""
    path = directory / rel
    if rel not in files:
        raise SimulationError(f"{path}: not listed in {MANIFEST} ({_regenerate(directory)})")
    blob = _read(path, directory)
    if hashlib.sha256(blob).hexdigest() != files[rel]:
        raise SimulationError(f"{path}: changed since enuvo-gen generate wrote it (its SHA-256 differs from "
                              f"{MANIFEST}); {_regenerate(directory)} instead of editing it")
    return blob


def _load_function(path: Path) -> ca.Function:
    try:
        return ca.Function.load(str(path))
    except RuntimeError as exc:
        raise SimulationError(f"{path}: cannot load CasADi function: {str(exc).splitlines()[0]}") from None


def _check_config(path: Path, config: dict[str, Any]) -> None:
    required = ("plant_parameters", "gain_names", "controller_state_names", "initial_state",
                "modes", "update_rule", "mode_enum", "plant_parameter_names", "plant_state_names",
                "lq_state_names", "measurement_names", "gain_groups", "gains_signed_by_g0", "sizes",
                "parameter_table")
    missing = [k for k in required if k not in config]
    if missing:
        raise SimulationError(f"{path}: missing key(s) {', '.join(missing)}")
    for mode in config.get("mode_order", config["mode_enum"]):
        if mode not in config["modes"]:
            raise SimulationError(f"{path}: modes: no entry for controller mode {mode!r}")
        if len(config["modes"][mode]["gains"]) != len(config["gain_names"]):
            raise SimulationError(f"{path}: modes.{mode}.gains: expected {len(config['gain_names'])} values")
    if not all(math.isfinite(float(v)) for v in config["plant_parameters"]):
        raise SimulationError(f"{path}: plant_parameters: non-finite value")


def load_model(model_dir: str | Path | None = None) -> EmittedModel:
    """Load the functions and configuration from ``model_dir`` (default: the shipped model, :func:`default_model_dir`).

    Raises :class:`SimulationError` naming the missing or unreadable file.
    """
    directory = Path(model_dir) if model_dir is not None else default_model_dir()
    if not directory.is_dir():
        raise SimulationError(f"{directory}: model folder does not exist "
                              f"(run `enuvo-gen generate --out {directory}`)")
    for folder in (directory, directory / "casadi"):
        problem = foreign_write_problem(folder) if folder.is_dir() else None
        if problem is not None:
            raise SimulationError(f"{folder}: {problem}; a model others can change is not loaded")
    _not_a_model_folder(directory)
    files = _manifest_files(directory)
    functions: dict[str, ca.Function] = {}
    for name in FUNCTION_NAMES:
        rel = f"casadi/{name}.casadi"
        _verified(directory, rel, files)
        functions[name] = _load_function(directory / rel)
    cfg_path = directory / "controller_config.json"
    blob = _verified(directory, "controller_config.json", files)
    try:
        config = json.loads(blob)
    except (ValueError, RecursionError) as exc:
        raise SimulationError(f"{cfg_path}: not valid JSON: {exc}") from None
    if not isinstance(config, dict):
        raise SimulationError(f"{cfg_path}: not a JSON object")
    try:
        _check_config(cfg_path, config)
    except (TypeError, KeyError, ValueError, AttributeError, IndexError) as exc:
        if isinstance(exc, SimulationError):
            raise
        raise SimulationError(f"{cfg_path}: malformed ({type(exc).__name__}: {exc})") from None
    return EmittedModel(directory=directory, functions=functions, config=config)
