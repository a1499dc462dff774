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
import itertools
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._motor import reachable_speed
from .._params import cast, with_overrides
from .._pytree import stack
from .._simulate import PAPER_NOISE_SIGMA, simulate
from .._validate import ConfigError, where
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
from ._cost import POWER_METRICS, TERMS, CostWeights
from ._optimize import (
    LINE_SEARCH,
    OptimizerSpec,
    TuneState,
    evaluate,
    init_state,
    lr_scale,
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
    references: Any = None  # {"e_ref_K": .., "P_ref_W": ..}: the cost's scales as used

    def gains(self, theta: Any) -> Any:
        return self.problem.gains(jnp.asarray(theta), self.data.base_gains, self.data.bounds)

    def theta(self, gains: Any) -> Any:
        """The coordinates of the tuned gains of ``gains`` (a gain pytree or a dict)."""
        if isinstance(gains, dict):
            gains = dataclasses.replace(self.data.base_gains, **gains)
        return self.problem.theta(gains, self.data.bounds)

    def values(self, theta: Any) -> dict[str, float]:
        """The tuned values at coordinates ``theta`` (host floats)."""
        v = self.problem.values(jnp.asarray(theta), self.data.bounds)
        return {k: float(x) for k, x in v.items()}

    def gains_dict(self, theta: Any) -> dict[str, float]:
        g = self.gains(theta)
        return {f.name: float(getattr(g, f.name)) for f in dataclasses.fields(g)}


def _dtype() -> Any:
    return jnp.float64 if jax.config.jax_enable_x64 else jnp.float32


def _span(profile: Any) -> tuple[float, float]:
    """(min, max) a scenario ``Profile`` can take: its knots -+ its sinusoid's amplitude."""
    v, a = np.asarray(profile.values, float), abs(float(np.asarray(profile.amplitude)))
    return float(v.min()) - a, float(v.max()) + a


def bounds(cfg: TuneConfig, controller: Any, params: Any, scenarios: tuple) -> dict[str, Any]:
    """(lo, hi) of every tuned parameter mapped by a scaled sigmoid: the config's
    ``gains.bounds``, and for a tuned set-point without them its physical range
    (docs/tuning.md, "Set-points"):

    - ``omega_po`` [rad/s]: from peak Q_in / (M1 * engine_dT_max_K), the slowest pump that
      carries the scenarios' peak heat with T_e - T_r <= engine_dT_max_K, to the pump's
      hardware limit (``clip_pump_target``'s top: its rating or what its supply can drive);
      bounds in the config must lie inside this range.
    - ``T_vro`` [K]: from max T_ed - engine_dT_max_K to min T_ed - delta1 (the radiator
      set-point below every engine set-point by the guard floor of T_e - T_r, and no further
      below the highest than the engine's T_e - T_r limit).
    """
    setpoints = getattr(controller, "setpoints", ())
    dT = cfg.engine_dT_max_K
    out = dict(cfg.bounds)  # the config refuses bounds of an untuned gain
    q_peak = max(_span(sc.Q_in)[1] for sc in scenarios)
    ted_lo = min(_span(sc.T_ed)[0] for sc in scenarios)
    ted_hi = max(_span(sc.T_ed)[1] for sc in scenarios)
    phys = {
        "omega_po": (q_peak / (float(params.M1) * dT),
                     float(reachable_speed(params.omega_p_max, params.pump))),
        "T_vro": (ted_hi - dT, ted_lo - float(getattr(controller, "delta1", 0.0))),
    }  # fmt: skip
    why = {
        "omega_po": f"peak Q_in {q_peak:g} W / (M1 {float(params.M1):.4g} W/(K*rad/s) * "
                    f"gains.engine_dT_max_K {dT:g} K) to the pump's hardware limit",
        "T_vro": f"max T_ed {ted_hi:g} K - gains.engine_dT_max_K {dT:g} K to min T_ed "
                 f"{ted_lo:g} K - delta1",
    }  # fmt: skip
    for name in (t for t in cfg.tune if t in setpoints):
        lo_p, hi_p = phys[name]
        lo, hi = out.get(name, (lo_p, hi_p))
        if not (lo_p - 1e-9 <= lo < hi <= hi_p + 1e-9):
            given = f" = [{lo:g}, {hi:g}]" if name in out else f": the default [{lo:g}, {hi:g}]"
            raise ConfigError(f"{where(cfg.source, f'gains.bounds.{name}')}{given} is not a range "
                              f"inside the physical one [{lo_p:.4g}, {hi_p:.4g}] ({why[name]}); "
                              "give bounds inside it, or relax gains.engine_dT_max_K")  # fmt: skip
        out[name] = (lo, hi)
    return out


def resolve_setpoints(gains: Any, controller: Any, params: Any, scenarios: tuple,
                      tune: tuple[str, ...]) -> Any:  # fmt: skip
    """``gains`` with a tuned ``omega_po`` of 0 ("the plant's") set to the first scenario's
    (``scenario_params``): the value a tuned set-point starts from."""
    if "omega_po" in tune and "omega_po" in getattr(controller, "setpoints", ()) \
            and float(gains.omega_po) == 0.0:  # fmt: skip
        po = scenario_params(params, scenarios[0]).omega_po
        return dataclasses.replace(gains, omega_po=jnp.asarray(po, jnp.asarray(gains.K_e).dtype))
    return gains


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
    scenarios = tuple(scenarios)
    bnds = bounds(cfg, controller, params, scenarios)
    problem = Problem(plant=plant, controller=controller, sim=sim, tune=cfg.tune,
                      noise_keys=cfg.noise_keys, resample=cfg.noise_resample, robust=robust, bounded=tuple(bnds))  # fmt: skip
    if robust is not None:
        for sc in scenarios:
            check_spec(robust.spec, scenario_params(params, sc), sc, sim.noise_sigma)
    base = dataclasses.replace(controller.default_gains(), **cfg.initial)
    base = cast(jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), base), dtype)
    if cfg.average_over and robust is not None:
        cfg, note = _drop_average_over(cfg, robust)
        notices.append(note)
    data = Data(params=params, scenarios=scenarios,
                scenario_weights=jnp.asarray(sw / sw.sum(), dtype), base_gains=base,
                bounds={k: (jnp.asarray(lo, dtype), jnp.asarray(hi, dtype))
                        for k, (lo, hi) in bnds.items()},
                variants=parameter_sets(cfg, params, dtype))  # fmt: skip
    starts = [dict(cfg.initial)] + [{**cfg.initial, **s} for s in cfg.starts]
    lams = tuple(lambdas) if lambdas else (cfg.cost["power"],)
    runs, thetas = [], []
    for i, st in enumerate(starts):
        g = resolve_setpoints(dataclasses.replace(base, **st), controller, params, scenarios,
                              cfg.tune)  # fmt: skip
        for name, (lo, hi) in bnds.items():
            if not lo < float(getattr(g, name)) < hi:
                tab = "gains.initial" if i == 0 else f"gains.starts[{i - 1}]"
                raise ConfigError(f"{where(cfg.source, f'{tab}.{name}')} = "
                                  f"{float(getattr(g, name)):g}: outside the bounds "
                                  f"({lo:.6g}, {hi:.6g}) of gains.bounds.{name} (the start must "
                                  "lie strictly inside: the sigmoid never reaches them)")  # fmt: skip
        th = problem.theta(g, data.bounds)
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

    def weights_with(e_ref: float, P_ref: float) -> CostWeights:
        return CostWeights(rms=full(c["rms"]), peak=full(c["peak"]),
                           power=jnp.asarray([r["lambda"] for r in runs], dtype),
                           saturation=full(c["saturation"]), guard=full(c["guard"]),
                           e_ref=full(e_ref), P_ref=full(P_ref), valve=full(c["valve"]),
                           excess=full(c["excess"]),
                           rate_ref=full(c["valve_rate_ref_per_s"]),
                           power_metric=c["power_metric"])  # fmt: skip

    refs = {"e_ref_K": c["e_ref_K"], "P_ref_W": c["P_ref_W"]}
    if "initial" in refs.values():
        refs = initial_references(cfg, problem, data, theta0, weights_with(1.0, 1.0), refs)
    weights = weights_with(refs["e_ref_K"], refs["P_ref_W"])
    opt, step = _optimizer_and_step(problem, OptimizerSpec.of(cfg), problem.mode(cfg.gradient))
    step = functools.partial(step, lr_scale=jnp.asarray(lr_scale(cfg), dtype))
    mode = problem.mode(cfg.gradient)
    return Setup(cfg=cfg, problem=problem, data=data, weights=weights, theta0=theta0,
                 runs=tuple(runs), mode=mode, seed_key=jax.random.PRNGKey(cfg.seed),
                 step=step, optimizer=opt,
                 scenario_names=tuple(s.name for s in cfg.scenarios),
                 notices=tuple(notices), references=refs)  # fmt: skip


def _drop_average_over(cfg: TuneConfig, robust: Any) -> tuple[TuneConfig, str]:
    """With --robust, ``cost.average_over`` goes: the Monte Carlo batch already samples the
    plant, and a grid on top would multiply every step's simulations by the grid's size. Only
    if the spec samples each averaged parameter, so that dropping the grid loses no variation
    (else the config is refused, naming what the spec lacks)."""
    sampled = {e.name for e in robust.spec.entries}
    missing = [k for k in cfg.average_over if k not in sampled]
    name = where(cfg.source, "cost.average_over")
    if missing:
        raise ConfigError(f"{name}: not with --robust unless the uncertainty spec samples "
                          f"{', '.join(missing)} too (its Monte Carlo batch replaces the grid: "
                          "put them in the spec, or take them out of average_over)")  # fmt: skip
    note = (f"{name} ({', '.join(cfg.average_over)}) is not used with --robust: the "
            "uncertainty spec samples these parameters in every step's batch")
    return dataclasses.replace(cfg, average_over={}), note


def parameter_sets(cfg: TuneConfig, params: Any, dtype: Any) -> Any:
    """The plant parameter sets of ``cost.average_over`` stacked along a leading axis (None
    without it): ``params`` with every combination of the listed values, the first path
    varying slowest. A path or value the plant refuses is a ``ConfigError`` naming it."""
    if not cfg.average_over:
        return None
    paths = list(cfg.average_over)
    sets = []
    for combo in itertools.product(*cfg.average_over.values()):
        try:
            sets.append(cast(with_overrides(params, dict(zip(paths, combo, strict=True))), dtype))
        except ValueError as e:
            raise ConfigError(f"{where(cfg.source, 'cost.average_over')}: {e}") from None
    return stack(sets)


def evaluation_key(cfg: TuneConfig) -> Any:
    """The fixed noise key of every evaluation outside the steps: the references, the final
    pick and the summary."""
    return jax.random.PRNGKey(cfg.seed + 10_000)


def initial_references(cfg: TuneConfig, problem: Problem, data: Data, theta0: Any,
                       unit: CostWeights, refs: dict[str, Any]) -> dict[str, float]:  # fmt: skip
    """``refs`` with each "initial" scale replaced by the first start's (``gains.initial``)
    value on the tuning scenarios (their weighted mean, on ``evaluation_key``): e_ref_K its
    settled RMS error, P_ref_W its power metric. Then J = w_rms + lambda at that start (with
    the other weights 0), and lambda is the price of a fraction of the start's power in
    fractions of its error."""
    _, aux = evaluate(problem, jnp.asarray(theta0), unit, evaluation_key(cfg), data)
    sw = np.asarray(data.scenario_weights)

    def mean(key: str) -> float:
        return float(sum(sw[i] * float(np.asarray(m[key])[0])
                         for i, m in enumerate(aux["scenarios"])))  # fmt: skip

    keys = {"e_ref_K": "rms_error_settled_K", "P_ref_W": POWER_METRICS[unit.power_metric]}
    out = dict(refs)
    for name, v in refs.items():
        if v == "initial":
            out[name] = mean(keys[name])
            if not (np.isfinite(out[name]) and out[name] > 0):
                raise ConfigError(f"{where(cfg.source, f'cost.{name}')} = \"initial\": the "
                                  f"start's {keys[name]} is {out[name]!r}, not a usable scale "
                                  "(> 0); give a number")  # fmt: skip
    return out


@functools.lru_cache(maxsize=16)
def _optimizer_and_step(problem: Problem, spec: OptimizerSpec, mode: str) -> tuple[Any, Any]:
    """One optimiser and jitted step per (problem, optimiser settings, mode): building the same
    config twice in a process (a resume, the Pareto runs, tests) reuses the compiled step."""
    opt = make_optimizer(spec)
    return opt, make_step(problem, opt, mode, line_search=spec.name in LINE_SEARCH)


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
        # a line search whose proposal raised the cost: the run did not move (guarded_line_search)
        row["uphill"] = bool(info["uphill"][r]) if "uphill" in info else False
        # a line search's step length, else the schedule's learning rate
        row["lr"] = float(info["lr"][r]) if "lr" in info else lr
        if "trials" in info:  # a line search's cost-and-gradient evaluations, refused or not
            row["trials"] = int(info["trials"][r])
        row["wall_s"] = wall_s
        row.update(setup.values(info["theta"][r]))
        rows.append(row)
    return rows


def rejection_reason(info: dict[str, Any], r: int) -> str:
    """Why run ``r``'s evaluation in a step's ``info`` was rejected, in words: its cost or
    gradient not finite, or its trajectory not sound (a finite run the trust check did not
    trust is rejected too, and must not read as a NaN)."""
    why = []
    if not np.isfinite(np.asarray(info["J"][r])):
        why.append("cost not finite")
    if not np.all(np.isfinite(np.asarray(info["grad"][r]))):
        why.append("gradient not finite")
    if not bool(np.asarray(info["aux"]["finite"][r])):
        why.append("trajectory not sound (not finite, out of its physical bounds, or untrusted "
                   "by the trust check, docs/solvers.md §4; with power_metric = p_motoring "
                   "also its motoring powers unresolved)")  # fmt: skip
    return "; ".join(why)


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
            msgs.append(f"iteration {row['iteration']}, run {r}: {rejection_reason(info, r)} "
                        "at these gains; step rejected, back to the previous gains with half "
                        "the step")  # fmt: skip
        elif row["uphill"]:
            msgs.append(f"iteration {row['iteration']}, run {r}: the line search found no step "
                        "that lowers the cost; the run stays at these gains and restarts its "
                        "L-BFGS memory")  # fmt: skip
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
            why = "; ".join(f"run {b} {setup.runs[b]}: {rejection_reason(info, b)}" for b in bad)
            raise ValueError(f"the initial gains cannot be tuned from ({why}); change "
                             "gains.initial or gains.starts, or the [sim] settings")  # fmt: skip
        if on_step is not None and on_step(state, rows, msgs):
            break
    return state


def make_schedule_fn(setup: Setup) -> Callable[[int], float]:
    """The learning rate of step ``i`` as the history records it (NaN: the line search's)."""
    s, f = make_schedule(OptimizerSpec.of(setup.cfg)), lr_scale(setup.cfg)
    return (lambda i: float("nan")) if s is None else (lambda i: f * float(s(i)))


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
