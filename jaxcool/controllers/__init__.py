"""Controllers behind one interface (``Controller``)."""

from ._backstepping import Backstepping as Backstepping
from ._backstepping import CorrectedGains as CorrectedGains
from ._backstepping_paper import BacksteppingGains as BacksteppingGains
from ._backstepping_paper import BacksteppingPaper as BacksteppingPaper
from ._backstepping_paper import backstepping_paper_law as backstepping_paper_law
from ._base import Controller as Controller
from ._constant import ConstantCommand as ConstantCommand
from ._constant import ConstantGains as ConstantGains
from ._constant import OpenLoop as OpenLoop
from ._constant import OpenLoopGains as OpenLoopGains
from ._pid import PID as PID
from ._pid import PWM as PWM
from ._pid import PIDGains as PIDGains

CONTROLLERS: dict[str, type[Controller]] = {
    c.name: c for c in (Backstepping, BacksteppingPaper, PID, PWM, ConstantCommand, OpenLoop)
}


def get_controller(name: str) -> Controller:
    """A controller by name (``jaxcool list`` shows them)."""
    try:
        return CONTROLLERS[name]()
    except KeyError:
        raise ValueError(
            f"unknown controller '{name}'; valid: {', '.join(CONTROLLERS)}"
        ) from None
