"""A tuning run in memory: config -> (problem, data, runs) -> iterate the jitted step.

The runs are every initial gain set ("starts": the config's ``gains.initial`` and each
``[[gains.starts]]``) crossed with every power weight lambda (one, or ``pareto.lambdas``); they
are tuned together as one vmapped batch, which on a CPU costs little more than one run because a
single closed loop does not fill the machine. Files, checkpoints and the progress bar are the
caller's (``jaxcool.tuning._driver``); this module returns arrays and Python records.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._params import cast
from .._simulate import PAPER_NOISE_SIGMA, simulate
from .._validate import where
from ..controllers import get_controller
from ..plants import get_plant
from ..setup import (
    check_compatible,
    load_params,
    load_scenario,
    scenario_params,
    shorten_with_notice,
    sim_config,
)
from ..uncertainty import check_spec
from ._config import TuneConfig
from ._cost import TERMS, CostWeights
from ._optimize import (
    OptimizerSpec,
    TuneState,
    evaluate,
    init_state,
    make_optimizer,
    make_schedule,
    make_step,
)
from ._problem import Data, Problem


@dataclasses.dataclass(frozen=True)
class Setup:
    """A resolved config: static problem, dynamic data, and the batch of runs."""

    cfg: TuneConfig
    problem: Problem
    data: Data
    weights: CostWeights  # batched over runs: leading axis R
    theta0: Any  # [R, n]
    runs: tuple[dict[str, Any], ...]  # per run: {"start": i, "lambda": lam}
    mode: str  # forward | reverse
    seed_key: Any
    step: Any
    optimizer: Any
    scenario_names: tuple[str, ...]
    notices: tuple[str, ...] = ()  # what the setup changed unasked (a moved settling time)

    def gains(self, theta: Any) -> Any:
        return self.problem.gains(jnp.asarray(theta), self.data.base_gains)

    def gains_dict(self, theta: Any) -> dict[str, float]:
        g = self.gains(theta)
        return {f.name: float(getattr(g, f.name)) for f in dataclasses.fields(g)}


def _dtype() -> Any:
    return jnp.float64 if jax.config.jax_enable_x64 else jnp.float32


def build(cfg: TuneConfig, lambdas: tuple[float, ...] | None = None, params: Any = None,
          scenarios: tuple | None = None, robust: Any = None) -> Setup:  # fmt: skip
    """Resolve ``cfg`` into a ``Setup``. ``lambdas`` overrides the power weight with a sweep;
    ``params``/``scenarios`` override what the config names (tests); ``robust``: a
    ``RobustSpec`` makes J a risk measure over Monte Carlo batches."""
    dtype = _dtype()
    plant = get_plant(cfg.plant)
    controller = get_controller(cfg.controller)
    check_compatible(plant, controller, where(cfg.source, "run.controller"))
    if params is None:
        params = load_params(cfg.params)  # the config reader resolved its path
    params = cast(params, dtype)
    notices = []
    if scenarios is None:
        scenarios = []
        for i, s in enumerate(cfg.scenarios):
            sc, note = shorten_with_notice(load_scenario(s.name), s.duration, s.settle,
                                           where(cfg.source, f"scenario[{i}].duration"))  # fmt: skip
            scenarios.append(sc)
            notices += [note] if note else []
        scenarios = tuple(scenarios)
    sw = np.array([s.weight for s in cfg.scenarios], float)
    sim = sim_config(cfg.sim, cfg.source, noise=cfg.noise, soft_peak_tau=cfg.peak_tau_K,
                     noise_sigma=PAPER_NOISE_SIGMA if cfg.noise_sigma is None else cfg.noise_sigma)  # fmt: skip
    problem = Problem(plant=plant, controller=controller, sim=sim, tune=cfg.tune,
                      noise_keys=cfg.noise_keys, robust=robust)  # fmt: skip
    if robust is not None:
        for sc in scenarios:
            check_spec(robust.spec, scenario_params(params, sc), sc, sim.noise_sigma)
    base = dataclasses.replace(controller.default_gains(), **cfg.initial)
    base = cast(jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), base), dtype)
    data = Data(params=params, scenarios=tuple(scenarios),
                scenario_weights=jnp.asarray(sw / sw.sum(), dtype), base_gains=base)  # fmt: skip
    starts = [dict(cfg.initial)] + [{**cfg.initial, **s} for s in cfg.starts]
    lams = tuple(lambdas) if lambdas else (cfg.cost["power"],)
    runs, thetas = [], []
    for i, st in enumerate(starts):
        th = problem.theta(dataclasses.replace(base, **st))
        for lam in lams:
            runs.append({"start": i, "lambda": float(lam)})
            thetas.append(th)
    theta0 = jnp.stack(thetas).astype(dtype)
    bad = ~np.isfinite(np.asarray(theta0))
    if bad.any():
        r, j = map(int, np.argwhere(bad)[0])
        name = problem.tune[j]
        raise ValueError(f"gain {name} = {float(np.exp(theta0[r, j]))!r} (start {runs[r]['start']}) "
                         "cannot be tuned in log space: give gains.initial."
                         f"{name} a value > 0, or leave it out of gains.tune")  # fmt: skip
    c = cfg.cost
    R = len(runs)

    def full(v: float) -> Any:
        return jnp.full((R,), v, dtype)

    weights = CostWeights(rms=full(c["rms"]), peak=full(c["peak"]),
                          power=jnp.asarray([r["lambda"] for r in runs], dtype),
                          saturation=full(c["saturation"]), guard=full(c["guard"]),
                          e_ref=full(c["e_ref_K"]), P_ref=full(c["P_ref_W"]))  # fmt: skip
    opt, step = _optimizer_and_step(problem, OptimizerSpec.of(cfg), problem.mode(cfg.gradient))
    mode = problem.mode(cfg.gradient)
    return Setup(cfg=cfg, problem=problem, data=data, weights=weights, theta0=theta0,
                 runs=tuple(runs), mode=mode, seed_key=jax.random.PRNGKey(cfg.seed),
                 step=step, optimizer=opt,
                 scenario_names=tuple(s.name for s in cfg.scenarios),
                 notices=tuple(notices))  # fmt: skip


@functools.lru_cache(maxsize=16)
def _optimizer_and_step(problem: Problem, spec: OptimizerSpec, mode: str) -> tuple[Any, Any]:
    """One optimiser and jitted step per (problem, optimiser settings, mode): building the same
    config twice in a process (a resume, the Pareto runs, tests) reuses the compiled step."""
    opt = make_optimizer(spec)
    return opt, make_step(problem, opt, mode)


def initial_state(setup: Setup) -> TuneState:
    return init_state(setup.optimizer, setup.theta0)


def new_record(setup: Setup) -> dict[str, Any]:
    """Host-side record of a run: history rows and each run's best evaluated point."""
    R = len(setup.runs)
    return {"history": [], "best_J": [float("inf")] * R,
            "best_theta": [list(map(float, np.asarray(setup.theta0[r]))) for r in range(R)],
            "best_iteration": [-1] * R, "rejected": [0] * R}  # fmt: skip


def history_rows(setup: Setup, info: dict[str, Any], iteration: int, lr: float,
                 wall_s: float) -> list[dict[str, Any]]:  # fmt: skip
    """One CSV row per run for one step's ``info`` (the gains evaluated, not the update)."""
    rows = []
    info = jax.tree_util.tree_map(np.asarray, info)
    for r, run in enumerate(setup.runs):
        row: dict[str, Any] = {"iteration": iteration, "run": r, "start": run["start"],
                               "lambda": run["lambda"], "J": float(info["J"][r])}  # fmt: skip
        per = info["aux"]["scenarios"]
        for t in TERMS:
            row[t] = float(np.sum([per[i][t][r] * float(setup.data.scenario_weights[i])
                                   for i in range(len(per))]))  # fmt: skip
        row["eta_ess_K"] = float(per[0]["eta_ess_K"][r])
        row["p_sys_W"] = float(per[0]["p_sys_W"][r])
        row["grad_norm"] = float(info["grad_norm"][r])
        row["accepted"] = bool(info["ok"][r])
        row["lr"] = lr
        row["wall_s"] = wall_s
        for j, name in enumerate(setup.problem.tune):
            row[name] = float(np.exp(info["theta"][r, j]))
        rows.append(row)
    return rows


def update_record(record: dict[str, Any], info: dict[str, Any], rows: list[dict[str, Any]]) -> list[str]:
    """Add a step's rows; returns messages for rejected steps."""
    msgs = []
    record["history"].extend(rows)
    for r, row in enumerate(rows):
        if row["accepted"] and row["J"] < record["best_J"][r]:
            record["best_J"][r] = row["J"]
            record["best_theta"][r] = list(map(float, np.asarray(info["theta"][r])))
            record["best_iteration"][r] = row["iteration"]
        if not row["accepted"]:
            record["rejected"][r] += 1
            msgs.append(f"iteration {row['iteration']}, run {r}: cost, gradient or trajectory not "
                        "finite at these gains; step rejected, back to the previous gains with "
                        "half the step")  # fmt: skip
    return msgs


def iterate(setup: Setup, state: TuneState, record: dict[str, Any], until: int,
            on_step: Callable[[TuneState, list[dict[str, Any]], list[str]], bool] | None = None,
            clock: Callable[[], float] | None = None) -> TuneState:  # fmt: skip
    """Step until ``state.iteration == until``. ``on_step(state, rows, messages)`` runs after
    each step (progress, checkpoints); it returns True to stop early."""
    clock = clock or time.perf_counter
    sched = make_schedule_fn(setup)
    while int(state.iteration) < until:
        it = int(state.iteration)
        t0 = clock()
        state, info = setup.step(state, setup.weights, setup.seed_key, setup.data)
        jax.block_until_ready(state)
        rows = history_rows(setup, info, it, sched(it), clock() - t0)
        msgs = update_record(record, info, rows)
        if it == 0 and not all(r["accepted"] for r in rows):
            bad = [r for r, row in enumerate(rows) if not row["accepted"]]
            raise ValueError(f"run(s) {bad}: the initial gains give a non-finite cost, gradient or "
                             f"trajectory ({[setup.runs[b] for b in bad]}); change gains.initial "
                             "or gains.starts")  # fmt: skip
        if on_step is not None and on_step(state, rows, msgs):
            break
    return state


def make_schedule_fn(setup: Setup) -> Callable[[int], float]:
    s = make_schedule(OptimizerSpec.of(setup.cfg))
    return lambda i: float(s(i))


def final_evaluation(setup: Setup, thetas: Any, key: Any) -> tuple[np.ndarray, dict[str, Any]]:
    """J and per-scenario metrics of log-gains [R, n] with a fixed key (noise as configured)."""
    J, aux = evaluate(setup.problem, jnp.asarray(thetas), setup.weights, key, setup.data)
    return np.asarray(J), jax.tree_util.tree_map(np.asarray, aux)


def scenario_metrics(setup: Setup, aux: dict[str, Any], r: int) -> dict[str, dict[str, float]]:
    """Run ``r``'s metrics per scenario name, from a batched ``aux``."""
    return {name: {k: float(v[r]) for k, v in m.items()}
            for name, m in zip(setup.scenario_names, aux["scenarios"], strict=True)}  # fmt: skip


def trajectories(setup: Setup, theta: Any, key: Any) -> list[Any]:
    """One trajectory per tuning scenario at log-gains ``theta`` (noise as configured)."""
    g = setup.gains(theta)
    return [simulate(setup.problem.plant, setup.problem.controller,
                     scenario_params(setup.data.params, sc), g, sc, key, setup.problem.sim)
            for sc in setup.data.scenarios]  # fmt: skip
