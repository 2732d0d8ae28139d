"""Every parameter-file error: one line naming the file, the key and the problem; exit code 2."""
import re
import subprocess
import sys
from pathlib import Path

import pytest

from enuvo_gen.errors import ParameterError
from enuvo_gen.params import default_parameter_file, load_parameters

PAPER = default_parameter_file().read_text()


def _edit(tmp_path, old, new, count=1):
    assert old in PAPER
    path = tmp_path / "bad.toml"
    path.write_text(PAPER.replace(old, new, count))
    return path


M_LINE = 'm   = { value = 0.5392,   unit = "kg",       source = "Section 6: mass of the body" }'


CASES = [
    ("missing key", M_LINE, "", r"plant\.m: missing key"),
    ("unknown key", M_LINE, M_LINE + '\nmas = 0.5', r"plant\.mas: unknown key \(did you mean 'm'\?\)"),
    ("not a number", "value = 0.5392,", 'value = "0.5392",', r"plant\.m: not a number: '0\.5392'"),
    ("expression text", "value = 0.5392,", 'value = "__import__(\'os\')",', r"plant\.m: not a number"),
    ("nan", "value = 0.5392,", "value = nan,", r"plant\.m: is NaN"),
    ("infinite", "value = 0.5392,", "value = inf,", r"plant\.m: is infinite"),
    ("zero mass", "value = 0.5392,", "value = 0.0,", r"plant\.m: must be positive, got 0\.0"),
    ("negative radius", "value = 0.02485,", "value = -0.02485,", r"plant\.r_t: must be positive"),
    ("negative friction", "value = 1.0e-4,", "value = -1.0e-4,", r"plant\.c: must be zero or positive"),
    ("wrong unit", 'unit = "kg",       source = "Section 6: mass of the body"',
     'unit = "g",       source = "Section 6: mass of the body"', r"plant\.m: unit is 'g' but enuvo-gen expects 'kg'"),
    ("zero gain", "c_1      = { value = 6.0,", "c_1      = { value = 0.0,",
     r"controller\.state_feedback\.c_1: must be positive"),
    ("short K", "[19.0876, 0.1732, 2.25220, 0.1991]", "[19.0876, 0.1732]", r"lq\.K: must be a list of 4"),
    ("bad toml", "[plant]", "[plant", r"not valid TOML"),
]


@pytest.mark.parametrize("name,old,new,pattern", CASES, ids=[c[0] for c in CASES])
def test_load_error(tmp_path, name, old, new, pattern):
    path = _edit(tmp_path, old, new)
    with pytest.raises(ParameterError, match=pattern) as info:
        load_parameters(path)
    assert str(path) in str(info.value)
    assert "\n" not in str(info.value)


@pytest.mark.slow
@pytest.mark.parametrize("command", ["derive", "verify"])
def test_cli_exit_code_and_one_line(tmp_path, command):
    path = _edit(tmp_path, M_LINE, M_LINE + "\nmas = 0.5")
    r = subprocess.run([sys.executable, "-m", "enuvo_gen", command, "--params", str(path)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and re.search(r"bad\.toml: plant\.mas: unknown key \(did you mean 'm'\?\)", lines[0])


@pytest.mark.slow
def test_degenerate_mass_matrix_is_rejected(tmp_path):
    """A point body on the axle with no inertias: T = (M+m) x'^2/2 only, singular mass matrix."""
    text = PAPER
    for old, new in (("value = 2.16e-3,", "value = 1e-20,"), ("value = 8.632e-5,", "value = 1e-20,"),
                     ("value = 1.30e-7,", "value = 1e-20,"), ("value = 0.1073,", "value = 1e-9,")):
        text = text.replace(old, new)
    path = tmp_path / "degenerate.toml"
    path.write_text(text)
    r = subprocess.run([sys.executable, "-m", "enuvo_gen", "derive", "--params", str(path)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "mass matrix is not positive definite" in r.stderr


def test_plain_numbers_are_accepted_and_used(tmp_path):
    path = _edit(tmp_path, M_LINE, "m = 0.6")
    assert load_parameters(path).plant["m"] == 0.6
    assert load_parameters(path).sha256 != load_parameters().sha256


def test_missing_file():
    with pytest.raises(ParameterError, match="cannot read"):
        load_parameters(Path("/nonexistent/params.toml"))


def test_the_loader_reads_the_parameter_table_it_is_given(tmp_path):
    """Keys, units and ranges come from derive's table (derive/parameters.py, carried by controller_config.json):
    a table with another unit or range for one key changes what the same file is judged by."""
    import dataclasses

    from enuvo_gen.derive.model import Model
    from enuvo_gen.conventions import ParameterTable

    derived = ParameterTable.from_config(Model.parameter_table())
    assert derived == load_parameters().table           # the shipped model carries derive's table
    rows = list(derived.plant)
    j = [r.key for r in rows].index("m")
    rows[j] = dataclasses.replace(rows[j], unit="g")
    with pytest.raises(ParameterError, match=r"plant\.m: unit is 'kg' but enuvo-gen expects 'g'"):
        load_parameters(None, dataclasses.replace(derived, plant=tuple(rows)))
    gains = list(derived.controller)
    j = [r.key for r in gains].index("c_1")
    gains[j] = dataclasses.replace(gains[j], range="any")
    path = _edit(tmp_path, "c_1      = { value = 6.0", "c_1      = { value = -6.0")
    with pytest.raises(ParameterError, match=r"controller\.state_feedback\.c_1: must be positive"):
        load_parameters(path)
    assert load_parameters(path, dataclasses.replace(derived, controller=tuple(gains))).gains[
        "state_feedback"]["c_1"] == -6.0


def test_plant_symbols_take_their_assumptions_from_the_table():
    from enuvo_gen.derive.parameters import PLANT_TABLE
    from enuvo_gen.derive.symbols import PLANT_PARAMETERS

    assert [s.name for s in PLANT_PARAMETERS] == [e.key for e in PLANT_TABLE]
    for s, e in zip(PLANT_PARAMETERS, PLANT_TABLE):
        assert s.is_positive is (True if e.range == "positive" else None) and s.is_nonnegative
