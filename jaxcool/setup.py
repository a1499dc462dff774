"""The setup layer: names and files -> a typed ``Study`` ready to ``simulate``.

Every entry point (the CLI, tuning, sweeps, reproductions, benchmarks, experiments, tests)
builds its closed loop here, so each of these rules exists once:

- the parameters: a bundled set or a parameter TOML, the load-torque model (``quadratic_loads``),
  then ``--set``-style overrides;
- the scenario's minimum pump speed ``omega_po`` is applied to the parameters
  (``scenario_params``) unless the user set ``omega_po`` explicitly;
- a duration override caps the settling time at half of it (``shorten``), with a notice;
- controllers defined for the physical plants only are refused on the ``paper`` plant
  (``check_compatible``);
- the ``SimConfig`` (the one source of ``control_dt``) is built from a ``[sim]`` table
  (``sim_config``);
- a relative file name in a config file is resolved against that file's folder.

Example:
    >>> study = resolve(controller="pid", scenario="paper-test2", duration=60.0)
    >>> traj = simulate(*study.loop, jax.random.PRNGKey(0), study.sim)
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax.numpy as jnp

from ._params import QUADRATIC_NOMINAL_SPEED, get_params, with_overrides
from ._pytree import replace
from ._scenario import Scenario, get_scenario, scenario_from_dict
from ._simulate import SimConfig
from ._validate import check_choice, check_keys, check_number, resolve_path, where
from .controllers import Controller, get_controller
from .io.files import read_toml
from .plants import Plant, get_plant

#: Load-torque models of the pump and fan (``--load``, ``load`` in a sweep config); none
#: given: the parameter set's own (``bench``: quadratic; ``paper-printed``: constant).
LOAD_MODELS = ("constant", "quadratic")


@dataclasses.dataclass(frozen=True)
class Study:
    """A resolved closed loop: everything ``simulate`` takes but the key.

    ``params`` already carry the scenario's ``omega_po`` (unless it was set explicitly);
    ``notices`` are the changes the user did not ask for in so many words (a moved settling
    time), for the caller to print."""

    plant: Plant
    controller: Controller
    params: Any  # PlantParams, Python floats (cast to a dtype before simulating)
    gains: Any
    scenario: Scenario
    sim: SimConfig
    notices: tuple[str, ...] = ()

    @property
    def loop(self) -> tuple[Any, Any, Any, Any, Any]:
        """``(plant, controller, params, gains, scenario)``: ``simulate``'s first arguments."""
        return self.plant, self.controller, self.params, self.gains, self.scenario


#: The paper's ideal sensors (docs/model.md §11): no temperature lag, noise-free pressures.
#: ``resolve`` applies them, and constant loads, to the ``paper`` plant unless overridden.
PAPER_SENSORS = {"sensor.tau_T": 0.0, "sensor.sigma_P": 0.0}


def _loads(params: Any, quadratic: bool) -> Any:
    def q(motor: Any, omega_nom: float) -> Any:
        T_nom = motor.T_L0 + motor.T_L2 * omega_nom**2  # the torque at the nominal speed
        if quadratic:
            return replace(motor, T_L0=0.0 * motor.T_L0, T_L2=T_nom / omega_nom**2)
        return replace(motor, T_L0=T_nom, T_L2=0.0 * motor.T_L2)

    return replace(params, pump=q(params.pump, QUADRATIC_NOMINAL_SPEED["pump"]),
                   fan=q(params.fan, QUADRATIC_NOMINAL_SPEED["fan"]))  # fmt: skip


def quadratic_loads(params: Any) -> Any:
    """Load torques T_L2 * omega^2 (a centrifugal pump's and a fan's) with the same torque at
    the nominal speeds of ``QUADRATIC_NOMINAL_SPEED`` as ``params`` have there."""
    return _loads(params, True)


def constant_loads(params: Any) -> Any:
    """Constant load torques T_L0 (the paper's) equal to ``params``' torque at the nominal
    speeds of ``QUADRATIC_NOMINAL_SPEED`` (``bench``: the printed 0.30 and 0.60 N*m)."""
    return _loads(params, False)


def load_params(spec: Any = "bench", overrides: Mapping[str, float] | None = None,
                load: str | None = None, source: str | Path | None = None) -> Any:  # fmt: skip
    """A parameter set: a bundled name, a ``PlantParams``, or a TOML file (``base = "bench"`` +
    tables; relative to the folder of ``source``, the file naming it), then the load model
    (None: the set's own), then dotted-path ``overrides``."""
    if load is not None:
        check_choice("load", load, LOAD_MODELS)
    if isinstance(spec, str) and spec.endswith(".toml"):
        path = resolve_path(spec, source)
        data = read_toml(path)
        if not data:
            raise ValueError(f"'{path}': the parameter file is empty; give base = \"bench\" "
                             "(or \"paper-printed\") and the tables to change, e.g. [pump] J = 1e-4")  # fmt: skip
        try:
            base = data.pop("base", "bench")
            params = with_overrides(get_params(base), data)
        except ValueError as e:
            raise ValueError(f"'{path}': {e}") from None
    elif isinstance(spec, str):
        params = get_params(spec)
    else:
        params = spec
    if load is not None:
        params = _loads(params, load == "quadratic")
    return with_overrides(params, dict(overrides or {}))


def load_scenario(spec: Any = "paper-test2", source: str | Path | None = None) -> Scenario:
    """A scenario: a bundled name, a TOML file (relative to ``source``'s folder), an inline
    table (dict) or a ``Scenario``."""
    if isinstance(spec, Scenario):
        return spec
    if isinstance(spec, dict):
        return scenario_from_dict(spec)
    return get_scenario(resolve_path(spec, source))


def shorten_with_notice(scenario: Scenario, duration: float | None = None,
                        settle: float | None = None, name: str = "duration"
                        ) -> tuple[Scenario, str | None]:  # fmt: skip
    """``shorten``, and a notice when it moved the settling time the user did not give."""
    if duration is None and settle is None:
        return scenario, None
    d = scenario.duration if duration is None else float(check_number(name, duration, 0.0,
                                                                       lo_open=True))  # fmt: skip
    settle_name = name.rsplit("duration", 1)[0] + "settle"  # "--duration" -> "--settle"
    if settle is None:
        s = min(scenario.settle, d / 2)
    else:
        s = float(check_number(settle_name, settle, 0.0))
    if s >= d:
        raise ValueError(f"{settle_name} = {s:g} s: must be below the duration {d:g} s of "
                         f"scenario '{scenario.name}'")  # fmt: skip
    notice = None
    if settle is None and s != scenario.settle:
        notice = (f"{scenario.name}: settling time moved from {scenario.settle:g} s to {s:g} s, "
                  f"half the {name} {d:g} s (metrics are taken after it)")  # fmt: skip
    return replace(scenario, duration=d, settle=s), notice


def shorten(scenario: Scenario, duration: float | None = None,
            settle: float | None = None) -> Scenario:  # fmt: skip
    """``scenario`` with a new ``duration`` [s] and ``settle`` [s]; without ``settle`` the
    settling time is capped at half the duration. Raises ``ValueError`` for a duration <= 0
    or a settling time not below the duration."""
    return shorten_with_notice(scenario, duration, settle)[0]


def scenario_params(params: Any, scenario: Scenario, explicit: bool = False) -> Any:
    """``params`` with the scenario's minimum pump speed ``omega_po`` (paper-test2 runs the
    pump around 40 rad/s), unless it sets none or ``explicit`` (the user set omega_po). Works
    on traced parameters (the tuning objective applies it per scenario inside jit)."""
    if scenario.omega_po is None or explicit:
        return params
    if isinstance(params.C_e, (int, float)):  # host values stay Python floats
        return replace(params, omega_po=float(scenario.omega_po))
    dtype = jnp.asarray(params.C_e).dtype
    return replace(params, omega_po=jnp.asarray(scenario.omega_po, dtype))


def check_compatible(plant: Plant, controller: Controller, name: str = "controller") -> None:
    """Refuse a controller defined for the physical plants only on the ``paper`` plant, with
    the controller's reason (``Controller.paper_plant_reason``)."""
    if getattr(controller, "physical_plants_only", False) and plant.name == "paper":
        why = getattr(controller, "paper_plant_reason", "") or (
            "on the 'paper' plant the valve input acts on the speed with the opposite sign "
            "(eq. 14), so its pump and fan loops run away")
        raise ValueError(
            f"{name} = '{controller.name}' is defined for the physical plants (hydraulic, "
            f"hydraulic+valves), not 'paper': {why}"
        )


def check_gain_sign(controller: Controller, key: str, value: float, name: str) -> None:
    """Refuse a gain the law needs positive (``Controller.positive_gains``) that is <= 0, or
    one it needs non-negative that is < 0."""
    if key in controller.positive_gains and not value > 0:
        raise ValueError(f"{name} = {value!r}: must be > 0 for controller '{controller.name}' "
                         "(its law needs this gain positive: docs/controllers.md)")  # fmt: skip
    if key in controller.nonnegative_gains and not value >= 0:
        raise ValueError(f"{name} = {value!r}: must be >= 0 for controller '{controller.name}' "
                         "(a negative value is positive feedback: docs/controllers.md)")  # fmt: skip
    if key in controller.switches and not controller.is_switch_value(value):
        raise ValueError(f"{name} = {value!r}: is a switch of controller '{controller.name}'; "
                         "valid: 0 or 1 (docs/controllers.md)")  # fmt: skip


@dataclasses.dataclass(frozen=True)
class GainsFile:
    """The gains a tuning run wrote (``best_gains.json``): ``gains`` (every tuned value:
    gains, filter constants, rates, design set-points such as backstepping's ``omega_po`` and
    ``T_vro``), and the ``controller`` and ``plant`` they were tuned for
    when the file says so; ``sim``: ``SimConfig`` fields the gains need (a bundled file's
    ``{"control": "continuous"}``; checked where the ``SimConfig`` is built)."""

    gains: dict[str, float]
    controller: str | None = None
    plant: str | None = None
    path: str = ""
    sim: dict[str, Any] = dataclasses.field(default_factory=dict)


def load_gains_file(path: str | Path, name: str = "--gains") -> GainsFile:
    """Read a JSON file with a top-level ``gains`` table (what ``jaxcool tune`` writes as
    ``best_gains.json``); errors name the file and what is wrong (``ValueError``)."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{name} {str(p)!r}: file not found")
    try:
        doc = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{name} {str(p)!r}: not valid JSON ({e})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("gains"), dict):
        raise ValueError(f"{name} {str(p)!r}: no top-level \"gains\" table")
    gains = {}
    for k, v in doc["gains"].items():
        check_number(f"{p}: gains.{k}", v, error=ValueError)
        gains[k] = float(v)
    ctrl, plant, sim = doc.get("controller"), doc.get("plant"), doc.get("sim", {})
    sim_config(sim, p)  # names and values, with the file named (a bad one fails here)
    return GainsFile(gains=gains, controller=ctrl if isinstance(ctrl, str) else None,
                     plant=plant if isinstance(plant, str) else None, path=str(p),
                     sim=dict(sim or {}))  # fmt: skip


def resolve_gains(controller: Controller, overrides: Mapping[str, float] | None = None,
                  name: str = "gain") -> Any:  # fmt: skip
    """The controller's default gains with ``overrides`` (finite numbers, known names)."""
    gains = controller.default_gains()
    if not overrides:
        return gains
    names = [f.name for f in dataclasses.fields(gains)]
    for k, v in overrides.items():
        if k not in names:
            raise ValueError(f"{name} '{k}': unknown gain for controller '{controller.name}'; "
                             f"valid: {', '.join(names)}")  # fmt: skip
        check_number(f"{name} '{k}'", v, error=ValueError)
        check_gain_sign(controller, k, v, f"{name} {k}")
    return dataclasses.replace(gains, **{k: float(v) for k, v in overrides.items()})


def sim_config(table: Mapping[str, Any] | SimConfig | None = None,
               source: str | Path | None = None, path: str = "sim",
               **fixed: Any) -> SimConfig:  # fmt: skip
    """The one ``SimConfig`` of a run: a ``[sim]`` table (any ``SimConfig`` field; a zero
    ``substeps`` means the plant's default) plus ``fixed`` fields set by the caller."""
    if isinstance(table, SimConfig):
        return dataclasses.replace(table, **fixed) if fixed else table
    fields = [f.name for f in dataclasses.fields(SimConfig)]
    table = dict(table) if isinstance(table, Mapping) else table  # a non-table is named below
    table = dict(check_keys(where(source, path), {} if table is None else table, fields))
    if table.get("substeps") == 0:
        table["substeps"] = None
    for k, v in table.items():
        if isinstance(v, bool) != isinstance(getattr(SimConfig(), k), bool) and v is not None:
            raise ValueError(f"{where(source, f'{path}.{k}')} = {v!r}: wrong type")
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{where(source, f'{path}.{k}')} = {v!r}: must be finite")
    try:
        return SimConfig(**{**table, **fixed})
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where(source, path)}: {e}") from None


def resolve(plant: str = "hydraulic", controller: str = "backstepping", params: Any = "bench",
            scenario: Any = "paper-test2", *, overrides: Mapping[str, float] | None = None,
            gains: Mapping[str, float] | None = None, load: str | None = None,
            duration: float | None = None, settle: float | None = None,
            sim: Mapping[str, Any] | SimConfig | None = None, source: str | Path | None = None,
            names: Mapping[str, str] | None = None) -> Study:  # fmt: skip
    """Resolve names, files and overrides into a ``Study``.

    **Arguments:**
    - ``plant``, ``controller``: registry names (``jaxcool list``); refused together when the
      controller is for the physical plants only and the plant is ``paper``.
    - ``params``: a bundled set, a parameter TOML or a ``PlantParams``; ``load``: the load
      model (None: the set's own); ``overrides``: dotted-path values (``{"pump.J": 1e-4}``). An ``omega_po``
      override wins over the scenario's.
    - ``scenario``: a bundled name, a TOML file, an inline table or a ``Scenario``;
      ``duration``, ``settle`` [s]: overrides (``shorten``: a notice says when it moves the
      settling time).
    - ``gains``: overrides of the controller's default gains.
    - ``sim``: a ``[sim]`` table or a ``SimConfig``.
    - ``source``: the config file that names these (relative files resolve against its
      folder); ``names``: how messages name each argument (e.g. ``{"duration": "--duration"}``).
    """
    names = dict(names or {})

    def nm(k: str) -> str:
        return names.get(k, where(source, k))

    plant_, controller_ = get_plant(plant), get_controller(controller)
    check_compatible(plant_, controller_, nm("controller"))
    if plant_.name == "paper":  # the paper's model in every piece, unless asked otherwise
        load = "constant" if load is None else load
        overrides = {**PAPER_SENSORS, **(overrides or {})}
    p = load_params(params, overrides, load, source)
    sc, notice = shorten_with_notice(load_scenario(scenario, source), duration, settle,
                                     nm("duration"))  # fmt: skip
    p = scenario_params(p, sc, explicit="omega_po" in (overrides or {}))
    return Study(plant=plant_, controller=controller_, params=p,
                 gains=resolve_gains(controller_, gains, nm("gains")), scenario=sc,
                 sim=sim_config(sim, source), notices=(notice,) if notice else ())  # fmt: skip
