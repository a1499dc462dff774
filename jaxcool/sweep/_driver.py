"""The Monte Carlo sweep: N closed-loop runs over sampled uncertainty, chunked and sharded
(``_shard``), with per-sample metrics, status and a decimated T_e trace, and the gradient
sensitivity of the worst samples. ``docs/sweeps.md`` describes determinism, the controller's
model, failed samples and several hosts."""

from __future__ import annotations

import functools
import math
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding
from tqdm import tqdm

from .._batch import varying_scenario_leaves
from .._metrics import metrics
from .._params import PlantParams, cast, validate_params
from .._scenario import Scenario
from .._simulate import SimConfig, simulate
from ..controllers import Controller
from ..io.sweep_files import write_sweep_files
from ..plants import Plant
from ..uncertainty import CONTROLLER_MODELS, Samples, UncertaintySpec, apply, check_spec, draw
from ._bound import (
    OPEN_GAINS,
    OPEN_VALVES,
    bound_from_peak,
    bound_skip_reason,
)
from ._result import SweepResult, failed_mask
from ._shard import (
    DEFAULT_MEMORY_BUDGET,
    default_devices,
    fetch,
    noise_key,
    per_sample_bytes,
    plan_chunk,
    prepare,
    sample_shardings,
)
from ._stats import envelope, summarize

_DEFAULT_CONFIG = SimConfig()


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
    bound: bool = False,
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
    - ``bound``: also run each sample with both valves fully open (``_bound``: the same
      samples, chunks and devices; about one more sweep of the cheap constant law) and add
      ``metrics["bound_K"]`` (NaN where that run is not sound) and ``metrics["excess_K"]`` =
      eta_ess - bound; ``info`` gets its ``bound_compile_s`` and ``bound_run_s``. Only on the
      physical plants (``bound_skip_reason``; ValueError on the others).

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
    devices = tuple(devices if devices is not None else default_devices())
    if not devices:
        raise ValueError("devices is empty: give at least one device")
    if bound and (why := bound_skip_reason(plant)):
        raise ValueError(why)
    check_spec(spec, params, scenario, config.noise_sigma)
    model = params if controller_model == "nominal" else None
    flags = varying_scenario_leaves(spec, scenario)  # the rest is shared by every sample
    dtype = jnp.asarray(params.C_e).dtype
    chunk = plan_chunk(n, len(devices),
                       per_sample_bytes(plant, controller, params, gains, scenario, config),
                       memory_budget_bytes, chunk)  # fmt: skip
    n_saved = int(round(scenario.duration / config.control_dt)) // config.save_every
    stride = max(1, math.ceil(n_saved / envelope_points))

    parts: list[tuple] = []
    twin: list[tuple] = []
    compile_s, b_compile_s, b_run_s, t_run = 0.0, 0.0, 0.0, time.perf_counter()
    bar = tqdm(total=n, desc="sweep", unit="run", disable=not progress, leave=False)
    try:
        for c0 in range(0, n, chunk):
            idx = np.arange(start + c0, start + c0 + chunk, dtype=np.int32)
            t0 = time.perf_counter()
            # Every process draws the whole chunk (cheap, identical) and feeds its devices.
            host = fetch(draw(spec, params, scenario, key, idx, config.noise_sigma))
            if c0 == 0:  # the first call compiles the sampler
                compile_s += time.perf_counter() - t0
            validate_params(host.params)
            fn, args = prepare(plant, controller, config, stride, key, devices, host, gains,
                                model, flags)  # fmt: skip
            if c0 == 0:
                t0 = time.perf_counter()
                fn.lower(*args).compile()
                compile_s += time.perf_counter() - t0
            m, st, T_e = fetch(fn(*args))
            keep = min(chunk, n - c0)
            cut = lambda x, k=keep: x[:k]  # noqa: E731
            if bound:  # the same samples with both valves open, on the same runner
                t0 = time.perf_counter()
                fn, args = prepare(plant, OPEN_VALVES, config, stride, key, devices,
                                   host, OPEN_GAINS, model, flags,
                                   kind="peak")  # fmt: skip
                if c0 == 0:
                    fn.lower(*args).compile()
                    b_compile_s += time.perf_counter() - t0
                t1 = time.perf_counter()
                twin.append(tuple(cut(x) for x in fetch(fn(*args))))
                b_run_s += time.perf_counter() - t1 + (t1 - t0 if c0 else 0.0)
            parts.append((cut(idx), jax.tree_util.tree_map(cut, host.values),
                          cut(host.noise_scale), jax.tree_util.tree_map(cut, m),
                          jax.tree_util.tree_map(cut, st), cut(T_e)))  # fmt: skip
            bar.update(keep)
    finally:
        bar.close()
    run_s = time.perf_counter() - t_run - compile_s - b_compile_s - b_run_s

    def cat(j: int) -> Any:
        return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *[p[j] for p in parts])

    m, st = cat(3), cat(4)
    t = (np.arange(n_saved) * config.save_every * config.control_dt)[::stride]
    result = SweepResult(
        index=cat(0), values={k: cat(1)[k] for k in spec.names}, noise_scale=cat(2), metrics=m,
        status=st, failed=failed_mask(m, st), t=t,
        T_ed=np.asarray(jax.vmap(scenario.T_ed)(jnp.asarray(t, dtype))), T_e=cat(5),
        info={"n": n, "start": start, "chunk": chunk, "chunks": math.ceil(n / chunk),
              "devices": len(devices), "processes": len({d.process_index for d in devices}),
              "device_kind": str(devices[0].device_kind),
              "compile_s": compile_s, "run_s": run_s, "envelope_stride": stride,
              "plant": plant.label, "controller": controller.name, "scenario": scenario.name,
              "duration_s": float(scenario.duration), "controller_model": controller_model,
              "bound": bool(bound)},
    )  # fmt: skip
    if bound:
        b = bound_from_peak(np.concatenate([p for p, _ in twin]),
                            np.concatenate([s for _, s in twin]))  # fmt: skip
        result.metrics = {**m, "bound_K": b, "excess_K": m["eta_ess_K"] - b}
        result.info |= {"bound_compile_s": b_compile_s, "bound_run_s": b_run_s}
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
    the ``k`` finite samples of ``result`` with the largest eta_ess (same values and noise;
    ``sample_gradients``).

    **Returns:** ``{"metric", "index" (k,), "grad": {name: (k,)} [metric unit per quantity
    unit], "per_std": {name: (k,)}}`` (the gradient times the sweep's std of the quantity).
    """
    ok = np.flatnonzero(~result.failed)
    if ok.size == 0:
        return {"metric": metric, "index": np.zeros(0, int), "grad": {}, "per_std": {}}
    pos = ok[np.argsort(-result.metrics["eta_ess_K"][ok], kind="stable")[:k]]
    _, grad = sample_gradients(plant, controller, params, gains, scenario, spec, key, config,
                               {nm: result.values[nm][pos] for nm in spec.names},
                               result.index[pos], metric, controller_model)  # fmt: skip
    std = {nm: float(np.std(result.values[nm][ok])) for nm in spec.names}
    return {"metric": metric, "index": result.index[pos], "grad": grad,
            "per_std": {nm: grad[nm] * std[nm] for nm in spec.names}}  # fmt: skip


def sample_gradients(plant: Plant, controller: Controller, params: PlantParams, gains: Any,
                     scenario: Scenario, spec: UncertaintySpec, key: Any, config: SimConfig,
                     values: dict[str, Any], index: Any, metric: str = "eta_ess_K",
                     controller_model: str = "nominal",
                     devices: Any = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:  # fmt: skip
    """d ``metric`` / d value of each sampled quantity of ``spec`` at the given samples.

    ``values``: each quantity's value per sample, shape (k,) (as ``Samples.values`` or a
    sweep's ``values``); ``index``: their sample indices, shape (k,), which pick each one's
    noise (``noise_key(key, i)``), so the run is the sweep's own. The controller knows the
    nominal ``params`` (``controller_model = "nominal"``: the gradient is the plant's
    sensitivity under a fixed controller) or each sample's (``"plant"``: through the
    controller's knowledge too). A max-type metric (``eta_ess_K``) has the gradient of its
    arg-max sample, almost everywhere. ``devices``: the samples are sharded over them (default:
    the local ones; k is padded to a multiple of their count).

    **Returns:** (the metric, shape (k,), as the sweep computed it; ``{name: (k,)}`` [metric
    unit per quantity unit]), host arrays.
    """
    devices = tuple(devices if devices is not None else default_devices())
    dtype = jnp.asarray(params.C_e).dtype
    p0, s0 = cast(params, dtype), cast(scenario, dtype)
    index = np.asarray(index, np.int32)
    k, d = index.size, len(devices)
    pad = (-k) % d  # the padding repeats the last sample; it is cut off below
    take = np.concatenate([np.arange(k), np.full(pad, k - 1, int)]).astype(int)
    v = {nm: np.asarray(values[nm], np.dtype(dtype))[take] for nm in spec.names}
    fn, row = _gradient_runner(plant, controller, config, spec, metric,
                               controller_model == "nominal", devices)  # fmt: skip
    grads, value = fn(jax.device_put(v, row), jax.device_put(index[take], row), p0, s0,
                      cast(gains, dtype), key)  # fmt: skip
    return np.asarray(value)[:k], {nm: np.asarray(grads[nm])[:k] for nm in spec.names}


@functools.lru_cache(maxsize=8)
def _gradient_runner(plant: Plant, controller: Controller, config: SimConfig,
                     spec: UncertaintySpec, metric: str, nominal: bool, devices: tuple
                     ) -> tuple[Any, NamedSharding]:  # fmt: skip
    """The compiled ``vmap(jacfwd)`` of ``sample_gradients`` (cached: a second call with new
    values, samples or gains does not recompile)."""

    def one(v: dict, i: Any, p0: PlantParams, s0: Scenario, gains: Any, key: Any) -> Any:
        p, s, ns = apply(spec, p0, s0, v, config.noise_sigma)
        traj = simulate(plant, controller, p, gains, s, noise_key(key, i), config, noise_scale=ns,
                        controller_params=p0 if nominal else None)  # fmt: skip
        m = metrics(traj)[metric]
        return m, m

    # Forward mode: one tangent per sampled quantity, vectorised; its memory does not grow
    # with the duration, and for ~25 quantities it compiles and runs faster than reverse mode.
    row, rep = sample_shardings(devices)
    grad = jax.vmap(jax.jacfwd(one, has_aux=True), in_axes=(0, 0, None, None, None, None))
    return jax.jit(grad, in_shardings=(row, row, rep, rep, rep, rep)), row


def simulate_samples(plant: Plant, controller: Controller, samples: Samples, gains: Any,
                     key: Any, config: SimConfig = _DEFAULT_CONFIG, stride: int = 1,
                     devices: Any = None, model: PlantParams | None = None,
                     spec: UncertaintySpec | None = None) -> tuple[dict, dict, np.ndarray]:  # fmt: skip
    """Simulate a ``Samples`` batch as ``run_sweep`` does one chunk (sharded over ``devices``;
    the batch size must be a multiple of their count). ``model``: the parameters the controller
    knows (``run_sweep`` passes the nominal ones); None: each sample's own. ``spec``: the spec
    the samples came from, so that only the scenario leaves it varies are batched (None: every
    leaf, slower, same numbers). Returns host (metrics, status, T_e)."""
    devices = tuple(devices if devices is not None else default_devices())
    host = fetch(samples)
    n_leaves = len(jax.tree_util.tree_leaves(host.scenario))
    flags = ((True,) * n_leaves if spec is None else
             varying_scenario_leaves(spec, jax.tree_util.tree_map(lambda x: x[0], host.scenario)))  # fmt: skip
    fn, args = prepare(plant, controller, config, stride, key, devices, host, gains, model,
                        flags)  # fmt: skip
    return fetch(fn(*args))


def write_sweep(result: SweepResult, out_dir: Any, config: dict[str, Any] | None = None,
                plots: bool = True) -> dict[str, Any]:  # fmt: skip
    """Write a sweep's files to ``out_dir`` (``jaxcool.io.sweep_files``: samples.csv,
    summary.json = ``summarize(result)``, envelope.npz = ``envelope(result)`` and every
    sample's decimated T_e, config.toml if ``config`` is given, PNG plots unless ``plots`` is
    false); returns the summary."""
    summary = summarize(result)
    write_sweep_files(result, summary, envelope(result), Path(out_dir), config, plots)
    return summary
