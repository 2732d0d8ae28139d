"""enuvo-gen: verified models and firmware from the e-nuvo-wheel adaptive backstepping paper."""

__version__ = "0.1.0"
__all__ = ["__version__"]

# Shipped data (templates, the paper's parameter file, the default generated model) is found through
# importlib (enuvo_gen.resources), never relative to a source checkout.
