"""Shared fixtures: the derived model and the paper's parameters are built once per session."""
import pytest


@pytest.fixture(scope="session")
def model():
    from derive.model import build_model
    return build_model()


@pytest.fixture(scope="session")
def paper_params():
    from enuvo_gen.params import load_parameters
    return load_parameters()


@pytest.fixture(scope="session")
def verdicts():
    from derive.verify import verify_all
    return {v.id: v for v in verify_all()}


@pytest.fixture(scope="session")
def forms():
    from derive.verify import _PAPER_VALUES, derived_forms
    return derived_forms(_PAPER_VALUES)
