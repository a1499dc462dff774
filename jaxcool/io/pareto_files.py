"""``jaxcool pareto``: tune each controller for a batch of power weights lambda and write the
front of |eta_ess| against P_sys (front.csv, front.png), with the paper's Table 3 points and the
untuned defaults on the same plot.

Every start of a tuning config (``gains.initial`` and each ``[[gains.starts]]``) is tuned for
every lambda, all in one vmapped batch, and each lambda's point is its best start (lowest J):
the cost has more than one basin (from the backstepping defaults, descent lowers K_e toward a
~1 K optimum; from K_e = 12000 W/K it raises K_e toward ~0.2 K), so one start per lambda would
trace the front of whichever basin it starts in."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path
from typing import Any

from .files import read_toml, write_json

#: Table 3 of the paper (test two): |eta_ess| [K], P_sys [W].
TABLE3 = {"backstepping": (0.7, 165.2), "pid": (1.2, 160.5), "pwm": (2.2, 127.9)}
_ALLOWED = {"configs", "lambdas", "iterations"}


def load_pareto_config(path: str | Path) -> dict[str, Any]:
    """Validate a Pareto config: ``configs`` (tuning configs, relative to this file),
    ``lambdas`` (>= 0), optional ``iterations``."""
    from ..tuning import ConfigError, load_config

    data = read_toml(path)
    unknown = set(data) - _ALLOWED
    if unknown:
        raise ConfigError(f"{path}: unknown field(s) {', '.join(sorted(unknown))}; valid: "
                          f"{', '.join(sorted(_ALLOWED))}")  # fmt: skip
    cfgs = data.get("configs")
    if not isinstance(cfgs, list) or not cfgs:
        raise ConfigError(f"{path}: configs must be a non-empty list of tuning config files")
    lams = data.get("lambdas")
    if (not isinstance(lams, list) or not lams
            or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not x >= 0 for x in lams)):
        raise ConfigError(f"{path}: lambdas = {lams!r} must be a non-empty list of numbers >= 0")
    it = data.get("iterations")
    if it is not None and (not isinstance(it, int) or isinstance(it, bool) or it < 1):
        raise ConfigError(f"{path}: iterations = {it!r} must be an integer >= 1")
    tune_cfgs = []
    for c in cfgs:
        p = Path(c) if Path(c).is_absolute() else Path(path).parent / c
        cfg = load_config(p)
        cfg = dataclasses.replace(cfg, iterations=it or cfg.iterations)
        tune_cfgs.append(cfg)
    return {"configs": tune_cfgs, "lambdas": tuple(float(x) for x in lams)}


def run_pareto(path: str | Path, out: Path, resume: bool = False, progress: bool = True
               ) -> list[dict[str, Any]]:  # fmt: skip
    """Tune every config for every lambda; returns the front rows (also front.csv)."""
    from .tuning_files import run_tune

    spec = load_pareto_config(path)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for cfg in spec["configs"]:
        sub = out / cfg.controller
        summary = run_tune(cfg, sub, resume=resume, progress=progress, lambdas=spec["lambdas"])
        scen = cfg.scenarios[0].name
        first = summary["runs"][0]  # start 0 = gains.initial (the defaults unless set)
        m0 = first["initial_metrics"][scen]
        rows.append({"controller": cfg.controller, "kind": "untuned", "lambda": "",
                     "eta_ess_K": m0["eta_ess_K"], "p_sys_W": m0["p_sys_W"],
                     "rms_error_settled_K": m0["rms_error_settled_K"], "J": ""})  # fmt: skip
        for lam in spec["lambdas"]:
            r = min((x for x in summary["runs"] if x["lambda"] == lam), key=lambda x: x["J"])
            m = r["metrics"][scen]
            rows.append({"controller": cfg.controller, "kind": "tuned", "lambda": r["lambda"],
                         "start": r["start"], "eta_ess_K": m["eta_ess_K"], "p_sys_W": m["p_sys_W"],
                         "rms_error_settled_K": m["rms_error_settled_K"], "J": r["J"],
                         **{f"gain_{k}": v for k, v in r["gains"].items()}})  # fmt: skip
    for c, (e, p) in TABLE3.items():
        rows.append({"controller": c, "kind": "paper Table 3", "lambda": "", "eta_ess_K": e,
                     "p_sys_W": p, "rms_error_settled_K": "", "J": ""})  # fmt: skip
    _mark_dominated(rows)
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    with open(out / "front.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    write_json(out / "front.json", rows)
    from .plots_tuning import plot_front

    plot_front(rows, out / "front.png", spec["configs"][0].scenarios[0].name)
    return rows


def _mark_dominated(rows: list[dict[str, Any]]) -> None:
    """``dominated``: another tuned point of the same controller has both lower |eta_ess|
    and lower P_sys."""
    for r in rows:
        r["dominated"] = r["kind"] == "tuned" and any(
            o is not r and o["kind"] == "tuned" and o["controller"] == r["controller"]
            and o["eta_ess_K"] <= r["eta_ess_K"] and o["p_sys_W"] <= r["p_sys_W"]
            and (o["eta_ess_K"], o["p_sys_W"]) != (r["eta_ess_K"], r["p_sys_W"])
            for o in rows)  # fmt: skip
