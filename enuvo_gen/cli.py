"""The `enuvo-gen` command line: parses arguments and dispatches to one module per command."""
import argparse
import atexit
import functools
import importlib
import math
import os
import shutil
import signal
import sys
import tempfile
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import NoReturn

from . import __version__
from .conventions import packaged_conventions
from .hardware import CURRENT_LIMIT_RANGE, DEFAULT_CURRENT_LIMIT, DEFAULT_RATE, RATE_RANGE
from .environment import matplotlib_fallback, quiet_font_cache, replacing_streams
from .errors import EnuvoError, FieldError, os_error_reason
from .io import atomic
from .io.atomic import locked_folder, remove_dead_folders
from .io.cache import user_cache_dir
from .io.trusted import private_dir_problem
from .io.quoting import shown_name

__all__ = ["main", "build_parser", "COMMANDS", "EXIT_BROKEN_PIPE", "EXIT_INTERRUPTED", "EXIT_TERMINATED",
           "Terminated", "ranged"]

#: command -> "module:function"; each function takes the parsed args and returns an exit code.
# Modules are imported only for the command that runs (`enuvo-gen params` never imports SymPy).
COMMANDS = {
    "params": "enuvo_gen.params_cmd:run_params",
    "derive": "enuvo_gen.derive_cmd:run_derive",
    "verify": "enuvo_gen.derive_cmd:run_verify",
    "report": "enuvo_gen.derive_cmd:run_report",
    "generate": "enuvo_gen.codegen.generate:run_generate",
    "check": "enuvo_gen.codegen.generate:run_check",
    "simulate": "enuvo_gen.sim.cli:run_simulate",
    "sweep": "enuvo_gen.sim.cli:run_sweep",
    "rates": "enuvo_gen.design.rates:run_rates",
    "export-c": "enuvo_gen.export_cmd:run_export",
    "design": "enuvo_gen.design.lqr:run_design",
    "identify": "enuvo_gen.identify.command:run_identify",
    "certify": "enuvo_gen.certify.command:run_certify",
}


#: Exit status after stdout was closed early (``enuvo-gen verify | head``): 128 + SIGPIPE, what a
#: process killed by SIGPIPE reports in a shell.
EXIT_BROKEN_PIPE = 141
#: Exit status after Ctrl-C (128 + SIGINT) and after SIGTERM (128 + SIGTERM), as a shell reports them.
EXIT_INTERRUPTED = 128 + signal.SIGINT
EXIT_TERMINATED = 128 + signal.SIGTERM

_DESCRIPTION = ("enuvo-gen turns the paper 'Adaptive Backstepping Control for a Two-Wheeled Autonomous "
                "Robot' (the e-nuvo-wheel) into a verified model, a simulator of its Section 6 and C "
                "controller code for a robot's microcontroller. For your robot: `enuvo-gen params --template "
                "> robot.toml`, fill in your values, then `enuvo-gen export-c --params robot.toml --out "
                "firmware`. `enuvo-gen COMMAND --help` explains each command.")

_EPILOG = ("exit codes: 0 ok; 1 a check failed (check: stale files, verify: a failed self-check) or a C compiler "
           "failed; 2 bad input (one line naming the file, key or option); 3 the controller would not balance "
           "(export-c refused by its gate and wrote nothing, or design found its sampled loop unstable); "
           "130 interrupted (Ctrl-C); 141 output pipe closed early; 143 terminated (SIGTERM). An interrupted "
           "run leaves every output as it was. The README (the package description: `pip show -v enuvo-gen` "
           "or the project page) has the details.")


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C's KeyboardInterrupt, so every clean-up runs."""


#: Ctrl-C and SIGTERM received while a command runs. The handler's exception can be swallowed where it lands (a
#: library's ``except ImportError`` around a C extension's initialisation, which Ctrl-C turns into an ImportError;
#: an exception in a destructor is only printed), so the signal is also recorded here and acted on before any
#: output is swapped in (``atomic.stop_check``) and when the command returns.
_RECEIVED: list[int] = []


def _raise_terminated(signum: int, frame: "FrameType | None") -> None:
    _RECEIVED.append(signum)
    raise Terminated()


def _raise_interrupted(signum: int, frame: "FrameType | None") -> None:
    _RECEIVED.append(signum)
    raise KeyboardInterrupt()


def _act_on_received() -> None:
    """Raise the signal that arrived (its exception was lost on the way), or do nothing."""
    if _RECEIVED:
        raise Terminated() if _RECEIVED[-1] == signal.SIGTERM else KeyboardInterrupt()


def _end_by_signal(signum: int) -> None:
    """End the program by ``signum`` itself, after the clean-up and the one line: the Unix convention, so that
    a calling shell loop or make stops too (a shell reports 128 + signum: 130, 143). Python would do so for
    SIGINT only some of the time (when it saw the KeyboardInterrupt inside an import), so always do it."""
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)


@contextmanager
def _signals_end_cleanly() -> Iterator[None]:
    """SIGTERM unwinds like Ctrl-C (staging removed, temporary folders deleted) while a command runs; both are
    recorded (:data:`_RECEIVED`), so one whose exception was swallowed still stops the command before it writes
    (``atomic.stop_check``). Ctrl-C keeps an embedding program's own handler, and stays ignored where it is (a
    background job)."""
    try:
        previous = signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:   # not the main thread (an embedding program): leave its handlers alone
        yield
        return
    interrupt = signal.getsignal(signal.SIGINT)
    if interrupt is signal.default_int_handler:
        signal.signal(signal.SIGINT, _raise_interrupted)
    _RECEIVED.clear()
    atomic.stop_check = _act_on_received
    try:
        yield
    finally:
        atomic.stop_check = None
        signal.signal(signal.SIGTERM, previous)
        if interrupt is signal.default_int_handler:
            signal.signal(signal.SIGINT, interrupt)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``enuvo-gen CMD: error: ...`` (exit 2), no usage block."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {' '.join(str(message).split())} (see {self.prog} --help)\n")


def _finite_positive(text: str) -> float:
    """A finite positive float."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a finite positive number, not {text!r}")
    return value


def ranged(low: float, high: float, unit: str, above: bool = False) -> "Callable[[str], float]":
    """argparse type: a float from ``low`` to ``high`` (``above``: strictly above ``low``), checked before any
    work, so that no option can make a command run for hours (ranges: README, "Option ranges")."""
    def parse(text: str) -> float:
        value = _finite_positive(text)
        if not (low < value if above else low <= value) or value > high:
            raise argparse.ArgumentTypeError(f"must be a number in {_interval(low, high, unit, above)}, not {text!r}")
        return value

    parse.__name__ = "number"
    return parse


#: Ranges of the numeric options [low, high], enforced by the parser (and listed in each option's help).
RATE_HZ = (1.0, 100_000.0)
#: export-c's --rate: [hardware] rate's range (hardware.py), since every mode's gate runs its conditions
EXPORT_RATE_HZ = RATE_RANGE
#: simulate --duration (a CLI range of its own: not the gate's or the verdicts' run length).
SIMULATE_DURATION_S = (0.0, 100.0)
#: Every option that sets the driver's current limit (simulate/export-c --saturation, design --u-max): the
#: [hardware] current_limit's range (hardware.py, its one owner).
SATURATION_A = CURRENT_LIMIT_RANGE
RTOL = (1e-10, 1e-2)
ATOL = (1e-12, 1e-3)
SGN_WIDTH_RAD = (1e-7, 1e-1)
THETA_MAX_DEG = (0.01, 89.0)
SAMPLES = (1, 2000)
#: certify: sampled robots, local workers, condition length [s] (certify/command.py holds the same ranges, the
#: top of the length is design/lqg.GATE_DURATION_S; tests/test_certify.py holds them equal: the command line does
#: not import the design at start-up).
CERTIFY_SAMPLES = (1, 100_000)
CERTIFY_WORKERS = (1, 1024)
CERTIFY_DURATION_S = (1.0, 600.0)
#: identify --plan: the dither's rms [A], the duration [s], the target relative 95 % half width.
PLAN_DITHER_A = (0.0, 5.0)
PLAN_DURATION_S = (2.0, 600.0)    # the upper edge plans in seconds; longer runs: the table's duration column
PLAN_TARGET = (0.0, 1.0)
#: export-c --coulomb AMPS: the declared Coulomb friction [A] (design/friction.py's COULOMB_RANGE_A; omit for none).
COULOMB_A = (0.0, 0.1)
#: export-c --certify N: sampled robots (certify/export_line.py holds the same range).
EXPORT_CERTIFY_SAMPLES = (1, 1000)


def _interval(low: float, high: float, unit: str, above: bool = False) -> str:
    return f"{'(' if above else '['}{low:g}, {high:g}]{' ' + unit if unit else ''}"


def _range_text(bounds: "tuple[float, float]", unit: str) -> str:
    return f"in {_interval(*bounds, unit)}"


def _nonnegative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 0 or value >= 2 ** 63:
        raise argparse.ArgumentTypeError(f"must be a whole number from 0 to 2^63 - 1, not {text!r}")
    return value


def _samples(text: str) -> int:
    value = _nonnegative_int(text)
    if not SAMPLES[0] <= value <= SAMPLES[1]:
        raise argparse.ArgumentTypeError(f"must be a whole number from {SAMPLES[0]} to {SAMPLES[1]}, not {text!r}")
    return value


def _ranged_int(low: int, high: int) -> "Callable[[str], int]":
    """argparse type: a whole number from ``low`` to ``high``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be a whole number from {low} to {high}, not {text!r}")
        return value

    parse.__name__ = "whole number"
    return parse


def _add_params(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", metavar="FILE", default=None,
                   help="parameter file (TOML, SI units; template: enuvo-gen params --template) "
                        "(default: the paper's values shipped with enuvo-gen)")


def _add_cache(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-cache", action="store_true",
                   help="derive and verify from scratch, neither reading nor writing the cache (default: use it)")
    p.add_argument("--cache-dir", metavar="DIR", default=None,
                   help="folder of the cache of parameter-independent symbolic results "
                        "(default: $XDG_CACHE_HOME/enuvo-gen, else ~/.cache/enuvo-gen)")
    p.add_argument("--verbose", action="store_true",
                   help="print to stderr where the cache is and what it served (default: off)")


_MODEL_HELP = ("generated model folder (default: the model shipped with enuvo-gen; its functions take the "
               "plant parameters as input, so --params works with it)")


def _command(sub: "argparse._SubParsersAction[_Parser]", name: str,
             summary: str) -> argparse.ArgumentParser:
    """A subcommand whose one-line ``summary`` is both its entry in ``enuvo-gen --help`` and the first
    line of ``enuvo-gen NAME --help``."""
    return sub.add_parser(name, help=summary, description=summary[:1].upper() + summary[1:] + ".",
                          epilog=_EPILOG)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="enuvo-gen", description=_DESCRIPTION, epilog=_EPILOG)
    parser.add_argument("--version", action="version", version=f"enuvo-gen {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = _command(sub, "params", "print a commented parameter-file template, or check a parameter file")
    _add_params(p)
    p.add_argument("--template", action="store_true",
                   help="print a parameter file with the paper's values, each entry commented with unit, "
                        "range and source (default: check --params and list its values)")

    p = _command(sub, "derive", "numbers of the derived model at the given parameters")
    _add_params(p)
    p.add_argument("--json", action="store_true",
                   help="print JSON (keys documented in the README) (default: a table)")
    _add_cache(p)

    p = _command(sub, "verify", "verdict on every equation the paper prints (Sections 2-5)")
    _add_params(p)
    p.add_argument("--json", action="store_true", help="print a JSON list of verdicts (default: a table)")
    _add_cache(p)

    p = _command(sub, "report", "write the derivation report (Markdown with LaTeX)")
    _add_params(p)
    p.add_argument("--out", metavar="FILE", default=None,
                   help="output file (default: generated/derivation_report.md in the current folder)")
    _add_cache(p)

    for name, help_text, out_help, templates_help in (
            ("generate", "write CasADi functions, C sources and the report into a folder",
             "output folder, replaced as a whole (default: generated/ in the current folder)",
             "folder whose templates override the shipped ones by name (default: none)"),
            ("check", "exit 1 naming each generated file that is stale",
             "folder to check (default: generated/ in the current folder)",
             "template override folder it was generated with (default: none)")):
        p = _command(sub, name, help_text)
        _add_params(p)
        p.add_argument("--out", metavar="DIR", default=None, help=out_help)
        p.add_argument("--templates", metavar="DIR", default=None, help=templates_help)
        _add_cache(p)

    p = _command(sub, "simulate", "run one of the paper's Section 6 scenarios")
    _add_params(p)
    p.add_argument("scenario", help="fig3, fig4, fig5 or fig6")
    p.add_argument("--model", metavar="DIR", default=None, help=_MODEL_HELP)
    p.add_argument("--duration", type=ranged(*SIMULATE_DURATION_S, "s", above=True), default=None, metavar="S",
                   help=f"simulated time [s], in {_interval(*SIMULATE_DURATION_S, 's', above=True)} (default: the scenario's, "
                        "as in the paper)")
    p.add_argument("--rate", type=ranged(*RATE_HZ, "Hz"), default=DEFAULT_RATE, metavar="HZ",
                   help=f"controller sampling rate [Hz], {_range_text(RATE_HZ, 'Hz')} (default: {DEFAULT_RATE:g})")
    p.add_argument("--continuous", action="store_true",
                   help="continuous-time controller (default: sampled data at --rate)")
    p.add_argument("--saturation", type=ranged(*SATURATION_A, "A"), default=None, metavar="AMPS",
                   help=f"clamp the applied current to +-AMPS [A], {_range_text(SATURATION_A, 'A')} (sampled-data "
                        "runs only) (default: no limit)")
    p.add_argument("--rtol", type=ranged(*RTOL, ""), default=None, metavar="R",
                   help=f"relative tolerance of the continuous-time integrator [1], {_range_text(RTOL, '')} "
                        "(default: 1e-6)")
    p.add_argument("--atol", type=ranged(*ATOL, ""), default=None, metavar="A",
                   help=f"absolute tolerance of the continuous-time integrator [state units], "
                        f"{_range_text(ATOL, '')} (default: 1e-9)")
    p.add_argument("--sgn-width", dest="sgn_width", type=ranged(*SGN_WIDTH_RAD, "rad"), default=None, metavar="W",
                   help="width of tanh(e/W) replacing the differentiator's sgn(e) in continuous time [rad], "
                        f"{_range_text(SGN_WIDTH_RAD, 'rad')} (default: 1e-6)")
    p.add_argument("--plot", metavar="FILE.png", default=None, help="write a plot (default: none)")
    p.add_argument("--json", action="store_true", help="print JSON (default: a table)")

    p = _command(sub, "sweep", "region of attraction and robustness to parameter errors")
    _add_params(p)
    p.add_argument("--model", metavar="DIR", default=None, help=_MODEL_HELP)
    p.add_argument("--plot", metavar="FILE.png", default=None, help="write a plot (default: none)")
    p.add_argument("--json", action="store_true", help="print JSON (default: a table)")
    p.add_argument("--samples", type=_samples, default=200,
                   help=f"Monte-Carlo samples for robustness [plants], {_range_text(SAMPLES, '')} (default: 200)")
    p.add_argument("--seed", type=_nonnegative_int, default=1,
                   help="random seed of the Monte-Carlo samples (default: 1)")

    p = _command(sub, "rates", "lowest control rate at which each controller recovers (5, 60 deg)")
    _add_params(p)
    p.add_argument("--model", metavar="DIR", default=None, help=_MODEL_HELP)
    p.add_argument("--max-rate", dest="max_rate", type=ranged(50.0, RATE_HZ[1], "Hz", above=True), default=100_000.0,
                   metavar="HZ", help=f"top of the searched rate bracket [Hz], in {_interval(50.0, RATE_HZ[1], 'Hz', above=True)} "
                                      "(default: 100000; the bottom is 50 Hz)")
    p.add_argument("--json", action="store_true", help="print JSON: bracket_hz, resolution, horizon_s, angles_deg, controllers (default: a table)")
    p.add_argument("--hardware", action="store_true",
                   help="the lowest rate at which the lqg design holds every 10-minute condition on [hardware] "
                        "(exit 3 when none up to its rate) (default: off, the paper's controllers from 5 and 60 deg)")

    p = _command(sub, "export-c", "write a drop-in C controller package")
    _add_params(p)
    p.add_argument("--out", metavar="DIR", required=True,
                   help="output folder (required; an existing one must be an earlier export)")
    p.add_argument("--precision", choices=("float", "double"), default="float",
                   help="C floating-point type (default: float)")
    p.add_argument("--rate", type=ranged(*EXPORT_RATE_HZ, "Hz"), default=None, metavar="HZ",
                   help=f"control rate the controller is stepped at [Hz], {_range_text(EXPORT_RATE_HZ, 'Hz')}, the "
                        "range of [hardware] rate: the gate runs its 10-minute conditions at the rate (default: lqg: the "
                        f"[hardware] rate, {DEFAULT_RATE:g} for the paper's robot; other modes: {DEFAULT_RATE:g})")
    p.add_argument("--mode", choices=packaged_conventions().modes + ("lqg",), default=None,
                   help="controller mode (default: lqg, designed for the [hardware] table: Kalman filter + LQ "
                        "within the current limit)")
    p.add_argument("--saturation", type=ranged(*SATURATION_A, "A"), default=None, metavar="AMPS",
                   help=f"clamp the current to +-AMPS [A], {_range_text(SATURATION_A, 'A')} (default: lqg: the "
                        "[hardware] current_limit; other modes: no limit)")
    p.add_argument("--gains", choices=("design", "file"), default="design",
                   help="design: run `enuvo-gen design` at --rate (default); file: the gains in --params as "
                        "written (the paper's Section 6 gains without --params: the paper variants)")
    p.add_argument("--driver", choices=("current", "voltage"), default=None,
                   help="lqg: the motor driver (default: the [hardware] driver, current for the paper's robot); "
                        "voltage: a PWM H-bridge on [hardware] supply_voltage, the package outputs the duty "
                        "(beyond the paper)")
    p.add_argument("--integral", action="store_true",
                   help="lqg, current driver: add integral action on the encoder's angle with back-calculation "
                        "anti-windup, so the robot holds its place on a slope and with an offset centre of mass; "
                        "the gate adds the real floor's conditions (beyond the paper) (default: off)")
    p.add_argument("--coulomb", type=ranged(*COULOMB_A, "A", above=True), default=0.0, metavar="AMPS",
                   help=f"lqg --integral: the declared Coulomb friction of motor and gearbox as an equivalent current "
                        f"[A], in {_interval(*COULOMB_A, 'A', above=True)}; the law adds 2x AMPS tanh(phi'_hat / 0.02 "
                        f"rad/s) to its command and the gate holds it at 0, 1x and 2x AMPS on the real floor (beyond "
                        f"the paper) (default: none)")
    p.add_argument("--cautious", action="store_true",
                   help="lqg, current driver: a cautious first controller, one law designed for every corner of the "
                        "--box around the parameter file's values; the gate runs every corner for 10 minutes (beyond "
                        "the paper; a slower loop with a smaller region) (default: off)")
    p.add_argument("--box", action="append", default=[], metavar="NAME=LOW:HIGH",
                   help="--cautious: the factor range of a [plant] value (m, M, J_p, J_t, J_m, l, r_t, c, a) around "
                        "the file's, LOW in [0.01, 1], HIGH in [1, 100], 1:1 takes it out; repeatable (default: "
                        "J_p, J_t, J_m 0.5:1.5, c 0.2:20, a 0.5:1.5)")
    p.add_argument("--allow-unstable", action="store_true",
                   help="export even when the controller does not balance the nominal plant, said in the "
                        "exported README (default: refuse, exit 3)")
    p.add_argument("--certify", type=_ranged_int(*EXPORT_CERTIFY_SAMPLES), default=None, metavar="N",
                   help=f"lqg: once the gate has passed, run `enuvo-gen certify` on this export's own C over N "
                        f"sampled robots (from {EXPORT_CERTIFY_SAMPLES[0]} to {EXPORT_CERTIFY_SAMPLES[1]}; about "
                        "2-4 s of a core per robot) and add how many held to the README (beyond the paper) "
                        "(default: off)")
    _add_cache(p)

    p = _command(sub, "design", "gains for the firmware rate: discrete LQR + placed velocity estimator")
    _add_params(p)
    p.add_argument("--mode", choices=("lq_est", "lqg"), default="lq_est",
                   help="lq_est: Bryson LQR + placed differentiator (default); lqg: designed for [hardware] and "
                        "proved under every 10-minute condition of the export gate (beyond the paper)")
    p.add_argument("--rate", type=ranged(*RATE_HZ, "Hz"), default=None, metavar="HZ",
                   help=f"controller rate [Hz], {_range_text(RATE_HZ, 'Hz')} (default: {DEFAULT_RATE:g}; lqg: [hardware] "
                        f"rate, {_range_text(RATE_RANGE, 'Hz')})")
    p.add_argument("--u-max", type=ranged(*SATURATION_A, "A"), default=None, metavar="A",
                   help=f"current limit [A], {_range_text(SATURATION_A, 'A')} (Bryson's rule; lqg: the clamp) (default: "
                        f"{DEFAULT_CURRENT_LIMIT:g}, assumed: the paper gives none; lqg: [hardware] current_limit)")
    p.add_argument("--theta-max", type=ranged(*THETA_MAX_DEG, "deg"), default=5.0, metavar="DEG",
                   help=f"tilt limit for Bryson's rule [deg], {_range_text(THETA_MAX_DEG, 'deg')} (default: 5)")
    p.add_argument("--out", metavar="FILE.toml", default=None,
                   help="write the parameter file with the designed gains (default: print it)")
    p.add_argument("--json", action="store_true",
                   help="print the design and its provenance as JSON (default: the parameter file)")

    p = _command(sub, "identify", "identify the robot from bench logs: a parameter file of the identified values and their intervals")
    p.add_argument("logs", nargs="*", metavar="LOG",
                   help="bench logs (CSV, enuvo-gen log format); the experiment column says each one's bench: "
                        "wheel_steps/wheel_chirp, pendulum_wheel_held, imu_rest; one log per bench")
    _add_params(p)
    p.add_argument("--fix", action="append", default=[], metavar="NAME=VALUE",
                   help="a [plant] value measured by other means (SI unit of the parameter file), repeatable; each "
                        "bench needs one absolute number: a, or J_t and J_m, for the wheel; m and l for the "
                        "pendulum (default: none fixed, only ratios are identified)")
    p.add_argument("--out", metavar="FILE.toml", default=None,
                   help="the parameter file to write, required with LOGs (default: none; an existing one is replaced only if "
                        "identify wrote it)")
    p.add_argument("--simulate-bench", metavar="DIR", default=None,
                   help="instead: write the bench logs (wheel.csv, pendulum.csv, imu.csv) of the robot of --params, "
                        "simulated, into DIR (default: off)")
    p.add_argument("--coulomb", type=ranged(0.0, 10.0, "A", above=True), default=0.02, metavar="AMPS",
                   help="--simulate-bench: the Coulomb friction as a current times a [A], in (0, 10] A (default: 0.02)")
    p.add_argument("--seed", type=_nonnegative_int, default=0,
                   help="--simulate-bench: the noise seed (default: 0)")
    p.add_argument("--plan", action="store_true",
                   help="instead: predict how well a closed-loop experiment (the file's lqg law balancing, a multisine "
                        "current dither of 6 tones in 0.3-11 Hz) determines J_p, c, a and the tilt bias, and how long "
                        "to run for --target (beyond the paper; default: off)")
    p.add_argument("--dither", type=ranged(*PLAN_DITHER_A, "A", above=True), default=0.05, metavar="AMPS",
                   help=f"--plan: the dither's rms [A], in {_interval(*PLAN_DITHER_A, 'A', above=True)} "
                        "(default: 0.05)")
    p.add_argument("--duration", type=ranged(*PLAN_DURATION_S, "s"), default=20.0, metavar="S",
                   help=f"--plan: the experiment's duration [s], {_range_text(PLAN_DURATION_S, 's')} (default: 20)")
    p.add_argument("--target", type=ranged(*PLAN_TARGET, "", above=True), default=0.03, metavar="REL",
                   help="--plan: the target relative 95 %% half width, in (0, 1] (default: 0.03)")
    p = _command(sub, "certify", "Monte-Carlo certification of the exported controller over sampled robots")
    _add_params(p)
    p.add_argument("--samples", type=_ranged_int(*CERTIFY_SAMPLES), default=200, metavar="N",
                   help=f"sampled robots [1], from {CERTIFY_SAMPLES[0]} to {CERTIFY_SAMPLES[1]} (default: 200)")
    p.add_argument("--spread", action="append", metavar="NAME=REL", default=None,
                   help="relative spread of a plant parameter (uniform half-width, or the standard deviation under "
                        "[spread] distribution = \"normal\"), REL in [0, 0.5]; NAME default: every parameter not "
                        "named; repeatable (default: the file's [identified] or [spread], else uniform 10 %% on "
                        "every parameter but g and i)")
    p.add_argument("--seed", type=_nonnegative_int, default=1, help="seed of the samples (default: 1)")
    p.add_argument("--workers", type=_ranged_int(*CERTIFY_WORKERS), default=None, metavar="N",
                   help=f"local worker processes, from {CERTIFY_WORKERS[0]} to {CERTIFY_WORKERS[1]}; 1 runs in this "
                        "process, more on a dask LocalCluster (default: the machine's cores)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="run on a user's dask cluster at ADDRESS, tcp://HOST:PORT (default: none, a local cluster)")
    p.add_argument("--duration", type=ranged(*CERTIFY_DURATION_S, "s"), default=CERTIFY_DURATION_S[1], metavar="S",
                   help=f"length of every condition [s], {_range_text(CERTIFY_DURATION_S, 's')} (default: "
                        f"{CERTIFY_DURATION_S[1]:g}, the export gate's 10 minutes)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="report folder (certify.json, certify.md, certify.png), replaced whole (default: "
                        "certify_report in the current folder)")
    p.add_argument("--only", type=_ranged_int(0, 10 ** 9), default=None, metavar="K",
                   help="rerun sample K alone and print its verdicts, writing nothing (default: every sample)")
    _add_cache(p)
    return parser


def _resolve_cache(args: argparse.Namespace) -> None:
    """Fill in the default cache folder (the environment is read here, never in library code); a cache
    folder that is not private to the user (:mod:`enuvo_gen.io.trusted`) is not used, with one warning line."""
    if hasattr(args, "cache_dir") and args.cache_dir is None and not args.no_cache:
        args.cache_dir = str(user_cache_dir())
    if getattr(args, "cache_dir", None) is not None and not args.no_cache and os.path.lexists(args.cache_dir):
        problem = private_dir_problem(args.cache_dir)
        if problem is not None:   # its pickles could run anyone's code: as ssh does with keys, do not use it
            print(f"enuvo-gen {args.command}: warning: cache {args.cache_dir} {problem}; running without the "
                  "cache", file=sys.stderr)
            args.no_cache = True


def _report_cache(args: argparse.Namespace) -> None:
    """``--verbose``: where the cache is and what it served, on stderr."""
    if not getattr(args, "verbose", False):
        return
    if args.no_cache:
        print("cache: off (--no-cache)", file=sys.stderr)
        return
    cache = getattr(args, "symbolic_cache", None)
    if cache is None:
        print(f"cache: {args.cache_dir} (not used by this command)", file=sys.stderr)
        return
    print(f"cache: {cache.directory} (key {cache.key[:16]})", file=sys.stderr)
    for name, event in cache.events:
        print(f"cache: {name}: {event} ({cache.path(name)})", file=sys.stderr)


def _no_convergence(exc: Exception) -> bool:
    """True for mpmath's NoConvergence (SymPy's nroots on a badly scaled model, e.g. a = 1e30)."""
    mpmath = sys.modules.get("mpmath")
    return mpmath is not None and isinstance(exc, mpmath.libmp.NoConvergence)


#: The option of each command that sets a library field (a FieldError names the field: library code does not
#: speak the command line). The current limit is one field with one option name per command.
FIELD_OPTIONS: dict[str, dict[str, str]] = {
    "export-c": {"hardware.rate": "--rate", "hardware.current_limit": "--saturation", "hardware.driver": "--driver",
                 "export.rate": "--rate", "export.saturation": "--saturation", "export.precision": "--precision",
                 "export.mode": "--mode", "export.gains": "--gains"},
    "design": {"hardware.rate": "--rate", "hardware.current_limit": "--u-max", "design.rate": "--rate",
               "design.limits.u_max": "--u-max", "design.limits.theta_max_deg": "--theta-max"},
    "rates": {"hardware.rate": "--rate"},
}


def _error_text(command: str, exc: EnuvoError) -> str:
    """The one line for an error: a field named by the command's option for it (FIELD_OPTIONS), bad input on one
    line."""
    if isinstance(exc, FieldError) and exc.field in FIELD_OPTIONS.get(command, {}):
        return f"{FIELD_OPTIONS[command][exc.field]}: {exc.problem}"
    return str(exc) if exc.exit_code != 2 else "\\n".join(str(exc).splitlines())  # bad input: one line


def _run(args: argparse.Namespace) -> int:
    module_name, func_name = COMMANDS[args.command].split(":")
    try:
        func = getattr(importlib.import_module(module_name), func_name)
        status = int(func(args) or 0)
    except EnuvoError as exc:
        text = _error_text(args.command, exc)
        print(f"enuvo-gen {args.command}: error: {shown_name(text)}", file=sys.stderr)   # undecodable bytes of a name escaped
        status = exc.exit_code
    except BrokenPipeError:
        raise
    except OSError as exc:  # a file-system failure no command anticipated: the path and the reason
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"enuvo-gen {args.command}: error: {shown_name(where)}{os_error_reason(exc)}", file=sys.stderr)
        status = 2
    except Exception as exc:  # noqa: BLE001 - only mpmath's NoConvergence is handled, the rest re-raised
        if not _no_convergence(exc):
            raise
        source = getattr(args, "params", None) or "the parameter values"
        print(f"enuvo-gen {args.command}: error: {source}: the closed-loop poles of the derived model do not "
              "converge numerically for these values (mpmath NoConvergence); check the magnitudes of the "
              "parameters", file=sys.stderr)
        status = 2
    _report_cache(args)
    return status


#: Name prefix of the private temporary folder of one run (TMPDIR of every compiler it starts).
_TMP_PREFIX = "enuvo-gen-tmp-"
#: Such a folder without its lock file (killed between creating it and locking it) is dead after [s].
_UNLOCKED_TMP_AGE_S = 600.0


@contextmanager
def _private_tmpdir() -> Iterator[None]:
    """One private, locked temporary folder per run: TMPDIR of the compilers it starts (their ``cc*.s``) and
    Python's tempfile folder, and matplotlib's folder when its own is not usable; removed at the end, also after
    Ctrl-C/SIGTERM, and by the next run after a kill."""
    quiet_font_cache()
    try:
        base = tempfile.gettempdir()
    except OSError:   # none of TMPDIR, /tmp, /var/tmp, /usr/tmp, the current folder is writable: a command that
        yield         # needs one says so in one line (_run); the others (params, derive) run without
        return
    remove_dead_folders(Path(base), (_TMP_PREFIX,), _UNLOCKED_TMP_AGE_S)
    try:
        path, fd = locked_folder(base, _TMP_PREFIX)
    except OSError:   # no usable temporary folder: run with the system's
        yield
        return
    folder = str(path)
    saved = os.environ.get("TMPDIR"), tempfile.tempdir, os.environ.get("MPLCONFIGDIR")
    matplotlib_dir = matplotlib_fallback(os.environ, folder)   # HOME read-only, XDG_CACHE_HOME a file
    os.environ["TMPDIR"], tempfile.tempdir = folder, folder
    if matplotlib_dir is not None:
        os.environ["MPLCONFIGDIR"] = matplotlib_dir
    try:
        yield
    finally:
        for name, value in (("TMPDIR", saved[0]), ("MPLCONFIGDIR", saved[2])):
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
        tempfile.tempdir = saved[1]
        shutil.rmtree(folder, ignore_errors=True)
        if fd is not None:
            os.close(fd)


def _interrupt_behind(exc: BaseException) -> "KeyboardInterrupt | None":
    """The KeyboardInterrupt (Ctrl-C or SIGTERM) in ``exc``'s chain of causes, if there is one."""
    seen: set[int] = set()
    cause: "BaseException | None" = exc
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, KeyboardInterrupt):
            return cause
        seen.add(id(cause))
        cause = cause.__cause__ or cause.__context__
    return None


@functools.cache
def _parser() -> argparse.ArgumentParser:
    """:func:`build_parser`, once per process: its defaults are constants (the environment is read after parsing,
    :func:`_resolve_cache`) and parsing does not change it, so a process that calls :func:`main` many times (the
    tests, a notebook) builds its 500 arguments once."""
    return build_parser()


def main(argv: "Sequence[str] | None" = None) -> int:
    """Run one command; every :class:`EnuvoError` and every OSError becomes one line on stderr.

    Output piped into a reader that stops early (``| head``) ends quietly with :data:`EXIT_BROKEN_PIPE`.
    """
    try:
        return _parse_and_run(argv)
    except KeyboardInterrupt as exc:
        return _interrupted(exc, argv)
    except BrokenPipeError:
        # The reader (e.g. `head`) closed the pipe: stop quietly. Point stdout at devnull so the
        # interpreter's own flush at exit does not raise again.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_BROKEN_PIPE


def _parse_and_run(argv: "Sequence[str] | None") -> int:
    """Parse ``argv`` and run its command with signals ending it cleanly, RuntimeWarnings silenced, the streams
    replaced and a private TMPDIR; the exit status (argparse's for --help, --version or a bad option)."""
    with _signals_end_cleanly(), warnings.catch_warnings(), replacing_streams(), _private_tmpdir():
        # NumPy/SciPy RuntimeWarnings (overflow, stiffness) would print before the one error line
        # that says what is wrong; the results they concern are checked and reported.
        warnings.simplefilter("ignore", RuntimeWarning)
        try:
            args = _parser().parse_args(argv)
        except SystemExit as exc:   # --help, --version, or a bad option (one line, exit 2)
            return exc.code if isinstance(exc.code, int) else 2
        _resolve_cache(args)
        status = _run_to_the_end(args)
        sys.stdout.flush()   # a closed pipe shows up here, inside the handler
    return status


def _run_to_the_end(args: argparse.Namespace) -> int:
    """:func:`_run` ``args``; a signal whose exception the command swallowed then ends it as the signal does, and
    an ImportError caused by Ctrl-C is the interrupt."""
    try:
        status = _run(args)
        _act_on_received()   # a signal whose exception was swallowed ends the command as the signal does
    except ImportError as exc:
        # Ctrl-C while a C extension initialises (SciPy's pybind11 modules) arrives as
        # "ImportError: initialization failed" caused by the KeyboardInterrupt: it is the interrupt
        raise _interrupt_behind(exc) or exc
    return status


def _interrupted(exc: KeyboardInterrupt, argv: "Sequence[str] | None") -> int:
    """One line naming the command and the signal (Ctrl-C or SIGTERM) on stderr, then the program itself ends by
    the signal (``argv`` None) or the caller gets :data:`EXIT_TERMINATED` / :data:`EXIT_INTERRUPTED`."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # a second Ctrl-C must not interrupt the message
    terminated = isinstance(exc, Terminated)
    command = next((a for a in (argv if argv is not None else sys.argv[1:]) if a in COMMANDS), "")
    what = "terminated (SIGTERM)" if terminated else "interrupted (Ctrl-C)"
    try:
        print(f"enuvo-gen{' ' + command if command else ''}: {what}; no output is left half-written",
              file=sys.stderr)
    except OSError:
        pass
    signal.signal(signal.SIGINT, signal.default_int_handler)
    if argv is None:   # the program itself
        _end_by_signal(signal.SIGTERM if terminated else signal.SIGINT)
    return EXIT_TERMINATED if terminated else EXIT_INTERRUPTED
