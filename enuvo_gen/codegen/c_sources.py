"""Render the C sources of both precisions: one table says which template renders which file.

Layout under ``generated/``: ``c/`` holds the ``double`` build, ``c_float/`` the ``float`` build.
Both folders define the same C names (``enuvo_plant_ode``, ``enuvo_controller_step``, ...), so
firmware compiles exactly one of them; the type differs, the API does not.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from enuvo_gen.derive.model import Model

from .. import __version__
from ..params import Parameters
from .c_context import as_mapping, banner, controller_context, floor_context, model_context, motor_context
from .c_printer import PRECISIONS, BodyMemo
from .jinja_env import References, render_template, template_inputs
from .specs import FunctionSpec

__all__ = ["CFile", "C_FILES", "FLOOR_C_FILES", "render_c_sources", "render_floor_sources"]


@dataclass(frozen=True)
class CFile:
    """``template`` renders ``file_name`` from the context called ``context``."""

    file_name: str
    template: str
    context: str   # "model", "controller" or "motor"


#: Which template renders which file (in every precision folder).
C_FILES = (
    CFile("enuvo_model.h", "model.h.jinja", "model"),
    CFile("enuvo_model.c", "model.c.jinja", "model"),
    CFile("enuvo_controller.h", "controller.h.jinja", "controller"),
    CFile("enuvo_controller.c", "controller.c.jinja", "controller"),
    CFile("enuvo_motor.h", "motor.h.jinja", "motor"),
    CFile("enuvo_motor.c", "motor.c.jinja", "motor"),
)

#: The real-floor plant's files (beyond the paper, docs/floor.md): rendered by ``generate`` only (render_all),
#: not by export-c, whose package they are not part of.
FLOOR_C_FILES = (
    CFile("enuvo_floor.h", "floor.h.jinja", "floor"),
    CFile("enuvo_floor.c", "floor.c.jinja", "floor"),
)


def render_c_sources(specs: Sequence[FunctionSpec], model: Model, params: Parameters,
                     config_dict: Mapping[str, Any], templates_dir: str | None = None,
                     cse: bool = True, bodies: BodyMemo | None = None, references: References | None = None
                     ) -> tuple[dict[str, bytes], dict[str, dict[str, str]]]:
    """Return ``(files, templates_used)``; ``bodies``: a memo of printed C bodies (:func:`enuvo_gen.codegen.c_printer.print_body`);
    ``references``: a memo of the templates' references (:func:`enuvo_gen.codegen.jinja_env.template_inputs`).

    ``files``: {relative path: bytes}; ``templates_used``: {relative path: {template: sha256}},
    the provenance the manifest and the banners record.
    """
    units = {row.key: row.unit for row in params.table.plant}   # the parameter table (derive/parameters.py)
    files: dict[str, bytes] = {}
    used: dict[str, dict[str, str]] = {}
    for precision in PRECISIONS:
        contexts = {
            "model": model_context(specs, model, params, precision, units, cse=cse, bodies=bodies),
            "controller": controller_context(specs, model, params, config_dict, precision, units, cse=cse,
                                             bodies=bodies),
            "motor": motor_context(specs, model, precision, cse=cse, bodies=bodies),
        }
        for entry in C_FILES:
            rel = f"{precision.folder}/{entry.file_name}"
            templates = template_inputs(entry.template, templates_dir, references)
            text = render_template(entry.template, as_mapping(contexts[entry.context]), templates_dir)
            head = banner(entry.file_name, __version__, params.sha256, templates, precision.name)
            files[rel] = (head + "\n" + text).encode("utf-8")
            used[rel] = templates
    return files, used


def render_floor_sources(specs: Sequence[FunctionSpec], params: Parameters, templates_dir: str | None = None,
                         cse: bool = True, bodies: BodyMemo | None = None, references: References | None = None
                         ) -> tuple[dict[str, bytes], dict[str, dict[str, str]]]:
    """:data:`FLOOR_C_FILES` of both precisions from the floor ``specs`` (codegen/specs.py:build_floor_specs),
    as :func:`render_c_sources` returns its files."""
    files: dict[str, bytes] = {}
    used: dict[str, dict[str, str]] = {}
    for precision in PRECISIONS:
        context = floor_context(specs, precision, cse=cse, bodies=bodies)
        for entry in FLOOR_C_FILES:
            rel = f"{precision.folder}/{entry.file_name}"
            templates = template_inputs(entry.template, templates_dir, references)
            text = render_template(entry.template, as_mapping(context), templates_dir)
            head = banner(entry.file_name, __version__, params.sha256, templates, precision.name)
            files[rel] = (head + "\n" + text).encode("utf-8")
            used[rel] = templates
    return files, used
