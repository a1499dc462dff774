"""diffrax peer: the same closed loop with one ``diffrax.diffeqsolve`` per 5 ms control period.

Same work as jaxcool: jaxcool's own ``plant.measure`` / noise / ``controller.__call__`` / clip /
``plant.hold`` per period (``common.control_sample``), then ``diffeqsolve`` over the period of
``plant.vector_field`` with the held input as ``args``, integrating the plant state and its flow
integrals (as jaxcool does), at a constant step of 0.125 ms. The periods run in a ``lax.scan``
grouped, like jaxcool's, into checkpointed blocks of ``save_every`` periods, so reverse-mode memory
is bounded the same way. The solver is the classic RK4 tableau (diffrax 0.7 ships no ``RK4``; it is
written here through diffrax's public ``ButcherTableau``/``AbstractERK``), or ``Tsit5``.

The noise standard deviation is a dynamic argument: sigma = 0 (the trajectory check) does the
same work as the timed runs.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from common import (
    Loop,
    batch_keys,
    batch_params,
    compile_timed,
    control_sample,
    dist_at,
    make_loop,
    max_abs_diff,
    rss_mb,
    run_timed,
)
from jax.flatten_util import ravel_pytree

from jaxcool import PAPER_NOISE_SIGMA, cast
from jaxcool.plants import Flows

try:
    import diffrax
except ImportError:  # optional peer
    diffrax = None


def _rk4_solver() -> Any:
    class ClassicRK4(diffrax.AbstractERK):
        """The classic 4-stage, 4th-order Runge-Kutta method (fixed steps only)."""

        tableau: ClassVar[diffrax.ButcherTableau] = diffrax.ButcherTableau(
            c=np.array([0.5, 0.5, 1.0]),
            b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
            b_error=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6 - 1.0]),  # unused at a constant step
            a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
        )
        interpolation_cls: ClassVar[Any] = diffrax.ThirdOrderHermitePolynomialInterpolation.from_k

        def order(self, terms: Any) -> int:
            return 4

    return ClassicRK4()


def make_run(loop: Loop, solver: Any) -> Any:
    """run(z, params, key, scenario, sigma) -> (T_e at the saved samples, tuning cost) for one
    trajectory; ``z`` are the log-gains (as in the jaxcool gradient benchmark)."""
    Ts, m, every = loop.config.control_dt, loop.substeps, loop.config.save_every
    n = loop.n_samples
    n_blocks = n // every
    _, unravel = ravel_pytree(cast(loop.gains, jnp.float64))

    def vf(t: Any, y: Any, args: Any) -> Any:
        u, params, scen = args
        return loop.plant.vector_field(t, y[0], u, params, dist_at(scen, t))

    term = diffrax.ODETerm(vf)

    def run(z: Any, params: Any, key: Any, scen: Any, sigma: Any) -> Any:
        dtype = jnp.asarray(params.C_e).dtype
        gains = cast(unravel(jnp.exp(z)), dtype)
        settle = jnp.asarray(scen.settle, dtype)

        def period(carry: tuple, k: Any) -> tuple:
            state, quad, cstate, sum_sq_s, n_s = carry
            u, cstate, err = control_sample(loop, k, state, cstate, params, gains, scen, key,
                                            sigma)  # fmt: skip
            t0 = k.astype(dtype) * Ts
            sol = diffrax.diffeqsolve(
                term, solver, t0, t0 + Ts, jnp.asarray(Ts / m, dtype), (state, quad),
                args=(u, params, scen), stepsize_controller=diffrax.ConstantStepSize(),
                saveat=diffrax.SaveAt(t1=True), max_steps=m + 1, throw=False,
            )  # fmt: skip
            state, quad = jax.tree_util.tree_map(lambda a: a[-1], sol.ys)
            s = (t0 >= settle).astype(dtype)
            return (state, quad, cstate, sum_sq_s + s * err * err, n_s + s)

        def block(carry: tuple, b: Any) -> tuple:
            T_e = params.T_ref + carry[0].dT_e
            carry, _ = jax.lax.scan(lambda c, k: (period(c, k), None), carry,
                                    b * every + jnp.arange(every))  # fmt: skip
            return carry, T_e

        z0 = jnp.zeros((), dtype)
        state0 = loop.plant.init_state(params, scen.init, dtype)
        carry0 = (state0, Flows.zeros(z0), loop.ctrl.init_state(params, gains, dtype),
                  z0, z0)  # fmt: skip
        carry, T_e = jax.lax.scan(jax.checkpoint(block), carry0, jnp.arange(n_blocks))
        carry, _ = jax.lax.scan(lambda c, k: (period(c, k), None), carry,
                                n_blocks * every + jnp.arange(n - n_blocks * every))  # fmt: skip
        _, quad, _, sum_sq_s, n_s = carry
        rms = jnp.sqrt(sum_sq_s / jnp.maximum(n_s, 1.0))
        p_sys = (quad.hyd_p + quad.hyd_f) / (n * Ts)
        return T_e, rms + p_sys / 200.0

    return run


def diffrax_case(case: dict) -> dict:
    if diffrax is None:
        print("  diffrax is not installed (pip install diffrax): peer skipped")
        return {"skipped": "diffrax is not installed"}
    solver = {"rk4": _rk4_solver, "tsit5": diffrax.Tsit5}[case.get("solver", "rk4")]()
    res: dict[str, Any] = {"diffrax_version": diffrax.__version__,
                           "solver": type(solver).__name__, "forward": [], "gradient": []}  # fmt: skip
    ref = np.load(case["reference"]) if case.get("reference") else None
    dt = jnp.float64

    loop = make_loop(case["horizon"])
    run = make_run(loop, solver)
    z0 = jnp.log(ravel_pytree(cast(loop.gains, dt))[0])
    fwd = jax.jit(jax.vmap(run, in_axes=(None, 0, 0, None, None)))
    n, m = loop.n_samples, loop.substeps
    for B in case["batches"]:
        p, k = batch_params(loop, B, dt), batch_keys(B)
        exe, ct = compile_timed(fwd, z0, p, k, loop.scenario, jnp.asarray(PAPER_NOISE_SIGMA, dt))
        (T_e, _), rt = run_timed(exe, z0, p, k, loop.scenario, jnp.asarray(PAPER_NOISE_SIGMA, dt),
                                 budget_s=case.get("budget_s", 6.0))  # fmt: skip
        # Noise off for the comparison (same executable, same work).
        T_e, _ = exe(z0, p, k, loop.scenario, jnp.asarray(0.0, dt))
        dT = max_abs_diff(np.asarray(T_e), ref) if ref is not None else math.nan
        row = {"batch": B, "horizon_s": loop.duration, **ct, **rt,
               "rk4_steps_per_s": B * n * m / rt["min_s"],
               "traj_sim_s_per_s": B * loop.duration / rt["min_s"],
               "max_abs_dT_e_vs_jaxcool_K": dT, "rss_MB": rss_mb()}  # fmt: skip
        res["forward"].append(row)
        print(f"  diffrax {res['solver']} forward batch {B:4d}, {loop.duration:g} s: compile "
              f"{ct['total_s']:.1f} s, run {rt['min_s']:.3f} s, {row['rk4_steps_per_s']:.3g} "
              f"RK4 steps/s; max |dT_e| vs jaxcool (noise off) {dT:.2e} K")  # fmt: skip

    gloop = make_loop(case["grad_horizon"])
    grun = make_run(gloop, solver)
    for B in case["grad_batches"]:
        p, k = batch_params(gloop, B, dt), batch_keys(B)
        sig = jnp.asarray(PAPER_NOISE_SIGMA, dt)

        def cost(z: Any, p: Any, k: Any, s: Any, sg: Any) -> Any:
            return jnp.mean(jax.vmap(grun, in_axes=(None, 0, 0, None, None))(z, p, k, s, sg)[1])

        f_exe, f_ct = compile_timed(jax.jit(cost), z0, p, k, gloop.scenario, sig)
        g_exe, g_ct = compile_timed(jax.jit(jax.grad(cost)), z0, p, k, gloop.scenario, sig)
        _, f_rt = run_timed(
            f_exe, z0, p, k, gloop.scenario, sig, budget_s=case.get("budget_s", 6.0)
        )
        g, g_rt = run_timed(
            g_exe, z0, p, k, gloop.scenario, sig, budget_s=case.get("budget_s", 6.0)
        )
        row = {"batch": B, "horizon_s": gloop.duration, "mode": "reverse",
               "fwd_compile": f_ct, "grad_compile": g_ct, "forward_s": f_rt["min_s"],
               "gradient_s": g_rt["min_s"], "ratio_to_forward": g_rt["min_s"] / f_rt["min_s"],
               "value": [float(x) for x in np.asarray(g)], "rss_MB": rss_mb()}  # fmt: skip
        res["gradient"].append(row)
        print(f"  diffrax {res['solver']} gradient batch {B:4d}, {gloop.duration:g} s: compile "
              f"{g_ct['total_s']:.1f} s, forward {f_rt['min_s']:.3f} s, gradient "
              f"{g_rt['min_s']:.3f} s = {row['ratio_to_forward']:.2f}x")  # fmt: skip
    return res
