"""toml_bounds: the linear pass that bounds keys, key parts and nesting before tomllib parses a parameter file."""
import time
import tomllib

import pytest

from enuvo_gen.params import default_parameter_file
from enuvo_gen.params_cmd import parameter_template
from enuvo_gen.toml_bounds import MAX_DEPTH, MAX_KEY_PARTS, MAX_KEYS, toml_bounds_problem

DEEP_KEY = "a." * MAX_KEY_PARTS + "b = 1\n"       # one part more than allowed

#: Valid TOML whose strings, comments and brackets hold what would be keys, dots and brackets elsewhere: each
#: is followed by DEEP_KEY, which the pass must still see at its true place (a lexer thrown off by them would
#: take the key for a value, and tomllib would spend quadratic time on it).
TRICKY = {
    "string with dots, = and brackets": 'x = "a.b = c.d [ { #"\n',
    "literal string": "x = 'a.b = [ {'\n",
    "escaped quote": 'x = "a \\" . = ["\n',
    "multi-line basic ending in quotes": 'x = ["""a\n.b = [""""", 1]\n',
    "multi-line literal ending in quotes": "x = ['''a\n= {''''', 1]\n",
    "multi-line basic with escaped closing": 'x = """a\\""" = [ """\n',
    "comment with a quote and brackets": "x = 1 # it's \"odd [ {\n",
    "empty inline table": "x = {}\n",
    "array over lines, trailing comma, comment": "x = [1,  # one\n 2,\n]\n",
    "array of inline tables": "x = [{a = 1}, {b.c = 2}]\n",
    "quoted key with dots": '"a.b.c.d.e.f.g.h.i.j.k.l.m.n.o.p.q.r" = 1\n',
    "array of tables": "[[t.u]]\nc = 1\n[[t.u]]\nc = 2\n",
    "header with a quoted part": '[t."a.b.c.d.e.f.g.h.i.j.k.l.m.n.o.p.q"]\nc = 1\n',
}


@pytest.mark.parametrize("name", sorted(TRICKY))
def test_strings_comments_and_brackets_never_hide_a_key(name):
    text = TRICKY[name]
    tomllib.loads(text)                              # valid TOML, within every bound
    assert toml_bounds_problem(text) is None
    problem = toml_bounds_problem(text + DEEP_KEY)
    assert problem is not None and f"more than {MAX_KEY_PARTS} dotted parts" in problem
    assert problem.startswith(f"line {text.count(chr(10)) + 1}:"), problem


def test_the_shipped_files_are_within_the_bounds():
    for text in (default_parameter_file().read_text(), parameter_template()):
        assert toml_bounds_problem(text) is None


@pytest.mark.parametrize("text, expected", [
    ("a." * (MAX_KEY_PARTS - 1) + "b = 1\n", None),
    (DEEP_KEY, f"line 1: a key of more than {MAX_KEY_PARTS} dotted parts"),
    ("[" + "a." * MAX_KEY_PARTS + "b]\n", f"line 1: a key of more than {MAX_KEY_PARTS} dotted parts"),
    ("[t]\n" + "".join(f"k{j} = 1\n" for j in range(MAX_KEYS - 1)), None),
    ("[t]\n" + "".join(f"k{j} = 1\n" for j in range(MAX_KEYS)), f"line {MAX_KEYS + 1}: more than {MAX_KEYS} keys"),
    ("x = {" + ", ".join(f"a{j} = 1" for j in range(MAX_KEYS)) + "}\n", f"line 1: more than {MAX_KEYS} keys"),
    ("x = " + "[" * MAX_DEPTH + "]" * MAX_DEPTH + "\n", None),
    ("x = " + "[" * (MAX_DEPTH + 1) + "]" * (MAX_DEPTH + 1) + "\n", "line 1: arrays or tables nested too deeply"),
])
def test_each_bound_at_its_edge(text, expected):
    problem = toml_bounds_problem(text)
    assert problem is None if expected is None else problem.startswith(expected), problem


def test_a_megabyte_is_read_in_a_fraction_of_a_second():
    """The pass is linear: shapes at the parameter file's size limit (1 MiB) take well under a second (0.02 s
    measured for the first two; tomllib takes 4.5 s for a key of 10 000 parts, 55 s for 40 000, 3.7 s for the
    float array). Strings cost a step each (150 000 of them: 0.6 s, tomllib 2 s): 50 000 here."""
    texts = ["x." * 500_000 + "y = 1\n", "x = [" + ", ".join("1.5" for _ in range(200_000)) + "]\n",
             "x = [\n" + ",\n".join('"a"' for _ in range(50_000)) + "]\n", "# " + "[" * 1_000_000 + "\n"]
    for text in texts:
        start = time.perf_counter()
        toml_bounds_problem(text)
        assert time.perf_counter() - start < 1.0
