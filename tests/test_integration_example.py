"""The export's integration example (issue 16): the SysTick skeleton builds for the Cortex-M4F with strict flags,
runs under qemu the closed loop of the Python twin, a fall gives FALLEN and zero current afterwards, and a
SysTick at the wrong rate gives BAD_DT."""
import math
import shutil
import subprocess

import numpy as np
import pytest

from enuvo_gen.export.integration import INTEGRATION_DURATION_S, INTEGRATION_SUBSTEPS

pytestmark = [pytest.mark.needs_cc, pytest.mark.slow]

_ARM = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wconversion", "-Wdouble-promotion",
        "-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]
_SOURCES = ["integration/app.c", "integration/board_qemu.c", "enuvo_controller.c", "enuvo_lqg.c",
            "enuvo_supervisor.c", "enuvo_model.c", "qemu/startup_mps2.c"]
_QEMU = ["qemu-system-arm", "-M", "mps2-an386", "-nographic", "-icount", "shift=0,sleep=off", "-semihosting-config",
         "enable=on,target=native", "-kernel"]


@pytest.fixture(scope="module")
def folder(request):
    """The default export (``export-c --out DIR``): the run's shared one (tests/conftest.py), so copy before writing."""
    absent = [tool for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "make") if not shutil.which(tool)]
    if absent:
        pytest.skip(f"the integration example needs {' and '.join(absent)}")
    return request.getfixturevalue("default_export")


def _run(folder, tmp_path, defines=(), edit=None):
    """Copy the export, optionally edit app.c, build the integration ELF with _ARM, run it: (rc, rows, stderr)."""
    work = tmp_path / "w"
    shutil.copytree(folder, work)
    if edit is not None:
        app = work / "integration" / "app.c"
        app.write_text(edit(app.read_text()))
    subprocess.run(["arm-none-eabi-gcc", *_ARM, *defines, "--specs=rdimon.specs", "-nostartfiles", "-T",
                    "qemu/mps2_an386.ld", "-I.", "-Iintegration", "-o", "i.elf", *_SOURCES, "-lm"], cwd=work,
                   check=True, capture_output=True)
    r = subprocess.run([*_QEMU, "i.elf"], cwd=work, capture_output=True, text=True, timeout=300)
    rows = np.array([[float(v) for v in line.split(",")] for line in r.stdout.splitlines()[1:]])
    return r.returncode, rows, r.stderr


def test_make_run_integration_balances_and_equals_the_twin(folder, tmp_path):
    """make run-integration exits 0 with the verdict line; the SysTick loop's float trajectory follows the Python
    twin's closed loop with the same plant, sensors, noise and start to 1e-3 rad (float vs double)."""
    from enuvo_gen.design.lqg import design_lqg
    from enuvo_gen.params import load_parameters
    from enuvo_gen.sim.hardware_loop import impairments
    from enuvo_gen.sim.loader import load_model
    from enuvo_gen.sim.supervised import run_supervised
    from enuvo_gen.design.supervisor import design_supervisor
    from enuvo_gen.sim.supervisor import Supervisor

    work = tmp_path / "m"
    shutil.copytree(folder, work)
    r = subprocess.run(["make", "-s", "run-integration"], cwd=work, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "enuvo_integration.elf: balanced" in r.stderr
    rows = np.loadtxt(work / "integration.csv", delimiter=",", skiprows=1)
    assert len(rows) == round(INTEGRATION_DURATION_S * 1000.0) and np.all(rows[:, 6] == 0)
    params = load_parameters()
    model, p, hw = load_model(), params.plant_vector(), params.hardware
    d = design_lqg(model, p, hw)
    twin = run_supervised(model, Supervisor(design_supervisor(model, p, d), d.law), hw.rate, hw.delay, hw.gyro, p,
                          impairments(hw), [], INTEGRATION_DURATION_S, (math.radians(5.0), 0.0, 0.0, 0.0),
                          INTEGRATION_SUBSTEPS)
    assert np.max(np.abs(rows[:, 1] - twin.x[:, 0])) <= 1e-3
    assert np.max(np.abs(rows[:, 5] - twin.u)) <= 0.05


def test_the_readme_shows_the_drive_and_the_folder_holds_its_plot(folder):
    readme = (folder / "README.md").read_text()
    assert "## Driving and stopping safely" in readme and "![drive 0.3 m/s, stop, hold](drive.png)" in readme
    assert "ENUVO_SUPERVISOR_FALLEN" in readme and "make run-integration" in readme
    assert (folder / "drive.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_fall_gives_fallen_and_zero_current_afterwards(folder, tmp_path):
    rc, rows, err = _run(folder, tmp_path, ["-DENUVO_INTEGRATION_THETA_D0=6.0"])
    assert rc != 0 and "fell at t =" in err
    status = rows[:, 6]
    k = int(np.argmax(status == 7))
    assert k > 0 and np.all(status[:k] == 0) and np.all(status[k:] == 7) and len(status) - k > 50
    assert np.all(rows[k:, 5] == 0.0)


def test_systick_at_a_wrong_rate_gives_bad_dt(folder, tmp_path):
    """A SysTick set up for 100 Hz instead of 1 kHz: every step after the first returns BAD_DT with 0 A."""
    def wrong_rate(text):
        assert "/ (uint32_t)1000u - 1u" in text
        return text.replace("/ (uint32_t)1000u - 1u", "/ (uint32_t)100u - 1u")
    rc, rows, err = _run(folder, tmp_path, edit=wrong_rate)
    assert rc != 0 and "a step did not return OK" in err
    assert np.all(rows[1:, 6] == 3) and np.all(rows[1:, 5] == 0.0)
