"""The public, typed library API: load a robot, verify, derive, generate, linearise, design, simulate, export.

What the command line does, as calls that return typed records and NumPy arrays (docs/api.md runs an example of
each as a test). The commands and these functions call the same code, so a notebook and ``enuvo-gen`` agree:

>>> import enuvo_gen.api as eg
>>> robot = eg.load()                       # the paper's parameters and the shipped model
>>> lin = eg.linearize(robot)               # A (4x4), B (4x1) at the upright, x = (theta, theta', phi, phi')
>>> design = eg.design(robot)               # the default export's law (lqg) for robot.hardware

The linearised plant and the designed law are also python-control objects (``lin.state_space()``,
``design.controller_state_space()``, ``design.closed_loop()``; ``pip install enuvo-gen[control]``). Errors are
the domain exceptions of :mod:`enuvo_gen.errors` (a ``ParameterError`` names the file and the key).

The derive side (SymPy) is imported only by the calls that need it (:func:`verify`, :func:`derive`,
:func:`generate`): loading, designing and simulating stay on the runtime half, which never imports SymPy.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .hardware import Hardware
from .design.lqg import LqgDesign, design_lqg
from .sim.law import DiscreteLaw
from .errors import UsageError
from .io.atomic import replace_file
from .identify.pipeline import identified_toml, identify_bench, written_by_identify
from .identify.simulate import truth_of, write_bench_logs
from .export.pipeline import export_c
from .params import Parameters, check_derived, load_parameters
from .sim.cli import simulate_scenario
from .sim.linear import zoh
from .sim.loader import EmittedModel, load_model
from .sim.simulate import Run, SimOptions

if TYPE_CHECKING:   # python-control is optional (the "control" extra); only its type is named here
    import control

__all__ = ["Robot", "load", "Verification", "verify", "derive", "generate", "Linearization", "linearize",
           "Design", "design", "simulate", "export", "simulate_bench", "identify", "SCENARIOS"]

#: The paper's Section 6 scenarios :func:`simulate` runs (docs/simulation.md).
SCENARIOS = ("fig3", "fig4", "fig5", "fig6")


@dataclass(frozen=True)
class Robot:
    """One robot: its validated parameter file and the emitted model its numbers are evaluated with.

    ``parameters``: :class:`enuvo_gen.params.Parameters` (plant, gains, ``[hardware]``); ``model``: the
    generated CasADi functions (:class:`enuvo_gen.sim.loader.EmittedModel`); ``source``: the parameter file as
    given to :func:`load` (None: the paper's, shipped), what the commands' ``--params`` would be."""

    parameters: Parameters
    model: EmittedModel
    source: str | None = None

    @property
    def plant_vector(self) -> tuple[float, ...]:
        """The plant parameters p in the model's order (``model.plant_parameter_names``)."""
        return self.parameters.plant_vector()

    @property
    def hardware(self) -> Hardware:
        """The declared ``[hardware]`` (rate, driver and its limits, sensors, delay), defaults where absent."""
        hardware = self.parameters.hardware
        return hardware if hardware is not None else Hardware()


def load(params: "str | Path | None" = None, model_dir: "str | Path | None" = None) -> Robot:
    """The robot of the parameter file ``params`` (default: the paper's, shipped) with the model of ``model_dir``
    (default: the shipped one). The file is checked as every command checks it, the derived numbers included
    (:class:`~enuvo_gen.errors.ParameterError` names the file and the key)."""
    parameters = load_parameters(params)
    model = load_model(model_dir)
    check_derived(parameters, model.derived_functions())
    return Robot(parameters=parameters, model=model, source=None if params is None else str(params))


@dataclass(frozen=True)
class Verification:
    """``verify``'s result: one verdict per printed equation (``verdicts``: :class:`enuvo_gen.derive.verify.Verdict`,
    ``.id``, ``.verdict`` "holds"/"erratum", ``.corrected``) and the derivation's self-checks (name, ok, detail)."""

    verdicts: tuple
    checks: tuple

    @property
    def ok(self) -> bool:
        """The derivation's own identities hold (errata of the paper do not make it false), as ``enuvo-gen verify``."""
        return all(ok for _, ok, _ in self.checks) and all(v.corrected_checked is not False for v in self.verdicts)

    @property
    def errata(self) -> tuple:
        """The verdicts where the print differs from the derivation."""
        return tuple(v for v in self.verdicts if v.verdict == "erratum")


def verify(robot: Robot | None = None) -> Verification:
    """Check the paper's printed equations against the derivation at ``robot``'s numbers (``enuvo-gen verify``)."""
    # The derive side imports SymPy (about a second): only the calls that need it pay for it.
    from .numbers import checked_model      # SymPy
    from .report import verification      # SymPy

    parameters = (robot or load()).parameters
    verdicts, checks = verification(checked_model(parameters), parameters)
    return Verification(verdicts=tuple(verdicts), checks=tuple(checks))


def derive(robot: Robot | None = None) -> dict[str, Any]:
    """The derived model's numbers at ``robot`` (``enuvo-gen derive --json``: M0..M4, g(0), delta, A, B, ...)."""
    from .numbers import checked_model, model_numbers   # SymPy: see verify

    parameters = (robot or load()).parameters
    return model_numbers(checked_model(parameters), parameters)


def generate(out_dir: "str | Path", robot: Robot | None = None) -> list[str]:
    """Write every generated file for ``robot``'s parameter file into ``out_dir`` in one swap (``enuvo-gen
    generate``); returns the file names. ``out_dir`` must be new, empty or a previous generation."""
    from .codegen.generate import GenerateConfig, generate_all   # SymPy: see verify

    parameters = (robot or load()).parameters
    return generate_all(out_dir, GenerateConfig(parameters=parameters))


@dataclass(frozen=True)
class Linearization:
    """The plant linearised at the upright: x' = A x + B u, x = ``states``, u the current [A]."""

    A: np.ndarray
    B: np.ndarray
    states: tuple[str, ...]

    def discretized(self, rate: float) -> tuple[np.ndarray, np.ndarray]:
        """(Ad, Bd): the exact zero-order-hold discretisation at ``rate`` [Hz]."""
        if not (np.isfinite(rate) and rate > 0):
            raise UsageError(f"rate must be a finite positive number of Hz, not {rate!r}")
        return zoh(self.A, self.B, 1.0 / rate)

    def state_space(self) -> "control.StateSpace":
        """The plant as ``control.StateSpace(A, B, I, 0)`` (all four states as outputs)."""
        control = _python_control()
        n = self.A.shape[0]
        return control.ss(self.A, self.B, np.eye(n), np.zeros((n, 1)), inputs=["u"], outputs=list(self.states),
                          states=list(self.states))


def linearize(robot: Robot | None = None) -> Linearization:
    """The derived linearisation (generated ``linearization`` function) at ``robot``'s plant parameters."""
    robot = robot or load()
    A, B = robot.model.linearization(robot.plant_vector)
    return Linearization(A=A, B=B, states=tuple(robot.model.conventions.plant_state_names))


@dataclass(frozen=True)
class Design:
    """The hardware-aware design the default export ships (``enuvo-gen design --mode lqg``).

    ``result``: :class:`enuvo_gen.design.lqg.LqgDesign` (weights, region at the limit ``roa_deg``, the optimal-control
    bound ``bound_deg``, their ``ratio``); ``law``: the discrete law xi' = Ac xi + Bu u + By y, u = Cc xi + Dc y
    (clamped to the current limit); ``linearization``: the plant it was designed on."""

    result: LqgDesign
    linearization: Linearization

    @property
    def law(self) -> DiscreteLaw:
        return self.result.law

    def controller_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C, D) of the law without its clamp, from the measurements y to the current u: the law's own
        feedback of the applied current (``Bu u``) folded in, A = Ac + Bu Cc, B = By + Bu Dc, C = Cc, D = Dc."""
        a = self.law.arrays()
        Bu = a["Bu"].reshape(-1, 1)
        Cc = a["Cc"].reshape(1, -1)
        Dc = a["Dc"].reshape(1, -1)
        return a["Ac"] + Bu @ Cc, a["By"] + Bu @ Dc, Cc, Dc

    def controller_state_space(self) -> "control.StateSpace":
        """The law (clamp off) as a discrete ``control.StateSpace`` with ``dt = 1/rate``, inputs y, output u."""
        control = _python_control()
        A, B, C, D = self.controller_matrices()
        return control.ss(A, B, C, D, self.law.dt, inputs=list(self.law.measurements), outputs=["u"])

    def closed_loop_matrix(self) -> np.ndarray:
        """The linear sampled-data closed loop (ZOH plant, the delay line, the law without clamp): its eigenvalues
        are inside the unit circle for every design :func:`design` returns."""
        Ad, Bd = self.linearization.discretized(self.law.rate)
        return self.law.loop_matrix(Ad, Bd)

    def closed_loop(self) -> "control.StateSpace":
        """:meth:`closed_loop_matrix` as an autonomous discrete ``control.StateSpace`` (no inputs; the plant
        states are its outputs)."""
        control = _python_control()
        F = self.closed_loop_matrix()
        n = self.linearization.A.shape[0]
        C = np.zeros((n, F.shape[0]))
        C[:, :n] = np.eye(n)
        return control.ss(F, np.zeros((F.shape[0], 1)), C, np.zeros((n, 1)), self.law.dt)


def design(robot: Robot | None = None, hardware: Hardware | None = None, bound: bool = True) -> Design:
    """Design the observer-based LQ law for ``hardware`` (default: the robot's ``[hardware]``): the weights with the
    largest region at the current limit, its region, and (``bound``) the optimal-control bound it is measured
    against. Raises :class:`~enuvo_gen.errors.UnstableError` when no weight gives a stable sampled loop."""
    robot = robot or load()
    hw = hardware if hardware is not None else robot.hardware
    result = design_lqg(robot.model, robot.plant_vector, hw, bound=bound)
    return Design(result=result, linearization=linearize(robot))


def simulate(robot: Robot | None = None, scenario: str = "fig3", options: SimOptions = SimOptions(),
             duration: float | None = None) -> list[Run]:
    """The runs of one of the paper's Section 6 scenarios (``enuvo-gen simulate``; :data:`SCENARIOS`), each a
    :class:`enuvo_gen.sim.simulate.Run` with ``t``, ``x`` (theta, theta', phi, phi'), ``u`` and ``fell``."""
    if scenario not in SCENARIOS:
        raise UsageError(f"scenario {scenario!r}: must be one of {', '.join(SCENARIOS)}")
    robot = robot or load()
    _, runs = simulate_scenario(robot.model, scenario, options, duration, robot.parameters)
    return runs


def export(out_dir: "str | Path", robot: Robot | None = None, **options: Any) -> Path:
    """Design, prove in the loop and write the C controller package into ``out_dir`` (``enuvo-gen export-c``); the
    keyword options are export-c's (``precision``, ``rate``, ``mode``, ``driver``, ...). Returns the folder.
    Raises :class:`~enuvo_gen.errors.UnstableError` (nothing written) when the gate refuses the controller."""
    robot = robot or load()
    return export_c(out_dir, params_path=robot.source, **options)


def simulate_bench(out_dir: "str | Path", robot: Robot | None = None, seed: int = 0,
                   coulomb_A: float = 0.02) -> list[Path]:
    """Write the bench logs (wheel.csv, pendulum.csv, imu.csv) of the robot, simulated, into ``out_dir`` (``enuvo-gen
    identify --simulate-bench``; :func:`enuvo_gen.identify.simulate.truth_of` says what is simulated)."""
    robot = robot or load()
    folder = Path(out_dir)
    folder.mkdir(exist_ok=True)
    return write_bench_logs(folder, truth_of(robot.parameters, coulomb_A), seed=seed)


def identify(logs: "list[str | Path]", robot: Robot | None = None, fixed: "dict[str, float] | None" = None,
             out: "str | Path | None" = None) -> Any:
    """Identify what the bench ``logs`` determine, starting from the robot's parameter file, with the ``fixed``
    [plant] values (``enuvo-gen identify``): a :class:`enuvo_gen.identify.pipeline.BenchIdentification` whose
    ``result.get(name).estimate`` has the value and its 95 % interval; with ``out``, the parameter file written
    there (an existing one only if identify wrote it)."""
    robot = robot or load()
    ident = identify_bench(list(logs), robot.parameters, fixed or {})
    if out is not None:
        replace_file(Path(out), identified_toml(ident, str(out)).encode("utf-8"), ours=written_by_identify)
    return ident


def _python_control() -> Any:
    """python-control, imported on first use (an optional extra: ``pip install enuvo-gen[control]``)."""
    try:
        import control
    except ImportError:
        raise UsageError("python-control is not installed: pip install 'enuvo-gen[control]' (or control)") from None
    return control

