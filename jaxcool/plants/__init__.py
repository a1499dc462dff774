"""Plant models at three fidelity levels, behind one interface (``Plant``)."""

from ._base import Flows as Flows
from ._base import Plant as Plant
from ._base import PlantState as PlantState
from ._base import ValveState as ValveState
from ._hydraulic import HydraulicPlant as HydraulicPlant
from ._paper import PaperPlant as PaperPlant
from ._valves import ValvePlant as ValvePlant

#: The registry: each physical plant with the bounded radiator (default) and, as ``NAME/eq2``,
#: with the paper's eq. (2) (docs/model.md §1.5).
PLANTS = {p.label: p for p in (PaperPlant(), HydraulicPlant(), ValvePlant(),
                               HydraulicPlant(radiator="paper"), ValvePlant(radiator="paper"))}


def get_plant(name: str) -> Plant:
    """A plant by name: ``paper``, ``hydraulic`` (default), ``hydraulic+valves``, or
    ``hydraulic/eq2``, ``hydraulic+valves/eq2`` (the paper's radiator, eq. 2)."""
    try:
        return PLANTS[name]
    except KeyError:
        raise ValueError(f"unknown plant '{name}'; valid: {', '.join(PLANTS)}") from None
