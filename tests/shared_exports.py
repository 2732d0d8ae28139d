"""Exports that several test modules read, each built once per test run (``conftest.shared_once``: once across
xdist workers and modules). They are shared: copy one before writing into it."""
from conftest import shared_once
from hardware_files import ideal_robot

from enuvo_gen.export.pipeline import export_c


def paper_gains_export(tmp_path_factory, precision, mode):
    """``export-c --precision P --mode M --gains file --allow-unstable``: the paper's gains (the backstepping
    modes fall, lq_est does not settle, so the gate is overridden)."""
    return shared_once(tmp_path_factory, f"paper-gains-{precision}-{mode}",
                       lambda folder: export_c(folder, precision=precision, mode=mode, gains="file",
                                               allow_unstable=True))


def designed_ideal_export(tmp_path_factory, precision):
    """``export-c --params ideal_robot.toml --precision P --mode lq_est``: the designed lq_est at 1 kHz for the
    robot with ideal sensors (under the declared noise the hardware gate refuses it: test_export_gate.py)."""
    def build(folder):
        robot = robot_folder(folder)
        robot.mkdir(exist_ok=True)
        export_c(folder, params_path=str(ideal_robot(robot)), precision=precision, mode="lq_est")
    return shared_once(tmp_path_factory, f"designed-ideal-{precision}", build)


#: The options of :func:`designed_ideal_2khz_export` (export_c keyword arguments besides the parameter file).
IDEAL_2KHZ = {"precision": "float", "rate": 2000.0, "saturation": 2.5, "mode": "lq_est"}


def designed_ideal_2khz_export(tmp_path_factory):
    """``export-c --params ideal_robot.toml --precision float --rate 2000 --saturation 2.5 --mode lq_est``: the
    designed lq_est at another rate than the default and another clamp than the driver's limit (test_export_c.py's
    rate and determinism tests: one design of this rate per run)."""
    def build(folder):
        robot = robot_folder(folder)
        robot.mkdir(exist_ok=True)
        export_c(folder, params_path=str(ideal_robot(robot)), **IDEAL_2KHZ)
    return shared_once(tmp_path_factory, "designed-ideal-2khz", build)


def robot_folder(export):
    """The folder holding the parameter file a shared export of a written robot was made from (its design.toml
    names that file's path in its "Reproduce with" line)."""
    return export.parent / f"{export.name}-robot"
