"""Robust tuning: J is a risk measure of the cost over a fresh Monte Carlo batch each step;
and its deterministic sibling, J averaged over a fixed grid of plant parameters
(``average_objective``, ``cost.average_over``).

Each step draws ``samples`` plants and scenarios from the uncertainty spec
(``jaxcool.uncertainty.sample``, keys from the step's key, so a resumed run draws the same
batches), simulates them as one vmapped batch with independent sensor noise, and reduces the
per-sample costs J_i with the configured measure:

- ``mean``: E[J];
- ``mean_std``: E[J] + k * std[J];
- ``cvar``: CVaR at level alpha, the mean of the worst ceil((1 - alpha) * samples) costs.

With ``antithetic = true`` the batch is samples / 2 draws and their mirror images
(``uncertainty.sample(..., mirror=True)``: every standard draw negated), each with its own
sensor-noise key: a variance reduction for the parts of J that are odd in the draws. Whether
it lowers the gradient's spread was measured only roughly (docs/tuning.md, "Robust tuning").

A sample whose run stopped being finite costs ``failure_penalty`` (a constant, so it adds no
gradient): excluding it instead would reward gains that make plants unstable. As in
``jaxcool.sweep``, the controller knows only the nominal model (``controller_model =
"nominal"``, the default; ``"plant"`` lets it know each sampled plant). Configured with
``jaxcool tune --config CFG --robust RISK.toml`` (see ``tuning/robust-vehicle.toml``).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

from .._batch import simulate_batch, split_scenarios, varying_scenario_leaves
from .._validate import Table
from ..io.files import read_toml
from ..setup import scenario_params
from ..uncertainty import CONTROLLER_MODELS, load_spec, sample, spec_to_dict
from ._cost import cost_and_metrics

MEASURES = ("mean", "mean_std", "cvar")


@dataclasses.dataclass(frozen=True)
class RobustSpec:
    measure: str = "cvar"
    alpha: float = 0.9
    k: float = 1.0
    samples: int = 16
    failure_penalty: float = 10.0
    controller_model: str = "nominal"  # uncertainty.CONTROLLER_MODELS
    antithetic: bool = False  # half the batch: the mirror images of the other half's draws
    spec: Any = None  # jaxcool.uncertainty.UncertaintySpec (hashable)
    source: str = ""


def load_robust(path: str | Path) -> RobustSpec:
    """Read ``[risk]`` (measure, alpha, k, samples, failure_penalty, controller_model,
    uncertainty: a bundled spec's name or a spec TOML relative to this file) from TOML."""
    r = Table(read_toml(path), path, "", allowed=("risk",)).table("risk", (
        "measure", "alpha", "k", "samples", "failure_penalty", "controller_model", "uncertainty",
        "antithetic"))
    unc = r.local_path("uncertainty", "default")
    antithetic = r.boolean("antithetic", False)
    samples = r.number("samples", 16, 2, 4096, integer=True)
    if antithetic and samples % 2:
        raise r.fail("samples", f" = {samples}: must be even with antithetic = true (each "
                     "draw comes with its mirror image)")  # fmt: skip
    return RobustSpec(measure=r.choice("measure", MEASURES, "cvar"),
                      alpha=r.number("alpha", 0.9, 0.0, 0.999),
                      k=r.number("k", 1.0, 0.0, 10.0),
                      samples=samples, antithetic=antithetic,
                      failure_penalty=r.number("failure_penalty", 10.0, 0.0, 1e6),
                      controller_model=r.choice("controller_model", CONTROLLER_MODELS, "nominal"),
                      spec=load_spec(unc, r.name("uncertainty")), source=str(path))  # fmt: skip


def risk(J: Any, rs: RobustSpec) -> Any:
    """The configured risk measure of per-sample costs ``J`` [B]."""
    if rs.measure == "mean":
        return jnp.mean(J)
    if rs.measure == "mean_std":
        return jnp.mean(J) + rs.k * jnp.std(J)
    n_tail = max(1, math.ceil((1.0 - rs.alpha) * J.shape[0]))
    return jnp.mean(jax.lax.top_k(J, n_tail)[0])


def _batch(rs: RobustSpec, nominal: Any, scenario: Any, key: Any, noise_sigma: float) -> Any:
    """The step's ``rs.samples`` draws: indices 0 .. B-1, or with ``rs.antithetic`` indices
    0 .. B/2-1 followed by their mirror images."""
    if not rs.antithetic:
        return sample(rs.spec, nominal, scenario, key, jnp.arange(rs.samples), noise_sigma)
    idx = jnp.arange(rs.samples // 2)
    a = sample(rs.spec, nominal, scenario, key, idx, noise_sigma)
    b = sample(rs.spec, nominal, scenario, key, idx, noise_sigma, mirror=True)
    return jax.tree_util.tree_map(lambda x, y: jnp.concatenate([x, y]), a, b)


def robust_objective(problem: Any, gains: Any, weights: Any, key: Any, data: Any
                     ) -> tuple[Any, dict[str, Any]]:  # fmt: skip
    """J = the weighted sum over scenarios of the risk of each one's Monte Carlo batch; aux as
    ``objective``'s, each scenario's metrics being means over its finite samples, plus
    ``risk``, ``failed`` (count) and ``eta_ess_p95_K``."""
    rs: RobustSpec = problem.robust
    B = rs.samples
    total = 0.0
    per: list[dict[str, Any]] = []
    finite = jnp.asarray(True)
    for i, scenario in enumerate(data.scenarios):
        nominal = scenario_params(data.params, scenario)
        S = _batch(rs, nominal, scenario, jax.random.fold_in(key, 1 + i), problem.sim.noise_sigma)
        keys = jax.random.split(jax.random.fold_in(key, 1000 + i), B)
        flags = varying_scenario_leaves(rs.spec, scenario)
        rows, shared = split_scenarios(S.scenario, flags)
        J, m = simulate_batch(problem.plant, problem.controller, S.params, gains,
                              jax.tree_util.tree_structure(S.scenario), flags, rows, shared,
                              keys, S.noise_scale, problem.sim,
                              nominal if rs.controller_model == "nominal" else None,
                              reduce=lambda traj: cost_and_metrics(traj, weights))  # fmt: skip
        ok = jnp.isfinite(J) & m.pop("finite")
        J = jnp.where(ok, J, rs.failure_penalty)
        R = risk(J, rs)
        total = total + data.scenario_weights[i] * R
        finite = finite & jnp.isfinite(R)
        out = {k: jnp.nanmean(jnp.where(ok, v, jnp.nan)) for k, v in m.items()}
        out["risk"] = R
        out["failed"] = jnp.sum(~ok).astype(J.dtype)
        out["eta_ess_p95_K"] = jnp.nanpercentile(jnp.where(ok, m["eta_ess_K"], jnp.nan), 95)
        per.append(out)
    return total, {"scenarios": tuple(per), "finite": finite}


def average_objective(problem: Any, gains: Any, weights: Any, key: Any, data: Any
                      ) -> tuple[Any, dict[str, Any]]:  # fmt: skip
    """J = the weighted sum over scenarios of the mean cost over every (parameter set, noise
    key) pair: the V plant parameter sets of ``data.variants`` (``cost.average_over``) times
    ``problem.noise_keys`` keys, the same K keys for every set (common random numbers). As in
    the Monte Carlo batch above, the controller knows only the nominal model
    (``data.params``), and the V x K runs are one ``simulate_batch``. aux as ``objective``'s
    (each scenario's metrics: means over the V x K runs)."""
    V = jax.tree_util.tree_leaves(data.variants)[0].shape[0]
    K = problem.noise_keys
    keys = jnp.tile(jax.random.split(key, K), (V, 1))  # run v * K + k gets key k
    total = 0.0
    per: list[dict[str, Any]] = []
    finite = jnp.asarray(True)
    for i, scenario in enumerate(data.scenarios):
        nominal = scenario_params(data.params, scenario)
        sets = jax.vmap(lambda p, sc=scenario: scenario_params(p, sc))(data.variants)
        sets = jax.tree_util.tree_map(lambda x: jnp.repeat(x, K, axis=0), sets)
        shared, treedef = jax.tree_util.tree_flatten(scenario)
        ones = jnp.ones((V * K,), jnp.asarray(nominal.C_e).dtype)
        J, m = simulate_batch(problem.plant, problem.controller, sets, gains, treedef,
                              (False,) * len(shared), [], shared, keys, ones, problem.sim,
                              nominal, reduce=lambda traj: cost_and_metrics(traj, weights))  # fmt: skip
        total = total + data.scenario_weights[i] * jnp.mean(J)
        finite = finite & jnp.all(m.pop("finite"))
        per.append({k: jnp.mean(v) for k, v in m.items()})
    return total, {"scenarios": tuple(per), "finite": finite}


def robust_to_dict(rs: RobustSpec) -> dict[str, Any]:
    """The risk settings as TOML-ready tables (``risk.toml`` and the run's config)."""
    return {"measure": rs.measure, "alpha": rs.alpha, "k": rs.k, "samples": rs.samples,
            "failure_penalty": rs.failure_penalty, "antithetic": rs.antithetic,
            "uncertainty": spec_to_dict(rs.spec)}  # fmt: skip
