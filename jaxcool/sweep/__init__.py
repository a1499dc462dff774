"""Monte Carlo sweeps: N closed-loop runs over sampled uncertainty, chunked and sharded over the
devices (``docs/sweeps.md``). ``run_sweep`` runs one (``bound=True``: with each sample's
open-valve lower bound; ``bound_skip_reason`` says where none applies; ``bias_floor`` adds the
T_e-sensor bias's floor); ``sample_gradients`` differentiates a metric of chosen samples;
``summarize`` and
``envelope`` reduce it; ``write_sweep`` writes its files; ``read_sweep_config`` reads ``jaxcool sweep --config``;
``join_processes`` makes one sweep run over several processes (``jax.distributed``)."""

from ._bound import OPEN_GAINS as OPEN_GAINS
from ._bound import bias_floor as bias_floor
from ._bound import bound_lines as bound_lines
from ._bound import bound_skip_reason as bound_skip_reason
from ._bound import excess_floor as excess_floor
from ._config import SweepConfig as SweepConfig
from ._config import SweepConfigError as SweepConfigError
from ._config import read_sweep_config as read_sweep_config
from ._driver import gradient_sensitivity as gradient_sensitivity
from ._driver import run_sweep as run_sweep
from ._driver import sample_gradients as sample_gradients
from ._driver import simulate_samples as simulate_samples
from ._driver import write_sweep as write_sweep
from ._hosts import join_processes as join_processes
from ._result import SweepResult as SweepResult
from ._result import failed_mask as failed_mask
from ._shard import DEFAULT_MEMORY_BUDGET as DEFAULT_MEMORY_BUDGET
from ._shard import NOISE_TAG as NOISE_TAG
from ._shard import noise_key as noise_key
from ._shard import per_sample_bytes as per_sample_bytes
from ._shard import plan_chunk as plan_chunk
from ._stats import ENVELOPE_PERCENTILES as ENVELOPE_PERCENTILES
from ._stats import SUMMARY_METRICS as SUMMARY_METRICS
from ._stats import bound_summary as bound_summary
from ._stats import envelope as envelope
from ._stats import spearman as spearman
from ._stats import stats as stats
from ._stats import summarize as summarize
