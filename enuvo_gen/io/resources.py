"""Where the shipped data lives: templates, the paper's parameter file and the default generated model.

The checkout keeps ``templates/`` and ``generated/`` at its top (the design card's layout); the build maps
them into the package as ``enuvo_gen.templates`` and ``enuvo_gen.generated`` (pyproject.toml,
``[tool.setuptools.package-dir]``), so the same import names find them in an editable install and in a
wheel. Nothing here looks at the source checkout or the current folder.
"""
import importlib.util
from importlib.resources import files
from pathlib import Path

__all__ = ["package_folder", "templates_dir", "packaged_model_dir", "derive_sources"]


def package_folder(package: str) -> Path:
    """The folder on disk of the (data or namespace) package ``package``.

    A real folder (not a Traversable) because Jinja's file loader and CasADi's ``Function.load`` need
    paths. Raises FileNotFoundError naming the package if it is not installed.
    """
    spec = importlib.util.find_spec(package)
    locations = list(spec.submodule_search_locations or []) if spec is not None else []
    for location in locations:
        if Path(location).is_dir():
            return Path(location)
    raise FileNotFoundError(f"package data {package} is not installed (reinstall enuvo-gen)")


def templates_dir() -> Path:
    """The shipped Jinja templates (``templates/`` of the checkout)."""
    return package_folder("enuvo_gen.templates")


def packaged_model_dir() -> Path:
    """The model generated from the paper's parameters (``generated/`` of the checkout)."""
    return package_folder("enuvo_gen.generated")


def derive_sources() -> dict:
    """{file name: bytes} of every Python source of the installed ``enuvo_gen.derive`` package (the checkout's derive/), sorted by name."""
    root = files("enuvo_gen.derive")
    return {entry.name: entry.read_bytes() for entry in sorted(root.iterdir(), key=lambda e: e.name)
            if entry.name.endswith(".py") and entry.is_file()}
