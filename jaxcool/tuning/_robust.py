"""Robust tuning: J is a risk measure of the cost over a fresh Monte Carlo batch each step.

Each step draws ``samples`` plants and scenarios from the uncertainty spec
(``jaxcool.uncertainty.sample``, keys from the step's key, so a resumed run draws the same
batches), simulates them as one vmapped batch with independent sensor noise, and reduces the
per-sample costs J_i with the configured measure:

- ``mean``: E[J];
- ``mean_std``: E[J] + k * std[J];
- ``cvar``: CVaR at level alpha, the mean of the worst ceil((1 - alpha) * samples) costs.

A sample whose run stopped being finite costs ``failure_penalty`` (a constant, so it adds no
gradient): excluding it instead would reward gains that make plants unstable. As in
``jaxcool.sweep``, the controller knows only the nominal model (``controller_model =
"nominal"``, the default; ``"plant"`` lets it know each sampled plant). Configured with
``jaxcool tune --config CFG --robust RISK.toml`` (see ``tuning/robust-paper-test2.toml``).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

MEASURES = ("mean", "mean_std", "cvar")


@dataclasses.dataclass(frozen=True)
class RobustSpec:
    measure: str = "cvar"
    alpha: float = 0.9
    k: float = 1.0
    samples: int = 16
    failure_penalty: float = 10.0
    controller_model: str = "nominal"  # uncertainty.CONTROLLER_MODELS
    spec: Any = None  # jaxcool.uncertainty.UncertaintySpec (hashable)
    source: str = ""


def load_robust(path: str | Path) -> RobustSpec:
    """Read ``[risk]`` (measure, alpha, k, samples, failure_penalty, controller_model,
    uncertainty) from TOML."""
    from ..io.files import read_toml
    from ..uncertainty import CONTROLLER_MODELS, load_spec
    from ._config import ConfigError

    data = read_toml(path)
    if set(data) - {"risk"}:
        raise ConfigError(f"{path}: unknown section(s) {', '.join(sorted(set(data) - {'risk'}))}; "
                          "valid: risk")  # fmt: skip
    r = data.get("risk", {})
    allowed = {"measure", "alpha", "k", "samples", "failure_penalty", "controller_model",
               "uncertainty"}  # fmt: skip
    if set(r) - allowed:
        raise ConfigError(f"{path}: risk: unknown field(s) {', '.join(sorted(set(r) - allowed))}; "
                          f"valid: {', '.join(sorted(allowed))}")  # fmt: skip
    measure = r.get("measure", "cvar")
    if measure not in MEASURES:
        raise ConfigError(f"{path}: risk.measure = {measure!r}; valid: {', '.join(MEASURES)}")
    model = r.get("controller_model", "nominal")
    if model not in CONTROLLER_MODELS:
        raise ConfigError(f"{path}: risk.controller_model = {model!r}; "
                          f"valid: {', '.join(CONTROLLER_MODELS)}")  # fmt: skip

    def num(name: str, default: float, lo: float, hi: float, integer: bool = False) -> Any:
        v = r.get(name, default)
        bad = isinstance(v, bool) or not isinstance(v, int if integer else (int, float))
        if bad or not math.isfinite(v) or not lo <= v <= hi:
            raise ConfigError(f"{path}: risk.{name} = {v!r} must be "
                              f"{'an integer' if integer else 'a number'} in [{lo}, {hi}]")  # fmt: skip
        return v

    unc = r.get("uncertainty", "default")
    if unc != "default" and not Path(unc).is_absolute():
        unc = str(Path(path).parent / unc)
    return RobustSpec(measure=measure, alpha=float(num("alpha", 0.9, 0.0, 0.999)),
                      k=float(num("k", 1.0, 0.0, 10.0)),
                      samples=num("samples", 16, 2, 4096, integer=True),
                      failure_penalty=float(num("failure_penalty", 10.0, 0.0, 1e6)),
                      controller_model=model,
                      spec=load_spec(unc), source=str(path))  # fmt: skip


def risk(J: Any, rs: RobustSpec) -> Any:
    """The configured risk measure of per-sample costs ``J`` [B]."""
    if rs.measure == "mean":
        return jnp.mean(J)
    if rs.measure == "mean_std":
        return jnp.mean(J) + rs.k * jnp.std(J)
    n_tail = max(1, math.ceil((1.0 - rs.alpha) * J.shape[0]))
    return jnp.mean(jax.lax.top_k(J, n_tail)[0])


def _batch_costs(problem: Any, gains: Any, weights: Any, S: Any, keys: Any, model: Any,
                 flags: tuple[bool, ...]) -> tuple[Any, dict[str, Any]]:  # fmt: skip
    """Per-sample (J, metrics) of a ``Samples`` batch. Only the scenario leaves that vary
    (``flags``) are batched, so a shared sinusoid is evaluated once per time for the batch."""
    from .._simulate import simulate
    from ..uncertainty import merge_scenario, split_scenarios
    from ._cost import cost_and_metrics

    rows, shared = split_scenarios(S.scenario, flags)
    treedef = jax.tree_util.tree_structure(S.scenario)

    def one(p: Any, r: list, k: Any, ns: Any) -> tuple[Any, dict[str, Any]]:
        sc = merge_scenario(treedef, flags, r, shared)
        traj = simulate(problem.plant, problem.controller, p, gains, sc, k, problem.sim, ns, model)
        return cost_and_metrics(traj, weights)

    return jax.vmap(one)(S.params, rows, keys, S.noise_scale)


def robust_objective(problem: Any, gains: Any, weights: Any, key: Any, data: Any
                     ) -> tuple[Any, dict[str, Any]]:  # fmt: skip
    from ..uncertainty import sample, varying_scenario_leaves
    from ._problem import scenario_params

    rs: RobustSpec = problem.robust
    B = rs.samples
    total = 0.0
    aux: dict[str, Any] = {}
    finite = jnp.asarray(True)
    for i, scenario in enumerate(data.scenarios):
        nominal = scenario_params(data.params, scenario)
        S = sample(rs.spec, nominal, scenario, jax.random.fold_in(key, 1 + i), jnp.arange(B),
                   problem.sim.noise_sigma)  # fmt: skip
        keys = jax.random.split(jax.random.fold_in(key, 1000 + i), B)

        model = nominal if rs.controller_model == "nominal" else None
        J, m = _batch_costs(problem, gains, weights, S, keys, model,
                            varying_scenario_leaves(rs.spec, scenario))  # fmt: skip
        ok = jnp.isfinite(J) & m.pop("finite")
        J = jnp.where(ok, J, rs.failure_penalty)
        R = risk(J, rs)
        total = total + data.scenario_weights[i] * R
        finite = finite & jnp.isfinite(R)
        for k, v in m.items():
            aux[f"s{i}/{k}"] = jnp.nanmean(jnp.where(ok, v, jnp.nan))
        aux[f"s{i}/risk"] = R
        aux[f"s{i}/failed"] = jnp.sum(~ok).astype(J.dtype)
        aux[f"s{i}/eta_ess_p95_K"] = jnp.nanpercentile(jnp.where(ok, m["eta_ess_K"], jnp.nan), 95)
    aux["finite"] = finite
    return total, aux


def run_robust(cfg: Any, risk_path: str, out: Path, resume: bool = False,
               progress: bool = True) -> dict[str, Any]:  # fmt: skip
    """``jaxcool tune --robust``: the tuning run of ``cfg`` with J = risk over samples."""
    from ..io.files import dumps_toml, to_python
    from ..io.tuning_files import run_tune

    rs = load_robust(risk_path)
    out.mkdir(parents=True, exist_ok=True)
    from ..uncertainty import spec_to_dict

    (out / "risk.toml").write_text(dumps_toml(to_python({
        "risk": {"measure": rs.measure, "alpha": rs.alpha, "k": rs.k, "samples": rs.samples,
                 "failure_penalty": rs.failure_penalty},
        "uncertainty": spec_to_dict(rs.spec)})))  # fmt: skip
    return run_tune(cfg, out, resume=resume, progress=progress, robust=rs)
