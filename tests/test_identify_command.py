"""`enuvo-gen identify`: bench logs of a simulated robot -> a parameter file whose intervals hold the truth.

The robot is issue 32's (J_p x1.5, viscous friction x10, torque gain x0.7, Coulomb friction 0.02 A x a, an IMU
mounted 2 deg off with biased accelerometers and gyro), its bench logs written by enuvo_gen/identify/simulate.py
(the estimators' own coverage on an independent simulation is tests/test_identify_bench.py's and
tests/test_identify_imu.py's). The wheel's inertia (J_t, J_m) and the body's m and l are fixed, as a user who
weighed and measured them would: then a, c and J_p are identified.
"""
import dataclasses
import math
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from enuvo_gen.cli import main
from enuvo_gen.identify import simulate
from enuvo_gen.identify.pipeline import identified_toml, identify_bench
from enuvo_gen.params import load_parameters

PAPER = load_parameters()
PLANT = {**PAPER.plant, "J_p": 1.5 * PAPER.plant["J_p"], "c": 10 * PAPER.plant["c"], "a": 0.7 * PAPER.plant["a"]}
TRUTH = simulate.BenchTruth(PLANT, tau_c=0.02 * PLANT["a"], mount=math.radians(2.0), acc_scale=1.01,
                            acc_bias=(0.05, -0.08), gyro_bias=math.radians(1.0))
FIXES = [f"m={PLANT['m']!r}", f"l={PLANT['l']!r}", f"J_t={PLANT['J_t']!r}", f"J_m={PLANT['J_m']!r}"]
#: The truth of each identified value (plant keys and bench quantities).
EXPECTED = {"a": PLANT["a"], "c": PLANT["c"], "J_p": PLANT["J_p"], "tau_c": TRUTH.tau_c,
            "a/J_w": PLANT["a"] / TRUTH.J_w, "kappa": PLANT["m"] * PLANT["g"] * PLANT["l"] / TRUTH.J_piv,
            "mount": TRUTH.mount, "gyro_bias": TRUTH.gyro_bias, "acc_x_bias": 0.05, "acc_z_bias": -0.08}
ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def bench_logs(tmp_path_factory):
    return simulate.write_bench_logs(tmp_path_factory.mktemp("bench"), TRUTH, seed=0)


def _interval(table, key):
    entry = table[key.replace("/", "_over_")]
    return entry["low"], entry["value"], entry["high"]


def test_identify_writes_a_parameter_file_whose_intervals_hold_the_truth(bench_logs, tmp_path, capsys):
    out = tmp_path / "robot.toml"
    argv = ["identify", *map(str, bench_logs), *[x for f in FIXES for x in ("--fix", f)], "--out", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    loaded = load_parameters(out)   # the tool's own reader: what export-c --params reads
    table = loaded.identified
    for key, truth in EXPECTED.items():
        low, value, high = _interval(table, key)
        assert low <= truth <= high, (key, low, truth, high)
    for key in ("a", "c", "J_p"):
        assert loaded.plant[key] == table[key]["value"] and table[key]["in_parameter_file"]
        assert f"\n{key} " in "\n" + printed
    assert abs(loaded.plant["J_p"] / PLANT["J_p"] - 1) < 0.03 and abs(loaded.plant["a"] / PLANT["a"] - 1) < 0.01
    assert abs(loaded.plant["c"] / PLANT["c"] - 1) < 0.05
    # unchanged: what the benches do not determine, and the fixed values
    assert {k: loaded.plant[k] for k in ("M", "r_t", "i", "g", "m", "l", "J_t", "J_m")} == \
        {k: PLANT[k] for k in ("M", "r_t", "i", "g", "m", "l", "J_t", "J_m")}
    assert loaded.gains == PAPER.gains and loaded.K == PAPER.K
    # the IMU's measured offset (about 1.7 deg) is beyond the declared 0.5 deg bound: the bound is raised to it
    assert 1.6 < loaded.hardware.tilt_bias < 1.8 and "hardware.tilt_bias" in printed
    assert "not identified" in printed and "M: no bench determines it" in printed
    assert table["fixed"] == sorted(["m", "l", "J_t", "J_m"]) and len(table["log_sha256"]) == 3
    # deterministic, and a file identify wrote is replaced
    first = out.read_bytes()
    assert main(argv) == 0 and out.read_bytes() == first


def test_without_a_fixed_scale_only_ratios_are_identified_and_nothing_is_invented(bench_logs, tmp_path, capsys):
    out = tmp_path / "robot.toml"
    assert main(["identify", *map(str, bench_logs), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    loaded = load_parameters(out)
    assert loaded.plant == PAPER.plant
    for key in ("a", "c", "J_t", "J_p"):
        assert f"  {key}: " in printed
        assert not loaded.identified.get(key, {}).get("in_parameter_file", False)
    assert "fix a (--fix a=" in printed and "fix m and l" in printed
    low, _, high = _interval(loaded.identified, "a/J_w")
    assert low <= EXPECTED["a/J_w"] <= high


def test_a_wrong_fixed_value_moves_the_identified_one_off_the_truth(bench_logs):
    """The fixed numbers matter (the test above could not pass with a wrong wheel inertia): J_m doubled gives an
    a whose interval misses the truth."""
    wrong = [f for f in FIXES if not f.startswith("J_m=")] + [f"J_m={2 * PLANT['J_m']!r}"]
    ident = identify_bench(bench_logs[:1], None, wrong)
    assert not ident.result.get("a").estimate.contains(PLANT["a"])   # with the right J_m it does: the test above


@pytest.mark.parametrize("case, message", [
    ("not a number", r"--fix 'a=1\+x': '1\+x' is not a number"),
    ("not a key", r"--fix 'tau=1': 'tau' is not a \[plant\] key; one of m, M, J_p"),
    ("out of range", r"--fix 'a=-1': a must be positive"),
    ("over-determined", r"--fix a, J_t and J_m over-determine the wheel bench's one free scale"),
    ("not a bench log", r"idle.csv:4: column experiment: no rows of a bench routine"),
    ("missing log", r"nope.csv:0: does not exist"),
    ("two wheel logs", r"column experiment: has rows of the wheel bench .*give one log per bench"),
    ("not ours", r"--out mine.toml: exists and was not written by enuvo-gen"),
    ("no out", r"--out FILE.toml is required"),
])
def test_bad_input_is_one_line_with_exit_2(bench_logs, tmp_path, monkeypatch, capsys, case, message):
    monkeypatch.chdir(tmp_path)
    wheel = str(bench_logs[0])
    idle = tmp_path / "idle.csv"
    idle.write_text("# enuvo-gen log 1\n# rate_Hz = 1000\nt_s,status,experiment\n0,0,idle\n0.001,0,idle\n")
    Path("mine.toml").write_text("[plant]\n")
    argv = {"not a number": [wheel, "--fix", "a=1+x", "--out", "r.toml"],
            "not a key": [wheel, "--fix", "tau=1", "--out", "r.toml"],
            "out of range": [wheel, "--fix", "a=-1", "--out", "r.toml"],
            "over-determined": [wheel, "--fix", "a=0.04", "--fix", "J_t=1e-4", "--fix", "J_m=1e-7", "--out", "r.toml"],
            "not a bench log": [str(idle), "--out", "r.toml"],
            "missing log": ["nope.csv", "--out", "r.toml"],
            "two wheel logs": [wheel, wheel, "--out", "r.toml"],
            "not ours": [wheel, "--out", "mine.toml"],
            "no out": [wheel]}[case]
    assert main(["identify", *argv]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith("enuvo-gen identify: error: ") and re.search(message, err), err
    assert not Path("r.toml").exists() and Path("mine.toml").read_text() == "[plant]\n"


def test_simulate_bench_writes_logs_identify_reads_and_never_a_users_file(tmp_path, capsys):
    folder = tmp_path / "bench"
    assert main(["identify", "--simulate-bench", str(folder), "--seed", "2"]) == 0
    names = sorted(p.name for p in folder.iterdir())
    assert names == sorted(simulate.BENCH_FILES.values())
    (folder / "imu.csv").write_text("my robot's log\n")
    capsys.readouterr()
    assert main(["identify", "--simulate-bench", str(folder)]) == 2
    assert "imu.csv: exists and was not written by enuvo-gen" in capsys.readouterr().err
    assert (folder / "imu.csv").read_text() == "my robot's log\n"


def test_the_simulated_bench_converges_in_the_substeps():
    """Twenty RK4 substeps per period agree with the ten the logs use, far below one encoder count."""
    quantum = 2 * math.pi / TRUTH.counts_per_rev
    for run, key in ((simulate.simulate_wheel, "phi"), (simulate.simulate_pendulum, "psi")):
        coarse, fine = run(TRUTH, 0, 10)[key], run(TRUTH, 0, 20)[key]
        assert np.max(np.abs(fine - coarse)) < 1e-4 * quantum
        assert np.ptp(coarse) > 40 * quantum
    one, two = simulate.simulate_imu(TRUTH, 4), simulate.simulate_imu(TRUTH, 4)   # the same seed, the same numbers
    assert all(np.array_equal(one[k], two[k]) for k in one)


@pytest.mark.slow
def test_the_chain_covers_the_truth_in_18_of_20_seeds(tmp_path):
    hits = dict.fromkeys(EXPECTED, 0)
    for seed in range(20):
        (tmp_path / f"s{seed}").mkdir()
        logs = simulate.write_bench_logs(tmp_path / f"s{seed}", TRUTH, seed=seed)
        result = identify_bench(logs, None, FIXES).result
        for key, truth in EXPECTED.items():
            hits[key] += result.get(key).estimate.contains(truth)
    assert all(n >= 18 for n in hits.values()), hits


@pytest.mark.slow
def test_export_c_takes_the_identified_file(tmp_path):
    """The README's walk: bench logs -> identify -> export-c --params (which designs and gates for it). The IMU
    here is mounted 0.3 deg off, inside the declared 0.5 deg bound (with the 2 deg of TRUTH the bound is raised to
    1.7 deg and the gate refuses the design: 'push theta' falls, docs/identify.md)."""
    truth = dataclasses.replace(TRUTH, mount=math.radians(0.3), acc_bias=(0.01, -0.01))
    logs = simulate.write_bench_logs(tmp_path, truth, seed=1)
    out = tmp_path / "robot.toml"
    argv = ["identify", *map(str, logs), *[x for f in FIXES for x in ("--fix", f)], "--out", str(out)]
    assert main(argv) == 0
    assert load_parameters(out).hardware.tilt_bias == PAPER.hardware.tilt_bias
    r = subprocess.run([sys.executable, "-m", "enuvo_gen", "export-c", "--params", str(out), "--out",
                        str(tmp_path / "firmware")], capture_output=True, text=True, cwd=ROOT, timeout=1200)
    assert r.returncode == 0, r.stderr
    assert tomllib.loads(out.read_text())["identified"]["J_p"]["in_parameter_file"] is True


def test_a_fixed_key_is_never_replaced_by_what_a_bench_says_of_it(bench_logs):
    ident = identify_bench(bench_logs[:1], None, {"a": PLANT["a"], "c": 5e-4})
    c = ident.result.get("c")
    assert not c.plant and "not written: c is fixed" in c.how and c.estimate.contains(PLANT["c"])
    assert "c" not in ident.result.plant_values and "J_t" in ident.result.plant_values
    text = identified_toml(ident)
    assert tomllib.loads(text)["plant"]["c"]["value"] == 5e-4


def test_certify_samples_the_intervals_identify_wrote(bench_logs, tmp_path):
    """The file identify writes is one certify reads: [identified]'s provenance and its bench quantities (no
    [plant] key) are not sampled, the identified [plant] values are drawn from their 95 % intervals, the rest
    from the default spread (it refused 'identified.tool: unknown key')."""
    from enuvo_gen.certify.sampling import spreads_of

    out = tmp_path / "robot.toml"
    assert main(["identify", *map(str, bench_logs), *[x for f in FIXES for x in ("--fix", f)], "--out", str(out)]) == 0
    loaded = load_parameters(out)
    names = list(loaded.plant)
    spreads = {s.name: s for s in spreads_of(names, loaded.plant, loaded.path, loaded.spread, loaded.identified, {})}
    for key in ("a", "c", "J_p"):
        entry = loaded.identified[key]
        assert spreads[key].source == "[identified]"
        assert spreads[key].low * loaded.plant[key] == pytest.approx(entry["low"])
        assert spreads[key].high * loaded.plant[key] == pytest.approx(entry["high"])
    assert spreads["m"].source != "[identified]" and "tau_c" not in spreads
