"""enuvo-gen: verified models and firmware from the e-nuvo-wheel adaptive backstepping paper."""
from pathlib import Path

__version__ = "0.1.0"
__all__ = ["__version__", "REPO_ROOT"]

#: The checkout this package runs from (editable install): templates/ and generated/ live here.
REPO_ROOT = Path(__file__).resolve().parent.parent
