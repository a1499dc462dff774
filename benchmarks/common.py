"""The closed loop every benchmark runs, and the measuring helpers they share.

One setup for every peer: plant ``hydraulic``, controller ``backstepping`` with its default
gains, scenario ``paper-test2`` (its duration overridable; ``jaxcool.resolve`` caps the settling
time and applies the scenario's omega_po, as for ``jaxcool simulate``), a 5 ms
control period and the plant's default sub-step (40 RK4 sub-steps of 0.125 ms).

A batch is a Monte Carlo sweep over keys *and* parameters: C_e, C_r and M2 are scaled by
1 + 0.05 u with u uniform in [-1, 1] from a fixed seed (row 0 is the nominal set), so every
trajectory does its own work even where the noise would not make it differ.

Import this only after the worker has chosen the precision (``jax_enable_x64``).
"""

from __future__ import annotations

import dataclasses
import math
import resource
import statistics
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import jaxcool as jc

PLANT = "hydraulic"
CONTROLLER = "backstepping"
SCENARIO = "paper-test2"
CONTROL_DT = 5.0e-3
SAVE_EVERY = 20
#: parameters perturbed across a batch, +-5 %
PERTURBED = ("C_e", "C_r", "M2")
PERTURB_SEED = 0
#: rows of the noise-free jaxcool reference every peer is checked against
REF_BATCH = 8


def dtype_of(name: str) -> Any:
    return {"float32": jnp.float32, "float64": jnp.float64}[name]


@dataclasses.dataclass(frozen=True)
class Loop:
    """The static parts of the closed loop for one horizon."""

    plant: Any
    ctrl: Any
    scenario: Any
    config: Any
    params: Any  # nominal PlantParams (Python floats)
    gains: Any  # controller.default_gains()

    @property
    def n_samples(self) -> int:
        return jc._simulate.n_samples(self.scenario, self.config)

    @property
    def substeps(self) -> int:
        return self.config.n_substeps(self.plant)

    @property
    def duration(self) -> float:
        return self.n_samples * self.config.control_dt


def make_loop(duration: float | None = None, noise: bool = True) -> Loop:
    """The benchmark's closed loop; ``duration`` overrides paper-test2's 600 s."""
    st = jc.resolve(PLANT, CONTROLLER, "bench", SCENARIO, duration=duration,
                    sim={"control_dt": CONTROL_DT, "save_every": SAVE_EVERY, "noise": noise,
                         "checkpoint": True})  # fmt: skip
    return Loop(st.plant, st.controller, st.scenario, st.sim, st.params, st.gains)


def perturbation(batch: int) -> np.ndarray:
    """(batch, len(PERTURBED)) factors 1 + 0.05 u; row 0 is 1 (nominal). Rows are a prefix of any
    larger batch's rows (the generator fills row by row)."""
    u = np.random.default_rng(PERTURB_SEED).uniform(-1.0, 1.0, (batch, len(PERTURBED)))
    u[0] = 0.0
    return 1.0 + 0.05 * u


def batch_params(loop: Loop, batch: int, dtype: Any) -> Any:
    """A ``PlantParams`` with every leaf of shape (batch,) in ``dtype``."""
    p = jc.cast(loop.params, dtype)
    p = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (batch,)), p)
    f = perturbation(batch)
    changes = {name: getattr(p, name) * jnp.asarray(f[:, i], dtype) for i, name in
               enumerate(PERTURBED)}  # fmt: skip
    return dataclasses.replace(p, **changes)


def batch_keys(batch: int, seed: int = 0) -> Any:
    return jax.random.split(jax.random.PRNGKey(seed), batch)


#: The scenario's disturbances at time t (a peer integrates the plant with them).
dist_at = jc.disturbance_at


def control_sample(loop: Loop, k: Any, state: Any, cstate: Any, params: Any, gains: Any,
                   scenario: Any, key: Any, sigma: Any) -> tuple[Any, Any, Any]:  # fmt: skip
    """What ``jaxcool.simulate`` does at a control sample before integrating
    (``jaxcool.control_step``): measure (+ noise of standard deviation ``sigma``, a dynamic value
    so that sigma = 0 does the same work), control, clip, hold. Returns (held input u, new
    controller state, T_ed - T_e at the sample)."""
    cs = jc.control_step(loop.plant, loop.ctrl, k, state, cstate, params, params, gains, scenario,
                         key, sigma, loop.config.control_dt)  # fmt: skip
    return cs.u, cs.cstate, cs.T_ed - (params.T_ref + state.dT_e)


def tuning_cost_from_metrics(m: dict) -> Any:
    """The tuning cost: RMS settled tracking error [K] + P_sys / 200 W."""
    return m["rms_error_settled_K"] + m["p_sys_W"] / 200.0


# ---------------------------------------------------------------------------------------------
# Measuring.


def rss_mb() -> float:
    """Peak resident set size of this process so far [MB] (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def compile_timed(jitted: Any, *args: Any) -> tuple[Any, dict]:
    """``jitted.lower(*args).compile()``, timed apart: returns (executable, times)."""
    t0 = time.perf_counter()
    lowered = jitted.lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    return compiled, {"lower_s": t1 - t0, "compile_s": t2 - t1, "total_s": t2 - t0}


def run_timed(fn: Any, *args: Any, budget_s: float = 6.0, max_reps: int = 5) -> tuple[Any, dict]:
    """Call ``fn(*args)`` (blocking on the result) once, then again while the total stays under
    ``budget_s``; returns (last output, times). Report ``min_s``: the least disturbed run on a
    shared machine; ``runs_s`` has them all."""
    times: list[float] = []
    out = None
    while True:
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
        if len(times) >= max_reps or sum(times) + times[-1] > budget_s:
            break
    return out, {"min_s": min(times), "median_s": statistics.median(times), "runs_s": times}


def memory_stats(compiled: Any) -> dict | None:
    """XLA's buffer sizes of a compiled executable [MB], where the backend reports them."""
    try:
        ma = compiled.memory_analysis()
    except Exception:  # not every backend implements it
        return None
    if ma is None:
        return None
    return {
        "temp_MB": ma.temp_size_in_bytes / 2**20,
        "argument_MB": ma.argument_size_in_bytes / 2**20,
        "output_MB": ma.output_size_in_bytes / 2**20,
    }


def flops_of(compiled: Any) -> dict:
    """XLA's cost analysis of a compiled executable (flops, transcendentals, bytes accessed)."""
    ca = compiled.cost_analysis()
    if isinstance(ca, list | tuple):  # older jax returned one dict per device
        ca = ca[0]
    ca = ca or {}
    return {k: float(ca.get(k, math.nan)) for k in ("flops", "transcendentals", "bytes accessed")}


def saved_T_e(traj: Any) -> np.ndarray:
    """T_e [K] at the saved samples, shape (batch, n_saved)."""
    return np.asarray(traj.T_e, dtype=np.float64)


def max_abs_diff(a: np.ndarray, b: np.ndarray) -> float:
    """max |a - b| over the common leading rows and saved points."""
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    r, c = min(a.shape[0], b.shape[0]), min(a.shape[1], b.shape[1])
    return float(np.max(np.abs(a[:r, :c] - b[:r, :c])))
