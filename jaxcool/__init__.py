"""jaxcool: a differentiable JAX simulator of a hydraulic-actuated engine cooling system.

The pipeline: scenario + parameters + controller -> ``simulate`` -> ``Trajectory`` ->
``metrics`` -> cost -> tuning / sweeps. SI units throughout.
"""

from ._integrate import SOLVERS as SOLVERS
from ._integrate import rk4_step as rk4_step
from ._integrate import rk4_steps as rk4_steps
from ._metrics import Outcome as Outcome
from ._metrics import init_accumulator as init_accumulator
from ._metrics import metrics as metrics
from ._metrics import status as status
from ._motor import flow_cap as flow_cap
from ._motor import regulator_flow as regulator_flow
from ._motor import steady_pressure as steady_pressure
from ._motor import valve_flow as valve_flow
from ._noise import add_noise as add_noise
from ._params import MotorParams as MotorParams
from ._params import PlantParams as PlantParams
from ._params import RadiatorParams as RadiatorParams
from ._params import SensorParams as SensorParams
from ._params import ValveParams as ValveParams
from ._params import bench as bench
from ._params import cast as cast
from ._params import get_params as get_params
from ._params import paper_printed as paper_printed
from ._params import validate_params as validate_params
from ._params import with_overrides as with_overrides
from ._pytree import stack as stack
from ._sample import ControlSample as ControlSample
from ._sample import control_step as control_step
from ._sample import disturbance_at as disturbance_at
from ._scenario import InitialState as InitialState
from ._scenario import Profile as Profile
from ._scenario import Scenario as Scenario
from ._scenario import get_scenario as get_scenario
from ._scenario import scenario_from_dict as scenario_from_dict
from ._signals import Command as Command
from ._signals import ControllerInfo as ControllerInfo
from ._signals import Disturbance as Disturbance
from ._signals import Measurement as Measurement
from ._signals import Reference as Reference
from ._simulate import PAPER_NOISE_SIGMA as PAPER_NOISE_SIGMA
from ._simulate import SimConfig as SimConfig
from ._simulate import Trajectory as Trajectory
from ._simulate import hydraulic_power as hydraulic_power
from ._simulate import n_samples as n_samples
from ._simulate import simulate as simulate
from .controllers import Controller as Controller
from .controllers import get_controller as get_controller
from .plants import Flows as Flows
from .plants import Plant as Plant
from .plants import PlantState as PlantState
from .plants import get_plant as get_plant
from .plants._paper import reduced_f_M as reduced_f_M
from .setup import Study as Study
from .setup import constant_loads as constant_loads
from .setup import quadratic_loads as quadratic_loads
from .setup import resolve as resolve
from .setup import scenario_params as scenario_params
from .setup import shorten as shorten

__version__ = "0.1.0"
