"""jaxcool itself: forward throughput, the noise-free reference, recompilation, gradients, and
the roofline figures. Each function is one worker case (``worker.py``) and returns a JSON dict."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from common import (
    REF_BATCH,
    Loop,
    batch_keys,
    batch_params,
    compile_timed,
    control_sample,
    dist_at,
    dtype_of,
    flops_of,
    make_loop,
    max_abs_diff,
    memory_stats,
    rss_mb,
    run_timed,
    saved_T_e,
    tuning_cost_from_metrics,
)
from jax.flatten_util import ravel_pytree

import jaxcool as jc
from jaxcool import cast
from jaxcool.plants import Flows

_BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"
_compiles = {"n": 0}


def _count_compiles(event: str, duration: float, **kwargs: Any) -> None:
    del duration, kwargs
    if event == _BACKEND_COMPILE:
        _compiles["n"] += 1


jax.monitoring.register_event_duration_secs_listener(_count_compiles)


def forward_fn(loop: Loop) -> Any:
    """``jit(vmap(simulate))`` over (params, keys); gains and scenario shared."""

    def sim(p: Any, g: Any, k: Any, s: Any) -> Any:
        return jc.simulate(loop.plant, loop.ctrl, p, g, s, k, loop.config)

    return jax.jit(jax.vmap(sim, in_axes=(0, None, 0, None)))


def _ref_path(out: str) -> Path:
    return Path(out) / "reference_T_e.npy"


def _noise_free_T_e(duration: float, dtype: Any) -> np.ndarray:
    loop = make_loop(duration, noise=False)
    p, k = batch_params(loop, REF_BATCH, dtype), batch_keys(REF_BATCH)
    traj = forward_fn(loop)(p, cast(loop.gains, dtype), k, loop.scenario)
    return saved_T_e(traj)


# ---------------------------------------------------------------------------------------------
# Forward.


def forward(case: dict) -> dict:
    """Forward throughput per batch size in one precision; optionally the reference, the
    recompilation check and the float32-vs-float64 check."""
    dtype = dtype_of(case["dtype"])
    loop = make_loop(case["duration"])
    n, m = loop.n_samples, loop.substeps
    res: dict[str, Any] = {"dtype": case["dtype"], "x64": bool(jax.config.jax_enable_x64),
                           "duration_s": loop.duration, "n_samples": n, "substeps": m,
                           "dt_s": loop.config.control_dt / m, "batches": []}  # fmt: skip
    if case.get("reference"):
        T_e = _noise_free_T_e(case["reference_duration"], dtype)
        np.save(_ref_path(case["out"]), T_e)
        res["reference"] = {"duration_s": case["reference_duration"], "rows": REF_BATCH,
                            "n_saved": int(T_e.shape[1])}  # fmt: skip
        print(f"  reference: {REF_BATCH} noise-free float64 trajectories, "
              f"{case['reference_duration']:g} s, saved to {_ref_path(case['out'])}")  # fmt: skip
    if case.get("precision_check"):
        ref = np.load(_ref_path(case["out"]))
        T_e = _noise_free_T_e(case["reference_duration"], dtype)
        res["precision_check"] = {"max_abs_dT_e_K": max_abs_diff(T_e, ref),
                                  "duration_s": case["reference_duration"]}  # fmt: skip
        print(f"  {case['dtype']} vs float64 (noise off): max |dT_e| = "
              f"{res['precision_check']['max_abs_dT_e_K']:.3g} K")  # fmt: skip

    fn = forward_fn(loop)
    for B in case["batches"]:
        p, k, g = batch_params(loop, B, dtype), batch_keys(B), cast(loop.gains, dtype)
        exe, ct = compile_timed(fn, p, g, k, loop.scenario)
        traj, rt = run_timed(exe, p, g, k, loop.scenario, budget_s=case.get("budget_s", 6.0))
        steps = B * n * m
        row = {
            "batch": B, **ct, **rt,
            "rk4_steps_per_s": steps / rt["min_s"],
            "us_per_sample_per_traj": rt["min_s"] / (n * B) * 1e6,
            "traj_sim_s_per_s": B * loop.duration / rt["min_s"],
            "state_dtype": str(traj.state.dT_e.dtype),
            "all_sound": bool(np.all(np.asarray(traj.sound))),
            "rss_MB": rss_mb(), "xla_memory": memory_stats(exe),
        }  # fmt: skip
        if B == max(case["batches"]):
            row["cost_analysis_whole_run"] = flops_of(exe)
        res["batches"].append(row)
        print(f"  {case['dtype']:7s} x64={res['x64']!s:5s} batch {B:5d}: compile "
              f"{ct['total_s']:5.1f} s, run {rt['min_s']:8.3f} s, {row['rk4_steps_per_s']:.3g} "
              f"RK4 steps/s, {row['us_per_sample_per_traj']:.2f} us/sample/traj")  # fmt: skip
        del traj, exe
    if case.get("recompile_check"):
        res["recompile"] = recompile_check(dtype, loop, fn, min(case["batches"], default=1))
    return res


def recompile_check(dtype: Any, loop: Loop, fn: Any, B: int) -> dict:
    """New values of params, gains, keys and scenario must not recompile: counts XLA backend
    compiles (a monitoring listener) and the jit caches, on the timed batched loop ``fn`` at batch
    ``B`` (already compiled ahead of time, which the jit call reuses) and on ``jc.simulate``
    itself (a 1 s loop)."""
    p1, k1, g1 = batch_params(loop, B, dtype), batch_keys(B, 1), cast(loop.gains, dtype)
    p2 = dataclasses.replace(
        p1, C_e=p1.C_e * 1.1, fan=dataclasses.replace(p1.fan, J=p1.fan.J * 0.9)
    )
    k2 = batch_keys(B, 2)
    g2 = jax.tree_util.tree_map(lambda x: x * 1.2, g1)
    sc = loop.scenario
    sc2 = dataclasses.replace(sc, Q_in=dataclasses.replace(sc.Q_in, values=sc.Q_in.values * 1.1))
    short = make_loop(1.0)
    s1 = cast(short.scenario, dtype)
    s2 = dataclasses.replace(s1, Q_in=dataclasses.replace(s1.Q_in, values=s1.Q_in.values * 1.1))
    p0 = cast(short.params, dtype)
    key = jax.random.PRNGKey(0)
    jax.block_until_ready((p1, p2, k1, k2, g1, g2, s1, s2, p0, key))

    out: dict[str, Any] = {}
    c0 = _compiles["n"]
    jax.block_until_ready(fn(p1, g1, k1, sc))
    c1 = _compiles["n"]
    jax.block_until_ready(fn(p2, g2, k2, sc2))
    c2 = _compiles["n"]
    out["batched"] = {"batch": B, "first_call_compiles": c1 - c0, "new_values_compiles": c2 - c1,
                      "jit_cache_size": fn._cache_size()}  # fmt: skip
    before = jc.simulate._cache_size()
    c3 = _compiles["n"]
    jax.block_until_ready(jc.simulate(short.plant, short.ctrl, p0, g1, s1, key, short.config))
    c4 = _compiles["n"]
    jax.block_until_ready(jc.simulate(short.plant, short.ctrl, p0, g2, s2,
                                      jax.random.PRNGKey(7), short.config))  # fmt: skip
    c5 = _compiles["n"]
    out["simulate"] = {"first_call_compiles": c4 - c3, "new_values_compiles": c5 - c4,
                       "jit_cache_growth": jc.simulate._cache_size() - before}  # fmt: skip
    out["no_recompilation"] = (out["batched"]["new_values_compiles"] == 0
                               and out["simulate"]["new_values_compiles"] == 0
                               and out["simulate"]["jit_cache_growth"] <= 1)  # fmt: skip
    print(f"  recompilation on new params/gains/keys/scenario values: batched "
          f"{out['batched']['new_values_compiles']}, simulate "
          f"{out['simulate']['new_values_compiles']} compiles -> "
          f"{'none' if out['no_recompilation'] else 'RECOMPILES'}")  # fmt: skip
    return out


# ---------------------------------------------------------------------------------------------
# Gradients.


def tuning_cost(loop: Loop) -> tuple[Any, Any, list[str]]:
    """(cost(z, params, keys, scenario), z0, names): the batch-mean tuning cost as a function of
    the log-gains vector z (the 10 gains of ``default_gains()``, flattened)."""
    g0 = cast(loop.gains, jnp.float64)
    flat, unravel = ravel_pytree(g0)
    names = [jax.tree_util.keystr(p).lstrip(".") for p, _ in
             jax.tree_util.tree_flatten_with_path(g0)[0]]  # fmt: skip

    def cost(z: Any, p: Any, k: Any, s: Any) -> Any:
        g = unravel(jnp.exp(z))
        traj = jax.vmap(lambda pp, kk: jc.simulate(loop.plant, loop.ctrl, pp, g, s, kk,
                                                   loop.config))(p, k)  # fmt: skip
        return jnp.mean(tuning_cost_from_metrics(jc.metrics(traj)))

    return cost, jnp.log(flat), names


def reverse_memory_estimate_MB(loop: Loop, batch: int) -> float:
    """What reverse mode must store with one checkpointed carry per saved block [MB]: the block
    carry (plant state, flow integrals, controller state, metric sums, status) x blocks x batch."""
    dt = jnp.float64
    z = jnp.zeros((), dt)
    carry = (loop.plant.init_state(cast(loop.params, dt), loop.scenario.init, dt),
             Flows.zeros(z), loop.ctrl.init_state(loop.params, loop.gains, dt),
             jc.init_accumulator(dt), jnp.zeros((), jnp.int32))  # fmt: skip
    nbytes = sum(x.nbytes for x in jax.tree_util.tree_leaves(carry))
    n_blocks = loop.n_samples // loop.config.save_every
    return nbytes * n_blocks * batch / 2**20


def gradient(case: dict) -> dict:
    """One gradient case (horizon, batch, mode) in a fresh process: the forward cost for
    reference, then ``jax.grad`` (mode "reverse") or ``jax.jacfwd`` (mode "forward")."""
    H, B, mode = case["horizon"], case["batch"], case["mode"]
    loop = make_loop(H)
    cost, z0, names = tuning_cost(loop)
    p, k = batch_params(loop, B, jnp.float64), batch_keys(B)
    res: dict[str, Any] = {"horizon_s": loop.duration, "batch": B, "mode": mode,
                           "gain_names": names, "rss_start_MB": rss_mb()}  # fmt: skip

    # The forward reference: the same cost, run no longer than fwd_ref_max_s, scaled linearly.
    H_f = min(H, case.get("fwd_ref_max_s") or H)
    loop_f = make_loop(H_f) if H_f < H else loop
    cost_f, _, _ = tuning_cost(loop_f)
    fwd_exe, fwd_ct = compile_timed(jax.jit(cost_f), z0, p, k, loop_f.scenario)

    d = jax.jit(jax.grad(cost)) if mode == "reverse" else jax.jit(jax.jacfwd(cost))
    grad_exe, grad_ct = compile_timed(d, z0, p, k, loop.scenario)
    res.update(fwd_compile=fwd_ct, grad_compile=grad_ct, rss_after_compile_MB=rss_mb(),
               xla_memory=memory_stats(grad_exe))  # fmt: skip
    xla = res["xla_memory"]
    est = reverse_memory_estimate_MB(loop, B) if mode == "reverse" else 0.0
    total_est = max(est, (xla["temp_MB"] + xla["argument_MB"]) if xla else 0.0) + rss_mb()
    res["estimate"] = {"checkpointed_carries_MB": est, "peak_rss_estimate_MB": total_est}
    print(f"  grad {mode:7s} {loop.duration:6g} s batch {B:4d}: compile {grad_ct['total_s']:.1f} s;"
          f" stored carries ~{est:.0f} MB, XLA temp {xla['temp_MB'] if xla else math.nan:.0f} MB,"
          f" peak RSS estimate {total_est:.0f} MB")  # fmt: skip

    val, fwd_rt = run_timed(fwd_exe, z0, p, k, loop_f.scenario, budget_s=case.get("budget_s", 6.0))
    scale = loop.duration / loop_f.duration
    res["forward"] = {**fwd_rt, "horizon_run_s": loop_f.duration, "scaled_by": scale,
                      "time_s": fwd_rt["min_s"] * scale, "cost": float(val),
                      "rss_MB": rss_mb()}  # fmt: skip
    limit = case.get("memory_limit_MB", 16 * 1024)
    if total_est > limit:
        res["skipped"] = (f"estimated peak RSS {total_est / 1024:.1f} GB exceeds the "
                          f"{limit / 1024:.3g} GB limit; not run")  # fmt: skip
        print("  SKIPPED: " + res["skipped"])
        return res
    g, rt = run_timed(grad_exe, z0, p, k, loop.scenario, budget_s=case.get("budget_s", 6.0))
    res["gradient"] = {**rt, "time_s": rt["min_s"], "value": [float(x) for x in np.asarray(g)],
                       "finite": bool(np.all(np.isfinite(np.asarray(g)))),
                       "peak_rss_MB": rss_mb()}  # fmt: skip
    res["ratio_to_forward"] = rt["min_s"] / res["forward"]["time_s"]
    print(f"  grad {mode:7s} {loop.duration:6g} s batch {B:4d}: forward "
          f"{res['forward']['time_s']:.3f} s{' (scaled)' if scale != 1 else ''}, gradient "
          f"{rt['min_s']:.3f} s = {res['ratio_to_forward']:.2f}x, peak RSS "
          f"{res['gradient']['peak_rss_MB']:.0f} MB")  # fmt: skip
    return res


# ---------------------------------------------------------------------------------------------
# Roofline.


def _fma_rate(dtype: Any, sizes: list[int], chain: int = 64) -> dict:
    """Elementwise flop rate of a fused chain of ``chain`` multiply-adds per element [flop/s]."""

    def fma(x: Any, a: Any, b: Any) -> Any:
        for _ in range(chain):
            x = x * a + b
        return x

    best, per_size = 0.0, {}
    for N in sizes:
        x = jnp.linspace(0.0, 1.0, N, dtype=dtype)
        a, b = jnp.asarray(0.999, dtype), jnp.asarray(1e-3, dtype)
        exe, _ = compile_timed(jax.jit(fma), x, a, b)
        jax.block_until_ready(exe(x, a, b))
        _, rt = run_timed(exe, x, a, b, budget_s=1.0, max_reps=10)
        rate = 2.0 * chain * N / rt["min_s"]
        per_size[str(N)] = rate
        best = max(best, rate)
    return {"best_flop_per_s": best, "by_size": per_size, "chain": chain}


def roofline(case: dict) -> dict:
    """XLA's flops per RK4 sub-step (the vector field's 4 stages + update) and per control sample
    (measure, noise, controller, clip), and the machine's elementwise flop rate."""
    dt = jnp.float64
    loop = make_loop(1.0)
    B = case.get("batch", 1024)
    p, k, g = batch_params(loop, B, dt), batch_keys(B), cast(loop.gains, dt)
    s = cast(loop.scenario, dt)
    state = jax.vmap(lambda pp: loop.plant.init_state(pp, s.init, dt))(p)
    z = jnp.zeros((B,), dt)
    y = (state, Flows.zeros(z))
    u = jc.Command(X_p=z + 0.5, X_f=z + 0.5)
    h = jnp.asarray(loop.config.control_dt / loop.substeps, dt)

    def step(y: Any, p: Any, u: Any) -> Any:
        f = lambda t, yy: loop.plant.vector_field(t, yy[0], u, p, dist_at(s, t))  # noqa: E731
        return jc.rk4_step(f, jnp.asarray(0.0, dt), y, h)

    rk4 = flops_of(jax.jit(jax.vmap(step)).lower(y, p, u).compile())
    cstate = jax.vmap(lambda pp: loop.ctrl.init_state(pp, g, dt))(p)

    def sample(st: Any, cs: Any, p: Any, kk: Any) -> Any:
        return control_sample(loop, jnp.asarray(3), st, cs, p, g, s, kk, 0.0447)

    ctl = flops_of(jax.jit(jax.vmap(sample)).lower(state, cstate, p, k).compile())
    m = loop.substeps
    per_step = rk4["flops"] / B + ctl["flops"] / B / m
    # an accelerator needs far more elements in flight than a CPU core to reach its peak
    cpu = jax.default_backend() == "cpu"
    sizes = case.get("sizes") or (
        [1 << 14, 1 << 18, 1 << 20] if cpu else [1 << 20, 1 << 24, 1 << 26]
    )
    res = {
        "batch_for_cost_analysis": B, "substeps": m,
        "rk4_step": {k_: v / B for k_, v in rk4.items()},
        "control_sample": {k_: v / B for k_, v in ctl.items()},
        "flops_per_rk4_step": per_step,
        "note": "XLA counts every elementwise op (compare, select, integer ops of the noise "
                "generator) as a flop; per step = rk4_step + control_sample / substeps",
        "fma_float64": _fma_rate(jnp.float64, sizes),
        "fma_float32": _fma_rate(jnp.float32, sizes),
    }  # fmt: skip
    print(f"  cost analysis: {rk4['flops'] / B:.0f} flops per RK4 sub-step + "
          f"{ctl['flops'] / B:.0f} per control sample -> {per_step:.0f} per sub-step; "
          f"elementwise FMA rate {res['fma_float64']['best_flop_per_s'] / 1e9:.1f} GFLOP/s "
          f"(float64), {res['fma_float32']['best_flop_per_s'] / 1e9:.1f} (float32)")  # fmt: skip
    return res
