"""Shared fixtures: the derived (SymPy) model, the paper's parameters and the verdicts, built once.

Names say which model a fixture is: ``derived_model`` is :class:`derive.model.Model` (SymPy),
``runtime_model`` the :class:`enuvo_gen.sim.loader.Model` loaded from the shipped generated/ (CasADi).
"""
import os
import shutil

import pytest


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: takes more than ~5 s (still runs in CI)")
    config.addinivalue_line("markers", "needs_cc: compiles C with the host compiler; skipped when there is none")


def pytest_collection_modifyitems(config, items):
    """Tests marked ``needs_cc`` are skipped, with the reason, on a machine without gcc or cc."""
    if shutil.which("gcc") or shutil.which("cc"):
        return
    skip = pytest.mark.skip(reason="no C compiler (gcc or cc) on PATH; scripts/setup.sh installs one")
    for item in items:
        if "needs_cc" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session", autouse=True)
def _private_user_cache(tmp_path_factory):
    """CLI runs in tests use a session-private cache folder, never the user's ~/.cache/enuvo-gen.

    The command line reads XDG_CACHE_HOME for its default --cache-dir (library code takes folders
    explicitly); the compiled-simulator cache follows it too.
    """
    old = os.environ.get("XDG_CACHE_HOME")
    os.environ["XDG_CACHE_HOME"] = str(tmp_path_factory.mktemp("xdg-cache"))
    yield
    if old is None:
        os.environ.pop("XDG_CACHE_HOME", None)
    else:
        os.environ["XDG_CACHE_HOME"] = old


@pytest.fixture(scope="session")
def runtime_model():
    from enuvo_gen.sim.loader import load_model
    return load_model()


@pytest.fixture(scope="session")
def derived_model():
    from derive.model import build_model
    return build_model()


@pytest.fixture(scope="session")
def paper_params():
    from enuvo_gen.params import load_parameters
    return load_parameters()


@pytest.fixture(scope="session")
def paper_values(derived_model, paper_params):
    """Plant parameter Symbol -> value of the shipped paper.toml."""
    return dict(zip(derived_model.parameters, paper_params.plant_vector()))


@pytest.fixture(scope="session")
def verdicts():
    from derive.verify import verify_all
    return {v.id: v for v in verify_all()}


@pytest.fixture(scope="session")
def forms(paper_values):
    from derive.verify import derived_forms
    return derived_forms(paper_values)
