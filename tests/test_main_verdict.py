"""Issue 16: every mode's exported example (main.c) prints the one-line verdict of enuvo_verdict.h, and the line
is the verdict design/verdict.py gives the example's own CSV (balanced / fell at t / not settled)."""
import dataclasses
import re
import shutil
import subprocess

import numpy as np
import pytest

from shared_exports import designed_ideal_export, paper_gains_export
from enuvo_gen.conventions import packaged_conventions
from enuvo_gen.design.verdict import settled, window_stats
from enuvo_gen.design.verdict import DURATION_S

pytestmark = pytest.mark.needs_cc

#: The line's start per exit status (verdict.h.jinja).
_LINES = {0: r"enuvo_example: balanced \(over the last window .*\)", 2: r"enuvo_example: fell at t = (\d+\.\d{3}) s",
          3: r"enuvo_example: not settled \(.*\)"}


def _example(folder, tmp_path):
    """Build the export's example with the host cc (main.c, the controller, the plant) and run it."""
    build = tmp_path / "build"
    shutil.copytree(folder, build)
    sources = ["main.c", "enuvo_controller.c", "enuvo_model.c"]
    subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-o", "example", *sources,
                    "-lm"], cwd=build, check=True, capture_output=True)
    return subprocess.run([str(build / "example")], cwd=build, capture_output=True, text=True)


def _csv_verdict(stdout, rate=1000.0):
    """design.verdict.settled of the example's CSV (a run shorter than the 10 s fell), and the last row's t."""
    rows = np.array([[float(v) for v in line.split(",")] for line in stdout.strip().splitlines()[1:]])
    fell = len(rows) < int(round(DURATION_S * rate))
    stats = window_stats(rows[:, 0], rows[:, 1], rows[:, 3], rows[:, 4], DURATION_S, fell)
    if not fell:               # the rows are the period starts: the run itself lasted the whole DURATION_S
        stats = dataclasses.replace(stats, t_end=DURATION_S)
    return settled(stats), float(rows[-1, 0])


def _check(run):
    line = run.stderr.strip().splitlines()[-1]
    assert run.returncode in _LINES, run.stderr
    match = re.fullmatch(_LINES[run.returncode], line)
    assert match, line
    verdict, t_last = _csv_verdict(run.stdout)
    expected = {"balanced": 0, "fell": 2}.get(verdict, 3)
    assert run.returncode == expected, (verdict, line)
    if run.returncode == 2:
        assert float(match.group(1)) == pytest.approx(t_last, abs=5e-4)     # the last sample before the fall
    return verdict


@pytest.mark.slow
@pytest.mark.parametrize("mode", packaged_conventions().mode_enum)
def test_paper_mode_example_prints_its_verdict_line(tmp_path_factory, tmp_path, mode):
    """The paper's gains (--gains file --allow-unstable): the backstepping modes fall (the line gives the time),
    lq_est does not settle in 10 s at 1 kHz; each line is the CSV's own verdict."""
    folder = paper_gains_export(tmp_path_factory, "double", mode)        # shared with test_export_c.py
    assert (folder / "enuvo_verdict.h").is_file()
    assert "enuvo_verdict.h" in (folder / "README.md").read_text()    # listed among the files
    _check(_example(folder, tmp_path))


@pytest.mark.slow
def test_designed_lq_est_example_prints_balanced(tmp_path_factory, tmp_path):
    """The designed lq_est for ideal sensors (the export's gate proved it): "balanced", exit 0."""
    folder = designed_ideal_export(tmp_path_factory, "double")          # shared with test_export_c.py
    assert _check(_example(folder, tmp_path)) == "balanced"
