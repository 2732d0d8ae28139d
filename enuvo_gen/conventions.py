"""The conventions derive/ decided (orders, sizes, gain layout, modes), read from controller_config.json.

``derive/controller.py`` decides them, ``codegen/controller_config.py`` writes them into
``generated/controller_config.json``; every runtime consumer (simulator, export, command line, design,
bench, tests) reads them here instead of retyping a list or a slice. Plain JSON: importing this
module loads neither NumPy nor CasADi, so the command line can build its choices from it.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

from .resources import packaged_model_dir

__all__ = ["Conventions", "packaged_conventions", "read_conventions"]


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
    gains_used: Mapping[str, tuple[str, ...]]
    sizes: Mapping[str, int]

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> "Conventions":
        """The conventions of a parsed ``controller_config.json``."""
        modes = config["modes"]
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
            gains_used={m: tuple(modes[m].get("gains_used", config["gain_names"])) for m in modes},
            sizes=dict(config["sizes"]),
        )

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
