"""enuvo-gen certify (issue 29): the sampling, the bound, the runs of the exported C, the report, the options.

The runs use 20 s conditions (``--duration 20``: the base robot balances within it) and a few samples, so the
slow tests take seconds, not the 10-minute gate's hours.
"""
import json
import math
from dataclasses import replace

import numpy as np
import pytest

from enuvo_gen.certify import sampling
from enuvo_gen.certify.command import CertifyRequest, certify, config_from_gated, prepare, rerun_command
from enuvo_gen.certify.runner import Program, RunConfig, run_sample
from enuvo_gen.certify.sampling import ParameterSpread, SamplingPlan, draw, parse_spread_option, spreads_of
from enuvo_gen.certify.stats import clopper_pearson, influence, summarise
from enuvo_gen.cli import CERTIFY_DURATION_S, CERTIFY_SAMPLES, CERTIFY_WORKERS, main
from enuvo_gen.errors import ParameterError, UsageError
from enuvo_gen.params import default_parameter_file, load_parameters
from enuvo_gen.io.quoting import shell_word

NAMES = ("m", "M", "J_p", "J_t", "J_m", "l", "r_t", "c", "i", "a", "g")
SHORT_S = 20.0


# --- the bound ----------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [1, 10, 200, 10_000])
def test_clopper_pearson_all_held_is_alpha_half_to_the_one_over_n(n):
    """k = n: the two-sided 95 % interval's lower end solves p^n = alpha/2, so it is 0.025^(1/n); k = 0 mirrors it."""
    low, high = clopper_pearson(n, n)
    assert high == 1.0 and low == pytest.approx(0.025 ** (1.0 / n), rel=1e-12)
    low0, high0 = clopper_pearson(0, n)
    assert low0 == 0.0 and high0 == pytest.approx(1.0 - 0.025 ** (1.0 / n), rel=1e-12)


def test_clopper_pearson_against_published_values():
    """Tabulated exact intervals: 5 of 10 -> [0.1871, 0.8129]; 0.9817 for 200 of 200 (the issue's n)."""
    low, high = clopper_pearson(5, 10)
    assert (round(low, 4), round(high, 4)) == (0.1871, 0.8129)
    assert round(clopper_pearson(200, 200)[0], 4) == 0.9817
    with pytest.raises(ValueError):
        clopper_pearson(3, 2)


# --- the sampling -------------------------------------------------------------------------------------------------

def _plan(seed=7, spreads=None, n_conditions=13):
    if spreads is None:
        params = load_parameters()
        spreads = spreads_of(NAMES, params.plant, params.path, None, None, {})
    return SamplingPlan(seed, spreads, n_conditions)


def test_a_sample_is_the_seed_sequences_spawned_child_whoever_draws_it():
    """Sample k uses SeedSequence(seed).spawn(...)[k]'s generator: the same robot alone, in any batch, in any order."""
    plan = _plan()
    children = np.random.SeedSequence(plan.seed).spawn(6)
    for k in (0, 3, 5):
        rng = np.random.default_rng(children[k])
        expected = [rng.uniform(s.low, s.high) if s.varied else 1.0 for s in plan.spreads]
        assert draw(plan, k).factors == tuple(expected)
    assert [draw(plan, k) for k in (5, 0, 3)] == [draw(plan, k) for k in (5, 0, 3)]
    assert draw(plan, 1) != draw(plan, 2) and draw(plan, 1) != draw(replace(plan, seed=8), 1)


def test_the_default_spread_is_uniform_ten_percent_but_g_and_i():
    plan = _plan()
    factors = np.array([draw(plan, k).factors for k in range(400)])
    for j, s in enumerate(plan.spreads):
        if s.name in sampling.FIXED:
            assert s.distribution == "fixed" and np.all(factors[:, j] == 1.0)
        else:
            assert (s.distribution, s.low, s.high) == ("uniform", 0.9, 1.1)
            assert 0.9 <= factors[:, j].min() < 0.91 and 1.09 < factors[:, j].max() <= 1.1
    d = draw(plan, 0)
    assert len(d.seeds) == len(d.bias) == 13 and all(0 <= b <= 1 for b in d.bias)
    assert all(0 <= s < 2 ** 32 for s in d.seeds)


def test_spread_precedence_option_identified_declared_fixed_default():
    nominal = dict(load_parameters().plant)
    spreads = {s.name: s for s in spreads_of(
        NAMES, nominal, "robot.toml", {"distribution": "normal", "default": 0.05, "l": 0.1},
        {"m": {"low": nominal["m"] * 0.98, "high": nominal["m"] * 1.02}, "a": {"low": 0.0627, "high": 0.0627}},
        {"J_p": 0.2, "c": 0.0})}
    assert (spreads["m"].distribution, spreads["m"].source) == ("uniform", "[identified]")
    assert spreads["m"].low == pytest.approx(0.98) and spreads["m"].high == pytest.approx(1.02)
    assert spreads["a"].distribution == "fixed"                   # an interval of one value
    assert (spreads["J_p"].distribution, spreads["J_p"].sd, spreads["J_p"].source) == ("normal", 0.2, "--spread")
    assert spreads["c"].distribution == "fixed"                   # --spread c=0
    assert (spreads["l"].distribution, spreads["l"].sd, spreads["l"].source) == ("normal", 0.1, "[spread]")
    assert (spreads["M"].sd, spreads["M"].source) == (0.05, "[spread] default")
    assert spreads["g"].distribution == spreads["i"].distribution == "fixed"
    with pytest.raises(UsageError, match="a normal spread is at most 0.25"):
        spreads_of(NAMES, nominal, "robot.toml", {"distribution": "normal"}, None, {"m": 0.3})


def test_normal_factors_are_cut_at_three_sd():
    s = ParameterSpread("m", "normal", 0.4, 1.6, 0.2, "test")
    plan = SamplingPlan(3, (s,), 1)
    f = np.array([draw(plan, k).factors[0] for k in range(2000)])
    assert np.all(np.abs(f - 1.0) <= 3 * 0.2) and 0.17 < f.std() < 0.21


def test_a_params_file_declares_its_spread(tmp_path):
    path = tmp_path / "robot.toml"
    path.write_text(default_parameter_file().read_text() + "\n[spread]\ndistribution = \"uniform\"\ndefault = 0.2\n"
                    "l = 0.05\n\n[identified]\nm = { low = 0.53, high = 0.55, unit = \"kg\" }\n")
    params = load_parameters(path)
    spreads = {s.name: s for s in spreads_of(NAMES, params.plant, params.path, params.spread, params.identified, {})}
    assert spreads["m"].low == pytest.approx(0.53 / 0.5392) and spreads["l"].high == pytest.approx(1.05)
    assert spreads["J_t"].high == pytest.approx(1.2)
    bad = tmp_path / "bad.toml"
    for text, match in (("[spread]\nl = 0.9\n", r"spread\.l: 0\.9 is outside"),
                        ("[spread]\nwheel = 0.1\n", r"spread\.wheel: unknown key"),
                        ("[spread]\ndistribution = \"cauchy\"\n", r"spread\.distribution"),
                        ("[identified]\nm = { low = 0.6, high = 0.5 }\n", r"identified\.m: the interval"),
                        ("[identified]\nm = 0.5\n", r"identified\.m: must be a table")):
        bad.write_text(default_parameter_file().read_text() + "\n" + text)
        p = load_parameters(bad)
        with pytest.raises(ParameterError, match=match):
            spreads_of(NAMES, p.plant, p.path, p.spread, p.identified, {})


@pytest.mark.parametrize("text, match", [("m", "expected NAME=REL"), ("wheel=0.1", "not a plant parameter"),
                                         ("m=big", "not a number"), ("m=0.7", r"REL must be in \[0, 0.5\]"),
                                         ("m=nan", r"REL must be in")])
def test_bad_spread_options(text, match):
    with pytest.raises(UsageError, match=match):
        parse_spread_option(text, NAMES)
    assert parse_spread_option("default=0.2", NAMES) == ("default", 0.2)


# --- the influence ------------------------------------------------------------------------------------------------

class _Row:
    def __init__(self, ok):
        self.passed, self.converged, self.verdict, self.max_theta_deg, self.name = ok, True, "x", 0.0, "c"


class _Result:
    def __init__(self, index, factors, ok):
        self.index, self.factors, self.rows = index, factors, (_Row(ok),)

    @property
    def held(self):
        return all(r.passed for r in self.rows)


def test_influence_finds_the_parameter_that_separates_failures():
    rng = np.random.default_rng(0)
    results = []
    for k in range(200):
        f = tuple(rng.uniform(0.8, 1.2, size=3))
        results.append(_Result(k, f, f[1] < 1.1))                 # fails at large values of the second
    ranked = influence(results, ("a", "b", "c"), (True, True, True))
    assert ranked[0].name == "b" and ranked[0].score == pytest.approx(1.0) and ranked[0].side == "larger"
    assert all(i.score < 0.3 for i in ranked[1:])
    s = summarise(results, ("a", "b", "c"), (True, True, True), ("c",))
    assert s.held == sum(r.held for r in results) and s.worst and all(not results[k].held for k in s.worst)
    assert influence([_Result(0, (1.0,), True)], ("a",), (True,)) == ()


# --- the options --------------------------------------------------------------------------------------------------

def test_cli_ranges_are_the_commands():
    from enuvo_gen.certify import command

    assert (CERTIFY_SAMPLES, CERTIFY_WORKERS, CERTIFY_DURATION_S) == (command.SAMPLES, command.WORKERS,
                                                                      command.DURATION_RANGE_S)


@pytest.mark.parametrize("argv, match", [
    (["--samples", "0"], "--samples: must be a whole number from 1 to 100000"),
    (["--samples", "1e9"], "--samples: not a whole number"),
    (["--workers", "0"], "--workers: must be a whole number from 1 to 1024"),
    (["--duration", "0.5"], "--duration: must be a number in"),
    (["--only", "-1"], "--only: must be a whole number"),
    (["--spread", "m=3"], "--spread 'm=3': REL must be in [0, 0.5]"),
    (["--spread", "zz=0.1"], "is not a plant parameter"),
    (["--scheduler", "localhost"], "expected a dask scheduler's address"),
])
def test_bad_options_give_one_line_and_exit_2(argv, match, capsys, tmp_path):
    assert main(["certify", "--out", str(tmp_path / "r"), *argv]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and match in err and "Traceback" not in err
    assert not (tmp_path / "r").exists()


def test_an_out_that_is_not_a_report_is_refused_before_any_run(capsys, tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("mine")
    (tmp_path / "file").write_text("x")
    for out, match in ((tmp_path / "mine", "is a non-empty folder that is not an enuvo-gen certify report"),
                       (tmp_path / "file", "exists and is not a folder")):
        assert main(["certify", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and match in err
    assert (tmp_path / "mine" / "notes.txt").read_text() == "mine"


def test_rerun_command_names_everything_that_draws_the_sample():
    r = CertifyRequest(params_path="my robot.toml", spread=("m=0.2",), seed=5, duration=20.0, samples=300)
    assert rerun_command(r, 17) == (f"enuvo-gen certify --params {shell_word('my robot.toml')} --spread m=0.2 --seed 5 "
                                    f"--duration 20.0 --only 17")
    assert rerun_command(CertifyRequest(), 3) == "enuvo-gen certify --seed 1 --only 3"


# --- runs of the exported C (slow) --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def prepared():
    return prepare(CertifyRequest(duration=SHORT_S, samples=4))


@pytest.mark.slow
@pytest.mark.needs_cc
def test_one_and_two_workers_give_the_same_results_and_report(prepared, tmp_path):
    """In-process (1 worker) and a dask LocalCluster of 2 workers: the same samples, rows and report bytes."""
    config, _ = prepared
    request = CertifyRequest(duration=SHORT_S, samples=4, out=str(tmp_path / "one"), workers=1)
    one = certify(request, config=config)
    two = certify(replace(request, workers=2, out=str(tmp_path / "two")), config=config)
    assert [(r.index, r.factors, r.rows) for r in one[1]] == [(r.index, r.factors, r.rows) for r in two[1]]
    assert one[0] == two[0] and one[0].held == 4                  # the nominal spread holds 20 s conditions
    for name in ("certify.json", "certify.md", "certify.png"):
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes()
    doc = json.loads((tmp_path / "one" / "certify.json").read_text())
    assert doc["held"] == 4 and doc["lower_bound_95"] == pytest.approx(0.025 ** 0.25)
    assert len(doc["results"]) == 4 and len(doc["conditions"]) == 13
    assert json.loads((tmp_path / "one" / "enuvo_certify.json").read_text())["files"] == [
        "certify.json", "certify.md", "certify.png"]


def _broken(gated, request, scale):
    """The export's files with the law's output gains scaled by ``scale`` (a controller that cannot hold)."""
    from enuvo_gen.export.pipeline import export_context

    plan = gated.designed.plan
    law = plan.law.law
    bad_law = replace(law, Cc=tuple(v * scale for v in law.Cc), Dc=tuple(v * scale for v in law.Dc))
    designed = replace(gated.designed, plan=replace(plan, law=replace(plan.law, law=bad_law)))
    _, parts = gated.mode.parts(export_context(gated.config), gated.config, designed)
    return config_from_gated(replace(gated, files={**gated.files, **parts}), request)


@pytest.mark.slow
@pytest.mark.needs_cc
def test_a_broken_controller_holds_few_robots_and_only_reproduces_a_sample(prepared):
    """Output gains at 0.3x: most robots fall; the worst sample rerun alone (--only) gives the same rows."""
    _, gated = prepared
    request = CertifyRequest(duration=SHORT_S, samples=6, out=None)
    config = _broken(gated, request, 0.3)
    summary, results, _, _, _ = certify(request, config=config)
    assert summary.fraction <= 1 / 6 and summary.lower < 0.2 and summary.worst
    k = summary.worst[0]
    alone = certify(replace(request, only=k), config=config)[1]
    assert [(r.index, r.rows) for r in alone] == [(k, results[k].rows)]
    assert any(row.verdict == "fell" for row in results[k].rows)


@pytest.mark.slow
@pytest.mark.needs_cc
def test_only_on_the_command_line_prints_the_samples_verdicts(capsys):
    assert main(["certify", "--duration", "20", "--only", "2", "--seed", "1"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("sample 2: held every condition") and out.count("held ") >= 13


@pytest.mark.slow
@pytest.mark.needs_cc
def test_ctrl_c_cancels_the_run_stops_the_local_cluster_and_writes_nothing(tmp_path):
    """Ctrl-C in a terminal (SIGINT to the whole process group) after the first batch: exit by SIGINT (a shell's
    130), the one interrupt line last, no report folder, and no process of the run left (workers, examples)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "report"
    proc = subprocess.Popen([sys.executable, "-m", "enuvo_gen", "certify", "--workers", "2", "--samples", "64",
                             "--duration", "20", "--out", str(out)], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        line = proc.stderr.readline()
        while line and not line.startswith("certify: "):
            line = proc.stderr.readline()
        assert line.startswith("certify: "), "no progress line"
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == -signal.SIGINT, err[-2000:]
    assert err.strip().splitlines()[-1] == "enuvo-gen certify: interrupted (Ctrl-C); no output is left half-written"
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == []
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.2)
    else:
        raise AssertionError("processes of the interrupted run are still alive")


@pytest.mark.slow
@pytest.mark.needs_cc
def test_a_users_scheduler_gives_the_same_results(prepared):
    """--scheduler ADDRESS: the same samples on a cluster the user started (here a LocalCluster of 2 workers,
    reached by its address only); an address nobody answers is one UsageError line."""
    from dask.distributed import LocalCluster

    from enuvo_gen.certify import cluster as cluster_module

    config, _ = prepared
    request = CertifyRequest(duration=SHORT_S, samples=3, out=None, workers=1)
    alone = certify(request, config=config)[1]
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as users:
        remote = certify(replace(request, scheduler=users.scheduler_address), config=config)[1]
    assert [(r.index, r.rows) for r in remote] == [(r.index, r.rows) for r in alone]
    old = cluster_module.CONNECT_TIMEOUT_S
    cluster_module.CONNECT_TIMEOUT_S = 1
    try:
        with pytest.raises(UsageError, match=r"--scheduler tcp://127.0.0.1:9: cannot reach the scheduler"):
            certify(replace(request, scheduler="tcp://127.0.0.1:9"), config=config)
    finally:
        cluster_module.CONNECT_TIMEOUT_S = old
