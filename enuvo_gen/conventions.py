"""The conventions derive/ decided (orders, sizes, gain layout, modes, rules), read from controller_config.json.

``derive/controller.py`` decides them, ``codegen/controller_config.py`` writes them into
``generated/controller_config.json``; every consumer (C context, simulator, export, command line,
design, bench, tests) reads them here instead of retyping a list, a slice or a rule. The two rules
the config carries are interpreted here once for every consumer that computes numbers
(:func:`signed_gains`, :meth:`Conventions.initial_controller_state`); the C context turns the same
rules into C text. Plain JSON: importing this module loads neither NumPy nor CasADi, so the command
line can build its choices from it.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping, Sequence

from .io.resources import packaged_model_dir

__all__ = ["Conventions", "ModeEntry", "InitialRuleEntry", "ParameterRow", "ParameterTable", "packaged_conventions",
           "read_conventions", "signed_gains"]


def signed_gains(gain_names: Sequence[str], gains: Sequence[float], g0: float,
                 signed_by_g0: Sequence[str]) -> list[float]:
    r"""``gains`` with each gain named in ``signed_by_g0`` set to copysign(|value|, g0).

    The one implementation of derive's sign rule (``derive/controller.py:GAINS_SIGNED_BY_G``): the
    update law needs :math:`\gamma_3 = \gamma_1/g` (Section 3.2, :math:`\dot V_3`), so a parameter
    file gives gamma_3's magnitude and g(0) of the nominal model its sign.
    """
    out = [float(v) for v in gains]
    for name in signed_by_g0:
        j = list(gain_names).index(name)
        out[j] = math.copysign(abs(out[j]), g0)
    return out


@dataclass(frozen=True)
class ModeEntry:
    """``modes.<name>`` of ``controller_config.json``: derive's :class:`derive.controller.Mode` record
    plus what the config derives from the law (gains and measurements it reads) and the file's gains."""

    name: str
    enum_value: int                  # the C enum value
    # what the law is (derive's record)
    law: str
    uses_estimates: bool
    gain_set: str
    # how it is named in documents and comments
    label: str
    equations: str
    # derived from the law's free symbols, and the parameter file's gains (gamma_3 signed)
    gains_used: tuple[str, ...]
    measurements_read: tuple[str, ...]
    gains: tuple[float, ...]

    @property
    def reads_measured_rates(self) -> bool:
        """The law reads measured rates (state feedback), not the differentiator estimates."""
        return not self.uses_estimates

    @classmethod
    def from_config(cls, name: str, entry: Mapping[str, Any]) -> "ModeEntry":
        return cls(name=name, enum_value=int(entry["enum_value"]), law=str(entry["law"]),
                   uses_estimates=bool(entry["uses_estimates"]), gain_set=str(entry["gain_set"]),
                   label=str(entry["label"]), equations=str(entry["equations"]),
                   gains_used=tuple(entry["gains_used"]), measurements_read=tuple(entry["measurements_read"]),
                   gains=tuple(float(v) for v in entry["gains"]))


@dataclass(frozen=True)
class InitialRuleEntry:
    """``initial_state.<name>`` of ``controller_config.json`` (derive's
    :class:`derive.controller.InitialRule`): ``kind`` ``"constant"`` (``value``), ``"g0"`` (``value`` is
    g(0) of the file's nominal plant) or ``"measurement"`` (the first value of ``measurement``)."""

    kind: str
    value: float
    measurement: str

    @classmethod
    def from_config(cls, where: str, entry: Mapping[str, Any]) -> "InitialRuleEntry":
        kind = entry.get("kind") if isinstance(entry, Mapping) else None
        if kind not in ("constant", "g0", "measurement"):
            raise ValueError(f"{where}: unknown initial rule {entry!r}")
        return cls(str(kind), float(entry.get("value", 0.0)), str(entry.get("measurement", "")))


#: How each range of the parameter table reads in a comment or a listing.
_RANGE_TEXT = {"positive": "> 0", "nonnegative": ">= 0", "any": "any sign"}


@dataclass(frozen=True)
class ParameterRow:
    """One entry of derive's parameter table (:class:`derive.parameters.ParameterEntry`) as
    ``controller_config.json``'s ``parameter_table`` carries it."""

    key: str
    unit: str
    range: str
    meaning: str

    @classmethod
    def from_config(cls, entry: Mapping[str, Any]) -> "ParameterRow":
        row = cls(str(entry["key"]), str(entry["unit"]), str(entry["range"]), str(entry["meaning"]))
        if row.range not in _RANGE_TEXT:
            raise ValueError(f"parameter_table: {row.key}: unknown range {row.range!r}")
        return row

    @property
    def range_text(self) -> str:
        """The range as a comment states it (``> 0``)."""
        return _RANGE_TEXT[self.range]

    def problem(self, value: float) -> str | None:
        """Why ``value`` is outside the range, or None."""
        if self.range == "positive" and not value > 0:
            return f"must be positive, got {value!r}"
        if self.range == "nonnegative" and not value >= 0:
            return f"must be zero or positive, got {value!r}"
        return None


@dataclass(frozen=True)
class ParameterTable:
    """The numbers a parameter file holds (derive/parameters.py): ``plant`` in the order of the plant vector,
    ``controller`` in the order of the gain vector (one table per gain set of ``gain_sets``, the modes' sets in
    the paper's order), ``lq`` the list K. Read by :mod:`enuvo_gen.params` (the file's keys, units, ranges),
    ``params --template``, the TOML writer and the C comments."""

    plant: tuple[ParameterRow, ...]
    controller: tuple[ParameterRow, ...]
    lq: ParameterRow
    gain_sets: tuple[str, ...]

    @classmethod
    def from_config(cls, table: Mapping[str, Any]) -> "ParameterTable":
        """The table of ``controller_config.json``'s ``parameter_table`` (or of
        :meth:`derive.model.Model.parameter_table`, the same plain data)."""
        return cls(plant=tuple(ParameterRow.from_config(e) for e in table["plant"]),
                   controller=tuple(ParameterRow.from_config(e) for e in table["controller"]),
                   lq=ParameterRow.from_config(table["lq"]), gain_sets=tuple(table["gain_sets"]))

    def units(self) -> dict[str, str]:
        """{key: unit} of the plant parameters and the gains."""
        return {row.key: row.unit for row in self.plant + self.controller}


@dataclass(frozen=True)
class Conventions:
    """The parameter-independent part of ``controller_config.json``.

    ``modes`` is the paper's order (Section 6: fig3 bs_sf, fig4 bs_est, fig5/6 lq_est),
    ``mode_enum`` the order of the C enum values 0, 1, 2; ``gains_used[mode]`` the gains the mode's
    law depends on (derived from the law's free symbols).
    """

    modes: tuple[str, ...]
    mode_enum: tuple[str, ...]
    plant_parameter_names: tuple[str, ...]
    plant_state_names: tuple[str, ...]
    lq_state_names: tuple[str, ...]
    measurement_names: tuple[str, ...]
    controller_state_names: tuple[str, ...]
    gain_names: tuple[str, ...]
    gain_groups: Mapping[str, tuple[str, ...]]
    gains_signed_by_g0: tuple[str, ...]
    mode_entries: Mapping[str, ModeEntry]
    initial_rules: Mapping[str, InitialRuleEntry]
    sizes: Mapping[str, int]
    parameter_table: ParameterTable

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> "Conventions":
        """The conventions of a parsed ``controller_config.json``."""
        rules = {name: InitialRuleEntry.from_config(f"initial_state.{name}", entry)
                 for name, entry in config["initial_state"].items()}
        for name, rule in rules.items():
            if rule.kind == "measurement" and rule.measurement not in config["measurement_names"]:
                raise ValueError(f"initial_state.{name}: {rule.measurement!r} is not a measurement")
        return cls(
            modes=tuple(config.get("mode_order", config["mode_enum"])),
            mode_enum=tuple(config["mode_enum"]),
            plant_parameter_names=tuple(config["plant_parameter_names"]),
            plant_state_names=tuple(config["plant_state_names"]),
            lq_state_names=tuple(config["lq_state_names"]),
            measurement_names=tuple(config["measurement_names"]),
            controller_state_names=tuple(config["controller_state_names"]),
            gain_names=tuple(config["gain_names"]),
            gain_groups={g: tuple(names) for g, names in config["gain_groups"].items()},
            gains_signed_by_g0=tuple(config["gains_signed_by_g0"]),
            mode_entries={m: ModeEntry.from_config(m, entry) for m, entry in config["modes"].items()},
            initial_rules=rules,
            sizes=dict(config["sizes"]),
            parameter_table=ParameterTable.from_config(config["parameter_table"]),
        )

    @property
    def gains_used(self) -> Mapping[str, tuple[str, ...]]:
        """Per mode, the gains its law depends on."""
        return {m: entry.gains_used for m, entry in self.mode_entries.items()}

    def mode(self, name: str) -> ModeEntry:
        """The record of mode ``name``."""
        return self.mode_entries[name]

    def signed_gains(self, gains: Sequence[float], g0: float) -> list[float]:
        """:func:`signed_gains` with this config's gain names and signed gains."""
        return signed_gains(self.gain_names, gains, g0, self.gains_signed_by_g0)

    def initial_controller_state(self, g0: float, y0: Mapping[str, float]) -> list[float]:
        """s(0) in ``controller_state_names`` order by the config's rules, with ``g0`` the nominal
        plant's g(0) (it may differ from the config's when a simulator is given another file) and
        ``y0`` the first measurement by name."""
        out = []
        for name in self.controller_state_names:
            rule = self.initial_rules[name]
            out.append(g0 if rule.kind == "g0" else float(y0[rule.measurement]) if rule.kind == "measurement"
                       else rule.value)
        return out

    def gain_index(self, name: str) -> int:
        """Index of gain ``name`` in the gain vector."""
        return self.gain_names.index(name)

    def group_indices(self, group: str) -> list[int]:
        """Indices in the gain vector of the gains of ``group`` (e.g. ``"lq"``, ``"wheel"``)."""
        return [self.gain_names.index(name) for name in self.gain_groups[group]]

    def z_in_x(self) -> list[int]:
        """For each entry of the LQ state z, its index in the plant state x."""
        return [self.plant_state_names.index(name) for name in self.lq_state_names]

    def y_in_x(self) -> list[int]:
        """For each entry of the measurement y, its index in the plant state x."""
        return [self.plant_state_names.index(name) for name in self.measurement_names]

    def mode_value(self, mode: str) -> int:
        """The C enum value of ``mode``."""
        return self.mode_enum.index(mode)

    @property
    def loop_state_size(self) -> int:
        """Size of the closed loop's state w = (s, x): controller state then plant state."""
        return self.sizes["controller_state"] + self.sizes["plant_state"]


def read_conventions(path: Path) -> Conventions:
    """The conventions of the ``controller_config.json`` at ``path``."""
    return Conventions.from_config(json.loads(Path(path).read_text()))


@lru_cache(maxsize=1)
def packaged_conventions() -> Conventions:
    """The conventions of the model shipped with enuvo-gen (``generated/controller_config.json``)."""
    return read_conventions(packaged_model_dir() / "controller_config.json")
