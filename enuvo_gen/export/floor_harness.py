r"""The real-floor gate in compiled C: the exported lqg law's own C against the generated real-floor plant's C.

Beyond the paper (issue 27 item 4; docs/floor.md, "The floor gate in C"). ``templates/export/floor_gate.c.jinja``
is the loop of ``sim/floor_loop.py`` written once in C: the generated ``enuvo_floor.c`` (the real-floor plant and
its accelerometer, double) and ``enuvo_motor.c``'s supply window (double) simulate the robot, the complementary
filter fuses the IMU, and the export's ``enuvo_lqg.c`` in the export's precision is the law. :class:`CFloorLoop`
builds it in the gate's work folder (through the compile memo) and runs it with :meth:`FloorLoop.run
<enuvo_gen.sim.floor_loop.FloorLoop.run>`'s arguments, returning the same :class:`~enuvo_gen.sim.hardware_loop.HwRun`,
so design/floor_gate.py judges both alike. The noise is the counter-based splitmix64 of ``sim/noise.py`` (three
channels: the accelerometer's two axes and the gyro), which the Python loop takes as ``noise`` to reproduce a C
run. The program is generic: every number of a run (start, floor, IMU, supply, plant) is an argument, so one build
serves every condition; its bytes are the store's key of every run (design/floor_gate.py).
"""
import math
import shutil
import subprocess
import threading
from dataclasses import replace
from pathlib import Path
from typing import Sequence

import numpy as np

from ..io.atomic import write_checked
from ..c_names import c_name, precision_named
from ..codegen.jinja_env import render_template
from ..io.compile_memo import compile_memoised, toolchain
from ..sim.law import DiscreteLaw
from ..errors import CompileError
from ..io.resources import packaged_model_dir
from ..sim.errors import SimulationError
from ..sim.floor_loop import DP_TABLEAU, INTEGRATORS, FloorConditions, ImuModel, Supply
from ..sim.hardware_loop import HwRun
from ..sim.noise import splitmix_channels
from ..sim.plant import FALL_ANGLE
from .context import ExportContext, FloorHarness, template_namespace

__all__ = ["FLOOR_TEMPLATE", "FLOOR_FOLDER", "FLOOR_PROGRAM", "NOISE_CHANNELS", "FloorHarness", "floor_harness",
           "render_floor_harness", "CFloorLoop", "floor_arguments", "INTEGRATOR_CODES", "c_noise"]

FLOOR_TEMPLATE = "export/floor_gate.c.jinja"
#: The harness and its double plant live in a folder of their own inside the gate's work folder, so that its
#: double ``enuvo_motor.h`` never meets a float export's.
FLOOR_FOLDER = "floor_gate"
FLOOR_PROGRAM = "floor_gate_example"
#: The harness's noise channels per sample: accelerometer x, y and the gyro (splitmix64 counters 2 (3k + j)).
NOISE_CHANNELS = 3
#: One sample on the program's stdout: x (4), u, the fused tilt.
_ROW = 6
#: The plant folder's C files (the double generation: the world is simulated in double whatever the export's).
_PLANT_FILES = (c_name("file", "floor", "c"), c_name("file", "floor", "h"), c_name("file", "motor", "c"),
                c_name("file", "motor", "h"))


def floor_harness(n_p: int, rate: float) -> FloorHarness:
    """The harness's part for a plant vector of ``n_p`` entries at ``rate`` [Hz] (offsets as
    :func:`floor_arguments` lays the vector out)."""
    a_floor = 8 + n_p
    rows = [", ".join(repr(float(v)) for v in list(row) + [0.0] * (5 - len(row))) for row in DP_TABLEAU[0]]
    return FloorHarness(
        plant=c_name("function", "floor_plant_ode"), accelerometer=c_name("function", "floor_accelerometer"),
        window=c_name("function", "motor_window"), plant_h=c_name("file", "floor", "h"),
        window_h=c_name("file", "motor", "h"), n_p=n_p, a_floor=a_floor, a_imu=a_floor + 4, a_bg=a_floor + 8,
        a_sigma=a_floor + 9, a_gamma=a_floor + 12, a_drive=a_floor + 13, a_seed=a_floor + 17, n_args=a_floor + 18,
        dp_a=", ".join("{ " + r + " }" for r in rows), dp_b=", ".join(repr(float(v)) for v in DP_TABLEAU[1]),
        channels=str(NOISE_CHANNELS), two_m53=repr(2.0 ** -53), two_pi=repr(2.0 * math.pi),
        fall_angle=repr(float(FALL_ANGLE)), dt=repr(1.0 / rate))


def render_floor_harness(ctx: ExportContext, n_p: int, rate: float) -> str:
    """The C text of the harness for the export's context (its lqg part names the law)."""
    if ctx.lqg is None or ctx.lqg.law.y.theta_d is None or ctx.lqg.law.delay < 1:
        raise SimulationError("the real-floor harness runs an lqg law with a gyro and a delay of at least one sample")
    return render_template(FLOOR_TEMPLATE, template_namespace(replace(ctx, floor_harness=floor_harness(n_p, rate))))


def floor_arguments(x0: Sequence[float], duration: float, method: str, substeps: int, quantum: float,
                    p: Sequence[float], floor: FloorConditions, imu: ImuModel, drive: Sequence[float],
                    gamma: float) -> list[str]:
    """The program's command line (the template's Usage), every number as ``repr`` (read back exactly)."""
    values = [*x0, duration, float(INTEGRATOR_CODES[method]), float(substeps), quantum, *p, *floor.vector(),
              *imu.vector(), imu.gyro_bias, *imu.sigmas(), gamma, *drive, float(imu.seed)]
    return [repr(float(v)) for v in values]


#: The harness's METHOD argument of each of sim/floor_loop.py's integrators.
INTEGRATOR_CODES = {"rk4": 0, "dp5": 1}
assert set(INTEGRATOR_CODES) == set(INTEGRATORS)


class CFloorLoop:
    """The exported law's C on the real floor: :meth:`run` as FloorLoop.run, in the built harness (module doc).

    ``folder``: the gate's work folder holding the export's C (enuvo_lqg.c/h, enuvo_controller.h); ``ctx``: the
    export's context; ``p_names``: the plant parameters' names in the model's order (the gear ``i`` is the
    supply window's)."""

    #: Runs at a time (each one process; the machine has two cores).
    workers = 2

    def __init__(self, folder: Path, ctx: ExportContext, law_source: str, p_names: Sequence[str],
                 rate: float) -> None:
        self.folder = folder
        self.p_names = list(p_names)
        self.rate = rate
        sub = folder / FLOOR_FOLDER
        sub.mkdir(exist_ok=True)
        harness = render_floor_harness(ctx, len(self.p_names), rate).encode("utf-8")
        write_checked(sub / "floor_gate.c", harness)
        plant_dir = packaged_model_dir() / precision_named("double").folder
        for name in _PLANT_FILES:
            write_checked(sub / name, (plant_dir / name).read_bytes())
        cc = shutil.which("cc") or shutil.which("gcc")
        chain = None if cc is None else toolchain(cc)
        if chain is None:
            raise CompileError("no C compiler (cc or gcc) on PATH: the real-floor gate runs the exported C")
        sources = [f"{FLOOR_FOLDER}/floor_gate.c", f"{FLOOR_FOLDER}/{_PLANT_FILES[0]}",
                   f"{FLOOR_FOLDER}/{_PLANT_FILES[2]}", law_source]
        built = compile_memoised(chain, ["-std=c99", "-O2", "-I.", *sources, "-lm"], folder, [FLOOR_PROGRAM],
                                 link=True)
        if built.returncode != 0:
            raise CompileError(f"{cc} failed on the real-floor harness", built.stderr)
        self._built = built
        self._exe: Path | None = None
        self._lock = threading.Lock()

    @property
    def identity(self) -> bytes:
        """The built program's bytes: what every run depends on besides its arguments."""
        return self._built.files[FLOOR_PROGRAM]

    def _program(self) -> Path:
        # the gate's two worker threads start together: one writes the program (its temporary file is named by
        # the process id, so two writers in one process would race: FileNotFoundError on the second's swap)
        with self._lock:
            if self._exe is None:
                self._exe = self._built.write(self.folder, FLOOR_PROGRAM)
            return self._exe

    def run(self, law: DiscreteLaw, x0: Sequence[float], duration: float, floor: FloorConditions = FloorConditions(),
            imu: ImuModel = ImuModel(), supply: Supply | None = None, p_plant: Sequence[float] | None = None,
            quantum: float = 0.0, method: str = "rk4", substeps: int = 1) -> HwRun:
        """One run of the exported law (which ``law`` must be: its rate and delay are read) from ``x0`` (FloorLoop.run's
        arguments; ``p_plant`` is required: the C has no nominal plant of its own)."""
        if method not in INTEGRATOR_CODES or substeps < 1:
            raise SimulationError(f"method must be one of {', '.join(INTEGRATOR_CODES)} and substeps >= 1")
        if p_plant is None or abs(law.rate - self.rate) > 1e-9 * self.rate:
            raise SimulationError("the C floor loop needs the plant vector and the law exported at its rate")
        drive = (1.0, 1.0, 0.0, 1e12) if supply is None else (
            float(p_plant[self.p_names.index("i")]), supply.resistance, supply.k_e, supply.supply_voltage)
        tau = imu.fusion_time_constant
        dt = 1.0 / self.rate
        args = floor_arguments(x0, duration, method, substeps, quantum if quantum > 0 else 1e-12, p_plant, floor,
                               imu, drive, tau / (tau + dt))
        done = subprocess.run([str(self._program()), *args], capture_output=True, cwd=self.folder, timeout=3600)
        if done.returncode != 0:
            raise SimulationError(f"the real-floor harness failed (exit {done.returncode}): "
                                  f"{done.stderr.decode('utf-8', 'replace').strip()}")
        rows = np.frombuffer(done.stdout, dtype=np.float64).reshape(-1, _ROW)
        fell = done.stderr.decode("ascii", "replace").strip().split(",")[1] == "1"
        nsteps = int(round(duration * self.rate))
        return HwRun(t=np.arange(len(rows)) * dt, x=rows[:, :4].copy(), u=rows[:, 4].copy(),
                     xi=np.empty((0, len(law.states))), fell=fell, duration=nsteps * dt,
                     extra={"method": method, "substeps": substeps, "fused_tilt": rows[:, 5].copy()})


def c_noise(imu: ImuModel, total: int) -> np.ndarray:
    """The harness's IMU noise of samples 0 .. total - 1 as FloorLoop.run's ``noise`` (total x 3, scaled by the
    IMU's sigmas): a Python run with it reproduces a C run's."""
    return splitmix_channels(imu.seed, NOISE_CHANNELS, total) * np.array(imu.sigmas())
