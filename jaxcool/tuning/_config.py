"""Tuning configuration: a TOML file, validated on load with the field's path in every error.

A config (see ``tuning/*.toml``)::

    [run]            plant, controller, params, seed, iterations, checkpoint_every, gradient
    [[scenario]]     name (or a .toml path), weight, optional duration / settle overrides
    [cost]           rms, peak, peak_tau_K, power (lambda), P_ref_W, e_ref_K, saturation, guard
    [noise]          enabled, keys (noise realisations averaged per step), sigma
    [gains]          tune (names), initial (overrides of the controller's defaults),
                     starts (extra initial points: [[gains.starts]] tables of gain values)
    [optimizer]      name (any optax optimiser), learning_rate, schedule, clip_norm,
                     options (keyword arguments of the optax optimiser)
    [sim]            substeps, save_every, control_dt
    [pareto]         lambdas (for ``jaxcool pareto``)

Every field has a default except ``run.controller`` and at least one ``[[scenario]]``; unknown
fields are errors (a typo must not silently fall back to a default).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

from .._scenario import SCENARIOS

GRADIENT_MODES = ("auto", "forward", "reverse")
SCHEDULES = ("constant", "cosine", "exponential", "warmup_cosine")


class ConfigError(ValueError):
    """A bad tuning config: the message names the field, the value and what is valid."""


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
    params: str = "bench"
    seed: int = 0
    iterations: int = 40
    checkpoint_every: int = 5
    gradient: str = "auto"
    cost: dict[str, float] = dataclasses.field(default_factory=dict)
    peak_tau_K: float = 0.05
    noise: bool = True
    noise_keys: int = 1
    noise_sigma: float | None = None
    tune: tuple[str, ...] = ()
    initial: dict[str, float] = dataclasses.field(default_factory=dict)
    starts: tuple[dict[str, float], ...] = ()
    optimizer: str = "adam"
    learning_rate: float = 0.1
    schedule: str = "constant"
    clip_norm: float | None = 1.0
    optimizer_options: dict[str, Any] = dataclasses.field(default_factory=dict)
    substeps: int | None = None
    save_every: int = 20
    control_dt: float = 5.0e-3
    lambdas: tuple[float, ...] = ()
    source: str = ""  # the file it came from

    def to_dict(self) -> dict[str, Any]:
        """The resolved config as TOML-ready tables (what ``config.toml`` records)."""
        out: dict[str, Any] = {
            "run": {"plant": self.plant, "controller": self.controller, "params": self.params,
                    "seed": self.seed, "iterations": self.iterations,
                    "checkpoint_every": self.checkpoint_every, "gradient": self.gradient},
            "cost": {**self.cost, "peak_tau_K": self.peak_tau_K},
            "noise": {"enabled": self.noise, "keys": self.noise_keys},
            "gains": {"tune": list(self.tune), "initial": dict(self.initial)},
            "optimizer": {"name": self.optimizer, "learning_rate": self.learning_rate,
                          "schedule": self.schedule,
                          "clip_norm": 0.0 if self.clip_norm is None else self.clip_norm,
                          "options": dict(self.optimizer_options)},
            "sim": {"save_every": self.save_every, "control_dt": self.control_dt,
                    "substeps": 0 if self.substeps is None else self.substeps},
        }  # fmt: skip
        if self.noise_sigma is not None:
            out["noise"]["sigma"] = self.noise_sigma
        for i, s in enumerate(self.scenarios):
            tab = {"name": s.name, "weight": s.weight}
            if s.duration is not None:
                tab["duration"] = s.duration
            if s.settle is not None:
                tab["settle"] = s.settle
            out[f"scenario_{i}"] = tab
        for i, st in enumerate(self.starts):
            out["gains"][f"start_{i}"] = dict(st)
        if self.lambdas:
            out["pareto"] = {"lambdas": list(self.lambdas)}
        return out


COST_DEFAULTS = {"rms": 1.0, "peak": 0.0, "power": 0.5, "saturation": 0.0, "guard": 0.0,
                 "e_ref_K": 1.0, "P_ref_W": 200.0}  # fmt: skip
_ALLOWED = {
    "run": {"plant", "controller", "params", "seed", "iterations", "checkpoint_every", "gradient"},
    "cost": set(COST_DEFAULTS) | {"peak_tau_K"},
    "noise": {"enabled", "keys", "sigma"},
    "gains": {"tune", "initial", "starts"},
    "optimizer": {"name", "learning_rate", "schedule", "clip_norm", "options"},
    "sim": {"substeps", "save_every", "control_dt"},
    "pareto": {"lambdas"},
    "scenario": {"name", "weight", "duration", "settle"},
}


def _where(src: str, path: str) -> str:
    return f"{src}: {path}" if src else path


def _num(v: Any, path: str, src: str, lo: float | None = None, hi: float | None = None,
         lo_open: bool = False, integer: bool = False) -> Any:  # fmt: skip
    ok_type = isinstance(v, int) if integer else isinstance(v, (int, float))
    if isinstance(v, bool) or not ok_type:
        kind = "an integer" if integer else "a number"
        raise ConfigError(f"{_where(src, path)} = {v!r} must be {kind}")
    if not math.isfinite(v):
        raise ConfigError(f"{_where(src, path)} = {v!r} must be finite")
    rng = f"{'(' if lo_open else '['}{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}]"
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise ConfigError(f"{_where(src, path)} = {v!r} is outside its valid range {rng}")
    if hi is not None and v > hi:
        raise ConfigError(f"{_where(src, path)} = {v!r} is outside its valid range {rng}")
    return v


def _check_keys(table: Any, section: str, src: str) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise ConfigError(f"{_where(src, section)} must be a table, got {table!r}")
    unknown = set(table) - _ALLOWED[section.split("[")[0]]
    if unknown:
        raise ConfigError(f"{_where(src, section)}: unknown field(s) {', '.join(sorted(unknown))}; "
                          f"valid: {', '.join(sorted(_ALLOWED[section.split('[')[0]]))}")  # fmt: skip
    return table


def parse_config(data: dict[str, Any], source: str = "") -> TuneConfig:
    """Validate a config dict (from TOML) into a ``TuneConfig``; raises ``ConfigError``."""
    from ..controllers import CONTROLLERS
    from ..plants import PLANTS

    src = source
    unknown = set(data) - set(_ALLOWED)
    if unknown:
        raise ConfigError(f"{_where(src, '')}unknown section(s) {', '.join(sorted(unknown))}; "
                          f"valid: {', '.join(sorted(_ALLOWED))}")  # fmt: skip
    run = _check_keys(data.get("run", {}), "run", src)
    kw: dict[str, Any] = {"source": source}
    if "controller" not in run:
        raise ConfigError(f"{_where(src, 'run.controller')} is required; valid: {', '.join(CONTROLLERS)}")
    kw["controller"] = run["controller"]
    if kw["controller"] not in CONTROLLERS:
        raise ConfigError(f"{_where(src, 'run.controller')} = {kw['controller']!r}; "
                          f"valid: {', '.join(CONTROLLERS)}")  # fmt: skip
    kw["plant"] = run.get("plant", "hydraulic")
    if kw["plant"] not in PLANTS:
        raise ConfigError(f"{_where(src, 'run.plant')} = {kw['plant']!r}; valid: {', '.join(PLANTS)}")
    kw["params"] = str(run.get("params", "bench"))
    kw["seed"] = _num(run.get("seed", 0), "run.seed", src, 0, integer=True)
    kw["iterations"] = _num(run.get("iterations", 40), "run.iterations", src, 1, integer=True)
    kw["checkpoint_every"] = _num(run.get("checkpoint_every", 5), "run.checkpoint_every", src, 1,
                                  integer=True)  # fmt: skip
    kw["gradient"] = run.get("gradient", "auto")
    if kw["gradient"] not in GRADIENT_MODES:
        raise ConfigError(f"{_where(src, 'run.gradient')} = {kw['gradient']!r}; "
                          f"valid: {', '.join(GRADIENT_MODES)}")  # fmt: skip

    scen = data.get("scenario")
    if not scen:
        raise ConfigError(f"{_where(src, '[[scenario]]')}: at least one scenario table is required "
                          f"(name = one of {', '.join(SCENARIOS)} or a .toml path)")  # fmt: skip
    if isinstance(scen, dict):
        scen = [scen]
    specs = []
    for i, s in enumerate(scen):
        p = f"scenario[{i}]"
        _check_keys(s, p, src)
        name = s.get("name")
        if not isinstance(name, str) or not (name in SCENARIOS or name.endswith(".toml")):
            raise ConfigError(f"{_where(src, p + '.name')} = {name!r}; valid: "
                              f"{', '.join(SCENARIOS)} or a scenario .toml path")  # fmt: skip
        if name.endswith(".toml") and not Path(name).is_absolute() and source:
            cand = Path(source).parent / name
            if cand.exists():
                name = str(cand)
        specs.append(ScenarioSpec(
            name=name, weight=_num(s.get("weight", 1.0), p + ".weight", src, 0.0, lo_open=True),
            duration=None if "duration" not in s else _num(s["duration"], p + ".duration", src, 0.0, lo_open=True),
            settle=None if "settle" not in s else _num(s["settle"], p + ".settle", src, 0.0),
        ))  # fmt: skip
    kw["scenarios"] = tuple(specs)

    cost = _check_keys(data.get("cost", {}), "cost", src)
    kw["cost"] = {k: float(_num(cost.get(k, d), f"cost.{k}", src, 0.0,
                                lo_open=k in ("e_ref_K", "P_ref_W")))
                  for k, d in COST_DEFAULTS.items()}  # fmt: skip
    if kw["cost"]["rms"] + kw["cost"]["peak"] + kw["cost"]["power"] <= 0:
        raise ConfigError(f"{_where(src, 'cost')}: rms, peak and power are all 0; nothing to minimise")
    kw["peak_tau_K"] = float(_num(cost.get("peak_tau_K", 0.05), "cost.peak_tau_K", src, 0.0,
                                  lo_open=True))  # fmt: skip

    noise = _check_keys(data.get("noise", {}), "noise", src)
    kw["noise"] = noise.get("enabled", True)
    if not isinstance(kw["noise"], bool):
        raise ConfigError(f"{_where(src, 'noise.enabled')} = {kw['noise']!r} must be true or false")
    kw["noise_keys"] = _num(noise.get("keys", 1), "noise.keys", src, 1, 64, integer=True)
    if "sigma" in noise:
        kw["noise_sigma"] = float(_num(noise["sigma"], "noise.sigma", src, 0.0))

    ctrl = CONTROLLERS[kw["controller"]]()
    defaults = ctrl.default_gains()
    names = [f.name for f in dataclasses.fields(defaults)]
    gains = _check_keys(data.get("gains", {}), "gains", src)
    tune = gains.get("tune", names)
    if not isinstance(tune, list) or not tune or any(t not in names for t in tune):
        raise ConfigError(f"{_where(src, 'gains.tune')} = {tune!r}: a non-empty list of gain names "
                          f"of '{kw['controller']}'; valid: {', '.join(names)}")  # fmt: skip
    if len(set(tune)) != len(tune):
        raise ConfigError(f"{_where(src, 'gains.tune')} = {tune!r} repeats a gain")
    kw["tune"] = tuple(tune)

    def gain_table(tab: Any, path: str) -> dict[str, float]:
        if not isinstance(tab, dict):
            raise ConfigError(f"{_where(src, path)} must be a table of gain = value")
        out = {}
        for k, v in tab.items():
            if k not in names:
                raise ConfigError(f"{_where(src, f'{path}.{k}')}: unknown gain; valid: {', '.join(names)}")
            out[k] = float(_num(v, f"{path}.{k}", src, 0.0, lo_open=k in tune))
        return out

    kw["initial"] = gain_table(gains.get("initial", {}), "gains.initial")
    starts = gains.get("starts", [])
    if not isinstance(starts, list):
        raise ConfigError(f"{_where(src, 'gains.starts')} must be an array of tables ([[gains.starts]])")
    kw["starts"] = tuple(gain_table(s, f"gains.starts[{i}]") for i, s in enumerate(starts))

    opt = _check_keys(data.get("optimizer", {}), "optimizer", src)
    import optax

    kw["optimizer"] = opt.get("name", "adam")
    if not isinstance(kw["optimizer"], str) or not callable(getattr(optax, kw["optimizer"], None)):
        raise ConfigError(f"{_where(src, 'optimizer.name')} = {kw['optimizer']!r} is not an optax "
                          "optimiser (e.g. adam, adamw, sgd, lion, rmsprop, adabelief)")  # fmt: skip
    kw["learning_rate"] = float(_num(opt.get("learning_rate", 0.1), "optimizer.learning_rate", src,
                                     0.0, 10.0, lo_open=True))  # fmt: skip
    kw["schedule"] = opt.get("schedule", "constant")
    if kw["schedule"] not in SCHEDULES:
        raise ConfigError(f"{_where(src, 'optimizer.schedule')} = {kw['schedule']!r}; "
                          f"valid: {', '.join(SCHEDULES)}")  # fmt: skip
    clip = _num(opt.get("clip_norm", 1.0), "optimizer.clip_norm", src, 0.0)
    kw["clip_norm"] = float(clip) if clip > 0 else None
    options = opt.get("options", {})
    if not isinstance(options, dict):
        raise ConfigError(f"{_where(src, 'optimizer.options')} must be a table of keyword arguments")
    kw["optimizer_options"] = dict(options)

    sim = _check_keys(data.get("sim", {}), "sim", src)
    sub = sim.get("substeps", 0)
    sub = _num(sub, "sim.substeps", src, 0, 10000, integer=True)
    kw["substeps"] = sub or None
    kw["save_every"] = _num(sim.get("save_every", 20), "sim.save_every", src, 1, integer=True)
    kw["control_dt"] = float(_num(sim.get("control_dt", 5e-3), "sim.control_dt", src, 0.0, 1.0,
                                  lo_open=True))  # fmt: skip

    par = _check_keys(data.get("pareto", {}), "pareto", src)
    lams = par.get("lambdas", [])
    if not isinstance(lams, list):
        raise ConfigError(f"{_where(src, 'pareto.lambdas')} must be a list of numbers >= 0")
    kw["lambdas"] = tuple(float(_num(x, f"pareto.lambdas[{i}]", src, 0.0)) for i, x in enumerate(lams))
    return TuneConfig(**kw)


def load_config(path: str | Path) -> TuneConfig:
    """Read and validate a tuning config TOML file."""
    from ..io.files import read_toml

    return parse_config(read_toml(path), source=str(path))
