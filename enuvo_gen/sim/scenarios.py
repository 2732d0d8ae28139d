"""The paper's Section 6 cases by name (fig3-fig6): which controllers, from which initial angles."""
import math
from dataclasses import dataclass

from enuvo_gen.conventions import packaged_conventions

from .errors import SimulationError

__all__ = ["Scenario", "SCENARIOS", "scenario", "initial_state"]


@dataclass(frozen=True)
class Scenario:
    """Runs = every (controller, theta(0)) pair; other initial states are zero (Section 6.1)."""

    name: str
    title: str
    controllers: tuple
    theta0_deg: tuple
    duration: float
    panels: tuple        # which panels the paper's figure shows
    paper_claim: str


#: Panels: the plant state (``plant_state_names``), and for the adaptive laws the estimates too.
_STATE = packaged_conventions().plant_state_names
_ADAPT = _STATE + ("g", "Gamma")

SCENARIOS = {
    "fig3": Scenario("fig3", "Fig. 3: backstepping, state feedback", ("bs_sf",), (5.0, 60.0), 10.0, _ADAPT,
                     "theta converges to zero from 5 and 60 deg; phi has an offset; ghat, Gammahat "
                     "end near the true g, Gamma for the small angle"),
    "fig4": Scenario("fig4", "Fig. 4: backstepping with velocity estimators", ("bs_est",), (5.0, 60.0), 10.0,
                     _ADAPT, "converges; performance not good from the large angle"),
    "fig5": Scenario("fig5", "Fig. 5: backstepping vs LQ, both with estimators, 5 deg",
                     ("bs_est", "lq_est"), (5.0,), 10.0, _STATE,
                     "both converge; LQ performs better than backstepping"),
    "fig6": Scenario("fig6", "Fig. 6: backstepping vs LQ, both with estimators, 35 deg",
                     ("bs_est", "lq_est"), (35.0,), 10.0, _STATE,
                     "backstepping keeps the states bounded; LQ is unstable"),
}


def scenario(name: str) -> Scenario:
    if name not in SCENARIOS:
        raise SimulationError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    return SCENARIOS[name]


def initial_state(theta0_deg: float) -> tuple[float, ...]:
    """Plant state (``plant_state_names``) with theta(0) in degrees, all else zero."""
    names = packaged_conventions().plant_state_names
    return tuple(math.radians(theta0_deg) if name == "theta" else 0.0 for name in names)
