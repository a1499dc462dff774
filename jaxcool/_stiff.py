"""Stiffness-aware fixed-cost integrators for one control sample (``docs/solvers.md``).

``rosenbrock_euler_steps`` is the linearly implicit (Rosenbrock-)Euler method on the flattened,
scaled plant state with the exact Jacobian: per sub-step of length h,

    (I - h J) dz = h F(z),   J = dF/dz at the sub-step's start,

which is L-stable (R(z) = 1/(1 - z) -> 0 as z -> -inf): a load-pressure mode at h*lambda ~ 100
is damped in one step, never rung, so a 5 ms step is stable whatever the operating point.

The power flows are integrated through the plant's stored energy S (``Plant.stored_energy``):
P_L Q_L = dS/dt + (B_m omega^2 + T_L omega + C_im P_L^2), so each flow is split into the
exact change of S over the sample (a state function: it telescopes, whatever the step did to
the fast pressure transient) and the remainder, a dissipation that depends on the slow speeds
and is integrated by the same linearly implicit rule as the state. Without the split, a step
that does not resolve the ~0.5 ms pressure transient the sample's command jump excites gets
the P_L Q_L quadrature 13 % wrong (noise on); with it, the energy is as good as the speeds.

Every function here is a fixed-cost ``lax.scan`` with static counts, differentiable, and adds
the sample's increment to ``y0`` once (float32-safe, as ``rk4_steps``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

_tm = jax.tree_util.tree_map


def _split_flows(f: Callable, storage: Callable) -> Callable:
    """``f`` with its flows replaced by flows - dS/dt (the part that is not stored)."""

    def g(t: Any, s: Any) -> tuple[Any, Any]:
        ds, flows = f(t, (s, None))
        dS = jax.jvp(storage, (s,), (ds,))[1]
        return ds, _tm(jnp.subtract, flows, dS)

    return g


def _flat_system(f: Callable, t0: Any, y0: Any, storage: Callable, scale: Any):
    """The sample's system in z = (state - state0) / scale: ``rhs(t, z) -> [dz/dt, G]``, G
    the unstored flows, and ``finish(z, dq) -> (state, quad)``."""
    state0, quad0 = y0
    g = _split_flows(f, storage)
    flat0, unravel = ravel_pytree(state0)
    sc = ravel_pytree(_tm(lambda s, x: jnp.broadcast_to(jnp.asarray(s, x.dtype), x.shape),
                          scale, state0))[0]  # fmt: skip

    def rhs(t: Any, z: Any) -> Any:
        ds, q = g(t, unravel(flat0 + sc * z))
        return jnp.concatenate([ravel_pytree(ds)[0] / sc, ravel_pytree(q)[0]])

    def finish(z: Any, dq: Any) -> tuple[Any, Any]:
        state1 = _tm(jnp.add, state0, unravel(sc * z))
        # S(end) - S(start): the stored part of each flow, exact whatever the transient did.
        dS = _tm(jnp.subtract, storage(state1), storage(state0))
        leaves, treedef = jax.tree_util.tree_flatten(quad0)
        dq_tree = jax.tree_util.tree_unflatten(treedef, [dq[i] for i in range(len(leaves))])
        return state1, _tm(lambda q, a, b: q + (a + b), quad0, dq_tree, dS)

    nq = len(jax.tree_util.tree_leaves(quad0))
    return rhs, finish, flat0.shape[0], nq, flat0.dtype


def _scan_steps(step: Callable, f: Callable, t0: Any, y0: Any, dt: Any, n: int,
                storage: Callable, scale: Any) -> Any:  # fmt: skip
    rhs, finish, nz, nq, dtype = _flat_system(f, t0, y0, storage, scale)

    def body(carry: tuple[Any, Any], j: Any) -> tuple[tuple[Any, Any], None]:
        z, dq = carry
        t = t0 + j.astype(dt.dtype) * dt
        dz, dq_step = step(lambda w: rhs(t, w), z, dt, nz)
        return (z + dz, dq + dq_step), None

    init = (jnp.zeros((nz,), dtype), jnp.zeros((nq,), dtype))
    (z, dq), _ = jax.lax.scan(body, init, jnp.arange(n))
    return finish(z, dq)


def _euler_step(F: Callable, z: Any, h: Any, nz: int) -> tuple[Any, Any]:
    """(I - h J) dz = h F(z); the flow rows (zero eigenvalues) give dq = h (G + J_G dz)."""
    jac, r = jax.jacfwd(lambda w: (F(w),) * 2, has_aux=True)(z)
    dz = jnp.linalg.solve(jnp.eye(nz, dtype=z.dtype) - h * jac[:nz], h * r[:nz])
    return dz, h * (r[nz:] + jac[nz:] @ dz)


#: Newton iterations of the implicit Euler step (the first is the linearly implicit step).
_NEWTON_ITERATIONS = 2


def _implicit_euler_step(F: Callable, z: Any, h: Any, nz: int) -> tuple[Any, Any]:
    """Backward Euler, dz = h F(z + dz), by a fixed number of Newton iterations from dz = 0;
    the first iteration is the linearly implicit step, the next re-linearise at its end. On a
    piecewise-linear term (the make-up valve's max(-P_L, 0)) the end point's Jacobian is on
    the side the step ends on, so a step across the kink lands on the right branch, where the
    linearly implicit step keeps the slope of the side it started on. dq = h G(z + dz)."""
    dz, dq = _euler_step(F, z, h, nz)
    eye = jnp.eye(nz, dtype=z.dtype)
    for _ in range(_NEWTON_ITERATIONS - 1):
        jac, r = jax.jacfwd(lambda w: (F(w),) * 2, has_aux=True)(z + dz)
        delta = jnp.linalg.solve(eye - h * jac[:nz], h * r[:nz] - dz)
        dz = dz + delta
        dq = h * (r[nz:] + jac[nz:] @ delta)
    return dz, dq


#: ROS2's gamma (Verwer et al. 1999): 1 + 1/sqrt(2) makes it L-stable.
_ROS2_GAMMA = 1.0 + 0.5**0.5


def _ros2_step(F: Callable, z: Any, h: Any, nz: int) -> tuple[Any, Any]:
    """Two-stage L-stable Rosenbrock (ROS2), one Jacobian and one LU per step:
    W k1 = F(z), W k2 = F(z + h k1) - 2 k1, dz = h (3 k1 + k2) / 2, W = I - gamma h J;
    the flow rows of the augmented W are solved by substitution."""
    jac, r = jax.jacfwd(lambda w: (F(w),) * 2, has_aux=True)(z)
    gh = _ROS2_GAMMA * h
    lu = jax.scipy.linalg.lu_factor(jnp.eye(nz, dtype=z.dtype) - gh * jac[:nz])
    k1 = jax.scipy.linalg.lu_solve(lu, r[:nz])
    k1q = r[nz:] + gh * (jac[nz:] @ k1)
    r2 = F(z + h * k1)
    k2 = jax.scipy.linalg.lu_solve(lu, r2[:nz] - 2.0 * k1)
    k2q = r2[nz:] - 2.0 * k1q + gh * (jac[nz:] @ k2)
    return 0.5 * h * (3.0 * k1 + k2), 0.5 * h * (3.0 * k1q + k2q)


#: Squarings the fixed-cost matrix exponential may apply: its scaled argument has an inf-norm
#: <= _EXPM_THETA for ||hJ|| up to _EXPM_THETA * 2**_EXPM_MAX_SQUARINGS (~4e3; the stiffest
#: hydraulic mode at a 5 ms step is ~95).
_EXPM_MAX_SQUARINGS = 14
_EXPM_THETA = 0.25
#: Taylor degree on the scaled argument: 0.25**11 / 11! ~ 6e-15, float64 rounding.
_EXPM_DEGREE = 10


def _expm(A: Any) -> Any:
    """exp(A) by scaling and squaring of a Taylor polynomial at fixed cost: no value-dependent
    control flow (the squarings not needed are ``where``-selected identities), so it vmaps and
    differentiates (forward and reverse) like any matmul chain."""
    dtype = A.dtype
    norm = jnp.max(jnp.sum(jnp.abs(A), axis=1))
    s = jnp.clip(jnp.ceil(jnp.log2(jnp.maximum(norm, 1e-30) / _EXPM_THETA)), 0,
                 _EXPM_MAX_SQUARINGS)  # fmt: skip
    s = jax.lax.stop_gradient(s)
    As = A * jnp.exp2(-s).astype(dtype)
    eye = jnp.eye(A.shape[0], dtype=dtype)
    E = eye + As / _EXPM_DEGREE
    for k in range(_EXPM_DEGREE - 1, 0, -1):  # Horner: I + As/1 (I + As/2 (...))
        E = eye + (As @ E) / k

    def square(E: Any, i: Any) -> tuple[Any, None]:
        return jnp.where(i < s, E @ E, E), None

    E, _ = jax.lax.scan(square, E, jnp.arange(_EXPM_MAX_SQUARINGS, dtype=dtype))
    return E


def _exp_euler_step(F: Callable, z: Any, h: Any, nz: int) -> tuple[Any, Any]:
    """Exponential Rosenbrock-Euler: dw = h phi1(h J) F(w) on the augmented w = (z, q), from
    one exponential of [[h J, h F], [0, 0]] (its last column holds h phi1(h J) F). Exact on the
    linearisation, so a lightly damped (omega, P_L) oscillation is neither damped nor shifted
    by the step, whatever h (the linearly implicit step damps it at h omega_h ~ 1.8)."""
    jac, r = jax.jacfwd(lambda w: (F(w),) * 2, has_aux=True)(z)
    n = r.shape[0]
    A = jnp.zeros((n + 1, n + 1), z.dtype)
    A = A.at[:n, :nz].set(h * jac).at[:n, n].set(h * r)
    d = _expm(A)[:n, n]
    return d[:nz], d[nz:]


def exp_euler_steps(f: Callable[[Any, Any], Any], t0: Any, y0: Any, dt: Any, n: int, *,
                    storage: Callable[[Any], Any], scale: Any) -> Any:  # fmt: skip
    """``n`` exponential Rosenbrock-Euler steps (order 2 with the exact Jacobian, exact on
    linear systems, one Jacobian and one exponential per step); arguments as
    ``rosenbrock_euler_steps``."""
    return _scan_steps(_exp_euler_step, f, t0, y0, dt, n, storage, scale)


def rosenbrock_euler_steps(f: Callable[[Any, Any], Any], t0: Any, y0: Any, dt: Any, n: int, *,
                           storage: Callable[[Any], Any], scale: Any) -> Any:  # fmt: skip
    """``n`` linearly implicit Euler steps of ``dt`` from ``(t0, y0)``, ``y0 = (state, quad)``.

    **Arguments:**
    - ``f(t, y) -> (d state/dt, flows)``: the plant's vector field with the input held.
    - ``storage(state) -> Flows``: energy stored in the state [J] per flow (zeros where a flow
      stores nothing); the quadrature integrates ``flows - dS/dt`` and adds S(end) - S(start).
    - ``scale``: a state pytree of positive typical magnitudes (SI); the Jacobian is formed in
      state / scale so that its entries are rates [1/s] and the solve is well conditioned in
      float32.

    Each step: z = (state - state0) / scale, (I - h J) dz = h F(z), dq = h (G + dG/dz dz) with
    G the unstored flows: the linearly implicit Euler step of the augmented system
    (state, quad), whose quadrature rows have zero eigenvalues. Order 1, L-stable.
    """
    return _scan_steps(_euler_step, f, t0, y0, dt, n, storage, scale)


def implicit_euler_steps(f: Callable[[Any, Any], Any], t0: Any, y0: Any, dt: Any, n: int, *,
                         storage: Callable[[Any], Any], scale: Any) -> Any:  # fmt: skip
    """``n`` backward Euler steps (``_NEWTON_ITERATIONS`` Newton iterations each, exact
    Jacobian); arguments as ``rosenbrock_euler_steps``. Order 1, L-stable."""
    return _scan_steps(_implicit_euler_step, f, t0, y0, dt, n, storage, scale)


def ros2_steps(f: Callable[[Any, Any], Any], t0: Any, y0: Any, dt: Any, n: int, *,
               storage: Callable[[Any], Any], scale: Any) -> Any:  # fmt: skip
    """``n`` ROS2 steps (order 2, L-stable, one Jacobian per step); arguments as
    ``rosenbrock_euler_steps``."""
    return _scan_steps(_ros2_step, f, t0, y0, dt, n, storage, scale)


#: Trust check (``docs/solvers.md`` §4): each flow's unstored integral (flow minus the change
#: of ``Plant.stored_energy``, the part that accumulates) over a sample may differ between the
#: run's step and half that step by this fraction of itself ...
TRUST_FLOW_RTOL = 5.0e-2
#: ... plus this power [W] times the sample period (a floor for flows near zero).
TRUST_FLOW_FLOOR_W = 10.0


def disagreement(y0: Any, y_run: Any, y_fine: Any, tol: Any, storage: Callable,
                 period: Any, apart: tuple[str, ...] = ()) -> tuple[Any, Any]:  # fmt: skip
    """How far two integrations of one sample from ``y0 = (state, quad)`` disagree, in units
    of the trust tolerances: <= 1 trusted, > 1 (or NaN) not. Returns ``(ratio, ratio_apart)``:
    the largest over the states and the flows but those named in ``apart``, and the largest
    over those (0 if none).

    ``y_run`` is the run's step and ``y_fine`` the same sample at a finer step; ``tol`` a
    state pytree of absolute tolerances (``Plant.trust_tolerance``; inf: not compared);
    ``storage`` the plant's stored energy (``Plant.stored_energy``); ``period`` [s]; ``apart``:
    names of ``quad``'s fields reported apart (``Plant.unresolved_flows``, docs/solvers.md §4).
    The flows are compared net of their stored energy: a stiff solver's end-of-sample
    pressure may differ by a few per cent between the two steps, and its compressed-oil
    energy with it, but that part telescopes over samples; the rest does not.
    """
    (s0, q0), (sa, qa), (sb, qb) = y0, y_run, y_fine
    ds = _tm(lambda a, b, e: jnp.max(jnp.abs(a - b) / e), sa, sb, tol)
    S0, Sa, Sb = storage(s0), storage(sa), storage(sb)
    floor = TRUST_FLOW_FLOOR_W * period

    def flow(a, b, q, e0, ea, eb):
        net_a, net_b = (a - q) - (ea - e0), (b - q) - (eb - e0)
        return jnp.abs(net_a - net_b) / (TRUST_FLOW_RTOL * (jnp.abs(net_b) + floor))

    dq = _tm(flow, qa, qb, q0, S0, Sa, Sb)
    names = [f.name for f in dataclasses.fields(dq)]
    main = jax.tree_util.tree_leaves(ds) + [getattr(dq, n) for n in names if n not in apart]
    rest = [getattr(dq, n) for n in names if n in apart]
    return _nanmax(main), (_nanmax(rest) if rest else jnp.zeros((), main[0].dtype))


def _nanmax(leaves: list) -> Any:
    """The largest of scalar ``leaves``, NaN if any is: a non-finite step never reads as
    trusted."""
    return jnp.max(jnp.stack([jnp.asarray(x, leaves[0].dtype) for x in leaves]))
