"""Any value in any entry of the parameter file: accepted, or one ParameterError line naming the key."""
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from enuvo_gen.errors import ParameterError
from enuvo_gen.params import FLOAT32_MAX, FLOAT32_MIN, default_parameter_file, load_parameters

PAPER = default_parameter_file().read_text()
ENTRIES = ["value = 0.5392,", "value = 9.81,", "value = 6.0,", "value = 1.0e-4,", "[19.0876,"]


def _toml(value):
    """A TOML literal for ``value`` (floats in repr form, so extremes and subnormals are written exactly)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return "{ " + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + " }"


values = st.recursive(
    st.floats() | st.integers(min_value=-10 ** 400, max_value=10 ** 400) | st.booleans()
    | st.text(alphabet=st.characters(codec="utf-8", exclude_categories=["Cs"]), max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.sampled_from(["value", "unit", "x"]), inner,
                                                                   max_size=3),
    max_leaves=8)


@pytest.mark.slow
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(entry=st.sampled_from(ENTRIES), value=values)
def test_any_value_is_accepted_or_refused_in_one_line(tmp_path, entry, value):
    text = PAPER.replace(entry, entry.split("=")[0] + "= " + _toml(value) + "," if "=" in entry
                         else "[" + _toml(value) + ",", 1)
    path = tmp_path / "fuzz.toml"
    path.write_text(text, encoding="utf-8")
    try:
        params = load_parameters(path)
    except ParameterError as exc:
        message = str(exc)
        assert "\n" not in message and len(message) < 400
        assert message.startswith(f"{path}: ")
        return
    numbers = params.plant_vector() + params.gain_vector("state_feedback") + params.gain_vector("output_feedback")
    for v in numbers:   # what is accepted survives the float build
        assert math.isfinite(v) and abs(v) <= FLOAT32_MAX and (v == 0.0 or abs(v) >= FLOAT32_MIN)
