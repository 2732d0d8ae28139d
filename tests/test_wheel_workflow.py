"""The README's "Your own robot" workflow, run by a wheel installed into a fresh venv, outside the checkout.

The wheel is built from a copy of this checkout (``pip wheel --no-deps``), installed with ``--no-deps --no-index``
into a new venv that sees the already-installed dependencies through a ``.pth`` line naming this environment's
site-packages (no network; ``.pth`` files of that folder, such as the editable install's finder, are not
processed). The venv is made without pip and this environment's pip installs into it (``pip --python``), which
compiles the package's bytecode as any wheel install does. Every command runs from a temporary folder with the
checkout off sys.path.

The robot workflow runs with an empty cache of its own (the cold path: derivation, design, compiled simulator,
all from the installed wheel); the defaults run shares the test run's cache, so the paper's default export the
other tests design is designed once per run.
"""
import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from conftest import shared_once

ROOT = Path(__file__).resolve().parent.parent
#: How many files a generation writes (those of the committed generated/).
GENERATED_FILES = sum(p.is_file() for p in (ROOT / "generated").rglob("*"))
# ~30 s: builds a wheel and a venv; runs in CI (the whole suite does); make run compiles the export.
pytestmark = [pytest.mark.slow, pytest.mark.needs_cc]


def _run(cmd, cwd, env, check=True, **kwargs):
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, **kwargs)
    if check and proc.returncode != 0:
        raise AssertionError(f"{cmd} exited {proc.returncode}\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}")
    return proc


@pytest.fixture(scope="session")
def installed(tmp_path_factory):
    """(bin folder of the fresh venv, environment for its commands, an empty cache folder of its own): built once
    per run and shared by the xdist workers (conftest.shared_once), so the three tests here can run at the same
    time. The environment's XDG_CACHE_HOME is the test run's (conftest._private_user_cache)."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    base = shared_once(tmp_path_factory, "wheel", lambda folder: _install(folder, env))
    return base / "venv" / "bin", env, base / "xdg-cache"


def _install(base, env):
    """Build the wheel of this checkout and install it into a new venv in ``base``."""
    base.mkdir()
    env = {**env, "XDG_CACHE_HOME": str(base / "xdg-cache")}
    wheels = base / "dist"
    # from a copy of the checkout without build products: setuptools' build/ keeps what earlier builds put
    # there (a stale top-level derive/ once), and a fresh clone has none
    source = base / "source"
    shutil.copytree(ROOT, source, symlinks=True, ignore=shutil.ignore_patterns(
        ".git", ".venv", "build", "dist", "out", "*.egg-info", "__pycache__", ".pytest_cache", ".mypy_cache",
        ".hypothesis"))
    # build isolation kept: the build gets the build-system table's setuptools, whatever this venv holds (a fresh
    # one, as CI's, has no `wheel` for setuptools' bdist_wheel)
    _run([sys.executable, "-m", "pip", "wheel", str(source), "--no-deps", "-q", "-w", str(wheels)], cwd=base, env=env)
    (wheel,) = wheels.glob("enuvo_gen-*.whl")
    venv = base / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=base, env=env)
    py = venv / "bin" / "python"
    site = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                     cwd=base, env=env).stdout.strip())
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps", "--no-index", str(wheel)],
         cwd=base, env=env)
    (base / "xdg-cache").mkdir(exist_ok=True)   # pip keeps its own cache there too
    # after the install, so that pip never sees (or touches) this environment's packages
    (site / "project-dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")


def test_installed_package_comes_from_the_venv(installed, tmp_path):
    bindir, env, _ = installed
    out = _run([str(bindir / "python"), "-c",
                "import sys, importlib.util, enuvo_gen, enuvo_gen.derive as derive; print(enuvo_gen.__file__); "
                "print(derive.__file__); "
                "print(any(p and __import__('os').path.samefile(p, sys.argv[1]) for p in sys.path "
                "if __import__('os').path.isdir(p))); print(importlib.util.find_spec('derive'))",
                str(ROOT)], cwd=tmp_path, env=env).stdout.split()
    venv_site = str(bindir.parent)
    assert out[0].startswith(venv_site) and out[1].startswith(venv_site), out
    assert out[2] == "False"   # the checkout is not on sys.path
    assert out[3] == "None"    # the wheel installs no top-level `derive` (it is enuvo_gen.derive)


def test_your_own_robot_workflow(installed, tmp_path):
    """README "Your own robot", step by step, in a folder outside the checkout, with an empty cache."""
    bindir, own_cache, env = installed[0], installed[2], dict(installed[1])
    env["XDG_CACHE_HOME"] = str(own_cache)
    tool = str(bindir / "enuvo-gen")
    work = tmp_path / "robot"
    work.mkdir()

    template = _run([tool, "params", "--template"], cwd=work, env=env).stdout
    # "edit it": a heavier body (the comment-annotated template is meant to be edited in place)
    assert "m   = { value = 0.5392," in template
    (work / "robot.toml").write_text(template.replace("m   = { value = 0.5392,", "m   = { value = 0.61,"))

    gen = _run([tool, "generate", "--params", "robot.toml", "--out", "robot_gen"], cwd=work, env=env)
    assert gen.stdout.strip() == f"wrote robot_gen{os.sep} ({GENERATED_FILES} files)"
    config = json.loads((work / "robot_gen" / "controller_config.json").read_text())
    assert config["plant_parameters"][0] == 0.61

    chk = _run([tool, "check", "--params", "robot.toml", "--out", "robot_gen"], cwd=work, env=env)
    assert chk.stdout.strip() == "robot_gen: up to date"
    stale = _run([tool, "check", "--out", "robot_gen"], cwd=work, env=env, check=False)   # paper's values
    assert stale.returncode == 1 and "parameter file changed" in stale.stderr

    sim = _run([tool, "simulate", "fig5", "--model", "robot_gen", "--params", "robot.toml", "--json",
                "--duration", "2"], cwd=work, env=env)
    runs = json.loads(sim.stdout)["runs"]
    assert {r["controller"] for r in runs} == {"bs_est", "lq_est"}
    # README: the generated functions do not depend on the values, so --params with the shipped model
    # simulates the same robot (plant and gains come from the file)
    for name in sorted(p.name for p in (work / "robot_gen" / "casadi").iterdir()):
        assert (work / "robot_gen" / "casadi" / name).read_bytes() == (ROOT / "generated" / "casadi" / name).read_bytes()
    shipped = _run([tool, "simulate", "fig5", "--params", "robot.toml", "--json", "--duration", "2"], cwd=work, env=env)
    assert json.loads(shipped.stdout)["runs"] == runs

    exp = _run([tool, "export-c", "--params", "robot.toml", "--out", "firmware/"], cwd=work, env=env)
    assert exp.stdout.strip().startswith("wrote ")
    # the default export is the hardware-aware lqg law designed for this robot (docs/design.md), proved by its
    # gate on the file's plant (the example's nominal plant) with the file's [hardware]
    record = json.loads((work / "firmware" / "enuvo_export.json").read_text())
    assert record["mode"] == "lqg" and record["gate_passed"] and not record["allow_unstable"]
    assert record["hardware"]["current_limit"] == 1.0
    assert re.search(r"example_p_nominal\[11\] = \{ 0\.61,", (work / "firmware" / "main.c").read_text())
    if shutil.which("make") and shutil.which("gcc"):
        _run(["make", "-s", "run"], cwd=work / "firmware", env=env)      # exits 0 only when balanced


def test_defaults_work_outside_the_checkout(installed, tmp_path):
    """The three failures of issue 10: generate, simulate and export-c with no checkout around."""
    bindir, env, _ = installed
    tool = str(bindir / "enuvo-gen")
    gen = _run([tool, "generate", "--out", "gen"], cwd=tmp_path, env=env)
    assert gen.stdout.strip() == f"wrote gen{os.sep} ({GENERATED_FILES} files)"
    for name in ("manifest.json", "c/enuvo_model.c", "casadi/plant_ode.casadi"):
        assert (tmp_path / "gen" / name).read_bytes() == (ROOT / "generated" / name).read_bytes(), name
    _run([tool, "generate"], cwd=tmp_path, env=env)   # default --out: ./generated
    assert (tmp_path / "generated" / "manifest.json").is_file()
    assert _run([tool, "check"], cwd=tmp_path, env=env).stdout.strip() == "generated: up to date"
    sim = _run([tool, "simulate", "fig3", "--duration", "0.05", "--json"], cwd=tmp_path, env=env)
    assert json.loads(sim.stdout)["scenario"] == "fig3"
    _run([tool, "export-c", "--out", "pk"], cwd=tmp_path, env=env)
    # the default export is a designed controller for the paper's plant: same plant model as the shipped one
    assert (tmp_path / "pk" / "enuvo_model.c").read_bytes().split(b"*/", 1)[1] == \
        (ROOT / "generated" / "c_float" / "enuvo_model.c").read_bytes().split(b"*/", 1)[1]
    verbose = _run([tool, "verify", "--verbose"], cwd=tmp_path, env=env)
    assert f"cache: {env['XDG_CACHE_HOME']}{os.sep}enuvo-gen" in verbose.stderr
