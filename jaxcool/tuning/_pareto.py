"""``jaxcool pareto``: tune each controller for a batch of power weights lambda and pick the
front of |eta_ess| against P_sys, with the paper's Table 3 points and the untuned defaults.

Every start of a tuning config (``gains.initial`` and each ``[[gains.starts]]``) is tuned for
every lambda, all in one vmapped batch, and each lambda's point is its best start (lowest J):
the cost has more than one basin, so one start per lambda would trace the front of whichever
basin it starts in (``docs/tuning.md``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from .._validate import Table, resolve_path
from ..io.files import read_toml
from ..io.pareto_files import write_front
from ._config import TuneConfig, load_config
from ._driver import override, run_tune

#: Table 3 of the paper (test two): |eta_ess| [K], P_sys [W].
TABLE3 = {"backstepping": (0.7, 165.2), "pid": (1.2, 160.5), "pwm": (2.2, 127.9)}


@dataclasses.dataclass(frozen=True)
class ParetoConfig:
    """A validated Pareto config: the tuning configs and the lambdas to tune each for."""

    configs: tuple[TuneConfig, ...]
    lambdas: tuple[float, ...]
    source: str = ""


def load_pareto_config(path: str | Path) -> ParetoConfig:
    """Validate a Pareto config: ``configs`` (tuning configs, relative to this file),
    ``lambdas`` (>= 0), optional ``iterations`` (overrides each config's)."""
    top = Table(read_toml(path), path, "", allowed=("configs", "lambdas", "iterations"))
    cfgs = top.get("configs", None)
    if not isinstance(cfgs, list) or not cfgs or not all(isinstance(c, str) for c in cfgs):
        raise top.fail("configs", f" = {cfgs!r}: must be a non-empty list of tuning config files")
    lams = top.numbers("lambdas", lo=0.0, nonempty=True)
    it = top.number("iterations", None, lo=1, integer=True)
    tune_cfgs = []
    for c in cfgs:
        cfg = load_config(resolve_path(c, path, suffixes=("",)))
        tune_cfgs.append(dataclasses.replace(cfg, iterations=it or cfg.iterations))
    return ParetoConfig(tuple(tune_cfgs), lams, str(path))


def run_pareto(path: str | Path, out: Path, resume: bool = False, progress: bool = True,
               iterations: int | None = None, duration: float | None = None,
               settle: float | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """Tune every config for every lambda; returns the front rows (also front.csv).
    ``iterations``, ``duration``, ``settle``: override every config's (``override``)."""
    spec = load_pareto_config(path)
    configs = [override(c, iterations, duration, settle) for c in spec.configs]
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for cfg in configs:
        summary = run_tune(cfg, out / cfg.controller, resume=resume, progress=progress,
                           lambdas=spec.lambdas)  # fmt: skip
        scen = cfg.scenarios[0].name
        m0 = summary["runs"][0]["initial_metrics"][scen]  # start 0: gains.initial
        rows.append({"controller": cfg.controller, "kind": "untuned", "lambda": "",
                     "eta_ess_K": m0["eta_ess_K"], "p_sys_W": m0["p_sys_W"],
                     "rms_error_settled_K": m0["rms_error_settled_K"], "J": ""})  # fmt: skip
        for lam in spec.lambdas:
            r = min((x for x in summary["runs"] if x["lambda"] == lam), key=lambda x: x["J"])
            m = r["metrics"][scen]
            rows.append({"controller": cfg.controller, "kind": "tuned", "lambda": r["lambda"],
                         "start": r["start"], "eta_ess_K": m["eta_ess_K"], "p_sys_W": m["p_sys_W"],
                         "rms_error_settled_K": m["rms_error_settled_K"], "J": r["J"],
                         **{f"gain_{k}": v for k, v in r["gains"].items()}})  # fmt: skip
    for c, (e, p) in TABLE3.items():
        rows.append({"controller": c, "kind": "paper Table 3", "lambda": "", "eta_ess_K": e,
                     "p_sys_W": p, "rms_error_settled_K": "", "J": ""})  # fmt: skip
    mark_dominated(rows)
    write_front(rows, out, spec.configs[0].scenarios[0].name)
    return rows


def mark_dominated(rows: list[dict[str, Any]]) -> None:
    """``dominated``: another tuned point of the same controller has both lower |eta_ess|
    and lower P_sys."""
    for r in rows:
        r["dominated"] = r["kind"] == "tuned" and any(
            o is not r and o["kind"] == "tuned" and o["controller"] == r["controller"]
            and o["eta_ess_K"] <= r["eta_ess_K"] and o["p_sys_W"] <= r["p_sys_W"]
            and (o["eta_ess_K"], o["p_sys_W"]) != (r["eta_ess_K"], r["p_sys_W"])
            for o in rows)  # fmt: skip
