"""Gradient-based gain tuning: cost -> log-gain objective -> optax steps over a batch of runs."""

from ._config import ConfigError as ConfigError
from ._config import TuneConfig as TuneConfig
from ._config import load_config as load_config
from ._config import parse_config as parse_config
from ._cost import CostWeights as CostWeights
from ._cost import cost_and_metrics as cost_and_metrics
from ._cost import cost_terms as cost_terms
from ._cost import total_cost as total_cost
from ._problem import Data as Data
from ._problem import Problem as Problem
from ._problem import objective as objective
from ._problem import value_and_grad as value_and_grad
from ._run import Setup as Setup
from ._run import build as build
