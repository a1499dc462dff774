"""Gradient-based gain tuning: cost -> log-gain objective -> optax steps over a batch of runs,
and the drivers that run it on disk (``run_tune``, ``run_robust``, ``run_pareto``)."""

from .._validate import ConfigError as ConfigError
from ._config import TuneConfig as TuneConfig
from ._config import load_config as load_config
from ._config import parse_config as parse_config
from ._cost import CostWeights as CostWeights
from ._cost import cost_and_metrics as cost_and_metrics
from ._cost import cost_terms as cost_terms
from ._driver import finish as finish
from ._driver import run_robust as run_robust
from ._driver import run_tune as run_tune
from ._optimize import LR_LINEAR as LR_LINEAR
from ._optimize import OptimizerSpec as OptimizerSpec
from ._optimize import evaluate as evaluate
from ._optimize import make_optimizer as make_optimizer
from ._pareto import ParetoConfig as ParetoConfig
from ._pareto import load_pareto_config as load_pareto_config
from ._pareto import run_pareto as run_pareto
from ._problem import Data as Data
from ._problem import Problem as Problem
from ._problem import cost_function as cost_function
from ._problem import objective as objective
from ._problem import value_and_grad as value_and_grad
from ._robust import RobustSpec as RobustSpec
from ._robust import load_robust as load_robust
from ._robust import risk as risk
from ._run import Setup as Setup
from ._run import build as build
from ._run import initial_state as initial_state
from ._run import iterate as iterate
from ._run import new_record as new_record
