"""SciPy and NumPy peers on the NumPy port of the vector field (``numpy_plant.py``).

The controller is *not* ported: each control period calls jaxcool's own measure / noise /
``controller.__call__`` / clip / hold (``common.control_sample``) as one jitted JAX call (vmapped
over the batch for the NumPy peer), so the peers differ from jaxcool only in how they integrate.
Its share of the wall time is reported apart (``controller_s``).

- ``scipy``: ``scipy.integrate.solve_ivp`` (RK45 and Radau, adaptive) once per 5 ms period in a
  Python loop, one trajectory, over a short horizon; extrapolated linearly to the full horizon and
  to a batch.
- ``numpy``: the classic RK4 at jaxcool's 0.125 ms sub-step, a Python loop over steps, vectorised
  over the trajectories of the batch.
"""

from __future__ import annotations

import math
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import numpy_plant as npp
from common import (
    Loop,
    batch_keys,
    batch_params,
    control_sample,
    make_loop,
    max_abs_diff,
)

from jaxcool import cast
from jaxcool.plants import PlantState


def make_controller(loop: Loop, batched: bool) -> Any:
    """jit(k, y, cstate, params, gains, scenario, key, sigma) -> (openings (2,) or (batch, 2),
    new controller state), with y the NumPy state vector (10,) or (10, batch)."""

    def ctl(k: Any, y: Any, cstate: Any, params: Any, gains: Any, scen: Any, key: Any,
            sigma: Any) -> Any:  # fmt: skip
        state = PlantState(dT_e=y[0], dT_r=y[1], omega_p=y[2], omega_f=y[3], P_Lp=y[4], P_Lf=y[5])
        u, cstate, _ = control_sample(loop, k, state, cstate, params, gains, scen, key, sigma)
        return jnp.stack([u.X_p, u.X_f]), cstate

    if batched:
        ctl = jax.vmap(ctl, in_axes=(None, 1, 0, 0, None, None, 0, None))
    return jax.jit(ctl)


def _setup(loop: Loop, batch: int) -> tuple:
    dt = jnp.float64
    params = batch_params(loop, batch, dt)
    keys = batch_keys(batch)
    gains = cast(loop.gains, dt)
    scen = cast(loop.scenario, dt)
    state = jax.vmap(lambda p: loop.plant.init_state(p, scen.init, dt))(params)
    cstate = jax.vmap(lambda p: loop.ctrl.init_state(p, gains, dt))(params)
    y0 = np.zeros((npp.N_STATE, batch))
    for i, name in enumerate(("dT_e", "dT_r", "omega_p", "omega_f", "P_Lp", "P_Lf")):
        y0[i] = np.asarray(getattr(state, name))
    return params, keys, gains, scen, cstate, y0


def scipy_case(case: dict, loop: Loop | None = None, quiet: bool = False) -> dict:
    """SciPy ``solve_ivp`` once per control period over ``loop`` (default: the benchmark's
    paper-test2 loop cut to ``case["horizon"]`` seconds; a caller may pass a sampled plant and
    scenario with other gains). Sensor noise is off; the sample is ``loop.params`` itself."""
    try:
        import scipy
        from scipy.integrate import solve_ivp
    except ImportError:
        print("  SciPy is not installed: peer skipped")
        return {"skipped": "scipy is not installed"}
    loop = loop if loop is not None else make_loop(case["horizon"])
    ref = np.load(case["reference"]) if case.get("reference") else None
    params, keys, gains, scen, cstate0, y0 = _setup(loop, 1)
    p1 = jax.tree_util.tree_map(lambda x: x[0], params)
    c1 = jax.tree_util.tree_map(lambda x: x[0], cstate0)
    pn = npp.from_params(p1)
    ctl = make_controller(loop, batched=False)
    sigma = jnp.asarray(0.0, jnp.float64)  # noise off for the comparison; the noise is still drawn
    Ts, n, every = loop.config.control_dt, loop.n_samples, loop.config.save_every
    rtol, atol = case.get("rtol", 1e-6), np.asarray(case.get("atol", [1e-6, 1e-6, 1e-4, 1e-4, 1.0,
                                                                       1.0, 1e-3, 1e-3, 1e-3, 1e-3]))  # fmt: skip

    def fun(t: float, y: np.ndarray, X_p: float, X_f: float) -> np.ndarray:
        return npp.vector_field(y, X_p, X_f, pn, npp.profile(scen.Q_in, t),
                                npp.profile(scen.Q_o, t), npp.profile(scen.T_inf, t))  # fmt: skip

    jax.block_until_ready(ctl(jnp.asarray(0), y0[:, 0], c1, p1, gains, scen, keys[0], sigma))
    res: dict[str, Any] = {"scipy_version": scipy.__version__, "horizon_s": loop.duration,
                           "rtol": rtol, "atol": atol.tolist(), "methods": []}  # fmt: skip
    for method in case.get("methods", ["RK45", "Radau"]):
        y, cstate, rec = y0[:, 0].copy(), c1, []
        t_ctl = nfev = njev = 0.0
        t_start = time.perf_counter()
        for k in range(n):
            if k % every == 0:
                rec.append(float(pn.T_ref) + y[0])
            tc = time.perf_counter()
            u, cstate = ctl(jnp.asarray(k), y, cstate, p1, gains, scen, keys[0], sigma)
            u = np.asarray(u)
            t_ctl += time.perf_counter() - tc
            t0 = k * Ts
            sol = solve_ivp(fun, (t0, t0 + Ts), y, method=method, rtol=rtol, atol=atol,
                            args=(float(u[0]), float(u[1])))  # fmt: skip
            y = sol.y[:, -1]
            nfev += sol.nfev
            njev += sol.njev
        wall = time.perf_counter() - t_start
        dT = max_abs_diff(np.asarray(rec)[None, : n // every], ref) if ref is not None else math.nan
        row = {"method": method, "wall_s": wall, "controller_s": t_ctl,
               "traj_sim_s_per_s": loop.duration / wall, "nfev_per_period": nfev / n,
               "njev_per_period": njev / n, "max_abs_dT_e_vs_jaxcool_K": dT,
               "full_horizon_s_per_traj": wall * case["full_horizon"] / loop.duration}  # fmt: skip
        res["methods"].append(row)
        if not quiet:
            print(f"  SciPy {method:5s}: {loop.duration:g} s simulated in {wall:.2f} s "
                  f"(controller {t_ctl:.2f} s, {row['nfev_per_period']:.0f} f-evals/period) -> "
                  f"{row['full_horizon_s_per_traj']:.0f} s per {case['full_horizon']:g}-s trajectory; "
                  f"max |dT_e| vs jaxcool {dT:.2e} K")  # fmt: skip
    return res


def rk4_loop(loop: Loop, batch: int, sigma: float = 0.0) -> dict:
    """The NumPy vectorised RK4 run; returns timings and T_e at the saved samples."""
    params, keys, gains, scen, cstate, y = _setup(loop, batch)
    pn = npp.from_params(params)
    ctl = make_controller(loop, batched=True)
    sig = jnp.asarray(sigma, jnp.float64)
    Ts, n, m, every = loop.config.control_dt, loop.n_samples, loop.substeps, loop.config.save_every
    h = Ts / m
    frac = np.arange(2 * m + 1) * (h / 2)  # stage times within a period
    jax.block_until_ready(ctl(jnp.asarray(0), y, cstate, params, gains, scen, keys, sig))
    rec, t_ctl = [], 0.0
    t_start = time.perf_counter()
    for k in range(n):
        if k % every == 0:
            rec.append(pn.T_ref + y[0])
        tc = time.perf_counter()
        u, cstate = ctl(jnp.asarray(k), y, cstate, params, gains, scen, keys, sig)
        u = np.asarray(u)
        t_ctl += time.perf_counter() - tc
        X_p, X_f = u[:, 0], u[:, 1]
        ts = k * Ts + frac
        Q_in, Q_o, T_inf = (npp.profile(s, ts) for s in (scen.Q_in, scen.Q_o, scen.T_inf))
        for j in range(m):
            a, b, c = 2 * j, 2 * j + 1, 2 * j + 2
            k1 = npp.vector_field(y, X_p, X_f, pn, Q_in[a], Q_o[a], T_inf[a])
            k2 = npp.vector_field(y + (h / 2) * k1, X_p, X_f, pn, Q_in[b], Q_o[b], T_inf[b])
            k3 = npp.vector_field(y + (h / 2) * k2, X_p, X_f, pn, Q_in[b], Q_o[b], T_inf[b])
            k4 = npp.vector_field(y + h * k3, X_p, X_f, pn, Q_in[c], Q_o[c], T_inf[c])
            y = y + (h / 6) * (k1 + 2.0 * (k2 + k3) + k4)
    wall = time.perf_counter() - t_start
    return {"wall_s": wall, "controller_s": t_ctl, "T_e": np.stack(rec, axis=1)[:, : n // every]}


def numpy_case(case: dict) -> dict:
    loop = make_loop(case["horizon"])
    ref = np.load(case["reference"]) if case.get("reference") else None
    n, m = loop.n_samples, loop.substeps
    res: dict[str, Any] = {"numpy_version": np.__version__, "horizon_s": loop.duration,
                           "batches": []}  # fmt: skip
    for B in case["batches"]:
        r = rk4_loop(loop, B)
        dT = max_abs_diff(r["T_e"], ref) if ref is not None else math.nan
        row = {"batch": B, "wall_s": r["wall_s"], "controller_s": r["controller_s"],
               "rk4_steps_per_s": B * n * m / r["wall_s"],
               "traj_sim_s_per_s": B * loop.duration / r["wall_s"],
               "max_abs_dT_e_vs_jaxcool_K": dT}  # fmt: skip
        res["batches"].append(row)
        print(f"  NumPy RK4 batch {B:4d}: {loop.duration:g} s simulated in {r['wall_s']:.2f} s "
              f"(controller {r['controller_s']:.2f} s), {row['rk4_steps_per_s']:.3g} RK4 steps/s; "
              f"max |dT_e| vs jaxcool {dT:.2e} K")  # fmt: skip
    return res
