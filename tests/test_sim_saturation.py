"""simulate --saturation clamps the applied current, and bad values are refused with exit code 2."""
import json
import subprocess
import sys

import pytest


def _simulate(*args):
    return subprocess.run([sys.executable, "-m", "enuvo_gen", "simulate", "fig5", "--duration", "2", *args],
                          capture_output=True, text=True)


@pytest.mark.slow
def test_saturation_bounds_the_current():
    free = json.loads(_simulate("--json").stdout)
    clamped = json.loads(_simulate("--json", "--saturation", "0.5").stdout)
    lq_free = next(r for r in free["runs"] if r["controller"] == "lq_est")
    lq_clamped = next(r for r in clamped["runs"] if r["controller"] == "lq_est")
    assert lq_free["max_abs_u_A"] > 0.5            # the limit is active in this run
    assert lq_clamped["max_abs_u_A"] <= 0.5 + 1e-12


@pytest.mark.parametrize("extra,message", [
    (["--saturation", "-1"], "argument --saturation: must be a finite positive number"),
    (["--saturation", "nan"], "argument --saturation: must be a finite positive number"),
    (["--saturation", "1", "--continuous"], "--saturation applies to sampled-data runs"),
])
def test_bad_saturation(extra, message):
    r = _simulate(*extra)
    assert r.returncode == 2
    assert message in r.stderr
