"""The tuning driver: a run on disk (progress, history, checkpoints, resume), its final
evaluation and summary (``best_gains.json``), plots, and the robust variant.

``--resume`` refuses a checkpoint written by a different config and says which field differs;
the PRNG state is the iteration (``_optimize``), so a resumed run ends bit-identical to an
uninterrupted one. Files are written by ``jaxcool.io``; this module decides what they hold.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from .._params import flatten_dict
from .._simulate import hydraulic_power
from ..io.files import dumps_toml, to_python, write_json
from ..io.tuning_files import CHECKPOINT_DIR, load_checkpoint, save_checkpoint, write_history
from ..setup import scenario_params
from ._config import TuneConfig
from ._optimize import state_from_arrays, state_to_arrays
from ._robust import RobustSpec, load_robust, robust_to_dict
from ._run import (
    Setup,
    build,
    final_evaluation,
    initial_state,
    iterate,
    new_record,
    scenario_metrics,
    trajectories,
)


def _stderr(message: str) -> None:
    print(message, file=sys.stderr)


def _check_same_config(out: Path, saved: dict[str, Any], config: dict[str, Any]) -> None:
    a, b = flatten_dict(saved), flatten_dict(json.loads(json.dumps(config)))
    diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    if diff:
        k = diff[0]
        raise ValueError(f"--resume: the checkpoint in {out / CHECKPOINT_DIR} was written by a "
                         f"different config ({k}: checkpoint {a.get(k)!r}, config {b.get(k)!r}); "
                         "use the same config or a new --out")  # fmt: skip


def run_tune(cfg: TuneConfig, out: Path, resume: bool = False, progress: bool = True,
             lambdas: tuple[float, ...] | None = None, stop_after: int | None = None,
             plots: bool = True, robust: RobustSpec | None = None,
             notify: Callable[[str], None] = _stderr) -> dict[str, Any]:  # fmt: skip
    """Run (or resume) the tuning of ``cfg`` into ``out``; returns the summary (also written
    to ``best_gains.json``). ``stop_after``: stop once this many steps are done (tests);
    ``notify``: where the setup's notices and rejected-step messages go."""
    out.mkdir(parents=True, exist_ok=True)
    setup = build(cfg, lambdas=lambdas, robust=robust)
    for note in setup.notices:
        notify(f"note: {note}")
    config = to_python(cfg.to_dict())
    if lambdas:
        config["pareto"] = {"lambdas": list(lambdas)}
    if robust is not None:
        config["robust"] = to_python(robust_to_dict(robust))
    (out / "config.toml").write_text(dumps_toml(config))
    state = initial_state(setup)
    record = new_record(setup)
    if resume:
        arrays, saved, record = load_checkpoint(out)
        _check_same_config(out, saved, config)
        state = state_from_arrays(state, arrays)
    done = int(state.iteration)
    total = cfg.iterations
    bar = None
    if progress:
        from tqdm import tqdm  # deferred: only a run with a progress bar needs it

        bar = tqdm(total=total, initial=done, desc="tune", unit="it", file=sys.stderr,
                   dynamic_ncols=True)  # fmt: skip

    def save(st: Any) -> None:
        save_checkpoint(out, state_to_arrays(st), record, config)
        write_history(out / "history.csv", record["history"])

    latest = {"state": state}

    def on_step(st: Any, rows: list[dict[str, Any]], msgs: list[str]) -> bool:
        latest["state"] = st
        best = min(rows, key=lambda r: r["J"] if r["accepted"] else float("inf"))
        for m in msgs:
            (bar.write if bar else notify)(m)
        if bar:
            bar.set_postfix(J=f"{best['J']:.4g}", eta_ess=f"{best['eta_ess_K']:.3f}K",
                            P_sys=f"{best['p_sys_W']:.1f}W", grad=f"{best['grad_norm']:.2g}")  # fmt: skip
            bar.update(1)
        it = int(st.iteration)
        if it % cfg.checkpoint_every == 0 or it == total:
            save(st)
        return stop_after is not None and it >= stop_after

    try:
        state = iterate(setup, state, record, total, on_step=on_step)
    except KeyboardInterrupt:
        if bar:
            bar.close()
        # Save the last completed step. A step interrupted after its rows were recorded is
        # dropped from the history; resuming redoes it with the same keys, so the same result.
        st = latest["state"]
        it = int(st.iteration)
        record["history"] = [r for r in record["history"] if r["iteration"] < it]
        save(st)
        notify(f"interrupted after {it} of {total} iterations; checkpoint in "
               f"{out / CHECKPOINT_DIR}; continue with --resume")  # fmt: skip
        raise
    if bar:
        bar.close()
    save(state)
    if int(state.iteration) < total:
        return {"stopped_at": int(state.iteration)}
    return finish(setup, state, record, out, plots=plots)


def finish(setup: Setup, state: Any, record: dict[str, Any], out: Path, plots: bool = True
           ) -> dict[str, Any]:  # fmt: skip
    """Pick each run's gains (its best evaluated point or its final point, whichever has the
    lower cost on a fixed evaluation key), write best_gains.json and plots."""
    eval_key = jax.random.PRNGKey(setup.cfg.seed + 10_000)
    final = np.asarray(state.theta)
    best = np.asarray(record["best_theta"])
    J_init, aux_init = final_evaluation(setup, setup.theta0, eval_key)
    J_fin, aux_fin = final_evaluation(setup, final, eval_key)
    J_best, aux_best = final_evaluation(setup, best, eval_key)
    runs = []
    thetas = []
    for r, run in enumerate(setup.runs):
        use_best = J_best[r] < J_fin[r]
        th = best[r] if use_best else final[r]
        thetas.append(th)
        runs.append({
            **run, "J": float(J_best[r] if use_best else J_fin[r]), "J_initial": float(J_init[r]),
            "picked": "best iterate" if use_best else "final iterate",
            "gains": setup.gains_dict(th), "initial_gains": setup.gains_dict(setup.theta0[r]),
            "metrics": scenario_metrics(setup, aux_best if use_best else aux_fin, r),
            "initial_metrics": scenario_metrics(setup, aux_init, r),
            "rejected_steps": record["rejected"][r],
        })  # fmt: skip
    i_best = int(np.argmin([r["J"] for r in runs]))
    cfg = setup.cfg
    summary = {
        "controller": cfg.controller, "plant": cfg.plant,
        "tuned": list(setup.problem.tune), "gradient": setup.mode,
        "iterations": int(state.iteration), "best_run": i_best,
        "gains": runs[i_best]["gains"], "J": runs[i_best]["J"],
        "J_initial": runs[i_best]["J_initial"], "metrics": runs[i_best]["metrics"],
        "initial_metrics": runs[i_best]["initial_metrics"], "runs": runs,
        "evaluation": f"noise key PRNGKey({cfg.seed + 10_000}), "
                      f"{cfg.noise_keys} realisation(s), noise {'on' if cfg.noise else 'off'}",
    }  # fmt: skip
    write_json(out / "best_gains.json", summary)
    if plots:
        # deferred: matplotlib loads only when plots are drawn
        from ..io.plots_tuning import plot_cost_history, plot_tuned_vs_initial

        plot_cost_history(record["history"], out / "cost_history.png")
        # the tuned gains as reported (rounded through best_gains.json's floats)
        tuned = np.log([runs[i_best]["gains"][n] for n in setup.problem.tune])
        curves = {"initial": _curves(setup, setup.theta0[i_best], eval_key),
                  "tuned": _curves(setup, tuned, eval_key)}  # fmt: skip
        plot_tuned_vs_initial(curves, [float(sc.settle) for sc in setup.data.scenarios],
                              list(setup.scenario_names), out / "tuned_vs_initial.png")  # fmt: skip
    return summary


def _curves(setup: Setup, theta: Any, key: Any) -> list[dict[str, np.ndarray]]:
    """Per scenario: t, T_e, T_ed [K] and the hydraulic power [W] at log-gains ``theta``."""
    out = []
    for sc, tr in zip(setup.data.scenarios, trajectories(setup, theta, key), strict=True):
        p = scenario_params(setup.data.params, sc)
        out.append({"t": np.asarray(tr.t), "T_e": np.asarray(tr.T_e), "T_ed": np.asarray(tr.T_ed),
                    "power": np.asarray(hydraulic_power(setup.problem.plant, tr, p)),
                    "save_dt": float(tr.save_dt)})  # fmt: skip
    return out


def run_robust(cfg: TuneConfig, risk_path: str | Path, out: Path, resume: bool = False,
               progress: bool = True) -> dict[str, Any]:  # fmt: skip
    """``jaxcool tune --robust``: the tuning run of ``cfg`` with J = risk over samples."""
    rs = load_robust(risk_path)
    out.mkdir(parents=True, exist_ok=True)
    d = robust_to_dict(rs)
    unc = d.pop("uncertainty")
    (out / "risk.toml").write_text(dumps_toml(to_python({"risk": d, "uncertainty": unc})))
    return run_tune(cfg, out, resume=resume, progress=progress, robust=rs)
