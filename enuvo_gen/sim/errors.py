"""The simulator's own error type."""
from enuvo_gen.errors import EnuvoError

__all__ = ["SimulationError"]


class SimulationError(EnuvoError, ValueError):
    """A simulation request that cannot run: unknown scenario, bad rate or duration, bad model folder."""

    exit_code = 2
