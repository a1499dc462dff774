"""Monte Carlo sweeps: N closed-loop runs over sampled uncertainty, chunked and sharded.

``run_sweep`` draws N samples of an uncertainty spec (``jaxcool.uncertainty``) around nominal
parameters and scenario, simulates each with ``jaxcool.simulate`` as one vmapped batch per
chunk, and keeps per sample its sampled values, ``jaxcool.metrics``, ``jaxcool.status`` and a
decimated T_e trace (for the percentile envelope). The sample axis of each chunk is sharded
over the devices (a 1-D ``Mesh`` named ``"samples"``); chunks are sized to a per-device memory
budget from the saved trajectory's size, and all chunks have one shape (the last is padded
with extra samples that are dropped), so the batch compiles once.

Determinism: sample i's values come from ``fold_in(key, i)`` (``uncertainty.sample``) and its
sensor noise from ``noise_key(key, i)``, so a sample's result does not depend on N, the chunk
size or the number of devices (tested: 4 host devices equal 1 to rounding).

The controller knows the nominal model, not the sampled bench (``controller_model =
"nominal"``): each sample's plant runs on its sampled parameters while the control law gets the
nominal ones (``simulate(..., controller_params=...)``), so the sweep measures the effect of
model error; ``"plant"`` hands the law each sample's exact parameters instead.

Failed samples (``status['finite']`` false, or a non-finite metric: ``simulate`` freezes a run
at its last finite state) are flagged in ``SweepResult.failed``, counted, and excluded from
every statistic; they never stop the batch.

Several hosts, with ``jax.distributed``: start the same script on every host, call
``jax.distributed.initialize()`` first (coordinator address, process count and id from the
cluster's environment, or as arguments), and pass ``devices=jax.devices()`` (the default when
``jax.process_count() > 1``). Every process then samples each chunk itself (cheap and
identical everywhere), feeds its own devices their slice of the sample axis, and the results
are all-gathered, so each process returns the full ``SweepResult``; write files from
``jax.process_index() == 0`` only. On CPU hosts the all-gather needs
``jax.config.update("jax_cpu_collectives_implementation", "gloo")`` before ``initialize``
(checked: 2 processes x 2 CPU devices reproduce the one-process numbers exactly). Without a
coordinator, hosts can split the index range instead: host h of H runs
``run_sweep(..., n=n // H, start=h * n // H)`` (sample i is the same wherever it runs) and the
samples.csv files are concatenated.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from ._metrics import metrics, status
from ._params import PlantParams, cast, validate_params
from ._scenario import Scenario
from ._simulate import SimConfig, simulate
from .controllers import Controller
from .plants import Plant
from .uncertainty import (
    CONTROLLER_MODELS,
    Samples,
    UncertaintySpec,
    _sample,
    apply,
    check_spec,
    merge_scenario,
    split_scenarios,
    tag,
    varying_scenario_leaves,
)

#: Metrics that summaries report (mean, percentiles and worst: the largest value).
SUMMARY_METRICS = ("eta_ess_K", "rms_error_settled_K", "p_sys_W")
#: Percentiles of the T_e envelope [%].
ENVELOPE_PERCENTILES = (1.0, 5.0, 25.0, 50.0, 75.0, 95.0, 99.0)
#: Default per-device memory budget for one chunk [bytes].
DEFAULT_MEMORY_BUDGET = 1 << 30
#: The ``fold_in`` datum of the sensor-noise stream of a sample (apart from every quantity's).
NOISE_TAG = tag("simulate.noise")
_DEFAULT_CONFIG = SimConfig()


@dataclasses.dataclass
class SweepResult:
    """A finished sweep, on the host (NumPy). N samples, n_env envelope times.

    ``index`` (N,): sample indices; ``values``: each sampled quantity (N,) in the spec's order
    (a parameter's SI value, a scenario level [W or K], a noise sigma); ``noise_scale`` (N,);
    ``metrics``, ``status``: ``jaxcool.metrics`` and ``jaxcool.status`` per sample, (N,)
    each; ``failed`` (N,) bool; ``t`` (n_env,) [s], ``T_ed`` (n_env,) [K] (nominal reference)
    and ``T_e`` (N, n_env) [K]: the decimated engine temperature; ``info``: how it ran (n,
    chunk, chunks, devices, compile and run seconds); ``sensitivity``: see ``run_sweep``'s
    ``grad_worst``.
    """

    index: np.ndarray
    values: dict[str, np.ndarray]
    noise_scale: np.ndarray
    metrics: dict[str, np.ndarray]
    status: dict[str, np.ndarray]
    failed: np.ndarray
    t: np.ndarray
    T_ed: np.ndarray
    T_e: np.ndarray
    info: dict[str, Any]
    sensitivity: dict[str, Any] | None = None


def noise_key(key: Any, i: Any) -> Any:
    """The sensor-noise key of sample ``i`` (distinct from its uncertainty streams)."""
    return jax.random.fold_in(jax.random.fold_in(key, i), NOISE_TAG)


def failed_mask(m: dict[str, Any], st: dict[str, Any]) -> np.ndarray:
    """True where a sample is not finite or any of its metrics is not."""
    bad = ~np.asarray(st["finite"], bool)
    for v in m.values():
        bad |= ~np.isfinite(np.asarray(v, float))
    return bad


# ---------------------------------------------------------------------------------------------
# Chunking and sharding.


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


def _put(tree: Any, sharding: NamedSharding) -> Any:
    """Host arrays -> global arrays laid out by ``sharding`` (works on one or many processes:
    each process supplies the shards of its own devices from its identical host copy)."""

    def put(x: Any) -> Any:
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])

    return jax.tree_util.tree_map(put, tree)


def _fetch(tree: Any) -> Any:
    """Global arrays -> host NumPy (all-gathered when other processes hold some shards)."""

    def get(x: Any) -> np.ndarray:
        if getattr(x, "is_fully_addressable", True):
            return np.asarray(x)
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))

    return jax.tree_util.tree_map(get, tree)


def _batch(plant: Plant, controller: Controller, config: SimConfig, stride: int,
           key_impl: str | None, matched: bool, treedef: Any, flags: tuple[bool, ...],
           params: PlantParams, rows: list, shared: list, gains: Any, key_data: Any, index: Any,
           noise_scale: Any, model: PlantParams) -> tuple[dict, dict, Any]:  # fmt: skip
    """Simulate a batch of sampled (params, scenario, noise scale) under a controller that knows
    ``model`` (or, if ``matched``, each sample's own params); returns metrics, status,
    T_e[:, ::stride]. The scenario comes split (``uncertainty.split_scenarios``): the leaves
    that vary between samples, batched, and the rest once for all, so that a profile's sinusoid
    is evaluated once per time for the batch (a per-sample copy made the whole sweep ~3x
    slower: README "Monte Carlo sweeps", ``benchmarks/sweep_devices.py``)."""
    key = key_data if key_impl is None else jax.random.wrap_key_data(key_data, impl=key_impl)

    def one(p: PlantParams, r: list, i: Any, ns: Any) -> Any:
        s = merge_scenario(treedef, flags, r, shared)
        return simulate(plant, controller, p, gains, s, noise_key(key, i), config, noise_scale=ns,
                        controller_params=None if matched else model)  # fmt: skip

    traj = jax.vmap(one)(params, rows, index, noise_scale)
    return metrics(traj), status(traj), traj.T_e[:, ::stride]


@functools.lru_cache(maxsize=16)
def _runner(plant: Plant, controller: Controller, config: SimConfig, stride: int,
            key_impl: str | None, matched: bool, treedef: Any, flags: tuple[bool, ...],
            devices: tuple) -> tuple[Any, NamedSharding, NamedSharding]:  # fmt: skip
    mesh = Mesh(np.asarray(devices, dtype=object), ("samples",))
    row, rep = NamedSharding(mesh, P("samples")), NamedSharding(mesh, P())
    fn = functools.partial(_batch, plant, controller, config, stride, key_impl, matched,
                           treedef, flags)  # fmt: skip
    shardings = (row, row, rep, rep, rep, row, row, rep)
    return jax.jit(fn, in_shardings=shardings, out_shardings=row), row, rep


def simulate_samples(plant: Plant, controller: Controller, samples: Samples, gains: Any,
                     key: Any, config: SimConfig = _DEFAULT_CONFIG, stride: int = 1,
                     devices: Any = None, model: PlantParams | None = None,
                     spec: UncertaintySpec | None = None) -> tuple[dict, dict, np.ndarray]:  # fmt: skip
    """Simulate a ``Samples`` batch as ``run_sweep`` does one chunk (sharded over ``devices``;
    the batch size must be a multiple of their count). ``model``: the parameters the controller
    knows (``run_sweep`` passes the nominal ones); None: each sample's own. ``spec``: the spec
    the samples came from, so that only the scenario leaves it varies are batched (None: every
    leaf, slower, same numbers). Returns host (metrics, status, T_e)."""
    devices = tuple(devices if devices is not None else _default_devices())
    host = _fetch(samples)
    n_leaves = len(jax.tree_util.tree_leaves(host.scenario))
    flags = ((True,) * n_leaves if spec is None else
             varying_scenario_leaves(spec, jax.tree_util.tree_map(lambda x: x[0], host.scenario)))  # fmt: skip
    fn, args = _prepare(plant, controller, config, stride, key, devices, host, gains, model,
                        flags)  # fmt: skip
    return _fetch(fn(*args))


def _prepare(plant: Plant, controller: Controller, config: SimConfig, stride: int, key: Any,
             devices: tuple, host: Samples, gains: Any, model: PlantParams | None,
             flags: tuple[bool, ...]) -> tuple[Any, tuple]:  # fmt: skip
    """The compiled runner for a host ``Samples`` chunk and its arguments: samples sharded along
    their first axis; gains, key, the shared scenario leaves (``flags`` false: see
    ``uncertainty.varying_scenario_leaves``) and the controller's model replicated (without a
    model, sample 0's params stand in, unused)."""
    raw, impl = _key_parts(key)
    treedef = jax.tree_util.tree_structure(host.scenario)
    fn, row, rep = _runner(plant, controller, config, stride, impl, model is None, treedef,
                           flags, devices)  # fmt: skip
    rows, shared = split_scenarios(host.scenario, flags)
    dtype = np.asarray(host.params.C_e).dtype
    g = jax.device_get(cast(gains, dtype))
    if model is None:
        model = jax.tree_util.tree_map(lambda x: x[0], host.params)
    m = jax.device_get(cast(model, dtype))
    return fn, (_put(host.params, row), _put(rows, row), _put(shared, rep), _put(g, rep),
                _put(raw, rep), _put(host.index, row), _put(host.noise_scale, row),
                _put(m, rep))  # fmt: skip


def _default_devices() -> list:
    return jax.local_devices() if jax.process_count() == 1 else jax.devices()


def _key_parts(key: Any) -> tuple[np.ndarray, str | None]:
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        return np.asarray(jax.random.key_data(key)), str(jax.random.key_impl(key))
    return np.asarray(key), None


# ---------------------------------------------------------------------------------------------
# The sweep.


def run_sweep(
    plant: Plant,
    controller: Controller,
    params: PlantParams,
    gains: Any,
    scenario: Scenario,
    spec: UncertaintySpec,
    n: int,
    key: Any,
    config: SimConfig = _DEFAULT_CONFIG,
    chunk: int | None = None,
    memory_budget_bytes: int = DEFAULT_MEMORY_BUDGET,
    devices: Any = None,
    progress: bool = True,
    start: int = 0,
    envelope_points: int = 600,
    grad_worst: int = 0,
    grad_metric: str = "rms_error_settled_K",
    controller_model: str = "nominal",
) -> SweepResult:
    """Run samples ``start .. start + n - 1`` of ``spec`` around (``params``, ``scenario``).

    **Arguments:**
    - ``plant``, ``controller``, ``gains``, ``config``: as for ``jaxcool.simulate`` (the gains
      are the same for every sample); ``params``, ``scenario``: the nominal values (scalar
      leaves); the dtype follows ``params``.
    - ``spec``: an ``UncertaintySpec`` (``uncertainty.load_spec``); ``n``: number of samples;
      ``key``: PRNG key (sample i: ``fold_in(key, i)``; its noise: ``noise_key(key, i)``).
    - ``chunk``: samples per vmapped batch (rounded up to a multiple of the device count);
      default: what fits ``memory_budget_bytes`` per device (``plan_chunk``).
    - ``devices``: the devices to shard the sample axis over (default: all local ones, or all
      global ones after ``jax.distributed.initialize()``); ``progress``: a tqdm bar.
    - ``envelope_points``: the T_e trace is kept at about this many times (every k-th saved
      point) for the envelope.
    - ``grad_worst``: if > 0, for the ``grad_worst`` finite samples with the largest
      ``eta_ess_K``, the gradient of ``grad_metric`` (a smooth metric) w.r.t. each sampled
      parameter and scenario quantity (forward-mode AD through ``simulate``: one extra
      compile, and a run about as costly as a few forward runs per sample).
      ``sensitivity['per_std']`` scales it by the sweep's std of each quantity: the metric
      change for a one-std change.
    - ``controller_model``: what the controller knows of the plant. ``"nominal"`` (default):
      the nominal ``params``, as a controller designed on the model and run on a bench that
      differs from it; ``"plant"``: each sample's own parameters (a perfectly informed law,
      which hides the model error that the sweep is meant to expose).

    **Returns:** a ``SweepResult`` (host arrays). Raises ``ValueError`` for a spec that leaves
    the valid parameter ranges (before any simulation).

    Example:
        >>> r = run_sweep(get_plant("hydraulic"), get_controller("constant"), bench(),
        ...               ConstantGains(), get_scenario("paper-test2"), load_spec(), 64,
        ...               jax.random.PRNGKey(0))
        >>> summarize(r)["eta_ess_K"]["p95"]
    """
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"n = {n!r} must be an integer >= 1 (the number of samples)")
    if not isinstance(start, int) or start < 0:
        raise ValueError(f"start = {start!r} must be an integer >= 0")
    if not isinstance(envelope_points, int) or envelope_points < 1:
        raise ValueError(f"envelope_points = {envelope_points!r} must be an integer >= 1")
    if controller_model not in CONTROLLER_MODELS:
        raise ValueError(f"controller_model = {controller_model!r} must be one of "
                         f"{', '.join(CONTROLLER_MODELS)}")  # fmt: skip
    devices = tuple(devices if devices is not None else _default_devices())
    if not devices:
        raise ValueError("devices is empty: give at least one device")
    check_spec(spec, params, scenario, config.noise_sigma)
    model = params if controller_model == "nominal" else None
    flags = varying_scenario_leaves(spec, scenario)  # the rest is shared by every sample
    dtype = jnp.asarray(params.C_e).dtype
    chunk = plan_chunk(n, len(devices),
                       per_sample_bytes(plant, controller, params, gains, scenario, config),
                       memory_budget_bytes, chunk)  # fmt: skip
    n_saved = int(round(scenario.duration / config.control_dt)) // config.save_every
    stride = max(1, math.ceil(n_saved / envelope_points))

    from tqdm import tqdm

    parts: list[tuple] = []
    compile_s, t_run = 0.0, time.perf_counter()
    bar = tqdm(total=n, desc="sweep", unit="run", disable=not progress, leave=False)
    try:
        for c0 in range(0, n, chunk):
            idx = np.arange(start + c0, start + c0 + chunk, dtype=np.int32)
            t0 = time.perf_counter()
            # Every process draws the whole chunk (cheap, identical) and feeds its devices.
            host = _fetch(_sample(spec, params, scenario, key, idx, config.noise_sigma))
            if c0 == 0:  # the first call compiles the sampler
                compile_s += time.perf_counter() - t0
            validate_params(host.params)
            fn, args = _prepare(plant, controller, config, stride, key, devices, host, gains,
                                model, flags)  # fmt: skip
            if c0 == 0:
                t0 = time.perf_counter()
                fn.lower(*args).compile()
                compile_s += time.perf_counter() - t0
            m, st, T_e = _fetch(fn(*args))
            keep = min(chunk, n - c0)
            cut = lambda x, k=keep: x[:k]  # noqa: E731
            parts.append((cut(idx), jax.tree_util.tree_map(cut, host.values),
                          cut(host.noise_scale), jax.tree_util.tree_map(cut, m),
                          jax.tree_util.tree_map(cut, st), cut(T_e)))  # fmt: skip
            bar.update(keep)
    finally:
        bar.close()
    run_s = time.perf_counter() - t_run - compile_s

    def cat(j: int) -> Any:
        return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *[p[j] for p in parts])

    m, st = cat(3), cat(4)
    t = (np.arange(n_saved) * config.save_every * config.control_dt)[::stride]
    result = SweepResult(
        index=cat(0), values={k: cat(1)[k] for k in spec.names}, noise_scale=cat(2), metrics=m,
        status=st, failed=failed_mask(m, st), t=t,
        T_ed=np.asarray(jax.vmap(scenario.T_ed)(jnp.asarray(t, dtype))), T_e=cat(5),
        info={"n": n, "start": start, "chunk": chunk, "chunks": math.ceil(n / chunk),
              "devices": len(devices), "device_kind": str(devices[0].device_kind),
              "compile_s": compile_s, "run_s": run_s, "envelope_stride": stride,
              "plant": plant.name, "controller": controller.name, "scenario": scenario.name,
              "duration_s": float(scenario.duration), "controller_model": controller_model},
    )  # fmt: skip
    if grad_worst > 0:
        result.sensitivity = gradient_sensitivity(
            plant, controller, params, gains, scenario, spec, key, config, result, grad_worst,
            grad_metric, controller_model)  # fmt: skip
    return result


def gradient_sensitivity(plant: Plant, controller: Controller, params: PlantParams, gains: Any,
                         scenario: Scenario, spec: UncertaintySpec, key: Any, config: SimConfig,
                         result: SweepResult, k: int, metric: str = "rms_error_settled_K",
                         controller_model: str = "nominal") -> dict[str, Any]:  # fmt: skip
    """d ``metric`` / d value of each sampled quantity (parameters, scenario, noise sigma), for
    the ``k`` finite samples of ``result`` with the largest eta_ess (same values and noise).
    With ``controller_model = "nominal"`` the controller keeps the nominal model, so the
    gradient is the plant's sensitivity under a fixed controller; ``"plant"`` differentiates
    through the controller's knowledge of the plant too.

    **Returns:** ``{"metric", "index" (k,), "grad": {name: (k,)} [metric unit per quantity
    unit], "per_std": {name: (k,)}}`` (the gradient times the sweep's std of the quantity).
    """
    ok = np.flatnonzero(~result.failed)
    if ok.size == 0:
        return {"metric": metric, "index": np.zeros(0, int), "grad": {}, "per_std": {}}
    pos = ok[np.argsort(-result.metrics["eta_ess_K"][ok], kind="stable")[:k]]
    names = list(spec.names)
    dtype = jnp.asarray(params.C_e).dtype
    p0, s0 = cast(params, dtype), cast(scenario, dtype)
    values = {nm: jnp.asarray(result.values[nm][pos], dtype) for nm in spec.names}

    def one(v: dict, i: Any) -> Any:
        p, s, ns = apply(spec, p0, s0, v, config.noise_sigma)
        model = p0 if controller_model == "nominal" else None
        traj = simulate(plant, controller, p, gains, s, noise_key(key, i), config, noise_scale=ns,
                        controller_params=model)  # fmt: skip
        return metrics(traj)[metric]

    # Forward mode: one tangent per sampled quantity, vectorised; its memory does not grow
    # with the duration, and for ~15 quantities it compiles and runs faster than reverse mode
    # (measured: 6 s vs 14 s to compile, 0.10 s vs 0.44 s to run two 2 s samples on CPU).
    grads = jax.jit(jax.vmap(jax.jacfwd(one)))(values, jnp.asarray(result.index[pos]))
    grad = {nm: np.asarray(grads[nm]) for nm in names}
    std = {nm: float(np.std(result.values[nm][ok])) for nm in names}
    return {"metric": metric, "index": result.index[pos], "grad": grad,
            "per_std": {nm: grad[nm] * std[nm] for nm in names}}  # fmt: skip


# ---------------------------------------------------------------------------------------------
# Statistics (NaN-safe: failed samples are excluded).


def _ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 1..n with ties given their average rank."""
    order = np.argsort(x, kind="stable")
    xs = x[order]
    ranks = np.empty(len(x))
    i = 0
    while i < len(x):
        j = i
        while j + 1 < len(x) and xs[j + 1] == xs[i]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2 + 1
        i = j + 1
    return ranks


def spearman(x: Any, y: Any) -> float:
    """Spearman rank correlation over the pairs where both are finite (NaN if < 3 pairs or a
    constant column)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3:
        return math.nan
    rx, ry = _ranks(x[ok]), _ranks(y[ok])
    rx, ry = rx - rx.mean(), ry - ry.mean()
    den = math.sqrt(float(np.sum(rx * rx) * np.sum(ry * ry)))
    return float(np.sum(rx * ry) / den) if den > 0 else math.nan


def stats(x: Any, ok: Any) -> dict[str, float]:
    """mean, p50, p90, p95, p99 and worst (max) of ``x`` over ``ok`` and finite (NaN if none)."""
    x = np.asarray(x, float)
    good = np.asarray(ok, bool) & np.isfinite(x)
    keys = ("mean", "p50", "p90", "p95", "p99", "worst")
    if not good.any():
        return {k: math.nan for k in keys} | {"worst_index": -1}
    v = x[good]
    q = np.percentile(v, [50, 90, 95, 99])
    return {"mean": float(v.mean()), "p50": float(q[0]), "p90": float(q[1]),
            "p95": float(q[2]), "p99": float(q[3]), "worst": float(v.max()),
            "worst_index": int(np.flatnonzero(good)[np.argmax(v)])}  # fmt: skip


def envelope(result: SweepResult, percentiles: tuple = ENVELOPE_PERCENTILES) -> dict[str, Any]:
    """T_e percentiles over the finite samples at each envelope time [K], plus min and max."""
    T = result.T_e[~result.failed]
    out: dict[str, Any] = {"t_s": result.t, "T_ed_K": result.T_ed}
    if T.shape[0] == 0:
        nan = np.full(result.t.shape, np.nan)
        return out | {f"p{p:g}": nan for p in percentiles} | {"min": nan, "max": nan}
    q = np.percentile(T, percentiles, axis=0)
    out |= {f"p{p:g}": q[i] for i, p in enumerate(percentiles)}
    return out | {"min": T.min(axis=0), "max": T.max(axis=0)}


def summarize(result: SweepResult) -> dict[str, Any]:
    """The sweep's summary: stats of ``SUMMARY_METRICS`` over the finite samples (``worst_index``
    is the sample index), failure count, Spearman correlation of each sampled quantity with
    eta_ess (the drivers of the worst cases), and the gradient sensitivity if computed."""
    ok = ~result.failed
    out: dict[str, Any] = {"n": int(result.index.size), "n_failed": int(result.failed.sum()),
                           "failed_indices": result.index[result.failed].tolist()}  # fmt: skip
    for name in SUMMARY_METRICS:
        s = stats(result.metrics[name], ok)
        if s["worst_index"] >= 0:
            s["worst_index"] = int(result.index[s["worst_index"]])
        out[name] = s
    eta = np.where(ok, result.metrics["eta_ess_K"], np.nan)
    out["spearman_eta_ess"] = {k: spearman(v, eta) for k, v in result.values.items()}
    if result.sensitivity is not None:
        sens = result.sensitivity
        out["sensitivity"] = {"metric": sens["metric"], "index": np.asarray(sens["index"]).tolist(),
                              "grad": {k: v.tolist() for k, v in sens["grad"].items()},
                              "per_std": {k: v.tolist() for k, v in sens["per_std"].items()}}  # fmt: skip
    out["info"] = dict(result.info)
    return out


# ---------------------------------------------------------------------------------------------
# Files.


def _csv_cell(v: Any) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return repr(float(v))


def write_sweep(result: SweepResult, out_dir: Any, config: dict[str, Any] | None = None,
                plots: bool = True) -> dict[str, Any]:  # fmt: skip
    """Write a sweep's files to ``out_dir``; returns the summary (``summarize``).

    ``samples.csv``: one row per sample: index, sampled values (SI), metrics, status, failed.
    ``summary.json``: ``summarize(result)``. ``envelope.npz``: the T_e percentile envelope
    (``envelope``) and the decimated T_e of every sample (``T_e_K``, NaN rows for failed
    ones). ``config.toml``: ``config`` if given (the resolved inputs). PNG plots
    (``jaxcool.io.plots_sweep``) unless ``plots`` is false.
    """
    import csv
    from pathlib import Path

    from .io.files import dumps_toml, to_python, write_json

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    metric_names = list(result.metrics)
    status_names = list(result.status)
    with open(out / "samples.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["index", *result.values, "noise_scale", *metric_names, *status_names,
                    "failed"])  # fmt: skip
        for r in range(result.index.size):
            w.writerow([_csv_cell(result.index[r]),
                        *(_csv_cell(v[r]) for v in result.values.values()),
                        _csv_cell(result.noise_scale[r]),
                        *(_csv_cell(result.metrics[k][r]) for k in metric_names),
                        *(_csv_cell(result.status[k][r]) for k in status_names),
                        _csv_cell(result.failed[r])])  # fmt: skip
    summary = summarize(result)
    write_json(out / "summary.json", summary)
    env = envelope(result)
    T_e = np.where(result.failed[:, None], np.nan, result.T_e)
    np.savez_compressed(out / "envelope.npz", T_e_K=T_e, index=result.index,
                        **{k: np.asarray(v) for k, v in env.items()})  # fmt: skip
    if config is not None:
        (out / "config.toml").write_text(dumps_toml(to_python(config)))
    if plots:
        from .io.plots_sweep import plot_sweep

        title = (
            f"{result.info.get('scenario', '')} | {result.info.get('plant', '')} | "
            f"{result.info.get('controller', '')} | N = {result.index.size}"
        )
        plot_sweep(result, summary, env, out, title)
    return summary


# ---------------------------------------------------------------------------------------------
# The sweep config (``jaxcool sweep --config``).


class SweepConfigError(ValueError):
    """A bad sweep config: the message names the field, the value and what is valid."""


#: Fields of a sweep config, their types and defaults (``None``: unset).
SWEEP_FIELDS: dict[str, tuple[tuple[type, ...], Any]] = {
    "description": ((str,), ""),
    "plant": ((str,), "hydraulic"),
    "controller": ((str,), "backstepping"),
    "params": ((str,), "bench"),
    "load": ((str,), "constant"),
    "scenario": ((str, dict), "paper-test2"),
    "duration": ((int, float), None),
    "settle": ((int, float), None),
    "gains": ((str, dict), None),
    "uncertainty": ((str, dict), "default"),
    "n": ((int,), None),
    "seed": ((int,), 0),
    "noise": ((bool,), True),
    "envelope_points": ((int,), 600),
    "controller_model": ((str,), "nominal"),
    "sim": ((dict,), None),
}
_SIM_FIELDS = {"save_every": (int,), "substeps": (int,), "control_dt": (int, float),
               "noise_sigma": (int, float)}  # fmt: skip


def read_sweep_config(path: Any = None) -> dict[str, Any]:
    """Read and validate a sweep config TOML (``None``: every default); see the fields in
    ``SWEEP_FIELDS`` and ``tuning/sweep-paper-test2.toml``.

    ``scenario`` and ``params`` are bundled names or TOML paths (``scenario`` may also be an
    inline table in the scenario format); ``gains`` a table of overrides of the controller's
    defaults or the path of a JSON file with a top-level ``"gains"`` table (``best_gains.json``
    of a tuning run); ``uncertainty`` ``"default"`` (the bundled spec), a TOML path or an inline
    table; ``[sim]`` takes save_every, substeps, control_dt, noise_sigma. Relative paths are
    relative to the config file's folder. Returns the fields with defaults filled, ``gains``
    as a dict and ``uncertainty`` as an ``UncertaintySpec``.
    """
    import json
    from pathlib import Path

    from .io.files import read_toml
    from .uncertainty import load_spec, parse_spec

    data = {} if path is None else read_toml(path)
    base = Path(path).parent if path is not None else Path(".")
    unknown = sorted(set(data) - set(SWEEP_FIELDS))
    if unknown:
        raise SweepConfigError(f"unknown sweep config field(s) {unknown}; valid: "
                               f"{', '.join(SWEEP_FIELDS)}")  # fmt: skip
    cfg: dict[str, Any] = {}
    for name, (types, default) in SWEEP_FIELDS.items():
        v = data.get(name, default)
        if v is not None and (isinstance(v, bool) and bool not in types
                              or not isinstance(v, types)):  # fmt: skip
            raise SweepConfigError(f"sweep config '{name}' = {v!r} must be of type "
                                   f"{' or '.join(t.__name__ for t in types)}")  # fmt: skip
        cfg[name] = v

    def local(p: str) -> str:
        q = Path(p)
        return str(q if q.is_absolute() else base / q)

    for name in ("params", "scenario"):
        if isinstance(cfg[name], str) and cfg[name].endswith(".toml"):
            cfg[name] = local(cfg[name])
    for name, lo in (("n", 1), ("seed", 0), ("envelope_points", 1)):
        if cfg[name] is not None and cfg[name] < lo:
            raise SweepConfigError(f"sweep config '{name}' = {cfg[name]} must be >= {lo}")
    if cfg["controller_model"] not in CONTROLLER_MODELS:
        raise SweepConfigError(f"sweep config 'controller_model' = {cfg['controller_model']!r} "
                               f"is invalid; valid: {', '.join(CONTROLLER_MODELS)}")  # fmt: skip
    if cfg["load"] not in ("constant", "quadratic"):
        raise SweepConfigError(f"sweep config 'load' = {cfg['load']!r} is invalid; valid: "
                               "constant, quadratic")  # fmt: skip
    for name in ("duration", "settle"):
        v = cfg[name]
        if v is not None and not (math.isfinite(v) and (v > 0 if name == "duration" else v >= 0)):
            raise SweepConfigError(f"sweep config '{name}' = {v} s must be finite and "
                                   f"{'> 0' if name == 'duration' else '>= 0'}")  # fmt: skip
    sim = cfg["sim"] or {}
    for k, v in sim.items():
        if k not in _SIM_FIELDS:
            raise SweepConfigError(f"unknown field 'sim.{k}'; valid: {', '.join(_SIM_FIELDS)}")
        if isinstance(v, bool) or not isinstance(v, _SIM_FIELDS[k]):
            raise SweepConfigError(f"sweep config 'sim.{k}' = {v!r} must be a number")
    cfg["sim"] = sim
    gains = cfg["gains"]
    if isinstance(gains, str):
        gp = Path(local(gains))
        if not gp.is_file():
            raise SweepConfigError(f"sweep config 'gains': file not found: '{gp}'")
        try:
            doc = json.loads(gp.read_text())
        except json.JSONDecodeError as e:
            raise SweepConfigError(f"sweep config 'gains': '{gp}' is not valid JSON: {e}") from None
        if not isinstance(doc, dict) or not isinstance(doc.get("gains"), dict):
            raise SweepConfigError(f"sweep config 'gains': '{gp}' has no top-level \"gains\" table")
        gains = doc["gains"]
    gains = gains or {}
    for k, v in gains.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise SweepConfigError(f"sweep config gain '{k}' = {v!r} must be a number")
    cfg["gains"] = {k: float(v) for k, v in gains.items()}
    unc = cfg["uncertainty"]
    cfg["uncertainty"] = (parse_spec(unc) if isinstance(unc, dict)
                          else load_spec(unc if unc == "default" else local(unc)))  # fmt: skip
    return cfg
