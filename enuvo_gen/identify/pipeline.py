"""Bench logs to a parameter file: read the logs, run each bench's estimator, combine with the fixed values, write the TOML.

Beyond the paper (docs/identify.md, "`enuvo-gen identify`"). :func:`identify_bench` is the library's entry
(the command line's too): each log's ``experiment`` column says which bench its rows are
(:data:`enuvo_gen.identify.combine.BENCH_ROUTINES`; one log per bench), the matching estimator runs on them, and
:func:`enuvo_gen.identify.combine.combine` turns the estimates and the fixed values into parameter values.
:func:`identified_toml` writes the input parameter file with those values replaced and an ``[identified]``
provenance table (each value's 95 % interval, its bench, log and formula; the logs' sha256; what was fixed; what
was not identified and why), in the schema :func:`enuvo_gen.params.load_parameters` reads, so that ``generate``,
``design`` and ``export-c --params`` take it as it is.
"""
import hashlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from .. import __version__
from ..errors import UsageError
from ..params import Parameters, check_derived, check_float_build, default_parameter_file, load_parameters
from ..params_toml import parameter_file_text
from ..sim.loader import load_model
from ..io.quoting import shell_word
from .bench import PendulumEstimate, WheelEstimate, estimate_pendulum, estimate_wheel
from .combine import BENCH_ROUTINES, BenchResult, combine
from .errors import LogError
from .imu import ImuEstimate, estimate_imu
from .log import EXPERIMENTS, Log, read_log

__all__ = ["BenchIdentification", "identify_bench", "parse_fixes", "identified_toml", "written_by_identify",
           "identify_command", "IDENTIFY_MARK"]

#: The start of the first line of every file identify writes (and of the only files it replaces).
IDENTIFY_MARK = "# Written by enuvo-gen "
_COMMAND_WORD = " identify "


@dataclass(frozen=True)
class BenchIdentification:
    """The result of :func:`identify_bench`: the parameter file read (``params``), the ``fixed`` values, the
    ``logs`` by bench (path as given, sha256, routines), each bench's estimate, and the ``result``."""

    params: Parameters
    fixed: Mapping[str, float]
    logs: Mapping[str, tuple[str, str, tuple[str, ...]]]
    wheel: WheelEstimate | None
    pendulum: PendulumEstimate | None
    imu: ImuEstimate | None
    result: BenchResult


def parse_fixes(texts: Sequence[str], params: Parameters) -> dict[str, float]:
    """``NAME=VALUE`` texts (``--fix``) as {plant key: float}: NAME one of the [plant] keys, VALUE a finite
    number (``float()``, never evaluated) in the key's range, each NAME once; UsageError naming the text."""
    rows = {row.key: row for row in params.table.plant}
    fixed: dict[str, float] = {}
    for text in texts:
        name, sep, raw = text.partition("=")
        name, raw = name.strip(), raw.strip()
        if not sep:
            raise UsageError(f"--fix {text!r}: expected NAME=VALUE (a [plant] key: {', '.join(rows)})")
        if name not in rows:
            raise UsageError(f"--fix {text!r}: {name!r} is not a [plant] key; one of {', '.join(rows)}")
        try:
            value = float(raw)
        except ValueError:
            raise UsageError(f"--fix {text!r}: {raw!r} is not a number") from None
        if not math.isfinite(value):
            raise UsageError(f"--fix {text!r}: {raw!r} is not finite")
        problem = rows[name].problem(value)
        if problem:
            raise UsageError(f"--fix {text!r}: {name} {problem} [{rows[name].unit}]")
        if name in fixed:
            raise UsageError(f"--fix {text!r}: {name} is fixed twice")
        fixed[name] = value
    return fixed


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _route(paths: Sequence[Path | str]) -> dict[str, tuple[Log, str]]:
    """{bench: (its log, the path as given)}: each log's rows of each bench; LogError for a log with none, or a
    bench in two logs."""
    found: dict[str, tuple[Log, str]] = {}
    for given in paths:
        log = read_log(given)
        used = False
        for bench, routines in BENCH_ROUTINES.items():
            if not any(log.rows_of(r).any() for r in routines):
                continue
            if bench in found:
                raise LogError(log.where(f"has rows of the {bench} bench ({', '.join(routines)}), and so has "
                                         f"{found[bench][1]}; give one log per bench", "experiment", 0))
            found[bench] = (log, str(given))
            used = True
        if not used:
            benches = ", ".join(r for routines in BENCH_ROUTINES.values() for r in routines)
            raise LogError(log.where(f"no rows of a bench routine ({benches}); identify reads bench logs (the "
                                     "closed-loop estimation from balancing logs is not built yet)", "experiment", 0))
    return found


def identify_bench(logs: Sequence[Path | str], params: Parameters | Path | str | None = None,
                   fixed: Mapping[str, float] | Sequence[str] = ()) -> BenchIdentification:
    """Identify what the bench ``logs`` determine (module docstring). ``params``: the parameter file whose values
    the result starts from (a loaded one, a path, or None: the paper's); ``fixed``: {plant key: value} or
    ``NAME=VALUE`` texts, the numbers measured by other means. Raises LogError, IdentificationError, UsageError."""
    if not isinstance(params, Parameters):
        params = load_parameters(params)
    if not logs:
        raise UsageError("no LOG given: identify reads one bench log or more")
    texts = [f"{k}={float(v)!r}" for k, v in fixed.items()] if isinstance(fixed, Mapping) else list(fixed)
    fix = parse_fixes(texts, params)
    plant = {**params.plant, **fix}
    functions = _derived_functions()
    _check_plant(params, params.plant, functions)   # before the work: what every --params command refuses
    routed = _route(logs)
    wheel = estimate_wheel(routed["wheel"][0]) if "wheel" in routed else None
    pendulum = estimate_pendulum(routed["pendulum"][0]) if "pendulum" in routed else None
    imu = estimate_imu(routed["imu"][0], g=plant["g"]) if "imu" in routed else None
    names = {bench: given for bench, (_, given) in routed.items()}
    result = combine(plant, fix, wheel=wheel, pendulum=pendulum, imu=imu, logs=names,
                     tilt_bias_deg=float(params.hardware.tilt_bias))
    written = {**plant, **{k: v.estimate.value for k, v in result.plant_values.items()}}
    _check_plant(replace(params, path=f"{params.path} with the identified values"), written, functions)
    sources = {}
    for bench, (log, given) in routed.items():
        routines = tuple(r for r in EXPERIMENTS if r in BENCH_ROUTINES[bench] and log.rows_of(r).any())
        sources[bench] = (given, _sha256(Path(given)), routines)
    return BenchIdentification(params, fix, sources, wheel, pendulum, imu, result)


def _derived_functions() -> Any:
    """The derived numbers' functions of the shipped model (generated/'s CasADi functions, no SymPy)."""
    return load_model().derived_functions()


def _check_plant(params: Parameters, plant: Mapping[str, float], functions: Any) -> None:
    """The derived-number checks of every ``--params`` command (params.check_derived, check_float_build) on
    ``plant`` (ParameterError naming ``params.path``): the identified file must be one the later commands take."""
    candidate = replace(params, plant=dict(plant))
    check_derived(candidate, functions)
    check_float_build(candidate, functions)


def identify_command(ident: BenchIdentification, out: str) -> str:
    """The ``enuvo-gen identify`` command line that reproduces ``ident`` (logs in bench order)."""
    parts = ["enuvo-gen identify"] + [shell_word(given) for given, _, _ in ident.logs.values()]
    if not _is_default(ident.params):
        parts.append(f"--params {shell_word(ident.params.path)}")
    parts += [f"--fix {k}={v!r}" for k, v in ident.fixed.items()] + [f"--out {shell_word(out)}"]
    return " ".join(parts)


def _is_default(params: Parameters) -> bool:
    return Path(params.path) == default_parameter_file()


def _key(name: str) -> str:
    """A bare TOML key for an estimate's name (``a/J_w`` -> ``a_over_J_w``)."""
    return name.replace("/", "_over_")


#: [identified]'s provenance entries, written by identified_toml (scalars and lists); every other entry is one
#: identified quantity, a table of :data:`ENTRY_FIELDS` (certify/sampling.py reads both).
PROVENANCE_KEYS = frozenset({"tool", "level", "source_parameter_file", "source_parameter_sha256", "logs", "log_sha256",
                             "log_benches", "fixed", "not_identified"})
#: The fields of an identified quantity's table; ``in_parameter_file`` false: a bench quantity with no [plant] key.
ENTRY_FIELDS = frozenset({"value", "low", "high", "sd", "unit", "bench", "log", "how", "in_parameter_file"})


def identified_toml(ident: BenchIdentification, out: str = "robot.toml") -> str:
    """The parameter file: ``ident.params`` with the fixed and identified [plant] values (and any [hardware] bound
    the IMU raised) replaced, each entry's ``source`` saying where its value comes from, and ``[identified]``."""
    params, result = ident.params, ident.result
    origin = shell_word(Path(params.path).name)
    header = [f"Written by enuvo-gen {__version__} identify from bench logs (beyond the paper; docs/identify.md).",
              f"Reproduce with: {identify_command(ident, out)}",
              "[plant] entries whose source starts with 'enuvo-gen identify' come from the logs; [identified] gives",
              "each one's 95 % interval, bench and formula, and what the logs could not identify."]
    values: dict[str, tuple[Any, str]] = {f"plant.{k}": (v, "fixed: enuvo-gen identify --fix") for k, v in ident.fixed.items()}
    for key, v in result.plant_values.items():
        e = v.estimate
        values[f"plant.{key}"] = (e.value, f"enuvo-gen identify: {v.bench} bench ({v.log}), 95 % "
                                           f"[{e.low:.6g}, {e.high:.6g}] {e.unit}")
    for key, (value, how) in result.hardware.items():
        values[f"hardware.{key}"] = (value, how)
    table: dict[str, Any] = {
        "tool": f"enuvo-gen {__version__} identify", "level": 0.95,
        "source_parameter_file": "enuvo-gen's paper.toml" if _is_default(params) else params.path,
        "source_parameter_sha256": params.sha256,
        "logs": [given for given, _, _ in ident.logs.values()],
        "log_sha256": [sha for _, sha, _ in ident.logs.values()],
        "log_benches": list(ident.logs),
        "fixed": sorted(ident.fixed),
        "not_identified": [f"{m.key}: {m.why}" for m in result.missing],
    }
    for v in result.values:
        e = v.estimate
        table[_key(v.key)] = {"value": e.value, "low": e.low, "high": e.high, "sd": e.sd, "unit": e.unit,
                              "bench": v.bench, "log": v.log, "how": v.how, "in_parameter_file": v.plant}

    def source(dotted: str) -> str:
        return "from enuvo-gen's paper.toml" if _is_default(params) else f"from {origin}"

    return parameter_file_text(params, header, source, values=values, tables={"identified": table})


def written_by_identify(head: bytes) -> bool:
    """True for the first bytes of a file :func:`identified_toml` wrote (only such a file may be replaced)."""
    first = head.split(b"\n", 1)[0].decode("utf-8", "replace")
    return first.startswith(IDENTIFY_MARK) and _COMMAND_WORD in first
