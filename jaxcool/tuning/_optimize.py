"""The optimiser and its jitted step, for a batch of runs (starts x lambdas) tuned together.

One step, for every run r at once (vmapped): J, dJ/dtheta at theta_r with this iteration's
noise keys (``noise.resample = false``: the seed's keys at every step, so the optimiser sees
one fixed, deterministic sample of the noise); gradient clipping and the optax update; and a
guard. A line-search optimiser (``LINE_SEARCH``: L-BFGS with optax's zoom line search) also
gets the cost function itself, with the step's noise keys fixed inside it
(``_problem.cost_function``): every point the line search tries is compared on the same noise
(common random numbers); its update runs over the runs one after another (``lax.map``, see
``make_step``). A run whose cost or gradient is not finite, or whose trajectory is not sound
(``Trajectory.sound``: finite, within its bounds, trusted), does not take the step: it goes
back to its previous gains and optimiser state and halves its step scale (a backtrack), and
the host prints a message. A line search whose proposal does not lower the cost is refused
(``guarded_line_search``): the run stays where it is and restarts its optimiser state. With
``noise.resample`` (the default) the iteration's keys are
``fold_in(seed_key, iteration)``, so the PRNG state is the iteration count: a run resumed
from a checkpoint draws the same noise as an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._pytree import pytree_dataclass
from ._config import LBFGS_OPTIONS, LINE_SEARCH, TuneConfig
from ._problem import Data, Problem, cost_function, objective, value_and_grad


@dataclasses.dataclass(frozen=True)
class OptimizerSpec:
    """The optimiser settings of a config, hashable (one compiled step per distinct spec)."""

    name: str
    learning_rate: float | None  # None: the line search alone picks the step (L-BFGS)
    schedule: str
    iterations: int  # 0 for a constant schedule, which does not depend on it
    clip_norm: float | None
    options: tuple  # sorted (keyword, value) pairs of the optax optimiser

    @classmethod
    def of(cls, cfg: TuneConfig) -> OptimizerSpec:
        """The compiled step's settings. For an optimiser whose update is linear in its learning
        rate (``LR_LINEAR``) the spec holds a unit rate and the run's rate scales the update at
        run time (``lr_scale``): configs that differ only in ``learning_rate`` share one
        compiled step."""
        its = 0 if cfg.schedule == "constant" else cfg.iterations
        lr = 1.0 if _rate_at_run_time(cfg) else cfg.learning_rate
        return cls(cfg.optimizer, lr, cfg.schedule, its, cfg.clip_norm,
                   tuple(sorted((k, tuple(v) if isinstance(v, list) else v)
                                for k, v in cfg.optimizer_options.items())))  # fmt: skip


#: optax optimisers whose update is ``learning_rate(count) * direction`` with a direction that
#: does not depend on the rate (the rate is their last transformation): the rate can then be a
#: run-time factor instead of a compiled constant (``tests/test_tuning.py`` checks the
#: linearity of each). Others (a line search, Polyak steps, schedule-free averaging) keep it
#: compiled in.
LR_LINEAR = ("adam", "adamw", "adamax", "amsgrad", "nadam", "radam", "adabelief", "yogi",
             "rmsprop", "adagrad", "sgd", "lion", "lamb", "novograd")  # fmt: skip


def _rate_at_run_time(cfg: TuneConfig) -> bool:
    """Whether ``cfg``'s learning rate is a run-time factor of a step compiled at rate 1."""
    return cfg.learning_rate is not None and cfg.optimizer in LR_LINEAR


def lr_scale(cfg: TuneConfig) -> float:
    """The run-time factor of the updates of a step built from ``OptimizerSpec.of(cfg)``: the
    config's learning rate where the spec holds a unit rate, else 1."""
    return float(cfg.learning_rate) if _rate_at_run_time(cfg) else 1.0


def make_schedule(spec: OptimizerSpec) -> Any:
    """The learning-rate schedule of ``spec`` (a function of the update count); None when the
    line search alone sets the step."""
    lr, n = spec.learning_rate, spec.iterations
    if lr is None:
        return None
    if spec.schedule == "constant":
        return optax.constant_schedule(lr)
    if spec.schedule == "cosine":
        return optax.cosine_decay_schedule(lr, decay_steps=n, alpha=0.1)
    if spec.schedule == "exponential":
        return optax.exponential_decay(lr, transition_steps=n, decay_rate=0.1)
    warm = max(1, n // 10)
    return optax.warmup_cosine_decay_schedule(0.1 * lr, lr, warm, max(n, warm + 1), 0.1 * lr)


def make_optimizer(spec: OptimizerSpec) -> optax.GradientTransformation:
    """``clip_by_global_norm`` (if set) then ``optax.<name>(schedule, **options)``; for
    ``lbfgs``, ``optax.lbfgs`` with ``optax.scale_by_zoom_linesearch`` (``LBFGS_OPTIONS``;
    ``max_learning_rate = 0``: no cap on the line search's step)."""
    if spec.name in LINE_SEARCH:
        o = {**LBFGS_OPTIONS, **dict(spec.options)}
        ls = optax.scale_by_zoom_linesearch(
            max_linesearch_steps=int(o["max_linesearch_steps"]),
            max_learning_rate=float(o["max_learning_rate"]) or None)  # fmt: skip
        opt = optax.lbfgs(learning_rate=make_schedule(spec), memory_size=int(o["memory_size"]),
                          scale_init_precond=bool(o["scale_init_precond"]), linesearch=ls)  # fmt: skip
        if spec.clip_norm is not None:
            return optax.chain(optax.clip_by_global_norm(spec.clip_norm), opt)
        return opt
    # the config checked the options (``_config._optax_options``)
    opt = getattr(optax, spec.name)(learning_rate=make_schedule(spec), **dict(spec.options))
    if spec.clip_norm is not None:
        return optax.chain(optax.clip_by_global_norm(spec.clip_norm), opt)
    return opt


@pytree_dataclass
class TuneState:
    """Everything a resumed run needs (with the config): leading axis = runs."""

    theta: Any  # [R, n] log-gains to evaluate next
    opt_state: Any  # optax state, batched over runs
    prev_theta: Any  # [R, n] the last gains whose evaluation was finite
    prev_opt_state: Any
    scale: Any  # [R] step scale, halved at each backtrack
    iteration: Any  # int32 scalar: steps taken (also the PRNG state)


def init_state(opt: optax.GradientTransformation, theta0: Any) -> TuneState:
    opt_state = jax.vmap(opt.init)(theta0)
    return TuneState(theta=theta0, opt_state=opt_state, prev_theta=theta0,
                     prev_opt_state=opt_state, scale=jnp.ones(theta0.shape[:1], theta0.dtype),
                     iteration=jnp.asarray(0, jnp.int32))  # fmt: skip


def make_step(problem: Problem, opt: optax.GradientTransformation, mode: str,
              line_search: bool = False) -> Any:  # fmt: skip
    """``step(state, weights, seed_key, data, lr_scale=1.0) -> (state, info)``, jitted.
    ``lr_scale`` (traced) multiplies every update: the learning rate of an optimiser built with a
    unit rate (``OptimizerSpec.of``). ``line_search``: ``opt`` needs the value and the cost
    function (``value_fn``) at each update; ``info`` then holds the step length it chose
    (``lr``)."""
    vg = value_and_grad(problem, mode)

    @jax.jit
    def step(state: TuneState, weights: Any, seed_key: Any, data: Data,
             lr_scale: Any = 1.0) -> tuple[TuneState, dict]:  # fmt: skip
        key = jax.random.fold_in(seed_key, state.iteration) if problem.resample else seed_key
        J, aux, g = jax.vmap(vg, in_axes=(0, 0, None, None))(state.theta, weights, key, data)
        ok = jnp.isfinite(J) & jnp.all(jnp.isfinite(g), axis=-1) & aux["finite"]
        g_safe = jnp.where(ok[:, None], g, 0.0)
        info = {}
        if line_search:

            def update(g_r: Any, s_r: Any, th_r: Any, J_r: Any, w_r: Any, ok_r: Any) -> Any:
                def search(_: Any) -> Any:
                    return guarded_line_search(opt, g_r, s_r, th_r, J_r,
                                               cost_function(problem, mode, w_r, key, data))

                def skip(_: Any) -> Any:  # a rejected run's update is discarded below anyway
                    # (its step length stays the state's: the history repeats the last one)
                    lr = jnp.asarray(optax.tree.get(s_r, "learning_rate"), J_r.dtype)
                    return (jax.tree_util.tree_map(jnp.zeros_like, g_r), s_r,
                            {"uphill": jnp.asarray(False), "lr": lr,
                             "trials": jnp.zeros((), jnp.int32)})  # fmt: skip

                # a real branch here (under lax.map): a rejected run runs no line search,
                # whose every trial would be a cost and gradient evaluation at bad gains
                return jax.lax.cond(ok_r, search, skip, None)

            # lax.map, not vmap: under vmap the line search's lax.cond branches both run (each
            # a cost evaluation) and its while_loop runs until the slowest run is done.
            updates, new_opt, search = jax.lax.map(lambda a: update(*a), (
                g_safe, state.opt_state, state.theta, jnp.where(ok, J, 0.0), weights, ok))  # fmt: skip
            info.update(search)  # uphill, lr (the step length taken), trials
        else:
            updates, new_opt = jax.vmap(opt.update)(g_safe, state.opt_state, state.theta)
        cand = state.theta + state.scale[:, None] * (lr_scale * updates)

        def pick(a: Any, b: Any) -> Any:
            return jnp.where(ok.reshape(ok.shape + (1,) * (a.ndim - 1)), a, b)

        new = TuneState(
            theta=pick(cand, state.prev_theta),
            opt_state=jax.tree_util.tree_map(pick, new_opt, state.prev_opt_state),
            prev_theta=pick(state.theta, state.prev_theta),
            prev_opt_state=jax.tree_util.tree_map(pick, state.opt_state, state.prev_opt_state),
            scale=jnp.where(ok, state.scale, 0.5 * state.scale),
            iteration=state.iteration + 1,
        )  # fmt: skip
        info.update({"J": J, "aux": aux, "grad": g, "grad_norm": jnp.linalg.norm(g, axis=-1),
                     "ok": ok, "theta": state.theta})  # fmt: skip
        return new, info

    return step


def guarded_line_search(opt: optax.GradientTransformation, g: Any, opt_state: Any, theta: Any,
                        J: Any, value_fn: Any) -> tuple[Any, Any, dict]:  # fmt: skip
    """One line-search update of ``opt`` at ``theta`` (cost ``J``, gradient ``g``), refused
    when it does not go down: ``(update, new_state, search)``, ``search`` = ``uphill`` (the
    refusal), ``lr`` (the step length taken: 0 when refused) and ``trials`` (the cost and
    gradient evaluations the search ran, refused or not).

    When the zoom search runs out of trials without a step of sufficient decrease, optax takes
    the last step length it tried, whose cost may be above ``J`` (``docs/tuning.md``, "What a
    step costs"); where every trial was infinite (unsound runs, ``cost_function``) it takes a
    step of length 0, whose value is ``J`` itself, and keeps 0 as the next search's first
    guess. The search has already evaluated its point (the state's ``value``, on the step's own
    noise keys, so the comparison is on common random numbers): where it is not strictly below
    ``J`` (equal, above, or NaN; an accepted step has sufficient decrease, so it is strictly
    below) the update is zero and the optimiser restarts from ``opt.init(theta)``: L-BFGS
    forgets the curvature pairs that produced the failed direction, and its next step is a
    line search along the scaled gradient from a unit step length."""
    update, new_state = opt.update(g, opt_state, theta, value=J, grad=g, value_fn=value_fn)
    value = optax.tree.get(new_state, "value")
    uphill = ~(value < J)
    lr = jnp.asarray(optax.tree.get(new_state, "learning_rate"), J.dtype)
    search = {"uphill": uphill, "lr": jnp.where(uphill, jnp.zeros_like(lr), lr),
              "trials": jnp.asarray(optax.tree.get(new_state, "num_linesearch_steps"),
                                    jnp.int32)}  # fmt: skip
    fresh = opt.init(theta)
    update = jax.tree_util.tree_map(lambda u: jnp.where(uphill, jnp.zeros_like(u), u), update)
    new_state = jax.tree_util.tree_map(lambda a, b: jnp.where(uphill, a, b), fresh, new_state)
    return update, new_state, search


@functools.partial(jax.jit, static_argnums=0)
def evaluate(problem: Problem, theta: Any, weights: Any, key: Any, data: Data) -> tuple[Any, Any]:
    """J and aux for a batch of runs' log-gains [R, n] (no gradient), one key for all."""
    return jax.vmap(lambda th, w: objective(problem, th, w, key, data))(theta, weights)


def state_to_arrays(state: TuneState) -> dict[str, Any]:
    """The state's leaves as NumPy arrays (``leaf_0``, ...), for a checkpoint."""
    return {f"leaf_{i}": np.asarray(x) for i, x in enumerate(jax.tree_util.tree_leaves(state))}


def state_from_arrays(template: TuneState, arrays: dict[str, Any]) -> TuneState:
    """Rebuild a state with ``template``'s structure from ``state_to_arrays`` output; raises
    ``ValueError`` when the checkpoint does not fit the config (other gains, runs, optimiser)."""
    leaves, treedef = jax.tree_util.tree_flatten(template)
    if len(arrays) != len(leaves):
        raise ValueError(f"checkpoint has {len(arrays)} arrays, this config's state {len(leaves)}: "
                         "it was written by another config")  # fmt: skip
    out = []
    for i, ref in enumerate(leaves):
        a = arrays[f"leaf_{i}"]
        if a.shape != jnp.shape(ref) or a.dtype != jnp.asarray(ref).dtype:
            raise ValueError(f"checkpoint array {i} is {a.shape} {a.dtype}, this config needs "
                             f"{jnp.shape(ref)} {jnp.asarray(ref).dtype}")  # fmt: skip
        out.append(jnp.asarray(a))
    return jax.tree_util.tree_unflatten(treedef, out)
