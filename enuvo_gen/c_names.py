"""The C text of the generated and exported code: names (one table), precisions (one table), status codes
and the literal printer.

Importing this module loads neither SymPy nor NumPy (the float literal printer imports NumPy when it
runs): code generation (``codegen/c_context.py``, ``codegen/c_printer.py``), the export (``export.py``,
whose templates receive these names in their context), the benchmarks and the tests all take the
names and the precisions from here instead of spelling ``enuvo_*``/``ENUVO_*`` or float32's limits
themselves.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

from .errors import CPrintError

__all__ = ["c_name", "c_literal_text", "STATUS_CODES", "mode_constant", "status_constant", "export_names",
           "Precision", "DOUBLE", "FLOAT", "PRECISIONS", "precision_named"]


@dataclass(frozen=True)
class Precision:
    """A C floating-point type and everything that depends on it: spelling, limits, bits, NumPy dtype.

    Attributes
    ----------
    name : str
        ``"double"`` or ``"float"`` (also the C type).
    literal_suffix : str
        Appended to every floating literal (``""`` or ``"f"``).
    func_suffix : str
        Appended to every libm function (``""`` or ``"f"``: ``sinf``).
    folder : str
        Folder under ``generated/`` holding the C sources of this precision.
    repr_digits : int
        Significant digits that round-trip a value of this type (``%.<repr_digits>g``).
    numpy_dtype : str
        The NumPy dtype of the same IEEE format (``"float64"``, ``"float32"``).
    max_finite, min_normal : float
        The largest finite and the smallest positive normal value (IEEE 754 binary64 / binary32).
    bits_type, exponent_mask : str
        The C unsigned integer of the type's width and the mask of all its exponent bits (set: inf or NaN).
    """

    name: str
    literal_suffix: str
    func_suffix: str
    folder: str
    repr_digits: int
    numpy_dtype: str
    max_finite: float
    min_normal: float
    bits_type: str
    exponent_mask: str

    @property
    def c_type(self) -> str:
        return self.name


DOUBLE = Precision("double", "", "", "c", 17, "float64", 1.7976931348623157e308, 2.2250738585072014e-308,
                   "uint64_t", "UINT64_C(0x7ff0000000000000)")
FLOAT = Precision("float", "f", "f", "c_float", 9, "float32", 3.4028234663852886e38, 1.1754943508222875e-38,
                  "uint32_t", "UINT32_C(0x7f800000)")
#: Every precision enuvo-gen emits, in the order of the generated folders.
PRECISIONS = (DOUBLE, FLOAT)


def precision_named(name: str) -> Precision:
    """The :data:`PRECISIONS` entry called ``name`` (``"double"`` or ``"float"``)."""
    for precision in PRECISIONS:
        if precision.name == name:
            return precision
    raise ValueError(f"unknown precision {name!r}")

_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")

#: (suffix, value, meaning) of the controller's status codes; 0 is success.
STATUS_CODES = (
    ("OK", 0, "u_out holds the new current; the state advanced by one step"),
    ("NULL_POINTER", 1, "a pointer argument is NULL"),
    ("NOT_INITIALISED", 2, "the state was not initialised by init (magic missing)"),
    ("BAD_DT", 3, "dt is not finite or not positive"),
    ("BAD_MEASUREMENT", 4, "a measurement the mode uses is NaN or infinite"),
    ("BAD_CONFIG", 5, "unknown mode, or u_max not a finite number >= 0 (> 0 when saturate is set)"),
    ("NONFINITE_RESULT", 6, "u or the next state would not be finite (state kept)"),
)


def c_name(kind: str, *parts: str) -> str:
    """The C name of a generated symbol; the only place such names are made.

    ``kind``: ``"function"`` -> ``enuvo_a_b``, ``"type"`` -> ``enuvo_a_b_t``, ``"constant"`` ->
    ``ENUVO_A_B``, ``"index"`` -> ``ENUVO_A_b`` (the last part keeps its case: ``m`` and ``M``
    are different parameters), ``"file"`` -> ``enuvo_a.b``, ``"guard"`` -> ``ENUVO_A_B_H``,
    ``"library"`` -> ``libenuvo_a.a``.
    """
    for part in parts:
        if not _IDENT.match(part):
            raise CPrintError(f"{part!r} cannot be part of a C name")
    if kind == "function":
        return "enuvo_" + "_".join(parts)
    if kind == "type":
        return "enuvo_" + "_".join(parts) + "_t"
    if kind == "constant":
        return "ENUVO_" + "_".join(parts).upper()
    if kind == "index":
        return "ENUVO_" + "_".join(p.upper() for p in parts[:-1]) + "_" + parts[-1]
    if kind == "file":
        stem, ext = parts
        return f"enuvo_{stem}.{ext}"
    if kind == "guard":
        return "ENUVO_" + "_".join(parts).upper() + "_H"
    if kind == "library":
        return "libenuvo_" + "_".join(parts) + ".a"
    raise ValueError(f"unknown kind of C name {kind!r}")


def mode_constant(mode: str) -> str:
    """The C enum constant of controller mode ``mode`` (``ENUVO_MODE_BS_EST``)."""
    return c_name("constant", "mode", mode)


def status_constant(suffix: str) -> str:
    """The C constant of status code ``suffix`` of :data:`STATUS_CODES` (``ENUVO_STATUS_OK``)."""
    return c_name("constant", "status", suffix)


def export_names() -> dict[str, str]:
    """The C and build names the export's templates print, by role: the templates spell none themselves
    (they print ``{{ c.<role> }}``)."""
    names = {
        # sources, objects and build products
        "controller_c": c_name("file", "controller", "c"),
        "controller_h": c_name("file", "controller", "h"),
        "controller_o": c_name("file", "controller", "o"),
        "model_c": c_name("file", "model", "c"),
        "model_h": c_name("file", "model", "h"),
        "library": c_name("library", "controller"),
        "target": c_name("function", "controller"),          # CMake project/target and library stem
        "example": c_name("function", "example"),
        "example_elf": c_name("file", "example", "elf"),
        "math_library": c_name("constant", "math", "library"),
        # the controller's API (generated/c*/enuvo_controller.h)
        "state_t": c_name("type", "controller", "state"),
        "config_t": c_name("type", "controller", "config"),
        "status_t": c_name("type", "status"),
        "init": c_name("function", "controller", "init"),
        "step": c_name("function", "controller", "step"),
        "default_config": c_name("function", "controller", "default_config"),
        "plant_ode": c_name("function", "plant_ode"),
        # the qemu start-up file's own symbols
        "reset_handler": c_name("function", "reset_handler"),
        "default_handler": c_name("function", "default_handler"),
        "vectors": c_name("function", "vectors"),
        "semihost_exit": c_name("function", "semihost_exit"),
        "cpacr": c_name("constant", "cpacr"),
        "sys_exit": c_name("constant", "sys", "exit"),
        "adp_application_exit": c_name("constant", "adp", "stopped", "application", "exit"),
        "adp_runtime_error": c_name("constant", "adp", "stopped", "runtime", "error"),
    }
    names.update({f"status_{suffix.lower()}": status_constant(suffix) for suffix, _, _ in STATUS_CODES})
    names.update({f"status_{suffix.lower()}_value": str(value) for suffix, value, _ in STATUS_CODES})
    return names


def c_literal_text(value: float, precision: str) -> str:
    """A C floating literal that rounds to ``value`` in ``precision`` (``"double"`` or ``"float"``).

    The only literal printer (``codegen.c_printer.c_literal`` and the export call it): double prints
    ``repr`` (round-trips), float the shortest text that round-trips float32 with an ``f`` suffix.
    Raises :class:`CPrintError` for a non-finite value or one float32 cannot hold.
    """
    value = float(value)
    if value != value or value in (float("inf"), float("-inf")):
        raise CPrintError(f"cannot print the non-finite constant {value!r}")
    real = precision_named(precision)
    if real is DOUBLE:
        text = repr(value)
    else:
        import numpy as np
        narrow = np.dtype(real.numpy_dtype).type
        single = float(narrow(value)) if abs(value) <= real.max_finite else float("inf")
        if single in (float("inf"), float("-inf")) or (value != 0.0 and abs(single) < real.min_normal):
            raise CPrintError(f"the constant {value!r} does not survive {real.numpy_dtype} (it becomes {single!r})")
        text = np.format_float_positional(narrow(value), unique=True, trim="0") \
            if 1e-4 <= abs(value) < 1e7 or value == 0.0 else \
            np.format_float_scientific(narrow(value), unique=True, trim="0")
    if "e" not in text and "." not in text and "inf" not in text:
        text += ".0"
    if text.endswith("."):
        text += "0"
    text = text.replace(".e", ".0e")
    return text + real.literal_suffix
