"""Every constant of the float C survives float32: the printer refuses what would overflow or flush to 0."""
import re
from pathlib import Path

import numpy as np
import pytest

from enuvo_gen.codegen.c_printer import DOUBLE, FLOAT, CPrintError, c_literal

REPO_ROOT = Path(__file__).resolve().parent.parent   # the checkout (tests run from it)

FLOAT32_MIN = float(np.finfo(np.float32).tiny)


@pytest.mark.parametrize("value", [1e39, -3.5e38, 1e-300, 5e-324, 1e-39, -1e-45])
def test_float_printer_refuses_what_float32_cannot_hold(value):
    with pytest.raises(CPrintError, match="does not survive float32"):
        c_literal(value, FLOAT)
    assert float(c_literal(value, DOUBLE)) == value   # double holds it


@pytest.mark.parametrize("value", [FLOAT32_MIN, 1e-30, 3.4e38, -2.5e-20, 0.0])
def test_float_printer_keeps_every_normal_value(value):
    text = c_literal(value, FLOAT)
    assert text.endswith("f")
    assert np.float32(text[:-1]) == np.float32(value)   # rounds to the same float32, never 0.0f for a non-zero


def test_every_literal_in_the_float_c_is_a_normal_float32():
    number = re.compile(r"(?<![\w.])(\d+\.\d*(?:e[+-]?\d+)?|\d+e[+-]?\d+)f\b")
    seen = 0
    for path in sorted((REPO_ROOT / "generated" / "c_float").glob("*.c")):
        for text in number.findall(path.read_text()):
            value = np.float32(text)
            assert np.isfinite(value), (path.name, text)
            assert value == 0 or abs(value) >= FLOAT32_MIN, (path.name, text)
            assert (value == 0) == (float(text) == 0.0), (path.name, text)
            seen += 1
    assert seen > 50


@pytest.mark.parametrize("precision", ["double", "float"])
def test_precision_table_matches_ieee(precision):
    """c_names.PRECISIONS, the one table of what a precision means, against NumPy's IEEE limits."""
    from enuvo_gen.c_names import precision_named

    real = precision_named(precision)
    info = np.finfo(np.dtype(real.numpy_dtype))
    assert (real.max_finite, real.min_normal) == (float(info.max), float(info.tiny))
    assert real.bits_type == f"uint{info.bits}_t" and real.repr_digits == (17 if info.bits == 64 else 9)
    mask = int(real.exponent_mask.split("(")[1].rstrip(")"), 16)
    assert mask == ((1 << info.nexp) - 1) << info.nmant
