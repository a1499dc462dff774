"""Backward Euler with a line search (``implicit-euler-ls``, docs/solvers.md §9).

The continuous-time controller mode puts the law inside the vector field; with the printed
gains on the ``paper`` plant the pump's speed loop has a 15 us time constant between two clips
(X = 0 and X = 1, where the law has no slope), a band of ~0.6 rad/s in omega_p. Plain Newton
on the backward Euler equation, started in a clipped region, takes the explicit step of the
saturated motor (~20 rad/s in 2.5 ms), overshoots the band into the other clip and cycles
there: the pump chattered between -60 and +35 rad/s. Here each Newton direction is followed
by a fixed-cost backtracking search: the residual dz - h F(z + dz) is evaluated at the step
lengths 1, 1/2, ..., 2^-(_LS_STEPS - 1) at once (vmap) and the smallest is kept, so the first
iteration lands in the band and the next are Newton steps on its linear piece. On a scalar
loop whose rate falls with the state the residual has slope >= 1, so a short enough step
along the Newton direction always decreases it; on the coupled state the search is a
heuristic, and the trust check (the same step at twice the sub-steps) says when it was not
enough. Order 1, L-stable; arguments and the energy split as ``rosenbrock_euler_steps``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from ._stiff import _scan_steps

#: Newton iterations per step, each with a line search.
_LS_ITERATIONS = 4
#: Step lengths tried per iteration: 1, 1/2, ..., 2^-(_LS_STEPS - 1) (the smallest, ~5e-4 of
#: a saturated motor's explicit step, is ~0.01 rad/s on the paper plant's pump).
_LS_STEPS = 12


def _ls_step(F: Callable, z: Any, h: Any, nz: int) -> tuple[Any, Any]:
    """One backward Euler step dz = h F(z + dz) by damped Newton; dq = h G(z + dz)."""
    eye = jnp.eye(nz, dtype=z.dtype)
    alphas = jnp.exp2(-jnp.arange(_LS_STEPS, dtype=z.dtype))

    def residual(dz: Any) -> Any:
        return dz - h * F(z + dz)[:nz]

    dz = jnp.zeros_like(z)
    for _ in range(_LS_ITERATIONS):
        jac, r = jax.jacfwd(lambda w: (F(w),) * 2, has_aux=True)(z + dz)
        delta = jnp.linalg.solve(eye - h * jac[:nz, :nz], h * r[:nz] - dz)
        cand = dz[None, :] + alphas[:, None] * delta[None, :]
        norms = jnp.max(jnp.abs(jax.vmap(residual)(cand)), axis=1)
        # NaN never wins; ties go to the longest step (argmin takes the first).
        best = jnp.argmin(jnp.where(jnp.isnan(norms), jnp.inf, norms))
        dz = cand[best]
    return dz, h * F(z + dz)[nz:]


def implicit_euler_ls_steps(f: Callable[[Any, Any], Any], t0: Any, y0: Any, dt: Any, n: int, *,
                            storage: Callable[[Any], Any], scale: Any) -> Any:  # fmt: skip
    """``n`` backward Euler steps, each by ``_LS_ITERATIONS`` line-searched Newton iterations
    (exact Jacobian); arguments as ``rosenbrock_euler_steps``. Order 1, L-stable."""
    return _scan_steps(_ls_step, f, t0, y0, dt, n, storage, scale)
