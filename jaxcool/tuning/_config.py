"""Tuning configuration: a TOML file, validated on load with the field's path in every error.

A config (see ``tuning/*.toml``)::

    [run]            plant, controller, params, seed, iterations, checkpoint_every, gradient
    [[scenario]]     name (or a .toml path), weight, optional duration / settle overrides
    [cost]           rms, peak, peak_tau_K, power (lambda), power_metric, P_ref_W, e_ref_K
                     (a number, or "initial": the start's value), valve,
                     valve_rate_ref_per_s, excess, saturation, guard, average_over
                     ({"dotted.parameter" = [values]}: J is the mean over every combination)
    [noise]          enabled, keys (noise realisations averaged per step), sigma, resample
                     (false: the same keys at every step, a fixed sample of the noise)
    [gains]          tune (names), initial (overrides of the controller's defaults),
                     starts (extra initial points: [[gains.starts]] tables of gain values),
                     bounds (name = [lo, hi]: a scaled-sigmoid parametrisation),
                     engine_dT_max_K (the T_e - T_r limit behind omega_po's lower bound)
    [optimizer]      name (any optax optimiser, or "lbfgs": L-BFGS with a zoom line search),
                     learning_rate, schedule, clip_norm, options (keyword arguments of the
                     optax optimiser; for lbfgs, those of ``LBFGS_OPTIONS``)
    [sim]            substeps (0: the plant's default), save_every, control_dt, and any
                     other ``SimConfig`` field but the noise and peak settings above
    [pareto]         lambdas (for ``jaxcool pareto``)

Every field has a default except ``run.controller`` and at least one ``[[scenario]]``; unknown
fields are errors (a typo must not silently fall back to a default).
"""

from __future__ import annotations

import dataclasses
import inspect
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import optax

from .._params import flatten_dict
from .._scenario import SCENARIOS
from .._simulate import SimConfig
from .._validate import ConfigError, Table, check_keys, check_number, where
from ..controllers import CONTROLLERS
from ..io.files import read_toml
from ..plants import PLANTS
from ._cost import POWER_METRICS

GRADIENT_MODES = ("auto", "forward", "reverse")
#: Optimisers whose update runs a line search on the cost (``optimizer.name``).
LINE_SEARCH = ("lbfgs",)
#: ``optimizer.options`` of L-BFGS and their defaults: the memory, and the zoom line search's
#: most steps and largest step length (0: no cap).
LBFGS_OPTIONS = {"memory_size": 10, "max_linesearch_steps": 16, "max_learning_rate": 0.0,
                 "scale_init_precond": True}  # fmt: skip
SCHEDULES = ("constant", "cosine", "exponential", "warmup_cosine")


@dataclasses.dataclass(frozen=True)
class ScenarioSpec:
    name: str  # a built-in scenario name or a path to a scenario TOML
    weight: float = 1.0
    duration: float | None = None  # [s], overrides the scenario's
    settle: float | None = None  # [s], overrides the scenario's


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """A validated tuning config (all values plain Python; see the module docstring)."""

    controller: str
    scenarios: tuple[ScenarioSpec, ...]
    plant: str = "hydraulic"
    params: str = "bench"  # a bundled set, or a parameter TOML path (resolved: see source)
    seed: int = 0
    iterations: int = 40
    checkpoint_every: int = 5
    gradient: str = "auto"
    cost: dict[str, Any] = dataclasses.field(default_factory=dict)
    # dotted plant-parameter path -> its values; J averages over their Cartesian product
    average_over: dict[str, tuple[float, ...]] = dataclasses.field(default_factory=dict)
    peak_tau_K: float = 0.05
    noise: bool = True
    noise_keys: int = 1
    noise_resample: bool = True  # False: every step uses the seed's keys (a fixed sample)
    noise_sigma: float | None = None
    tune: tuple[str, ...] = ()
    initial: dict[str, float] = dataclasses.field(default_factory=dict)
    starts: tuple[dict[str, float], ...] = ()
    bounds: dict[str, tuple[float, float]] = dataclasses.field(default_factory=dict)
    engine_dT_max_K: float = 8.0
    optimizer: str = "adam"
    learning_rate: float | None = 0.1  # None: the line search picks the step (lbfgs)
    schedule: str = "constant"
    clip_norm: float | None = 1.0
    optimizer_options: dict[str, Any] = dataclasses.field(default_factory=dict)
    sim: dict[str, Any] = dataclasses.field(default_factory=lambda: dict(SIM_DEFAULTS))
    lambdas: tuple[float, ...] = ()
    source: str = ""  # the file it came from

    def to_dict(self) -> dict[str, Any]:
        """The resolved config as TOML-ready tables (what ``config.toml`` records)."""
        out: dict[str, Any] = {
            "run": {"plant": self.plant, "controller": self.controller, "params": self.params,
                    "seed": self.seed, "iterations": self.iterations,
                    "checkpoint_every": self.checkpoint_every, "gradient": self.gradient},
            "cost": {**self.cost, "peak_tau_K": self.peak_tau_K,
                     **({"average_over": {k: list(v) for k, v in self.average_over.items()}}
                        if self.average_over else {})},
            "noise": {"enabled": self.noise, "keys": self.noise_keys,
                      "resample": self.noise_resample},
            "gains": {"tune": list(self.tune), "initial": dict(self.initial),
                      "bounds": {k: list(v) for k, v in self.bounds.items()},
                      "engine_dT_max_K": self.engine_dT_max_K},
            "optimizer": {"name": self.optimizer,
                          **({} if self.learning_rate is None
                             else {"learning_rate": self.learning_rate}),
                          "schedule": self.schedule,
                          "clip_norm": 0.0 if self.clip_norm is None else self.clip_norm,
                          "options": dict(self.optimizer_options)},
            "sim": dict(self.sim),
        }  # fmt: skip
        if self.noise_sigma is not None:
            out["noise"]["sigma"] = self.noise_sigma
        out["scenario"] = []
        for s in self.scenarios:
            tab = {"name": s.name, "weight": s.weight}
            if s.duration is not None:
                tab["duration"] = s.duration
            if s.settle is not None:
                tab["settle"] = s.settle
            out["scenario"].append(tab)
        if self.starts:
            out["gains"]["starts"] = [dict(st) for st in self.starts]
        if self.lambdas:
            out["pareto"] = {"lambdas": list(self.lambdas)}
        return out


#: The [cost] table's numbers and their defaults (docs/tuning.md, "The cost").
COST_DEFAULTS = {"rms": 1.0, "peak": 0.0, "power": 0.5, "valve": 0.0, "excess": 0.0,
                 "saturation": 0.0, "guard": 0.0, "e_ref_K": 1.0, "P_ref_W": 200.0,
                 "valve_rate_ref_per_s": 1.0}  # fmt: skip
#: The weights of the smooth terms: at least one must be > 0.
SMOOTH_WEIGHTS = ("rms", "peak", "power", "valve", "excess")
#: Reference scales that may be "initial": the start's own value (``_run.references``).
INITIAL_REFS = ("e_ref_K", "P_ref_W")
#: The [sim] table's defaults (written to config.toml in this order).
SIM_DEFAULTS = {"save_every": 20, "control_dt": 5.0e-3, "substeps": 0}
#: SimConfig fields that other tables set ([noise], cost.peak_tau_K).
_SIM_ELSEWHERE = ("noise", "noise_sigma", "soft_peak_tau")
_ALLOWED = {
    "run": ("plant", "controller", "params", "seed", "iterations", "checkpoint_every", "gradient"),
    "cost": (*COST_DEFAULTS, "peak_tau_K", "power_metric", "average_over"),
    "noise": ("enabled", "keys", "sigma", "resample"),
    "gains": ("tune", "initial", "starts", "bounds", "engine_dT_max_K"),
    "optimizer": ("name", "learning_rate", "schedule", "clip_norm", "options"),
    "pareto": ("lambdas",),
    "scenario": ("name", "weight", "duration", "settle"),
}


#: Most parameter sets ``cost.average_over`` may make (each costs a simulation per evaluation).
MAX_PARAMETER_SETS = 64
#: Parameters ``cost.average_over`` refuses, and why: the plant never reads them, and the
#: controller keeps the nominal model, so every set would cost the same.
CONTROLLER_ONLY = {"omega_po": "the controller's minimum pump speed (the floor of its pump "
                               "target), which the plant never reads"}  # fmt: skip


def _average_over(cost: Table) -> dict[str, tuple[float, ...]]:
    """``cost.average_over``: a table of plant-parameter paths (``"sensor.tau_T" = [..]`` or
    nested tables) to non-empty lists of numbers; their product at most
    ``MAX_PARAMETER_SETS`` sets. The paths and values are checked against the plant
    parameters by ``_run.parameter_sets``."""
    tab = cost.table("average_over")
    flat = flatten_dict(tab.data)
    path = where(cost.source, f"{tab.path}")
    out = {}
    n = 1
    for k, v in flat.items():
        if k in CONTROLLER_ONLY:
            raise ConfigError(f"{path}.{k}: {CONTROLLER_ONLY[k]}; the controller keeps the "
                              "nominal model (run.params), so averaging over it changes "
                              "nothing. Set it in run.params, or tune it (gains.tune) where "
                              "the controller has it as a gain")  # fmt: skip
        if not isinstance(v, list) or not v:
            raise ConfigError(f"{path}.{k} = {v!r}: must be a non-empty list of numbers (the "
                              "values of that plant parameter to average the cost over)")  # fmt: skip
        vals = []
        for i, x in enumerate(v):
            vals.append(float(check_number(f"{path}.{k}[{i}]", x, error=ConfigError)))
        if len(set(vals)) != len(vals):
            raise ConfigError(f"{path}.{k} = {v!r}: repeats a value")
        out[k] = tuple(vals)
        n *= len(vals)
    if n > MAX_PARAMETER_SETS:
        raise ConfigError(f"{path}: {n} parameter sets (the product of the list lengths "
                          f"{' x '.join(str(len(v)) for v in out.values())}); at most "
                          f"{MAX_PARAMETER_SETS}: each costs one simulation per scenario, "
                          "noise key and step")  # fmt: skip
    return out


def _line_search_optimizer(opt: Table, kw: dict[str, Any]) -> None:
    """L-BFGS's [optimizer] fields into ``kw``: no learning rate by default (the line search
    picks the step; one given scales the direction first), no gradient clipping (it would
    make the direction disagree with the cost the line search measures), and the options of
    ``LBFGS_OPTIONS`` only."""
    kw["learning_rate"] = opt.number("learning_rate", None, lo=0.0, hi=10.0, lo_open=True)
    if kw["learning_rate"] is None and kw["schedule"] != "constant":
        raise opt.fail("schedule", f" = \"{kw['schedule']}\": a schedule scales "
                                   "optimizer.learning_rate, and there is none (the line search "
                                   "picks the step): give a learning_rate or drop the schedule")  # fmt: skip
    clip = opt.number("clip_norm", 0.0, lo=0.0)
    if clip > 0:
        raise opt.fail("clip_norm", f" = {clip:g}: must be 0 (off) with name = "
                                    f"\"{kw['optimizer']}\": its line search sets the step "
                                    "length; cap it with options.max_learning_rate")  # fmt: skip
    kw["clip_norm"] = None
    o, d = opt.table("options", tuple(LBFGS_OPTIONS)), LBFGS_OPTIONS
    kw["optimizer_options"] = {
        "memory_size": o.number("memory_size", d["memory_size"], lo=1, hi=1000, integer=True),
        "max_linesearch_steps": o.number("max_linesearch_steps", d["max_linesearch_steps"],
                                         lo=1, hi=1000, integer=True),
        "max_learning_rate": o.number("max_learning_rate", d["max_learning_rate"], lo=0.0),
        "scale_init_precond": o.boolean("scale_init_precond", d["scale_init_precond"]),
    }  # fmt: skip


def _optax_options(opt: Table, name: str, learning_rate: float) -> dict[str, Any]:
    """``optimizer.options``, the keyword arguments of ``optax.<name>``, checked by building
    the optimiser and taking one update on a vector of zeros: a wrong keyword or value is an
    error here, naming the file, not a traceback from inside the jitted step."""
    options = dict(opt.table("options").data)
    if "learning_rate" in options:
        raise opt.fail("options.learning_rate", ": give it as optimizer.learning_rate")
    try:
        o = getattr(optax, name)(learning_rate=learning_rate, **options)
        p = jnp.zeros(2)
        o.update(p, o.init(p), p)
    except (TypeError, ValueError, AttributeError) as e:
        msg = " ".join(str(e).split()) or type(e).__name__
        raise opt.fail("options", f" = {options!r}: optax.{name} refuses these keyword "
                                  f"arguments ({msg})") from None  # fmt: skip
    return options


def _sim_fields() -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(SimConfig) if f.name not in _SIM_ELSEWHERE)


def load_config(path: str | Path) -> TuneConfig:
    """Read and validate a tuning config TOML; relative files in it (``run.params``, scenario
    TOMLs) resolve against its folder. Raises ``ConfigError`` naming the file and field."""
    return parse_config(read_toml(path), source=str(path))


def parse_config(data: dict[str, Any], source: str = "") -> TuneConfig:
    """Validate a config dict (from TOML) into a ``TuneConfig``; raises ``ConfigError``."""
    top = Table(data, source, "", allowed=(*_ALLOWED, "sim"))
    run = top.table("run", _ALLOWED["run"])
    kw: dict[str, Any] = {"source": source}
    kw["controller"] = run.choice("controller", CONTROLLERS)
    kw["plant"] = run.choice("plant", PLANTS, "hydraulic")
    kw["params"] = run.local_path("params", "bench")
    kw["seed"] = run.number("seed", 0, lo=0, integer=True)
    kw["iterations"] = run.number("iterations", 40, lo=1, integer=True)
    kw["checkpoint_every"] = run.number("checkpoint_every", 5, lo=1, integer=True)
    kw["gradient"] = run.choice("gradient", GRADIENT_MODES, "auto")

    scen = top.tables("scenario", _ALLOWED["scenario"])
    if not scen:
        raise ConfigError(f"{where(source, '[[scenario]]')}: at least one scenario table is "
                          f"required (name = one of {', '.join(SCENARIOS)} or a .toml path)")  # fmt: skip
    specs = []
    for s in scen:
        name = s.get("name", None)
        if not isinstance(name, str) or not (name in SCENARIOS or name.endswith(".toml")):
            raise s.fail("name", f" = {name!r}: must be one of {', '.join(SCENARIOS)} or a "
                                 "scenario .toml path")  # fmt: skip
        duration = s.number("duration", None, lo=0.0, lo_open=True)
        settle = s.number("settle", None, lo=0.0)
        if duration is not None and settle is not None and settle >= duration:
            raise s.fail("settle", f" = {settle:g} s: must be below {s.path}.duration = "
                                   f"{duration:g} s")  # fmt: skip
        specs.append(ScenarioSpec(name=s.local_path("name"),
                                  weight=s.number("weight", 1.0, lo=0.0, lo_open=True),
                                  duration=duration, settle=settle))  # fmt: skip
    kw["scenarios"] = tuple(specs)

    cost = top.table("cost", _ALLOWED["cost"])
    kw["cost"] = {}
    for k, d in COST_DEFAULTS.items():
        if k in INITIAL_REFS and cost.get(k, d) == "initial":
            kw["cost"][k] = "initial"
        elif k in INITIAL_REFS and isinstance(cost.get(k, d), str):
            raise cost.fail(k, f" = {cost.get(k)!r}: must be a number > 0 or \"initial\" (the "
                               "start's value on the tuning scenarios)")  # fmt: skip
        else:
            ref = k in (*INITIAL_REFS, "valve_rate_ref_per_s")
            kw["cost"][k] = cost.number(k, d, lo=0.0, lo_open=ref)
    kw["cost"]["power_metric"] = cost.choice("power_metric", POWER_METRICS, "p_sys")
    if sum(kw["cost"][k] for k in SMOOTH_WEIGHTS) <= 0:
        raise ConfigError(f"{where(source, 'cost')}: {', '.join(SMOOTH_WEIGHTS)} are all 0; "
                          "nothing to minimise")  # fmt: skip
    kw["peak_tau_K"] = cost.number("peak_tau_K", 0.05, lo=0.0, lo_open=True)
    kw["average_over"] = _average_over(cost)

    noise = top.table("noise", _ALLOWED["noise"])
    kw["noise"] = noise.boolean("enabled", True)
    kw["noise_keys"] = noise.number("keys", 1, lo=1, hi=64, integer=True)
    if not kw["noise"] and kw["noise_keys"] > 1:
        raise noise.fail("keys", f" = {kw['noise_keys']}: with noise.enabled = false every key "
                                 "gives the same run (each costs a simulation); give keys = 1 "
                                 "or enable the noise")  # fmt: skip
    kw["noise_resample"] = noise.boolean("resample", True)
    kw["noise_sigma"] = noise.number("sigma", None, lo=0.0)

    ctrl_cls = CONTROLLERS[kw["controller"]]
    defaults = ctrl_cls().default_gains()
    names = [f.name for f in dataclasses.fields(defaults)]
    setpoints = getattr(ctrl_cls, "setpoints", ())
    gains = top.table("gains", _ALLOWED["gains"])
    # by default every loop gain whose default is > 0: the tuner works in log space, so a gain
    # that is off at 0 (a filter, a rate limit) is tuned only when named, from a positive
    # initial; the design set-points are tuned only when named
    tune = gains.get("tune", [n for n in names
                              if n not in setpoints and float(getattr(defaults, n)) > 0])
    if not isinstance(tune, list) or not tune or any(t not in names for t in tune):
        raise gains.fail("tune", f" = {tune!r}: must be a non-empty list of gain names of "
                                 f"'{kw['controller']}'; valid: {', '.join(names)}")  # fmt: skip
    if len(set(tune)) != len(tune):
        raise gains.fail("tune", f" = {tune!r}: repeats a gain")
    switches = ctrl_cls.switches
    if any(t in switches for t in tune):
        raise gains.fail("tune", f" = {tune!r}: {', '.join(t for t in tune if t in switches)} "
                                 "is a switch (0 or 1), not tunable; set it in gains.initial")  # fmt: skip
    kw["tune"] = tuple(tune)

    btab = gains.table("bounds", names)
    bounds = {}
    for k, v in btab.data.items():
        bad = btab.fail(k, f" = {v!r}: must be [lo, hi], two finite numbers with lo < hi")
        if not (isinstance(v, list) and len(v) == 2):
            raise bad
        lo, hi = btab.numbers(k)
        if not lo < hi:
            raise bad
        if k not in tune:  # a bound that nothing uses is a typo or a forgotten gains.tune
            raise btab.fail(k, f" = {v!r}: {k} is not tuned (gains.tune = {tune!r}); bounds "
                               "apply to tuned gains only: add it to gains.tune or drop its "
                               "bounds")  # fmt: skip
        bounds[k] = (lo, hi)
    kw["bounds"] = bounds
    kw["engine_dT_max_K"] = gains.number("engine_dT_max_K", 8.0, lo=0.0, lo_open=True)
    # tuned in (lo, hi) by a scaled sigmoid: the set-points (default bounds: ``_run.bounds``)
    # and every gain given bounds; the others in log space
    bounded = {*bounds, *(t for t in tune if t in setpoints)}

    def gain_table(tab: Table) -> dict[str, float]:
        check_keys(where(source, tab.path), tab.data, names)
        pos = ctrl_cls.positive_gains
        # a gain tuned in log space must be > 0, and the law needs some positive (Controller)
        out = {k: tab.number(k, lo=0.0, lo_open=(k in tune and k not in bounded) or k in pos)
               for k in tab.data}  # fmt: skip
        bad = [k for k in out if k in switches and not ctrl_cls.is_switch_value(out[k])]
        if bad:
            raise tab.fail(bad[0], f" = {out[bad[0]]!r}: is a switch; valid: 0 or 1")
        return out

    kw["initial"] = gain_table(gains.table("initial"))
    kw["starts"] = tuple(gain_table(t) for t in gains.tables("starts"))

    opt = top.table("optimizer", _ALLOWED["optimizer"])
    name = opt.string("name", "adam")
    fn = getattr(optax, name, None)
    if not callable(fn) or "learning_rate" not in inspect.signature(fn).parameters:
        raise opt.fail("name", f" = {name!r}: is not an optax optimiser taking a learning_rate (e.g. adam, adamw, sgd, "
                               "lion, rmsprop, adabelief)")  # fmt: skip
    kw["optimizer"] = name
    kw["schedule"] = opt.choice("schedule", SCHEDULES, "constant")
    if name in LINE_SEARCH:
        _line_search_optimizer(opt, kw)
    else:
        kw["learning_rate"] = opt.number("learning_rate", 0.1, lo=0.0, hi=10.0, lo_open=True)
        clip = opt.number("clip_norm", 1.0, lo=0.0)
        kw["clip_norm"] = clip if clip > 0 else None
        kw["optimizer_options"] = _optax_options(opt, name, kw["learning_rate"])

    sim = top.table("sim", _sim_fields())
    kw["sim"] = {**SIM_DEFAULTS, **sim.data}
    sim.number("substeps", SIM_DEFAULTS["substeps"], lo=0, hi=10000, integer=True)
    sim.number("save_every", SIM_DEFAULTS["save_every"], lo=1, integer=True)
    sim.number("control_dt", SIM_DEFAULTS["control_dt"], lo=0.0, hi=1.0, lo_open=True)

    kw["lambdas"] = top.table("pareto", _ALLOWED["pareto"]).numbers("lambdas", [], lo=0.0)
    return TuneConfig(**kw)
