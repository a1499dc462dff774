"""The sweep config (``jaxcool sweep --config``, e.g. ``tuning/sweep-paper-test2.toml``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from .._validate import ConfigError, Table, resolve_path, where
from ..io.files import read_toml
from ..setup import LOAD_MODELS, load_gains_file
from ..uncertainty import CONTROLLER_MODELS, UncertaintySpec, load_spec, parse_spec


class SweepConfigError(ConfigError):
    """A bad sweep config: the message names the file, the field, the value and what is valid."""


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """A validated sweep config. ``params`` and ``scenario`` are bundled names or paths
    (resolved against the config's folder; ``scenario`` may be an inline table), ``gains``
    overrides of the controller's defaults, ``sim`` a ``[sim]`` table of ``SimConfig`` fields
    (``jaxcool.setup.sim_config`` checks it). ``bound``: also each sample's open-valve lower bound
    and excess error (``run_sweep``'s ``bound``), where the plant has one."""

    description: str = ""
    plant: str = "hydraulic"
    controller: str = "backstepping"
    params: str = "bench"
    load: str | None = None
    scenario: Any = "paper-test2"
    duration: float | None = None
    settle: float | None = None
    gains: dict[str, float] = dataclasses.field(default_factory=dict)
    uncertainty: UncertaintySpec | None = None
    n: int | None = None
    seed: int = 0
    noise: bool = True
    envelope_points: int = 600
    controller_model: str = "nominal"
    bound: bool = True
    sim: dict[str, Any] = dataclasses.field(default_factory=dict)
    source: str = ""


FIELDS = tuple(f.name for f in dataclasses.fields(SweepConfig) if f.name != "source")


def _gains(t: Table, base: Any) -> dict[str, float]:
    """A table of gain overrides, or the path of a JSON file with a top-level ``gains`` table
    (``best_gains.json`` of a tuning run, ``jaxcool.setup.load_gains_file``), relative to the
    config."""
    v = t.get("gains", {})
    if isinstance(v, str):
        gp = Path(resolve_path(v, base, suffixes=("",)))
        try:
            v = load_gains_file(gp, name=where(t.source, "gains")).gains
        except ValueError as e:
            raise t.error(str(e)) from None
    g = Table(v, t.source, "gains", error=t.error)
    return {k: g.number(k) for k in g.data}


def read_sweep_config(path: Any = None) -> SweepConfig:
    """Read and validate a sweep config TOML (``None``: every default). ``uncertainty`` is
    a bundled spec's name (``"default"``, ``"hard"``), a TOML path or an inline table; relative paths are
    relative to the config file's folder."""
    t = Table({} if path is None else read_toml(path), path, "", allowed=FIELDS,
              error=SweepConfigError)  # fmt: skip
    sc = t.get("scenario", "paper-test2")
    if not isinstance(sc, dict):
        sc = t.local_path("scenario", "paper-test2")
    unc = t.get("uncertainty", "default")
    if isinstance(unc, dict):
        spec = parse_spec(unc, prefix=f"{t.name('uncertainty')}.")
    else:
        spec = load_spec(t.local_path("uncertainty", "default"), t.name("uncertainty"))
    sim = t.get("sim", {})
    if not isinstance(sim, dict):
        raise t.fail("sim", f" = {sim!r}: must be a table")
    return SweepConfig(
        description=t.string("description", ""), plant=t.string("plant", "hydraulic"),
        controller=t.string("controller", "backstepping"),
        params=t.local_path("params", "bench"), load=(t.choice("load", LOAD_MODELS) if "load" in t.data else None),
        scenario=sc, duration=t.number("duration", None, lo=0.0, lo_open=True),
        settle=t.number("settle", None, lo=0.0), gains=_gains(t, path), uncertainty=spec,
        n=t.number("n", None, lo=1, integer=True), seed=t.number("seed", 0, lo=0, integer=True),
        noise=t.boolean("noise", True),
        envelope_points=t.number("envelope_points", 600, lo=1, integer=True),
        controller_model=t.choice("controller_model", CONTROLLER_MODELS, "nominal"),
        bound=t.boolean("bound", True),
        sim=dict(sim), source="" if path is None else str(path),
    )  # fmt: skip
