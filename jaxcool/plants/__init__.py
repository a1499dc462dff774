"""Plant models at three fidelity levels, behind one interface (``Plant``)."""

from ._base import Flows as Flows
from ._base import Plant as Plant
from ._base import PlantState as PlantState
from ._base import ValveState as ValveState
from ._hydraulic import HydraulicPlant as HydraulicPlant
from ._paper import PaperPlant as PaperPlant
from ._valves import ValvePlant as ValvePlant

PLANTS = {p.name: p for p in (PaperPlant, HydraulicPlant, ValvePlant)}


def get_plant(name: str) -> Plant:
    """A plant by name: ``paper``, ``hydraulic`` (default) or ``hydraulic+valves``."""
    try:
        return PLANTS[name]()
    except KeyError:
        raise ValueError(f"unknown plant '{name}'; valid: {', '.join(PLANTS)}") from None
