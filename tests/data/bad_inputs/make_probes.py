"""Writes the parameter-file probes of tests/test_catalogue.py (run from the checkout: python tests/data/bad_inputs/make_probes.py).

Each probe is the paper's file with one edit, and a header: ``# probe:`` what it is (and what issue 11 saw),
``# expect:`` a regex the one error line must match, ``# commands:`` where it applies (``all`` or a list),
``# stage:`` ``file`` (refused by the file checks, before the derivation is built) or ``derived`` (refused by
the derived-number checks, before any verification or code generation). cli_probes.toml is kept as it is.
"""
from pathlib import Path
ROOT = Path(__file__).resolve().parents[3]
P = (ROOT / "enuvo_gen" / "data" / "paper.toml").read_text()
out = Path(__file__).resolve().parent
PLANT = ["0.5392","0.071","2.16e-3","8.632e-5","1.30e-7","0.1073","0.02485","1.0e-4","30.0","0.0627","9.81"]
def plant_all(v):
    s = P
    for k in PLANT:
        assert "value = "+k+"," in s, k
        s = s.replace("value = "+k+",", "value = "+v+",", 1)
    return s
def rep(old, new, base=None):
    base = P if base is None else base
    assert old in base, old
    return base.replace(old, new, 1)
M = 'm   = { value = 0.5392,   unit = "kg",       source = "Section 6: mass of the body" }'
KU = 'unit = "A/rad, A/rad, A s/rad, A s/rad"'
G = 'gamma    = { value = 1.0,    unit = "1/s^2", source = "Section 6, output feedback case" }'
probes = {
  "int_400_digits": ("a 400-digit integer (issue: OverflowError, params.py:81)", r"plant\.m: integer of 400 digits is too large", "all",
                     rep("value = 0.5392,", "value = 1" + "0"*399 + ",")),
  "int_5000_digits": ("an integer beyond Python's 4300-digit conversion limit", r"not valid TOML: an integer of more than 4300 digits", "all",
                      rep("value = 0.5392,", "value = 1" + "0"*4999 + ",")),
  "plant_all_1e308": ("every plant value 1e308 (issue: OverflowError, params.py:169)", r"plant\.m: 1e\+308 overflows float32", "all", plant_all("1e308")),
  "plant_all_1e-300": ("every plant value 1e-300 (issue: generate passed, verify failed)", r"plant\.m: 1e-300 is below float32's smallest normal", "all", plant_all("1e-300")),
  "g_1e200": ("g = 1e200 (issue: LinAlgError, numbers.py:43)", r"plant\.g: 1e\+200 overflows float32", "all", rep("value = 9.81,", "value = 1e200,")),
  "a_5e-324": ("a = 5e-324 (issue: CPrintError non-finite constant)", r"plant\.a: 5e-324 is below float32", "all", rep("value = 0.0627,", "value = 5e-324,")),
  "a_1e-300": ("a = 1e-300 (issue: float C with inff; sweep LinAlgError)", r"plant\.a: 1e-300 is below float32", "all", rep("value = 0.0627,", "value = 1e-300,")),
  "m_1e308": ("m = 1e308 (issue: sweep ValueError)", r"plant\.m: 1e\+308 overflows float32", "all", rep("value = 0.5392,", "value = 1e308,")),
  "q_1_1e308": ("q_1 = 1e308 (issue: float C with inff, check up to date)", r"controller\.state_feedback\.q_1: 1e\+308 overflows float32", "all",
                rep("q_1      = { value = 400.0,", "q_1      = { value = 1e308,")),
  "gain_1e-45": ("a gain that float32 flushes to 0 (issue: printed as 0.0e+00f)", r"controller\.output_feedback\.q_3: 1e-45 is below float32", "all",
                 rep("q_3      = { value = 5.0,", "q_3      = { value = 1e-45,")),
  "K_unit_furlongs": ("[lq].K with unit furlongs (issue: accepted)", r"lq\.K: unit is 'furlongs' but enuvo-gen expects", "all", rep(KU, 'unit = "furlongs"')),
  "K_unknown_field": ("[lq].K with an unknown field (issue: accepted)", r"lq\.K: unknown field\(s\) 'colour'", "all", rep(KU, KU + ', colour = "red"')),
  "K_nan": ("a NaN gain in K", r"lq\.K\[1\]: is NaN", "all", rep("[19.0876, 0.1732,", "[19.0876, nan,")),
  "K_1e39": ("a K entry beyond float32", r"lq\.K\[0\]: 1e\+39 overflows float32", "all", rep("[19.0876,", "[1e39,")),
  "K_huge_array": ("K as an array of 10 000 numbers", r"lq\.K: must be a list of 4 numbers .*got an array of 10000 item\(s\)", "all",
                   rep("[19.0876, 0.1732, 2.25220, 0.1991]", "[" + ", ".join(["1.0"]*10000) + "]")),
  "K_table_no_value": ("K as a table without value", r"lq\.K: table has no 'value'", "all", rep("K = { value = [19.0876, 0.1732, 2.25220, 0.1991],", "K = {")),
  "key_with_newline": ("a key whose name holds a newline (the message must stay one line)", r"plant\.m\\nx: unknown key", "all",
                       rep(M, M + '\n"m\\nx" = 1.0')),
  "long_unknown_key": ("a 10 000-character key name", r"plant\.x{50}.*\.\.\.: unknown key", "all", rep(M, M + "\n" + "x"*10000 + " = 1.0")),
  "string_value": ("a number written as text", r"plant\.J_p: not a number: '2\.16e-3'", "all", rep("value = 2.16e-3,", 'value = "2.16e-3",')),
  "bool_value": ("a boolean", r"plant\.i: not a number: true", "all", rep("value = 30.0,", "value = true,")),
  "array_value": ("an array where a number belongs", r"plant\.l: not a number: an array of 2 item\(s\)", "all", rep("value = 0.1073,", "value = [0.1, 0.2],")),
  "datetime_value": ("a TOML date", r"plant\.r_t: not a number: a date/time", "all", rep("value = 0.02485,", "value = 2026-12-14,")),
  "plant_not_a_table": ("plant = 5", r"plant: must be a table, not the integer 5", "all",
                        "plant = 5\n" + P[P.index("[controller.state_feedback]"):]),
  "gain_set_not_a_table": ("controller.state_feedback = 5", r"controller\.state_feedback: must be a table", "all",
                           P[:P.index("[controller.state_feedback]")] + "[controller]\nstate_feedback = 5\n" + P[P.index("[controller.output_feedback]"):].replace("[controller.output_feedback]", "[controller.output_feedback]", 1)),
  "unit_not_text": ("a unit that is a number", r"plant\.M: unit is the integer 5 but enuvo-gen expects 'kg'", "all", rep('value = 0.071,    unit = "kg"', 'value = 0.071,    unit = 5')),
  "source_not_text": ("a source that is a table", r"plant\.M: source must be text, not a table", "all",
                      rep('source = "Section 6: mass of the cart (wheel)"', 'source = { a = 1 }')),
  "negative_gamma": ("a negative gain", r"controller\.output_feedback\.gamma: must be positive", "all", rep(G, G.replace("value = 1.0", "value = -1.0"))),
  "rate_100000": ("[hardware] rate = 100000, the former top of its range (issue 31: design --mode lqg ran 547 s, then failed naming no file or key)",
                  r"hardware\.rate: must be in \[10, 2000\] Hz, got 100000\.0", "all",
                  rep('rate           = { value = 1000.0,', 'rate           = { value = 100000.0,')),
  "not_utf8": ("bytes that are not UTF-8", r"not UTF-8 text \(byte \d+\)", "all", None),
  "degenerate_mass_matrix": ("a point body on the axle with no inertias: singular mass matrix", r"plant: mass matrix is not positive definite", "all",
                             rep("value = 0.1073,", "value = 1e-9,", rep("value = 1.30e-7,", "value = 1e-20,", rep("value = 8.632e-5,", "value = 1e-20,", rep("value = 2.16e-3,", "value = 1e-20,"))))),
  "plant_all_1e30": ("every plant value 1e30: the mass matrix overflows float32", r"plant: derived mass matrix M\(0\)\[0\]\[0\]: 5.0*1e\+90 overflows float32", "all", plant_all("1e30")),
  "plant_all_1e-20": ("every plant value 1e-20: the linearisation flushes to 0 in float32", r"plant: derived .* is below float32's smallest normal", "all", plant_all("1e-20")),
  "plant_all_1e-12": ("every plant value 1e-12: fine in double, the float C would lose the gravity term", r"plant: the float build loses derived linearisation A\[1\]\[0\]", "generate check export-c", plant_all("1e-12")),
}
for f in out.glob("*.toml"):
    if f.name == "cli_probes.toml":
        continue
    f.unlink()
for name, (why, expect, commands, text) in probes.items():
    stage = "derived" if name in ("degenerate_mass_matrix", "plant_all_1e30", "plant_all_1e-20", "plant_all_1e-12") else "file"
    head = f"# probe: {why}\n# expect: {expect}\n# commands: {commands}\n# stage: {stage}\n"
    path = out / f"{name}.toml"
    if text is None:
        path.write_bytes(head.encode() + b"[plant]\nm = 1.0 # \xff\xfe broken\n")
    else:
        path.write_text(head + text)
print(len(probes))
