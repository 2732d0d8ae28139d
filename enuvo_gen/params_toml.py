"""Write a parameter file (TOML) in the parameter table's schema: the one writer of `params --template` and `design`.

Every entry is ``key = { value = ..., unit = "...", source = "..." }`` below a comment with its unit, range
and meaning, all from the table :mod:`enuvo_gen.params` read the file with (derive/parameters.py,
carried by ``controller_config.json``) and, for ``[hardware]``, from ``enuvo_gen/hardware.py``. Numbers are
written so that they read back as the same float; strings are TOML basic strings with every control
character escaped (:func:`enuvo_gen.io.quoting.toml_string`).
"""
import functools
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from .hardware import HARDWARE_KEYS
from .params import Parameters
from .io.quoting import toml_string

__all__ = ["toml_value", "parameter_file_text"]

def toml_value(v: Any) -> str:
    """TOML text of a bool, number (read back as the same float; integers stay integers), string or list."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        text = repr(v)
        return text if any(ch in text for ch in ".einf") else text + ".0"
    if isinstance(v, str):
        return toml_string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def _entries(rows: Sequence[tuple[str, Any, str, str, str]]) -> list[str]:
    """Entry lines of (key, value, unit, source, comment) rows, each below its comment, keys aligned."""
    width = max(len(key) for key, *_ in rows)
    out = []
    for key, value, unit, source, comment in rows:
        out.append(f"# {key}: [{unit}] {comment}")
        out.append(f"{key:<{width}} = {{ value = {toml_value(value)}, unit = {toml_string(unit)}, "
                   f"source = {toml_string(source)} }}")
    return out


def parameter_file_text(params: Parameters, header: Sequence[str], source: Callable[[str], str],
                        values: Mapping[str, tuple[Any, str]] | None = None,
                        notes: Mapping[str, Sequence[str]] | None = None,
                        tables: Mapping[str, Mapping[str, Any]] | None = None,
                        every_hardware_key: bool = True) -> str:
    """A parameter file holding ``params`` (every table: plant, controller.<set>, lq, hardware).

    ``header``: the comment lines on top (without ``#``); ``source(dotted key)``: each entry's ``source``
    text; ``values``: {dotted key: (value, source)} written instead of the file's (``design``'s gains);
    ``notes``: comment lines above a table, by table name; ``tables``: further tables written after the
    entries as plain ``key = value`` (one level of sub-tables), e.g. ``design``'s ``[design]``.
    ``every_hardware_key``: write every key of ``[hardware]`` (a template), or only those the hardware's design
    reads (``Hardware.keys_in_effect``: a current-mode design records no driver keys).
    """
    values, notes, table = values or {}, notes or {}, params.table
    lines = [f"# {line}" if line else "#" for line in header] + [""]
    row = functools.partial(_row, values, source)
    lines += _section("plant", [row("plant", r.key, params.plant[r.key], r.unit, f"{r.range_text}; {r.meaning}")
                                for r in table.plant], notes)
    for gain_set in table.gain_sets:
        lines += _gain_set_section(params, gain_set, row, notes)
    lines += _section("lq", [row("lq", table.lq.key, list(params.K), table.lq.unit,
                                 f"{table.lq.range_text}; {table.lq.meaning}")], notes)
    lines += _section("hardware", _hardware_rows(params, row, every_hardware_key), notes)
    for name, entries in (tables or {}).items():
        lines += _plain_table(name, entries)
    return "\n".join(lines).rstrip("\n") + "\n"


_Row = tuple[str, Any, str, str, str]


def _row(values: Mapping[str, tuple[Any, str]], source: Callable[[str], str], name: str, key: str, value: Any,
         unit: str, comment: str) -> _Row:
    """The entry row (key, value, unit, source, comment) of ``key`` in table ``name``: its value and source from
    ``values`` when given there, else ``value`` and ``source(dotted key)``."""
    dotted = f"{name}.{key}"
    value, how = values.get(dotted, (value, source(dotted)))
    return key, value, unit, how, comment


def _section(name: str, rows: list[_Row], notes: Mapping[str, Sequence[str]]) -> list[str]:
    """The lines of table ``name``: its notes as comments, the header, the entries, a blank line."""
    return [f"# {line}" for line in notes.get(name, ())] + [f"[{name}]"] + _entries(rows) + [""]


def _gain_set_section(params: Parameters, gain_set: str, row: Callable[..., _Row],
                      notes: Mapping[str, Sequence[str]]) -> list[str]:
    """The lines of ``[controller.<gain_set>]``: every controller key of the table with the set's value."""
    name = f"controller.{gain_set}"
    return _section(name, [row(name, r.key, params.gains[gain_set][r.key], r.unit, f"{r.range_text}; {r.meaning}")
                           for r in params.table.controller], notes)


def _plain_table(name: str, entries: Mapping[str, Any]) -> list[str]:
    """The lines of a further table as plain ``key = value`` (None left out), its sub-tables one level deep after
    its own keys, and a blank line."""
    lines = [f"[{name}]"]
    nested = {k: v for k, v in entries.items() if isinstance(v, Mapping)}
    lines += [f"{k} = {toml_value(v)}" for k, v in entries.items() if v is not None and k not in nested]
    for sub, inner in nested.items():
        lines += ["", f"[{name}.{sub}]"] + [f"{k} = {toml_value(v)}" for k, v in inner.items() if v is not None]
    lines.append("")
    return lines


def _hardware_rows(params: Parameters, row: Callable[..., tuple[str, Any, str, str, str]], every: bool = True
                   ) -> list[tuple[str, Any, str, str, str]]:
    """[hardware] (enuvo_gen/hardware.py: units, ranges, the stated assumptions) as entry rows (``every``: all
    keys; else the keys in effect)."""
    keys = None if every else set(params.hardware.keys_in_effect())
    out = []
    for spec in HARDWARE_KEYS:
        if keys is not None and spec.key not in keys:
            continue
        value = getattr(params.hardware, spec.key)
        if spec.kind == "choice":
            rule = "one of " + ", ".join(f'"{c}"' for c in spec.choices)
        else:
            value = bool(value) if spec.kind == "boolean" else int(value) if spec.kind == "integer" else float(value)
            rule = "true or false" if spec.kind == "boolean" else (
                f"{'whole number ' if spec.kind == 'integer' else ''}in [{spec.low:g}, {spec.high:g}]")
        if spec.voltage_only:
            rule += ' (read with driver = "voltage" only)'
        out.append(row("hardware", spec.key, value, spec.unit, rule))
    return out
