"""SIGKILL generate and export-c at their write and swap points: the folder holds the old or the new content,
never missing, and the next normal run leaves no debris (fault injection through enuvo_gen.io.atomic.fault_hook).

export-c is killed at every point, with renameat2 and with the two-rename fallback. generate shares the
writer, so it is killed at every swap and removal point and at a few of its 20-odd file writes (first, a
CasADi file, the manifest: the rest are the same code path), in both modes.
"""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from enuvo_gen.io import atomic

#: Every test here compiles C (the generated or exported controller) with the host compiler.
pytestmark = pytest.mark.needs_cc

DRIVER = Path(__file__).with_name("kill_driver.py")
SWAP_POINTS = ["staged", "exchanged", "renamed old", "swapped", "removed"]


GENERATE_POINTS = ["wrote c/enuvo_controller.c", "wrote casadi/plant_ode.casadi", "wrote manifest.json",
                   *SWAP_POINTS]
JOBS = {
    "generate": {"new": ["generate"], "old": None,
                 "modes": {"exchange": GENERATE_POINTS, "two renames": GENERATE_POINTS}},
    "export-c": {"new": ["export-c"], "old": ["export-c", "--precision", "double", "--mode", "lq_est", "--allow-unstable"],
                 "modes": {"exchange": "all", "two renames": "all"}},
}


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """One driver process for all jobs (the derivation behind generate is done once)."""
    tmp = tmp_path_factory.mktemp("kill")
    jobs = JOBS
    if not atomic.exchange_supported():
        jobs = {k: dict(v, modes={m: p for m, p in v["modes"].items() if m != "exchange"}) for k, v in JOBS.items()}
    spec = tmp / "spec.json"
    spec.write_text(json.dumps({"root": str(tmp / "jobs"), "jobs": jobs}))
    result = tmp / "result.json"
    done = subprocess.run([sys.executable, str(DRIVER), str(spec), str(result)], capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(result.read_text())


def _assert_safe(results, mode):
    assert results["exchange"] == (mode == "exchange")
    cases = results["cases"]
    assert {c["point"] for c in cases} >= ({"staged", "swapped"} | ({"exchanged"} if mode == "exchange"
                                                                     else {"renamed old"}))
    assert any(c["point"].startswith("removed ") for c in cases)
    for c in cases:
        where = f"{mode}: killed at {c['point']!r}"
        assert c["killed"], where
        # Old or new, never missing. Between the two renames of the fallback the folder is missing for an
        # instant; the kill there is repaired by the next run (checked below), and it is the only such point.
        allowed = {"old", "new"} | ({"missing"} if c["point"] == "renamed old" else set())
        assert c["after_kill"] in allowed, where
        if c["point"].startswith(("wrote", "staged")):
            assert c["after_kill"] == "old", where
        if c["point"].startswith(("exchanged", "swapped", "removed")):
            assert c["after_kill"] == "new", where
        assert c["rerun_rc"] == 0 and c["after_rerun"] == "new", where
        assert c["left_after_rerun"] == ["out"], where   # no staging, no old folder
        assert c["mode_after_rerun"] == "0o750", where


@pytest.mark.slow
@pytest.mark.parametrize("job, mode", [(j, m) for j in JOBS for m in JOBS[j]["modes"]])
def test_kill_at_every_point(killed, job, mode):
    if mode not in killed[job]:
        pytest.skip("renameat2 is not available here")
    r = killed[job][mode]
    if JOBS[job]["modes"][mode] == "all":
        assert len(r["cases"]) == len(r["points"]) > 15
    else:
        assert {c["point"] for c in r["cases"]} >= {"wrote c/enuvo_controller.c", "wrote manifest.json"}
    _assert_safe(r, mode)
