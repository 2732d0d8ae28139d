"""The one strict Jinja environment: shipped templates, optionally overridden by name from a folder.

Templates render in Jinja's ImmutableSandboxedEnvironment: a template (a user's override included) cannot reach
Python internals (``cycler.__init__.__globals__``), call unsafe methods or change the context it is given.
Every failure of a template (syntax, undefined name, an unsafe attribute, ``{{ 1/0 }}``, a template that
extends or includes itself, text that is not UTF-8) is one :class:`TemplateError` line (exit 2).
"""
from __future__ import annotations

import functools
import hashlib
import os
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

import jinja2
import jinja2.meta
import jinja2.sandbox

from ..errors import TemplateError
from ..io.resources import templates_dir
from ..io.trusted import UnreadableInput, read_bounded

__all__ = ["TEMPLATES_DIR", "environment", "render_template", "template_sha256", "template_inputs",
           "References"]

#: The shipped templates (``<thing>.<ext>.jinja``), package data ``enuvo_gen.templates``.
TEMPLATES_DIR = templates_dir()
#: Largest template read (the shipped ones are a few kB).
MAX_TEMPLATE_BYTES = 1 << 20


class _BoundedLoader(jinja2.FileSystemLoader):
    """FileSystemLoader whose files must be regular and at most :data:`MAX_TEMPLATE_BYTES` (a FIFO or a device
    named like a template in an override folder is refused, never read or silently skipped)."""

    def get_source(self, environment: jinja2.Environment, template: str) -> tuple[str, str, Any]:
        pieces = jinja2.loaders.split_template_path(template)
        for searchpath in self.searchpath:
            filename = os.path.join(searchpath, *pieces)
            if not os.path.lexists(filename):
                continue
            try:
                blob = read_bounded(filename, MAX_TEMPLATE_BYTES)
            except UnreadableInput as exc:
                raise TemplateError(f"template {filename}: {exc}") from None
            except OSError as exc:
                raise TemplateError(f"template {filename}: cannot read: {exc.strerror}") from None
            mtime = os.path.getmtime(filename)

            def uptodate(filename: str = filename, mtime: float = mtime) -> bool:
                try:
                    return os.path.getmtime(filename) == mtime
                except OSError:
                    return False
            return blob.decode("utf-8"), os.path.normpath(filename), uptodate
        raise jinja2.TemplateNotFound(template)


@lru_cache(maxsize=8)
def _environment(override: str | None) -> jinja2.Environment:
    search = [str(Path(override))] if override is not None else []
    search.append(str(TEMPLATES_DIR))
    return jinja2.sandbox.ImmutableSandboxedEnvironment(
        loader=_BoundedLoader(search),  # first folder holding the name wins
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        autoescape=False,
        auto_reload=True,
    )


def environment(templates_dir: str | None = None) -> jinja2.Environment:
    """The cached environment; ``templates_dir`` overrides shipped templates of the same name."""
    if templates_dir is not None and not Path(templates_dir).is_dir():
        problem = "is not a folder" if os.path.exists(templates_dir) else "does not exist"
        raise TemplateError(f"template folder {templates_dir} {problem}")
    return _environment(None if templates_dir is None else str(Path(templates_dir).resolve()))


def _source(env: jinja2.Environment, name: str) -> str:
    assert env.loader is not None
    try:
        source, _, _ = env.loader.get_source(env, name)
    except jinja2.TemplateNotFound:
        raise TemplateError(f"template {name} not found") from None
    except UnicodeDecodeError as exc:
        raise TemplateError(f"template {name}: not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise TemplateError(f"template {name}: cannot read: {exc.strerror}") from None
    return source


def template_sha256(name: str, templates_dir: str | None = None) -> str:
    """sha256 of the template text that renders with ``templates_dir`` (override or shipped)."""
    return hashlib.sha256(_source(environment(templates_dir), name).encode("utf-8")).hexdigest()


#: {sha256 of a template's text: the templates it imports or includes}: what :func:`template_inputs` found by
#: parsing, to serve again (a parse depends on the text alone; the environment's options are this module's).
References = dict[str, tuple[str, ...]]


def template_inputs(name: str, templates_dir: str | None = None,
                    references: References | None = None) -> dict[str, str]:
    """{template: sha256} of ``name`` and of every template it imports or includes, recursively.

    This is the provenance of a rendered file (banner, manifest): a change to a shared macro
    template shows as a change of every file that uses it. ``references``: a memo of earlier parses by
    text (read, and filled with each text parsed here; generate keeps it in its cache, so a warm run parses
    no template for its provenance).
    """
    env = environment(templates_dir)
    found: dict[str, str] = {}
    todo = [name]
    while todo:
        current = todo.pop()
        if current in found:
            continue
        source = _source(env, current)
        digest = found[current] = hashlib.sha256(source.encode("utf-8")).hexdigest()
        if references is not None and digest in references:
            todo.extend(references[digest])
            continue
        referenced = _referenced(templates_dir, current, source)
        if references is not None:
            references[digest] = referenced
        todo.extend(referenced)
    return found


@functools.cache
def _referenced(templates_dir: str | None, name: str, source: str) -> tuple[str, ...]:
    """The templates ``source`` (template ``name``) imports or includes, sorted. Memoised on the exact text:
    generate asks for the shared macro templates once per file it renders."""
    try:
        referenced = jinja2.meta.find_referenced_templates(environment(templates_dir).parse(source))
    except jinja2.TemplateSyntaxError as exc:
        raise TemplateError(f"template {name}: line {exc.lineno}: {exc.message}") from None
    return tuple(sorted(r for r in referenced if r is not None))


def render_template(name: str, context: Mapping[str, Any], templates_dir: str | None = None) -> str:
    """Render template ``name`` with the mapping ``context``; any Jinja failure is a TemplateError."""
    env = environment(templates_dir)
    try:
        return env.get_template(name).render(context)
    except jinja2.TemplateSyntaxError as exc:
        raise TemplateError(f"template {name}: line {exc.lineno}: {exc.message}") from None
    except jinja2.TemplateNotFound as exc:
        raise TemplateError(f"template {exc.name} not found (needed by {name})") from None
    except jinja2.UndefinedError as exc:
        raise TemplateError(f"template {name}: {exc.message}") from None
    except jinja2.sandbox.SecurityError as exc:
        raise TemplateError(f"template {name}: refused by the sandbox: {exc}") from None
    except jinja2.TemplateError as exc:
        raise TemplateError(f"template {name}: {exc}") from None
    except UnicodeDecodeError as exc:
        raise TemplateError(f"template {name} (or one it uses): not UTF-8 text (byte {exc.start})") from None
    except RecursionError:
        raise TemplateError(f"template {name}: extends or includes itself (endless recursion)") from None
    except OSError as exc:
        raise TemplateError(f"template {name}: cannot read: {exc.strerror}") from None
    except (TypeError, ValueError, ArithmeticError, LookupError, AttributeError) as exc:
        # e.g. an operator applied to a context value of the wrong kind, {{ 1/0 }}, a missing item
        raise TemplateError(f"template {name}: {type(exc).__name__}: {exc}") from None
