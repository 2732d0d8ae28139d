"""The identification log: one CSV format with units in its header, a bounded-memory validating reader, an atomic writer.

Beyond the paper (docs/identify.md, "The log format"). A log is UTF-8 text::

    # enuvo-gen log 1
    # rate_Hz = 1000
    # counts_per_rev = 1000
    t_s,gyro_radps,encoder_counts,u_cmd_A,u_meas_A,status,experiment
    0.000,0.0012,0,0.1,0.1013,0,wheel_steps
    ...

* line 1 is the format line :data:`FORMAT_LINE` exactly;
* then preamble lines ``# key = value`` (:data:`PREAMBLE`): ``rate_Hz`` (the declared sample rate) always,
  ``counts_per_rev`` when the log has ``encoder_counts``;
* then one header line: the column names of :data:`COLUMNS`, each ``quantity_unit`` in SI (``t_s``,
  ``tilt_rad``), in any order, each at most once, at least :data:`REQUIRED` of them;
* then one row per sample, comma separated, time strictly increasing at the declared rate.

The reader parses :data:`CHUNK_ROWS` rows at a time into NumPy arrays (never a Python object per cell for
the whole file), so a huge log is read in memory proportional to its numbers; :func:`iter_chunks` gives the
chunks themselves (memory bounded by one chunk). Every problem is one :class:`LogError` line
``FILE:LINE: column NAME: problem``.
"""
import csv
import itertools
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import numpy.typing as npt

from ..io.atomic import replace_file
from .errors import LogError

__all__ = ["FORMAT_LINE", "Column", "COLUMNS", "COLUMN_BY_NAME", "REQUIRED", "PREAMBLE", "EXPERIMENTS",
           "EXPERIMENT_ORDER", "JITTER", "RATE_TOLERANCE", "CHUNK_ROWS", "WRITER_MARK", "Log", "LogChunk", "iter_chunks", "read_log",
           "check_duration", "check_excitation", "write_log", "format_log", "LogReader", "log_written_by_enuvo_gen"]

#: The first line of every log: the format and its version.
FORMAT_LINE = "# enuvo-gen log 1"


@dataclass(frozen=True)
class Column:
    """One column of the format: ``name`` = ``quantity`` + ``_`` + ``unit`` (a unitless one is its quantity),
    ``kind`` ``"float"``, ``"int"`` or ``"name"`` (one of :data:`EXPERIMENTS`), and what it holds."""

    quantity: str
    unit: str
    kind: str
    meaning: str

    @property
    def name(self) -> str:
        return self.quantity if self.unit == "1" else f"{self.quantity}_{self.unit}"


#: Every column a log may have, in the order the writer writes them. Angles follow derive/lagrangian.py:
#: theta the body's tilt from the vertical, phi the wheel's angle relative to the body, u the current of the
#: torque a*u on phi (a referred to the wheel).
COLUMNS = (
    Column("t", "s", "float", "time of the sample (any origin, strictly increasing)"),
    Column("tilt", "rad", "float", "the IMU's tilt estimate of theta, the body's angle from the vertical"),
    Column("acc_x", "mps2", "float", "raw accelerometer along the body's forward axis [m/s^2] (at rest tilted "
                                     "by theta: -g sin theta)"),
    Column("acc_z", "mps2", "float", "raw accelerometer along the body's up axis [m/s^2] (at rest: g cos theta)"),
    Column("gyro", "radps", "float", "raw rate gyro about the axle: theta' plus its bias [rad/s]"),
    Column("phi", "rad", "float", "wheel angle relative to the body (the encoder converted)"),
    Column("encoder", "counts", "int", "raw encoder count of phi (counts_per_rev counts per turn of phi)"),
    Column("u_cmd", "A", "float", "commanded motor current of this period"),
    Column("u_meas", "A", "float", "measured motor current (current sense) at the sample"),
    Column("duty", "1", "float", "PWM duty of a voltage-mode driver, in [-1, 1]"),
    Column("v_supply", "V", "float", "measured supply voltage (optional)"),
    Column("speed_cmd", "mps", "float", "the speed command of the supervisor"),
    Column("pose", "rad", "float", "the known tilt theta the body is held at (imu_rest rows: the fixture's angle)"),
    Column("status", "1", "int", "the controller's status code (0 = OK, enuvo_gen/c_names.py:STATUS_CODES)"),
    Column("experiment", "1", "name", "the routine that produced the row (EXPERIMENTS)"),
)
COLUMN_BY_NAME = {c.name: c for c in COLUMNS}
_BY_QUANTITY = sorted(COLUMNS, key=lambda c: -len(c.quantity))   # longest first: u_cmd before u

#: Columns every log has.
REQUIRED = ("t_s", "status", "experiment")

#: The preamble's keys: (meaning, parser name). rate_Hz is required; counts_per_rev with encoder_counts.
PREAMBLE = {
    "rate_Hz": "the declared sample rate [Hz] (> 0)",
    "counts_per_rev": "encoder counts per revolution of phi (integer > 0)",
    "written_by": "who wrote the log (enuvo-gen's writer says enuvo-gen; a firmware may name itself)",
    "source": "free text: the robot, the firmware, the date",
}

#: The routines a row may come from (the ``experiment`` column), with what each is.
EXPERIMENTS = {
    "idle": "nothing commanded (start-up, between routines)",
    "wheel_steps": "body held still, wheel in the air: current steps (identify/bench.py:estimate_wheel)",
    "wheel_chirp": "body held still, wheel in the air: a current chirp (identify/bench.py:estimate_wheel)",
    "pendulum_wheel_held": "robot upside down, wheel clamped, body released from a few degrees",
    "pendulum_wheel_locked": "robot upside down on a pivot through the axle, wheel locked to the body",
    "imu_rest": "robot at rest in known orientations, pose_rad each (identify/imu.py:estimate_imu)",
    "balance": "balancing, no excitation",
    "balance_experiment": "balancing with the designed excitation on the speed command",
}

#: Largest deviation of one time step from the declared period, as a fraction of the period: a firmware's
#: timer jitter is far below it, one lost sample (a step of two periods) far above.
JITTER = 0.25
#: Largest deviation of the mean period over the log from the declared period (a fraction): a crystal is
#: within 1e-4, a wrongly declared rate (980 Hz declared 1000) is not.
RATE_TOLERANCE = 0.01
#: Rows parsed at once.
CHUNK_ROWS = 1 << 14
#: The preamble line enuvo-gen's writer puts into every log it writes (and the only logs it overwrites).
WRITER_MARK = "# written_by = enuvo-gen"
_MAX_PREAMBLE_LINES = 64


@dataclass(frozen=True)
class LogChunk:
    """Consecutive rows of a log: ``columns`` name -> array (float64, int64; ``experiment`` holds indices into
    ``experiment_names``), ``lines`` the file line of each row."""

    columns: Mapping[str, npt.NDArray[Any]]
    lines: npt.NDArray[np.int64]


@dataclass(frozen=True)
class Log:
    """A validated log: the preamble's numbers and the columns as arrays.

    ``columns``: header name -> array over the rows (float64 for ``float`` columns, int64 for ``int`` ones,
    int64 indices into :data:`EXPERIMENT_ORDER` for ``experiment``); ``lines``: the file line of each row.
    """

    path: Path
    rate_hz: float
    counts_per_rev: int | None
    columns: Mapping[str, npt.NDArray[Any]]
    lines: npt.NDArray[np.int64]
    header_line: int = 0
    preamble: Mapping[str, str] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.lines.size)

    @property
    def t(self) -> npt.NDArray[np.float64]:
        return self.columns["t_s"]

    def has(self, name: str) -> bool:
        return name in self.columns

    def where(self, message: str, column: str, row: int = -1) -> str:
        """``FILE:LINE: column NAME: message`` for row ``row`` (default: the last row)."""
        line = int(self.lines[row]) if len(self) else 0
        return f"{self.path}:{line}: column {column}: {message}"

    def channel(self, *names: str) -> tuple[str, npt.NDArray[Any]]:
        """The first of ``names`` the log has, and its array; LogError naming all of them when none."""
        for name in names:
            if name in self.columns:
                return name, self.columns[name]
        raise _error(self.path, self.header_line, " or ".join(names), "missing from the header; this estimate needs it")

    @property
    def phi(self) -> npt.NDArray[np.float64]:
        r""":math:`\phi` [rad]: ``phi_rad``, or ``encoder_counts`` times :math:`2\pi/\mathrm{counts\_per\_rev}`."""
        name, values = self.channel("phi_rad", "encoder_counts")
        if name == "phi_rad":
            return values
        assert self.counts_per_rev is not None   # the reader requires it with encoder_counts
        return values.astype(np.float64) * (2.0 * math.pi / self.counts_per_rev)

    @property
    def phi_quantum(self) -> float:
        """The resolution of :attr:`phi` [rad]: one count, or 0 when the log gives phi_rad."""
        return 2.0 * math.pi / self.counts_per_rev if "encoder_counts" in self.columns and self.counts_per_rev else 0.0

    def rows_of(self, experiment: str) -> npt.NDArray[np.bool_]:
        """Mask of the rows whose ``experiment`` is ``experiment``."""
        return self.columns["experiment"] == EXPERIMENT_ORDER.index(experiment)

    def select(self, mask: npt.NDArray[np.bool_]) -> "Log":
        """The rows of ``mask`` (the same preamble)."""
        return Log(self.path, self.rate_hz, self.counts_per_rev,
                   {k: v[mask] for k, v in self.columns.items()}, self.lines[mask], self.header_line, self.preamble)


#: The order of :data:`EXPERIMENTS`: the ``experiment`` column's integer codes.
EXPERIMENT_ORDER = tuple(EXPERIMENTS)


def _error(path: Path, line: int, column: str, message: str) -> LogError:
    return LogError(f"{path}:{line}: column {column}: {message}" if column else f"{path}:{line}: {message}")


def _classify_header(path: Path, line: int, names: Sequence[str]) -> list[Column]:
    """The Column of each header name; LogError for an unknown name, a differing unit, a duplicate, a missing one."""
    found: list[Column] = []
    for raw in names:
        name = raw.strip()
        column = COLUMN_BY_NAME.get(name)
        if column is None:
            same = next((c for c in _BY_QUANTITY if name.startswith(c.quantity + "_") or name == c.quantity), None)
            if same is not None:
                unit = name[len(same.quantity) + 1:] or "(none)"
                raise _error(path, line, name, f"unit {unit!r} differs from the format's {same.unit!r}: "
                             f"convert to {same.name}")
            raise _error(path, line, name or "(empty)",
                         f"unknown column; the format has {', '.join(COLUMN_BY_NAME)}")
        if column in found:
            raise _error(path, line, name, "appears twice in the header")
        found.append(column)
    for name in REQUIRED:
        if name not in {c.name for c in found}:
            raise _error(path, line, name, "missing from the header (every log has " + ", ".join(REQUIRED) + ")")
    return found


def _parse_preamble(path: Path, lines: Sequence[str]) -> dict[str, str]:
    values: dict[str, str] = {}
    for number, text in enumerate(lines, start=2):
        body = text[1:].strip()
        key, sep, value = body.partition("=")
        key, value = key.strip(), value.strip()
        if not sep or key not in PREAMBLE:
            raise _error(path, number, "", f"preamble line {text.strip()!r}: expected '# key = value' with key one "
                         f"of {', '.join(PREAMBLE)}")
        if key in values:
            raise _error(path, number, "", f"preamble key {key} appears twice")
        values[key] = value
    return values


def _positive_number(path: Path, line: int, key: str, text: str, integer: bool) -> float:
    try:
        value = float(int(text)) if integer else float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise _error(path, line, "", f"preamble {key} = {text!r}: must be a {'whole ' if integer else ''}number > 0")
    return value


class LogReader:
    """The state of one pass over a log: the preamble, the header's columns and the running time checks."""

    def __init__(self, path: Path, handle: BinaryIO) -> None:
        self.path = path
        self.handle = handle
        self.line = 0
        first = self._next_line()
        if first is None or first.rstrip("\r\n") != FORMAT_LINE:
            raise _error(path, 1, "", f"not an enuvo-gen log: the first line must be {FORMAT_LINE!r}")
        preamble_lines: list[str] = []
        header: str | None = None
        while True:
            text = self._next_line()
            if text is None:
                raise _error(path, self.line, "", "no header line (the column names) after the preamble")
            if not text.startswith("#"):
                header = text
                break
            if len(preamble_lines) >= _MAX_PREAMBLE_LINES:
                raise _error(path, self.line, "", f"more than {_MAX_PREAMBLE_LINES} preamble lines")
            preamble_lines.append(text)
        self.preamble = _parse_preamble(path, preamble_lines)
        self.header_line = self.line
        self.columns = _classify_header(path, self.line, next(csv.reader([header])))
        if "rate_Hz" not in self.preamble:
            raise _error(path, 2, "", "preamble has no rate_Hz (the declared sample rate)")
        rate_line = 2 + list(self.preamble).index("rate_Hz")
        self.rate_hz = _positive_number(path, rate_line, "rate_Hz", self.preamble["rate_Hz"], integer=False)
        self.counts_per_rev: int | None = None
        if "counts_per_rev" in self.preamble:
            cpr_line = 2 + list(self.preamble).index("counts_per_rev")
            self.counts_per_rev = int(_positive_number(path, cpr_line, "counts_per_rev",
                                                       self.preamble["counts_per_rev"], integer=True))
        if any(c.name == "encoder_counts" for c in self.columns) and self.counts_per_rev is None:
            raise _error(path, self.header_line, "encoder_counts", "needs the preamble's counts_per_rev")
        self.period = 1.0 / self.rate_hz
        self.last_t: float | None = None
        self.first_t: float | None = None
        self.rows = 0

    def _next_line(self) -> str | None:
        raw = self.handle.readline()
        if not raw:
            return None
        self.line += 1
        return self._decode(raw, self.line)

    def _decode(self, raw: bytes, line: int) -> str:
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise _error(self.path, line, "", "not UTF-8 text") from None

    def chunks(self, chunk_rows: int) -> Iterator[LogChunk]:
        width = len(self.columns)
        while True:
            first_line = self.line + 1
            raw = list(itertools.islice(self.handle, chunk_rows))
            try:
                texts = [line.decode("utf-8") for line in raw]
            except UnicodeDecodeError:
                texts = [self._decode(line, first_line + k) for k, line in enumerate(raw)]   # raises at its line
            del raw
            self.line += len(texts)
            if not texts:
                return
            rows = list(csv.reader(texts))   # one reader per chunk: a line holds no quoted newline (checked below)
            if len(rows) != len(texts):
                raise _error(self.path, first_line, "", "a quoted field spans lines; the format has none")
            for k, row in enumerate(rows if set(map(len, rows)) != {width} else ()):
                if len(row) != width:
                    what = "empty line inside the rows" if not row else f"{len(row)} fields, the header has {width}"
                    raise _error(self.path, first_line + k, "", what)
            lines = np.arange(first_line, first_line + len(rows), dtype=np.int64)
            yield self._convert(rows, lines)
            if len(texts) < chunk_rows:
                return

    def _convert(self, rows: list[list[str]], lines: npt.NDArray[np.int64]) -> LogChunk:
        cells = list(zip(*rows))
        columns: dict[str, npt.NDArray[Any]] = {}
        for column, values in zip(self.columns, cells):
            columns[column.name] = self._column(column, values, lines)
        self._check_time(columns["t_s"], lines)
        self.rows += len(rows)
        return LogChunk(columns, lines)

    def _column(self, column: Column, values: Sequence[str], lines: npt.NDArray[np.int64]) -> npt.NDArray[Any]:
        if column.kind == "name":
            names, codes = np.unique(np.char.strip(np.asarray(values, dtype=np.str_)), return_inverse=True)
            known = np.asarray([EXPERIMENT_ORDER.index(n) if n in EXPERIMENTS else -1 for n in names.tolist()])
            bad = np.flatnonzero(known[codes] < 0)
            if bad.size:
                k = int(bad[0])
                raise _error(self.path, int(lines[k]), column.name,
                             f"{values[k].strip()!r} is not a routine; one of {', '.join(EXPERIMENTS)}")
            return known[codes].astype(np.int64)
        dtype = np.int64 if column.kind == "int" else np.float64
        parse = int if column.kind == "int" else float
        try:   # float()/int() of each cell: parses Python's number syntax only, never evaluates
            array = np.fromiter(map(parse, values), dtype=dtype, count=len(values))
        except (ValueError, OverflowError):
            for k, value in enumerate(values):   # the first cell that does not parse, for its line
                try:
                    np.asarray([parse(value)], dtype=dtype)
                except (ValueError, OverflowError):
                    what = "a whole number" if column.kind == "int" else "a number"
                    raise _error(self.path, int(lines[k]), column.name, f"{value.strip()!r} is not {what}") from None
            raise   # pragma: no cover - the loop above finds the cell
        if column.kind == "float":
            bad = np.flatnonzero(~np.isfinite(array))
            if bad.size:
                k = int(bad[0])
                raise _error(self.path, int(lines[k]), column.name, f"{values[k].strip()!r} is not finite")
        return array

    def _check_time(self, t: npt.NDArray[np.float64], lines: npt.NDArray[np.int64]) -> None:
        previous = np.concatenate(([self.last_t], t[:-1])) if self.last_t is not None else t[:-1]
        current = t if self.last_t is not None else t[1:]
        at = lines if self.last_t is not None else lines[1:]
        step = current - previous
        back = np.flatnonzero(step <= 0)
        if back.size:
            k = int(back[0])
            raise _error(self.path, int(at[k]), "t_s", f"time {current[k]!r} s is not after the previous "
                         f"row's {previous[k]!r} s (time must increase)")
        off = np.flatnonzero(np.abs(step - self.period) > JITTER * self.period)
        if off.size:
            k = int(off[0])
            raise _error(self.path, int(at[k]), "t_s", f"step {step[k] * 1e3:.6g} ms differs from the declared "
                         f"period {self.period * 1e3:.6g} ms (rate_Hz = {self.rate_hz:g}) by more than "
                         f"{JITTER:.0%}" + (" (a lost sample?)" if step[k] > 1.5 * self.period else ""))
        if self.first_t is None:
            self.first_t = float(t[0])
        self.last_t = float(t[-1])


def _open(path: Path) -> BinaryIO:
    try:
        if not path.is_file():
            raise _error(path, 0, "", "is not a regular file" if path.exists() else "does not exist")
        return open(path, "rb")
    except OSError as exc:
        raise _error(path, 0, "", f"cannot read: {exc.strerror or exc}") from None


def iter_chunks(path: Path | str, chunk_rows: int = CHUNK_ROWS) -> Iterator[tuple[LogReader, LogChunk]]:
    """Validate ``path`` and yield ``(reader, chunk)`` for every :data:`CHUNK_ROWS` rows: memory bounded by one
    chunk. The reader holds the preamble (``rate_hz``, ``counts_per_rev``, ``columns``). Every problem raises
    :class:`LogError` when its chunk is reached; the mean rate is checked after the last chunk."""
    path = Path(path)
    with _open(path) as handle:
        reader = LogReader(path, handle)
        for chunk in reader.chunks(chunk_rows):
            yield reader, chunk
        if reader.rows >= 2 and reader.first_t is not None and reader.last_t is not None:
            mean = (reader.last_t - reader.first_t) / (reader.rows - 1)
            if abs(mean - reader.period) > RATE_TOLERANCE * reader.period:
                raise _error(path, reader.line, "t_s", f"mean period {mean * 1e3:.6g} ms over the log is not the "
                             f"declared {reader.period * 1e3:.6g} ms (rate_Hz = {reader.rate_hz:g}) within "
                             f"{RATE_TOLERANCE:.0%}: declare the rate the firmware ran at")


def read_log(path: Path | str, min_duration_s: float = 0.0, chunk_rows: int = CHUNK_ROWS) -> Log:
    """Read and validate a whole log into arrays (memory: the numbers, plus one chunk of text).

    ``min_duration_s``: refuse a log whose time span is shorter (:func:`check_duration`). A log needs at
    least two rows (one period)."""
    path = Path(path)
    parts: list[LogChunk] = []
    reader: LogReader | None = None
    for reader, chunk in iter_chunks(path, chunk_rows):
        parts.append(chunk)
    if reader is None or not parts:
        raise _error(path, 0, "", "has no rows after the header")
    names = [c.name for c in reader.columns]
    columns = {name: np.concatenate([p.columns[name] for p in parts]) for name in names}
    lines = np.concatenate([p.lines for p in parts])
    log = Log(path, reader.rate_hz, reader.counts_per_rev, columns, lines, reader.header_line, dict(reader.preamble))
    check_duration(log, max(min_duration_s, 1.0 / reader.rate_hz), "a log")
    return log


def check_duration(log: Log, min_duration_s: float, what: str) -> None:
    """LogError when the rows of ``log`` span less than ``min_duration_s`` [s] (``what`` says whose minimum)."""
    span = float(log.t[-1] - log.t[0]) if len(log) else 0.0
    if len(log) < 2 or span < min_duration_s * (1 - 1e-9):
        raise LogError(log.where(f"{len(log)} rows span {span:.6g} s; {what} needs at least "
                                 f"{min_duration_s:.6g} s", "t_s"))


def check_excitation(log: Log, column: str, values: npt.NDArray[Any], min_span: float, unit: str,
                     what: str) -> None:
    """LogError when ``values`` (the rows' ``column``) vary by less than ``min_span`` peak to peak: a log too
    quiet for ``what``."""
    span = float(np.ptp(values)) if values.size else 0.0
    if span < min_span:
        raise LogError(log.where(f"varies by {span:.6g} {unit} only; {what} needs at least {min_span:.6g} {unit} "
                                 f"peak to peak (too quiet)", column))


def _cell(column: Column, value: Any) -> str:
    if column.kind == "int":
        return str(int(value))
    return f"{float(value):.12g}"


def format_log(columns: Mapping[str, npt.ArrayLike], *, rate_hz: float, experiment: str | Sequence[str],
               counts_per_rev: int | None = None, source: str | None = None) -> bytes:
    """The bytes of a log (the module's format) of ``columns`` (name -> values, :data:`COLUMNS`' names; ``status``
    is 0 where not given), every row's ``experiment`` (one name for all rows, or one per row). Floats are
    written with 12 significant digits. Raises ValueError for an unknown column or mismatched lengths."""
    arrays = _column_arrays(columns)
    n = int(arrays["t_s"].size)
    arrays.setdefault("status", np.zeros(n, dtype=np.int64))
    names = [experiment] * n if isinstance(experiment, str) else list(experiment)
    _check_rows(arrays, names, n)
    _check_preamble_values(arrays, counts_per_rev, source)
    order = [c for c in COLUMNS if c.name in arrays]
    head = _preamble(order, rate_hz, counts_per_rev, source)
    text_columns = [[_cell(c, v) for v in arrays[c.name].tolist()] for c in order] + [names]
    body = "\n".join(",".join(row) for row in zip(*text_columns))
    return ("\n".join(head) + "\n" + body + ("\n" if n else "")).encode("utf-8")


def _column_arrays(columns: Mapping[str, npt.ArrayLike]) -> dict[str, npt.NDArray[Any]]:
    """``columns`` as arrays; ValueError for a name that is not a column of the format (``experiment`` is given
    apart) and for columns without ``t_s``."""
    unknown = [name for name in columns if name not in COLUMN_BY_NAME or name == "experiment"]
    if unknown:
        raise ValueError(f"unknown log columns {unknown}; the format has {list(COLUMN_BY_NAME)}")
    arrays = {name: np.asarray(values) for name, values in columns.items()}
    if "t_s" not in arrays:
        raise ValueError("a log needs t_s")
    return arrays


def _check_rows(arrays: Mapping[str, npt.NDArray[Any]], names: Sequence[str], n: int) -> None:
    """ValueError unless every row's experiment is one of :data:`EXPERIMENTS` and every column (and the
    experiments) has ``n`` values."""
    if any(name not in EXPERIMENTS for name in set(names)):
        raise ValueError(f"experiment must be one of {list(EXPERIMENTS)}")
    if any(a.shape != (n,) for a in arrays.values()) or len(names) != n:
        raise ValueError(f"every column must have {n} values (t_s's)")


def _check_preamble_values(arrays: Mapping[str, npt.NDArray[Any]], counts_per_rev: int | None,
                           source: str | None) -> None:
    """ValueError when ``encoder_counts`` is given without ``counts_per_rev`` or ``source`` is not one line."""
    if "encoder_counts" in arrays and counts_per_rev is None:
        raise ValueError("encoder_counts needs counts_per_rev")
    for text in (source or "",):
        if "\n" in text or "\r" in text:
            raise ValueError("source must be one line")


def _preamble(order: Sequence[Column], rate_hz: float, counts_per_rev: int | None, source: str | None) -> list[str]:
    """The lines before the rows: the format line, the rate, the writer's mark, the encoder's counts and the
    source when given, and the header of the ``order``'s columns then ``experiment``."""
    head = [FORMAT_LINE, f"# rate_Hz = {rate_hz:.12g}", WRITER_MARK]
    if counts_per_rev is not None:
        head.append(f"# counts_per_rev = {int(counts_per_rev)}")
    if source:
        head.append(f"# source = {source}")
    head.append(",".join([c.name for c in order] + ["experiment"]))
    return head


def log_written_by_enuvo_gen(head: bytes) -> bool:
    """An existing file is ours when it starts with the format line and its preamble has :data:`WRITER_MARK`."""
    lines = head.split(b"\n", _MAX_PREAMBLE_LINES + 2)
    if not lines or lines[0].rstrip(b"\r") != FORMAT_LINE.encode():
        return False
    for line in lines[1:_MAX_PREAMBLE_LINES + 1]:
        if not line.startswith(b"#"):
            return False
        if line.rstrip(b"\r") == WRITER_MARK.encode():
            return True
    return False


def write_log(path: Path | str, columns: Mapping[str, npt.ArrayLike], *, rate_hz: float,
              experiment: str | Sequence[str], counts_per_rev: int | None = None, source: str | None = None,
              option: str = "--out") -> Path:
    """Write :func:`format_log`'s bytes to ``path`` atomically (a temporary sibling renamed into place).

    An existing ``path`` is replaced only when enuvo-gen wrote it (its preamble has :data:`WRITER_MARK`): a
    log a robot recorded is never overwritten (OutputError, exit 2)."""
    data = format_log(columns, rate_hz=rate_hz, experiment=experiment, counts_per_rev=counts_per_rev, source=source)
    return replace_file(Path(os.fspath(path)), data, log_written_by_enuvo_gen, option)
