"""The `enuvo-gen` command line: parses arguments and dispatches to one module per command."""
import argparse
import importlib
import math
import sys

from . import __version__
from .errors import EnuvoError

__all__ = ["main", "build_parser"]

# command -> "module:function"; each function takes the parsed args and returns an exit code.
_COMMANDS = {
    "derive": "enuvo_gen.derive_cmd:run_derive",
    "verify": "enuvo_gen.derive_cmd:run_verify",
    "report": "enuvo_gen.derive_cmd:run_report",
    "generate": "enuvo_gen.codegen.generate:run_generate",
    "check": "enuvo_gen.codegen.generate:run_check",
    "simulate": "enuvo_gen.sim.cli:run_simulate",
    "sweep": "enuvo_gen.sim.cli:run_sweep",
    "rates": "enuvo_gen.sim.cli:run_rates",
    "export-c": "enuvo_gen.export:run_export",
    "design": "enuvo_gen.design:run_design",
}


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``enuvo-gen CMD: error: ...`` (exit 2), no usage block."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {' '.join(str(message).split())} (see {self.prog} --help)\n")


def _finite_positive(text):
    """A finite positive float (argparse type of export-c's --rate and --saturation)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a finite positive number, not {text!r}")
    return value


def _nonnegative_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 0 or value >= 2 ** 63:
        raise argparse.ArgumentTypeError(f"must be a whole number from 0 to 2^63 - 1, not {text!r}")
    return value


def _positive_int(text):
    value = _nonnegative_int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, not {text!r}")
    return value


def _add_params(p):
    p.add_argument("--params", metavar="FILE", default=None,
                   help="parameter file (TOML); default: the paper's values shipped with enuvo-gen")


def build_parser():
    parser = _Parser(prog="enuvo-gen", description=__doc__)
    parser.add_argument("--version", action="version", version=f"enuvo-gen {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("derive", help="numbers of the derived model at the given parameters")
    _add_params(p)
    p.add_argument("--json", action="store_true", help="print JSON (keys documented in the README)")

    p = sub.add_parser("verify", help="verdict on every equation the paper prints (Sections 2-5)")
    _add_params(p)
    p.add_argument("--json", action="store_true", help="print a JSON list of verdicts")

    p = sub.add_parser("report", help="write the derivation report (Markdown with LaTeX)")
    _add_params(p)
    p.add_argument("--out", metavar="FILE", default=None,
                   help="output file (default: generated/derivation_report.md)")

    p = sub.add_parser("generate", help="write CasADi functions, C sources and the report into generated/")
    _add_params(p)
    p.add_argument("--out", metavar="DIR", default=None, help="output folder (default: generated/)")
    p.add_argument("--templates", metavar="DIR", default=None,
                   help="folder whose templates override the shipped ones by name")

    p = sub.add_parser("check", help="exit 1 naming each generated file that is stale")
    _add_params(p)
    p.add_argument("--out", metavar="DIR", default=None, help="folder to check (default: generated/)")
    p.add_argument("--templates", metavar="DIR", default=None)

    p = sub.add_parser("simulate", help="run one of the paper's Section 6 scenarios")
    _add_params(p)
    p.add_argument("scenario", help="fig3, fig4, fig5 or fig6")
    p.add_argument("--model", metavar="DIR", default=None, help="generated model folder (default: generated/)")
    p.add_argument("--duration", type=float, default=None, metavar="S")
    p.add_argument("--rate", type=float, default=1000.0, metavar="HZ")
    p.add_argument("--continuous", action="store_true", help="continuous-time controller")
    p.add_argument("--saturation", type=float, default=None, metavar="AMPS",
                   help="clamp the applied current to +-AMPS (sampled-data runs only)")
    p.add_argument("--rtol", type=float, default=None, metavar="R",
                   help="relative tolerance of the continuous-time integrator (default 1e-6)")
    p.add_argument("--atol", type=float, default=None, metavar="A",
                   help="absolute tolerance of the continuous-time integrator (default 1e-9)")
    p.add_argument("--sgn-width", dest="sgn_width", type=float, default=None, metavar="W",
                   help="width of tanh(e/W) replacing the differentiator's sgn(e) in continuous time "
                        "(default 1e-6 rad)")
    p.add_argument("--plot", metavar="FILE.png", default=None)
    p.add_argument("--json", action="store_true")

    p = sub.add_parser("sweep", help="region of attraction and robustness to parameter errors")
    _add_params(p)
    p.add_argument("--model", metavar="DIR", default=None)
    p.add_argument("--plot", metavar="FILE.png", default=None)
    p.add_argument("--json", action="store_true")
    p.add_argument("--samples", type=_positive_int, default=200, help="Monte-Carlo samples for robustness")
    p.add_argument("--seed", type=_nonnegative_int, default=1)

    p = sub.add_parser("rates", help="lowest control rate at which each controller recovers (5, 60 deg)")
    _add_params(p)
    p.add_argument("--model", metavar="DIR", default=None, help="generated model folder (default: generated/)")
    p.add_argument("--max-rate", dest="max_rate", type=float, default=100_000.0, metavar="HZ",
                   help="top of the searched rate bracket (default 100000; bottom 50 Hz)")
    p.add_argument("--json", action="store_true", help="print JSON (keys in docs/simulation.md)")

    p = sub.add_parser("export-c", help="write a drop-in C controller package")
    _add_params(p)
    p.add_argument("--out", metavar="DIR", required=True)
    p.add_argument("--precision", choices=("float", "double"), default="float")
    p.add_argument("--rate", type=_finite_positive, default=1000.0, metavar="HZ")
    p.add_argument("--mode", choices=("bs_sf", "bs_est", "lq_est"), default=None,
                   help="controller mode (default lq_est, the designed mode; docs/design.md)")
    p.add_argument("--saturation", type=_finite_positive, default=None, metavar="AMPS")
    p.add_argument("--gains", choices=("design", "file"), default="design",
                   help="design: run `enuvo-gen design` at --rate (default); file: the gains in --params as "
                        "written (the paper's Section 6 gains by default: the paper variants)")
    p.add_argument("--allow-unstable", action="store_true",
                   help="export even when the controller does not balance the nominal plant (said in the README)")

    p = sub.add_parser("design", help="gains for the firmware rate: discrete LQR + placed velocity estimator")
    _add_params(p)
    p.add_argument("--rate", type=float, default=1000.0, metavar="HZ", help="controller rate (default 1000)")
    p.add_argument("--u-max", type=float, default=1.0, metavar="A",
                   help="current limit for Bryson's rule (default 1 A, assumed: the paper gives none)")
    p.add_argument("--theta-max", type=float, default=5.0, metavar="DEG",
                   help="tilt limit for Bryson's rule (default 5 deg)")
    p.add_argument("--out", metavar="FILE.toml", default=None,
                   help="write the parameter file with the designed gains (default: print it)")
    p.add_argument("--json", action="store_true", help="print the design and its provenance as JSON")
    return parser


def main(argv=None):
    """Run one command; every :class:`EnuvoError` and every OSError becomes one line on stderr."""
    args = build_parser().parse_args(argv)
    module_name, func_name = _COMMANDS[args.command].split(":")
    try:
        func = getattr(importlib.import_module(module_name), func_name)
        return int(func(args) or 0)
    except EnuvoError as exc:
        text = str(exc) if exc.exit_code != 2 else "\\n".join(str(exc).splitlines())  # bad input: one line
        print(f"enuvo-gen {args.command}: error: {text}", file=sys.stderr)
        return exc.exit_code
    except BrokenPipeError:
        raise
    except OSError as exc:  # a file-system failure no command anticipated: the path and the reason
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"enuvo-gen {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
