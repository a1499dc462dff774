"""Chunking and sharding of a sweep: chunk sizes from a memory budget, the sample axis laid out
over a 1-D ``Mesh`` named ``"samples"``, and the compiled runner of one chunk (``jaxcool._batch``'s
batched runner under ``jit`` with those shardings). All chunks have one shape, so the batch
compiles once; host arrays are put on (and fetched from) the devices of every process."""

from __future__ import annotations

import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from .._batch import simulate_batch, split_scenarios
from .._metrics import metrics, status
from .._params import PlantParams, cast
from .._scenario import Scenario
from .._simulate import SimConfig, simulate
from ..controllers import Controller
from ..plants import Plant
from ..uncertainty import Samples, tag

#: Default per-device memory budget for one chunk [bytes].
DEFAULT_MEMORY_BUDGET = 1 << 30
#: The ``fold_in`` datum of the sensor-noise stream of a sample (apart from every quantity's).
NOISE_TAG = tag("simulate.noise")


def noise_key(key: Any, i: Any) -> Any:
    """The sensor-noise key of sample ``i`` (distinct from its uncertainty streams)."""
    return jax.random.fold_in(jax.random.fold_in(key, i), NOISE_TAG)


def per_sample_bytes(plant: Plant, controller: Controller, params: PlantParams, gains: Any,
                     scenario: Scenario, config: SimConfig) -> int:  # fmt: skip
    """Bytes of one saved ``Trajectory`` (n_saved x its leaves), from shapes only."""
    shapes = jax.eval_shape(
        lambda p, g, s: simulate(plant, controller, p, g, s, jax.random.PRNGKey(0), config),
        params,
        gains,
        scenario,
    )
    return int(sum(x.size * x.dtype.itemsize for x in jax.tree_util.tree_leaves(shapes)))


def plan_chunk(n: int, n_devices: int, sample_bytes: int, memory_budget_bytes: int,
               chunk: int | None = None) -> int:  # fmt: skip
    """Samples per chunk: a multiple of ``n_devices``.

    With ``chunk`` given, it is rounded up to a multiple of the device count. Otherwise each
    device gets as many samples as fit ``memory_budget_bytes`` (twice the saved trajectory per
    sample: the stacked scan outputs and their copy), and the chunks are balanced so that the
    padding of the last one is small.
    """
    if chunk is not None:
        if not isinstance(chunk, int) or chunk < 1:
            raise ValueError(f"chunk = {chunk!r} must be an integer >= 1")
        return n_devices * math.ceil(chunk / n_devices)
    per_device = max(1, memory_budget_bytes // max(1, 2 * sample_bytes))
    largest = per_device * n_devices
    n_chunks = math.ceil(n / largest)
    return n_devices * math.ceil(math.ceil(n / n_chunks) / n_devices)


def put(tree: Any, sharding: NamedSharding) -> Any:
    """Host arrays -> global arrays laid out by ``sharding`` (works on one or many processes:
    each process supplies the shards of its own devices from its identical host copy)."""

    def one(x: Any) -> Any:
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])

    return jax.tree_util.tree_map(one, tree)


def fetch(tree: Any) -> Any:
    """Global arrays -> host NumPy (all-gathered when other processes hold some shards)."""

    def get(x: Any) -> np.ndarray:
        if getattr(x, "is_fully_addressable", True):
            return np.asarray(x)
        return np.asarray(multihost_utils.process_allgather(x, tiled=True))

    return jax.tree_util.tree_map(get, tree)


def reduce_sweep(traj: Any, stride: int) -> tuple[dict, dict, Any]:
    """A sweep sample's results: metrics, status and T_e[::stride]."""
    return metrics(traj), status(traj), traj.T_e[::stride]


def reduce_peak(traj: Any, stride: int) -> tuple[Any, Any]:
    """Only what the open-valve bound needs (``_bound``): the settled overheating peak and
    soundness."""
    return metrics(traj)["overheat_settled_K"], status(traj)["sound"]


#: What a chunk returns per sample: ``"sweep"`` (``reduce_sweep``) or ``"peak"``.
REDUCERS = {"sweep": reduce_sweep, "peak": reduce_peak}


def run_chunk(plant: Plant, controller: Controller, config: SimConfig, stride: int,
              key_impl: str | None, matched: bool, treedef: Any, flags: tuple[bool, ...],
              kind: str, params: PlantParams, rows: list, shared: list, gains: Any,
              key_data: Any, index: Any, noise_scale: Any, model: PlantParams) -> Any:  # fmt: skip
    """Simulate a chunk of sampled (params, scenario rows, noise scale) under a controller that
    knows ``model`` (or, if ``matched``, each sample's own params); returns what
    ``REDUCERS[kind]`` keeps of each run (``"sweep"``: metrics, status, T_e[:, ::stride]). The
    scenario comes split (``jaxcool._batch.split_scenarios``)."""
    key = key_data if key_impl is None else jax.random.wrap_key_data(key_data, impl=key_impl)
    keys = jax.vmap(lambda i: noise_key(key, i))(index)
    reduce = REDUCERS[kind]
    return simulate_batch(plant, controller, params, gains, treedef, flags, rows, shared, keys,
                          noise_scale, config, None if matched else model,
                          reduce=lambda tr: reduce(tr, stride))  # fmt: skip


def sample_shardings(devices: tuple) -> tuple[NamedSharding, NamedSharding]:
    """The sweep's two shardings over ``devices``: one row per sample split over a 1-D
    "samples" mesh, and replicated (parameters, gains, keys)."""
    mesh = Mesh(np.asarray(devices, dtype=object), ("samples",))
    return NamedSharding(mesh, P("samples")), NamedSharding(mesh, P())


@functools.lru_cache(maxsize=16)
def runner(plant: Plant, controller: Controller, config: SimConfig, stride: int,
            key_impl: str | None, matched: bool, treedef: Any, flags: tuple[bool, ...],
            devices: tuple, kind: str = "sweep") -> tuple[Any, NamedSharding, NamedSharding]:  # fmt: skip
    row, rep = sample_shardings(devices)
    fn = functools.partial(run_chunk, plant, controller, config, stride, key_impl, matched,
                           treedef, flags, kind)  # fmt: skip
    shardings = (row, row, rep, rep, rep, row, row, rep)
    return jax.jit(fn, in_shardings=shardings, out_shardings=row), row, rep


def prepare(plant: Plant, controller: Controller, config: SimConfig, stride: int, key: Any,
             devices: tuple, host: Samples, gains: Any, model: PlantParams | None,
             flags: tuple[bool, ...], kind: str = "sweep") -> tuple[Any, tuple]:  # fmt: skip
    """The compiled runner for a host ``Samples`` chunk and its arguments: samples sharded along
    their first axis; gains, key, the shared scenario leaves (``flags`` false: see
    ``uncertainty.varying_scenario_leaves``) and the controller's model replicated (without a
    model, sample 0's params stand in, unused). ``kind``: what it returns (``REDUCERS``)."""
    raw, impl = key_parts(key)
    treedef = jax.tree_util.tree_structure(host.scenario)
    fn, row, rep = runner(plant, controller, config, stride, impl, model is None, treedef,
                           flags, devices, kind)  # fmt: skip
    rows, shared = split_scenarios(host.scenario, flags)
    dtype = np.asarray(host.params.C_e).dtype
    g = jax.device_get(cast(gains, dtype))
    if model is None:
        model = jax.tree_util.tree_map(lambda x: x[0], host.params)
    m = jax.device_get(cast(model, dtype))
    return fn, (put(host.params, row), put(rows, row), put(shared, rep), put(g, rep),
                put(raw, rep), put(host.index, row), put(host.noise_scale, row),
                put(m, rep))  # fmt: skip


def default_devices() -> list:
    return jax.local_devices() if jax.process_count() == 1 else jax.devices()


def key_parts(key: Any) -> tuple[np.ndarray, str | None]:
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        return np.asarray(jax.random.key_data(key)), str(jax.random.key_impl(key))
    return np.asarray(key), None
