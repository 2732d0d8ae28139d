"""Read and validate a parameter file (TOML): numbers are parsed as numbers, never evaluated."""
import difflib
import hashlib
import math
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NoReturn
from pathlib import Path

from .c_names import FLOAT
from .conventions import ParameterRow, ParameterTable, packaged_conventions
from .errors import ParameterError
from .hardware import HARDWARE_KEYS, Hardware, HardwareKey, hardware_problem
from .io.trusted import UnreadableInput, read_bounded
from .toml_bounds import toml_bounds_problem

__all__ = ["FLOAT32_MAX", "FLOAT32_MIN", "MAX_FILE_BYTES", "Parameters", "DerivedFunctions", "load_parameters",
           "default_parameter_file", "check_mass_matrix", "check_derived", "check_float_build"]

# The keys, their order, units and ranges are derive's parameter table (derive/parameters.py), read from
# controller_config.json (Conventions.parameter_table): nothing here retypes them.
#: [spread] and [identified] say how well the plant is known (read and checked by ``enuvo-gen certify``,
#: certify/sampling.py; recorded here, never evaluated).
_SECTIONS = {"plant", "controller", "lq", "design", "hardware", "spread", "identified"}
#: Every number enuvo-gen emits must survive the float build: finite in float32 and, unless zero, a
#: normal float32 (a subnormal is flushed to 0 by -ffast-math and by FPUs in flush-to-zero mode).
FLOAT32_MAX = FLOAT.max_finite
FLOAT32_MIN = FLOAT.min_normal
#: A parameter file is a few kB; anything larger than this is refused before it is parsed.
MAX_FILE_BYTES = 1 << 20


def default_parameter_file() -> Path:
    """The paper's parameters, shipped with the package."""
    return Path(__file__).with_name("data") / "paper.toml"


@dataclass(frozen=True, eq=False)
class Parameters:
    """A validated parameter file. Dicts keep the table's key order; ``table`` is the parameter table it was
    read with (units, ranges: what a writer of the same schema needs).

    Loaded once per command and passed on (never re-read from its path). Two are equal, and hash alike, when
    they hold the same content: the same bytes (``sha256``) at the same ``path`` read with the same table and
    hardware, so what is built from one (the C, the report) is memoised by content with ``functools``.
    """

    path: str
    sha256: str
    plant: dict
    gains: dict          # gain set name -> {key: value}
    K: tuple
    table: ParameterTable
    design: dict | None = None   # [design]: provenance written by `enuvo-gen design` (recorded, never evaluated)
    hardware: Any = None         # [hardware] as an enuvo_gen.hardware.Hardware (absent: its defaults)
    spread: dict | None = None   # [spread]: the declared spread per plant parameter (certify/sampling.py checks it)
    identified: dict | None = None   # [identified]: written by `enuvo-gen identify` (values, 95 % intervals, sources); certify/sampling.py reads its intervals

    def _content(self) -> tuple[Any, ...]:
        return (self.path, self.sha256, self.table, self.hardware)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Parameters) and self._content() == other._content()

    def __hash__(self) -> int:
        return hash(self._content())

    def plant_vector(self) -> tuple[float, ...]:
        return tuple(self.plant[row.key] for row in self.table.plant)

    def gain_vector(self, gain_set: str) -> tuple[float, ...]:
        """Gains in controller order, followed by K_1..K_4."""
        return tuple(self.gains[gain_set][row.key] for row in self.table.controller) + tuple(self.K)


def _fail(path: Any, key: str, problem: str) -> NoReturn:
    raise ParameterError(f"{path}: {_show(key)}: {problem}")


def _show(text: object, limit: int = 60) -> str:
    """``text`` on one line and short: control characters escaped, long names cut."""
    text = str(text)
    if text.isprintable() and len(text) <= limit:
        return text
    escaped = repr(text)[1:-1]
    return escaped if len(escaped) <= limit else escaped[:limit] + "..."


def _describe(raw: Any) -> str:
    """A short description of a value that is not a number (never the whole of a huge or deep value)."""
    if isinstance(raw, str):
        return repr(_show(raw, 40)) if raw.isprintable() and len(raw) <= 40 else f"'{_show(raw, 40)}'"
    if isinstance(raw, list):
        return f"an array of {len(raw)} item(s)"
    if isinstance(raw, dict):
        return "a table"
    if isinstance(raw, bool):
        return repr(raw).lower()
    if isinstance(raw, int):
        return f"the integer {_show(str(raw), 40)}"
    if isinstance(raw, float):
        return f"the number {raw!r}"
    return f"a date/time ({_show(str(raw), 40)})"


def _float32_problem(value: float) -> str | None:
    """Why ``value`` cannot go into the generated float C, or None."""
    if abs(value) > FLOAT32_MAX:
        return f"{value!r} overflows float32 (largest {FLOAT32_MAX:.4g}); the generated float C would hold inf"
    if value != 0.0 and abs(value) < FLOAT32_MIN:
        return (f"{value!r} is below float32's smallest normal number ({FLOAT32_MIN:.4g}); the generated float C "
                f"would flush it to 0")
    return None


def _suggest(key: str, known: Sequence[str]) -> str:
    """The closest known key, exact case first (m and M are different parameters)."""
    close = difflib.get_close_matches(key, list(known), n=1, cutoff=0.3)
    if not close:
        lowered = {k.lower(): k for k in reversed(list(known))}
        close = [lowered[k] for k in difflib.get_close_matches(key.lower(), list(lowered), n=1, cutoff=0.3)]
    return f" (did you mean '{close[0]}'?)" if close else ""


def _number(path: Any, key: str, raw: Any, unit: str | None) -> float:
    """A finite float from a number or from {value = number, unit = ..., source = ...}."""
    if isinstance(raw, dict):
        raw = _entry_value(path, key, raw, unit)
    if isinstance(raw, bool) or not isinstance(raw, (int, float)):
        _fail(path, key, f"not a number: {_describe(raw)}")
    try:
        value = float(raw)
    except OverflowError:
        _fail(path, key, f"integer of {len(str(abs(raw)))} digits is too large for a float")
    if math.isnan(value):
        _fail(path, key, "is NaN")
    if math.isinf(value):
        _fail(path, key, "is infinite")
    problem = _float32_problem(value)
    if problem:
        _fail(path, key, problem)
    return value


def _entry_value(path: Any, key: str, raw: Any, unit: str | None) -> Any:
    """The value of an entry table {value = ..., unit = ..., source = ...}; checks fields and unit."""
    extra = set(raw) - {"value", "unit", "source"}
    if extra:
        shown = ", ".join(repr(_show(k, 30)) for k in sorted(extra)[:3]) + (", ..." if len(extra) > 3 else "")
        _fail(path, key, f"unknown field(s) {shown}; allowed: value, unit, source")
    if "value" not in raw:
        _fail(path, key, "table has no 'value'")
    if "unit" in raw and unit is not None and raw["unit"] != unit:
        _fail(path, key, f"unit is {_describe(raw['unit'])} but enuvo-gen expects '{unit}'")
    if "source" in raw and not isinstance(raw["source"], str):
        _fail(path, key, f"source must be text, not {_describe(raw['source'])}")
    return raw["value"]


def _table(path: Any, data: dict[str, Any], name: str, shown: str | None = None) -> Any:
    shown = shown or name
    if name not in data:
        _fail(path, shown, "missing section")
    if not isinstance(data[name], dict):
        _fail(path, shown, f"must be a table, not {_describe(data[name])}")
    return data[name]


def _check_known(path: Any, table: Any, prefix: str, known: Sequence[str]) -> None:
    """Refuse a key of ``table`` that is not ``known`` (naming ``prefix.key`` and the nearest known key)."""
    for key in table:
        if key not in known:
            _fail(path, f"{prefix}.{key}", "unknown key" + _suggest(key, known))


def _read_entries(path: Any, table: Any, prefix: str, rows: Sequence[Any], read: Callable[[str, Any, Any], Any],
                  problem: Callable[[Any, Any], str | None]) -> dict[str, Any]:
    """The one reader of a table of entries (the plant's, each gain set's, ``[hardware]``): no unknown key, every
    row's key present unless the row is ``optional``, each value read by ``read(name, row, raw)`` and refused with
    ``problem(row, value)``; ``{key: value}`` in row order."""
    _check_known(path, table, prefix, [row.key for row in rows])
    out = {}
    for row in rows:
        name = f"{prefix}.{row.key}"
        if row.key not in table:
            if getattr(row, "optional", False):
                continue
            _fail(path, name, "missing key")
        value = read(name, row, table[row.key])
        why = problem(row, value)
        if why:
            _fail(path, name, why)
        out[row.key] = value
    return out


def _read_keys(path: Any, table: Any, prefix: str, rows: Sequence[ParameterRow]) -> dict[str, float]:
    """A table of numbers with units (``[plant]``, ``[controller.*]``): the rows of the parameter table."""
    return _read_entries(path, table, prefix, rows, lambda name, row, raw: _number(path, name, raw, row.unit),
                         lambda row, value: row.problem(value))


def load_parameters(path: "str | Path | None" = None, table: ParameterTable | None = None) -> Parameters:
    """Parse and validate ``path`` (default: the paper's file). Raises :class:`ParameterError`.

    ``table``: the parameter table to read it with (default: the shipped model's, which every runtime command
    uses; generate passes derive's own, so a changed table is read by the model it describes).

    Cheap (no derivation): every check on the file itself happens here, so a bad file is refused before
    any command starts its work. :func:`check_derived` checks what the derived model makes of the values.
    """
    path = Path(path) if path is not None else default_parameter_file()
    table = packaged_conventions().parameter_table if table is None else table
    blob = _read_blob(path)
    data = _parse_toml(path, _decode(path, blob))
    for key in data:
        if key not in _SECTIONS:
            _fail(path, key, "unknown section" + _suggest(key, sorted(_SECTIONS)))
    plant = _read_keys(path, _table(path, data, "plant"), "plant", table.plant)
    gains = _read_gains(path, data, table)
    K = _read_lq_gain(path, data, table)
    design = data.get("design")
    for name in ("design", "spread", "identified"):
        if name in data and not isinstance(data[name], dict):
            _fail(path, name, "must be a table")
    return Parameters(path=str(path), sha256=hashlib.sha256(blob).hexdigest(), plant=plant, gains=gains, K=K,
                      table=table, design=design, hardware=_read_hardware(path, data), spread=data.get("spread"),
                      identified=data.get("identified"))


def _read_blob(path: Path) -> bytes:
    """The bytes of the parameter file ``path``: a folder, a file over :data:`MAX_FILE_BYTES`, a FIFO or device and
    an unreadable file are refused (ParameterError)."""
    try:
        if path.is_dir():
            raise ParameterError(f"{path}: is a folder, not a parameter file")
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ParameterError(f"{path}: {size} bytes; a parameter file is at most {MAX_FILE_BYTES} bytes")
        return read_bounded(path, MAX_FILE_BYTES)   # a FIFO or device is refused; the limit holds while reading
    except UnreadableInput as exc:
        raise ParameterError(f"{path}: {exc}; a parameter file is a regular file of at most {MAX_FILE_BYTES} "
                             "bytes") from None
    except OSError as exc:
        raise ParameterError(f"{path}: cannot read: {exc.strerror}") from None


def _decode(path: Path, blob: bytes) -> str:
    """``blob`` as UTF-8 text (ParameterError naming the first bad byte)."""
    try:
        return blob.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ParameterError(f"{path}: not UTF-8 text (byte {exc.start})") from None


def _parse_toml(path: Path, text: str) -> dict[str, Any]:
    """``text`` parsed as TOML, after its bounds are checked (tomllib is quadratic in a dotted key's parts);
    ParameterError for text over a bound or invalid TOML."""
    problem = toml_bounds_problem(text)     # tomllib is quadratic in a dotted key's parts: bounded first
    if problem is not None:
        raise ParameterError(f"{path}: {problem}")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML: {_show(exc, 120)}") from None
    except RecursionError:
        raise ParameterError(f"{path}: not valid TOML: arrays or tables nested too deeply") from None
    except (ValueError, OverflowError, MemoryError) as exc:  # e.g. an integer beyond Python's digit limit
        problem = "an integer of more than 4300 digits" if "digits" in str(exc) else _show(exc, 120)
        raise ParameterError(f"{path}: not valid TOML: {problem}") from None


def _read_gains(path: Path, data: dict[str, Any], table: ParameterTable) -> dict[str, dict[str, float]]:
    """[controller]: exactly the table's gain sets, each a sub-table of the controller keys."""
    controller = _table(path, data, "controller")
    for key in controller:
        if key not in table.gain_sets:
            _fail(path, f"controller.{key}", "unknown gain set" + _suggest(key, table.gain_sets))
    gains = {}
    for name in table.gain_sets:
        if name not in controller:
            _fail(path, f"controller.{name}", "missing section")
        gains[name] = _read_keys(path, _table(path, controller, name, f"controller.{name}"), f"controller.{name}",
                                 table.controller)
    return gains


def _read_lq_gain(path: Path, data: dict[str, Any], table: ParameterTable) -> tuple[float, ...]:
    """[lq]: its one key, the LQ gain, a list of one number per LQ state (bare or as an entry with a unit)."""
    lq = _table(path, data, "lq")
    K_key = table.lq.key
    _check_known(path, lq, "lq", [K_key])
    if K_key not in lq:
        _fail(path, f"lq.{K_key}", "missing key")
    raw_K = _entry_value(path, f"lq.{K_key}", lq[K_key], table.lq.unit) if isinstance(lq[K_key], dict) else lq[K_key]
    z = packaged_conventions().lq_state_names
    if not isinstance(raw_K, list) or len(raw_K) != len(z):
        _fail(path, f"lq.{K_key}", f"must be a list of {len(z)} numbers ({', '.join(z)}), got {_describe(raw_K)}")
    return tuple(_number(path, f"lq.{K_key}[{j}]", v, None) for j, v in enumerate(raw_K))


def _read_hardware(path: Any, data: dict[str, Any]) -> Any:
    """[hardware] (enuvo_gen/hardware.py: units, ranges, defaults): every key when the table is given (the optional
    ones, the driver's, may be left out: they keep their defaults); a file without the table gets the stated
    defaults for the paper's robot."""
    if "hardware" not in data:
        return Hardware()
    values = _read_entries(path, _table(path, data, "hardware"), "hardware", HARDWARE_KEYS,
                           lambda name, spec, raw: _hardware_value(path, name, spec, raw),
                           lambda spec, value: hardware_problem(spec.key, value))
    kinds = {spec.key: spec.kind for spec in HARDWARE_KEYS}
    held: dict[str, Any] = {key: int(value) if kinds[key] == "integer" else value for key, value in values.items()}
    return Hardware(**held)


def _hardware_value(path: Any, name: str, spec: HardwareKey, raw: Any) -> Any:
    """One ``[hardware]`` entry's value: a number with its unit, or a boolean or a choice (bare or as an entry)."""
    if spec.kind not in ("boolean", "choice"):
        return _number(path, name, raw, spec.unit)
    raw = _entry_value(path, name, raw, spec.unit) if isinstance(raw, dict) else raw
    if spec.kind == "boolean" and not isinstance(raw, bool):
        _fail(path, name, f"must be true or false, not {_describe(raw)}")
    return raw


def check_mass_matrix(params: Parameters, mass_matrix: Callable[..., Any], samples: int = 181) -> None:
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


@dataclass(frozen=True)
class DerivedFunctions:
    """Numeric functions of the derived model that :func:`check_derived` evaluates.

    Built from the SymPy model (derive, verify, report, generate, check, export-c) or from the CasADi
    functions in generated/ (simulate, sweep), so every command runs the same checks.
    """

    mass_matrix: Callable   # (theta, p) -> 2x2 mass matrix of (1), (2)
    g: Callable             # (theta, p) -> g(theta) of the reduced form (Section 2)
    delta: Callable         # (p) -> wheel gain delta of (10)
    linearization: Callable  # (p) -> (A 4x4, B 4x1) at the upright, x = (theta, theta', phi, phi')


def check_derived(params: Parameters, functions: "DerivedFunctions") -> None:
    """Require the derived numbers to be finite and well-conditioned at ``params`` (ParameterError, exit 2).

    The mass matrix must be positive definite for |theta| < 90 deg (:func:`check_mass_matrix`); g(0), delta,
    the linearisation A, B and the LQ closed loop A + B K must be finite, and every non-zero one of the first
    four a normal float32 (what the generated float C computes at the upright must not overflow or flush to 0).
    """
    import numpy as np

    p = params.plant_vector()
    check_mass_matrix(params, functions.mass_matrix)

    def require(name: str, values: Any) -> None:
        values = np.atleast_1d(np.asarray(values, dtype=float))
        for index in np.ndindex(values.shape):
            v = float(values[index])
            where = name + ("".join(f"[{j}]" for j in index) if values.size > 1 else "")
            if not math.isfinite(v):
                _fail(params.path, "plant", f"derived {where} is not finite ({v!r})")
            problem = _float32_problem(v)
            if problem:
                _fail(params.path, "plant", f"derived {where}: {problem}")

    with np.errstate(all="ignore"):
        require("mass matrix M(0)", functions.mass_matrix(0.0, p))
        g0 = float(np.asarray(functions.g(0.0, p), dtype=float).ravel()[0])
        require("g(0)", g0)
        if g0 == 0.0:
            _fail(params.path, "plant", "derived g(0) is 0: the reduced form (Section 2) cannot be inverted")
        require("wheel gain delta", functions.delta(p))
        A, B = functions.linearization(p)
        nx = packaged_conventions().sizes["plant_state"]
        A = np.asarray(A, dtype=float).reshape(nx, nx)
        B = np.asarray(B, dtype=float).reshape(nx, 1)
        require("linearisation A", A)
        require("linearisation B", B)
        K_x = np.zeros(len(params.K))                             # K is in z order, A and B in x order
        K_x[packaged_conventions().z_in_x()] = params.K
        closed = A + B @ K_x[None, :]
        if not np.all(np.isfinite(closed)):
            _fail(params.path, "lq.K", "the LQ closed loop A + B K is not finite")


def check_float_build(params: Parameters, functions: "DerivedFunctions", rtol: float = 1e-3) -> None:
    """Require the derived numbers at the upright to survive float32 arithmetic (for the generated float C).

    Evaluates M(0), g(0), delta and the linearisation with float32 inputs and arithmetic and compares
    them with double: a non-zero double value whose float32 value is not finite, flushed to 0 or off by
    more than ``rtol`` (relative) means the float build would compute something else (ParameterError).
    """
    import numpy as np

    p64 = params.plant_vector()
    p32 = [np.float32(v) for v in p64]
    zero = np.float32(0.0)
    quantities = (
        ("mass matrix M(0)", lambda p, th: functions.mass_matrix(th, p), False),
        ("g(0)", lambda p, th: functions.g(th, p), False),
        ("wheel gain delta", lambda p, th: functions.delta(p), False),
        ("linearisation A", lambda p, th: functions.linearization(p)[0], True),
        ("linearisation B", lambda p, th: functions.linearization(p)[1], True),
    )
    with np.errstate(all="ignore"):
        for name, f, indexed in quantities:
            double = np.atleast_1d(np.asarray(f(p64, 0.0), dtype=float))
            single = np.atleast_1d(np.asarray(f(p32, zero), dtype=float))
            for index in np.ndindex(double.shape):
                d, s32 = float(double[index]), float(single[index])
                if d != 0.0 and not (math.isfinite(s32) and abs(s32 - d) <= rtol * abs(d)):
                    where = f"{name}{''.join(f'[{j}]' for j in index)}" if indexed or double.size > 1 else name
                    _fail(params.path, "plant", f"the float build loses derived {where}: {d:.6g} in double, "
                                                f"{s32:.6g} in float32 arithmetic")
