"""The one strict Jinja environment: shipped templates, optionally overridden by name from a folder."""
import hashlib
from functools import lru_cache
from pathlib import Path

import jinja2

from .. import REPO_ROOT
from ..errors import TemplateError

__all__ = ["TEMPLATES_DIR", "environment", "render_template", "template_sha256"]

#: The shipped templates (``<thing>.<ext>.jinja``).
TEMPLATES_DIR = REPO_ROOT / "templates"


@lru_cache(maxsize=8)
def _environment(override):
    search = [str(Path(override))] if override is not None else []
    search.append(str(TEMPLATES_DIR))
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(search),  # first folder holding the name wins
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        autoescape=False,
        auto_reload=True,
    )


def environment(templates_dir=None):
    """The cached environment; ``templates_dir`` overrides shipped templates of the same name."""
    if templates_dir is not None and not Path(templates_dir).is_dir():
        raise TemplateError(f"template folder {templates_dir} does not exist")
    return _environment(None if templates_dir is None else str(Path(templates_dir).resolve()))


def _source(env, name):
    try:
        source, _, _ = env.loader.get_source(env, name)
    except jinja2.TemplateNotFound:
        raise TemplateError(f"template {name} not found") from None
    return source


def template_sha256(name, templates_dir=None):
    """sha256 of the template text that renders with ``templates_dir`` (override or shipped)."""
    return hashlib.sha256(_source(environment(templates_dir), name).encode("utf-8")).hexdigest()


def render_template(name, context, templates_dir=None):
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
    except jinja2.TemplateError as exc:
        raise TemplateError(f"template {name}: {exc}") from None
    except TypeError as exc:  # e.g. an operator applied to a context value of the wrong kind
        raise TemplateError(f"template {name}: {exc}") from None
