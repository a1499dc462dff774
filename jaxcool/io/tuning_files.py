"""A tuning run on disk: progress bar, history CSV, checkpoints and resume, best_gains.json, plots.

``DIR/checkpoint/`` holds ``state.npz`` (log-gains, optimiser state, step scales, iteration:
the PRNG state is the iteration, see ``jaxcool.tuning._optimize``) and ``record.json`` (history
rows, each run's best point, the config it belongs to). Both are written to a temporary name and
renamed, so a run killed at any moment leaves the previous checkpoint intact. ``--resume``
refuses a checkpoint written by a different config and says which field differs.
"""

from __future__ import annotations

import csv
import json
import os
import sys
from pathlib import Path
from typing import Any

import jax
import numpy as np

from .files import dumps_toml, to_python, write_json

CHECKPOINT_DIR = "checkpoint"


def _atomic_write(path: Path, write: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def save_checkpoint(out: Path, state: Any, record: dict[str, Any], config: dict[str, Any]) -> None:
    from ..tuning._optimize import state_to_arrays

    d = out / CHECKPOINT_DIR
    d.mkdir(parents=True, exist_ok=True)

    def npz(p: Path) -> None:
        with open(p, "wb") as f:
            np.savez(f, **state_to_arrays(state))

    _atomic_write(d / "state.npz", npz)
    # json writes floats with repr, which reads back bit-exactly.
    _atomic_write(d / "record.json",
                  lambda p: p.write_text(json.dumps({"config": config, "record": record})))


def load_checkpoint(out: Path, template: Any, config: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
    """(state, record) from ``out/checkpoint``; ``ValueError`` if missing or from another config."""
    from ..tuning._optimize import state_from_arrays

    d = out / CHECKPOINT_DIR
    if not (d / "state.npz").exists() or not (d / "record.json").exists():
        raise ValueError(f"--resume: no checkpoint in {d} (run without --resume to start)")
    saved = json.loads((d / "record.json").read_text())
    from .._params import flatten_dict

    a, b = flatten_dict(saved["config"]), flatten_dict(json.loads(json.dumps(config)))
    diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    if diff:
        k = diff[0]
        raise ValueError(f"--resume: the checkpoint in {d} was written by a different config "
                         f"({k}: checkpoint {a.get(k)!r}, config {b.get(k)!r}); "
                         "use the same config or a new --out")  # fmt: skip
    with np.load(d / "state.npz") as z:
        arrays = {k: z[k] for k in z.files}
    return state_from_arrays(template, arrays), saved["record"]


def write_history(path: Path, rows: list[dict[str, Any]]) -> None:
    if not rows:
        return
    fields = list(rows[0])

    def w(p: Path) -> None:
        with open(p, "w", newline="") as f:
            wr = csv.DictWriter(f, fieldnames=fields)
            wr.writeheader()
            wr.writerows(rows)

    _atomic_write(path, w)


def run_tune(cfg: Any, out: Path, resume: bool = False, progress: bool = True,
             lambdas: tuple[float, ...] | None = None, stop_after: int | None = None,
             plots: bool = True, robust: Any = None) -> dict[str, Any]:  # fmt: skip
    """Run (or resume) the tuning of ``cfg`` into ``out``; returns the summary (also written
    to ``best_gains.json``). ``stop_after``: stop once this many steps are done (tests)."""
    from ..tuning import _run

    out.mkdir(parents=True, exist_ok=True)
    setup = _run.build(cfg, lambdas=lambdas, robust=robust)
    config = to_python(cfg.to_dict())
    if lambdas:
        config["pareto"] = {"lambdas": list(lambdas)}
    if robust is not None:
        from ..uncertainty import spec_to_dict

        config["robust"] = to_python({
            "measure": robust.measure, "alpha": robust.alpha, "k": robust.k,
            "samples": robust.samples, "failure_penalty": robust.failure_penalty,
            "uncertainty": spec_to_dict(robust.spec)})  # fmt: skip
    (out / "config.toml").write_text(dumps_toml(config))
    state = _run.initial_state(setup)
    record = _run.new_record(setup)
    if resume:
        state, record = load_checkpoint(out, state, config)
    done = int(state.iteration)
    total = cfg.iterations
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=done, desc="tune", unit="it", file=sys.stderr,
                   dynamic_ncols=True)  # fmt: skip

    latest = {"state": state}

    def on_step(st: Any, rows: list[dict[str, Any]], msgs: list[str]) -> bool:
        latest["state"] = st
        best = min(rows, key=lambda r: r["J"] if r["accepted"] else float("inf"))
        for m in msgs:
            (bar.write if bar else print)(m)
        if bar:
            bar.set_postfix(J=f"{best['J']:.4g}", eta_ess=f"{best['eta_ess_K']:.3f}K",
                            P_sys=f"{best['p_sys_W']:.1f}W", grad=f"{best['grad_norm']:.2g}")  # fmt: skip
            bar.update(1)
        it = int(st.iteration)
        if it % cfg.checkpoint_every == 0 or it == total:
            save_checkpoint(out, st, record, config)
            write_history(out / "history.csv", record["history"])
        return stop_after is not None and it >= stop_after

    try:
        state = _run.iterate(setup, state, record, total, on_step=on_step)
    except KeyboardInterrupt:
        if bar:
            bar.close()
        # Save the last completed step. A step interrupted after its rows were recorded is
        # dropped from the history; resuming redoes it with the same keys, so the same result.
        st = latest["state"]
        it = int(st.iteration)
        record["history"] = [r for r in record["history"] if r["iteration"] < it]
        save_checkpoint(out, st, record, config)
        write_history(out / "history.csv", record["history"])
        print(f"interrupted after {it} of {total} iterations; checkpoint in "
              f"{out / CHECKPOINT_DIR}; continue with --resume", file=sys.stderr)
        raise
    if bar:
        bar.close()
    save_checkpoint(out, state, record, config)
    write_history(out / "history.csv", record["history"])
    if int(state.iteration) < total:
        return {"stopped_at": int(state.iteration)}
    return finish(setup, state, record, out, plots=plots)


def finish(setup: Any, state: Any, record: dict[str, Any], out: Path, plots: bool = True
           ) -> dict[str, Any]:  # fmt: skip
    """Pick each run's gains (its best evaluated point or its final point, whichever has the
    lower cost on a fixed evaluation key), write best_gains.json, metrics.json and plots."""
    from ..tuning import _run

    eval_key = jax.random.PRNGKey(setup.cfg.seed + 10_000)
    final = np.asarray(state.theta)
    best = np.asarray(record["best_theta"])
    J_init, aux_init = _run.final_evaluation(setup, setup.theta0, eval_key)
    J_fin, aux_fin = _run.final_evaluation(setup, final, eval_key)
    J_best, aux_best = _run.final_evaluation(setup, best, eval_key)
    runs = []
    for r, run in enumerate(setup.runs):
        use_best = J_best[r] < J_fin[r]
        th = best[r] if use_best else final[r]
        aux = aux_best if use_best else aux_fin
        J = J_best[r] if use_best else J_fin[r]
        runs.append({
            **run, "J": float(J), "J_initial": float(J_init[r]),
            "picked": "best iterate" if use_best else "final iterate",
            "gains": setup.gains_dict(th), "initial_gains": setup.gains_dict(setup.theta0[r]),
            "metrics": _scenario_metrics(setup, aux, r),
            "initial_metrics": _scenario_metrics(setup, aux_init, r),
            "rejected_steps": record["rejected"][r],
        })  # fmt: skip
    i_best = int(np.argmin([r["J"] for r in runs]))
    summary = {
        "controller": setup.cfg.controller, "plant": setup.cfg.plant,
        "tuned": list(setup.problem.tune), "gradient": setup.mode,
        "iterations": int(state.iteration), "best_run": i_best,
        "gains": runs[i_best]["gains"], "J": runs[i_best]["J"],
        "J_initial": runs[i_best]["J_initial"], "metrics": runs[i_best]["metrics"],
        "initial_metrics": runs[i_best]["initial_metrics"], "runs": runs,
        "evaluation": f"noise key PRNGKey({setup.cfg.seed + 10_000}), "
                      f"{setup.cfg.noise_keys} realisation(s), noise {'on' if setup.cfg.noise else 'off'}",
    }  # fmt: skip
    write_json(out / "best_gains.json", summary)
    if plots:
        from .plots_tuning import plot_cost_history, plot_tuned_vs_initial

        plot_cost_history(record["history"], out / "cost_history.png")
        plot_tuned_vs_initial(setup, setup.theta0[i_best],
                              np.asarray(_theta_of(setup, runs[i_best]["gains"])),
                              out / "tuned_vs_initial.png")
    return summary


def _theta_of(setup: Any, gains: dict[str, float]) -> list[float]:
    return [float(np.log(gains[n])) for n in setup.problem.tune]


def _scenario_metrics(setup: Any, aux: dict[str, Any], r: int) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for i, name in enumerate(setup.scenario_names):
        pre = f"s{i}/"
        out[name] = {k[len(pre):]: float(v[r]) for k, v in aux.items() if k.startswith(pre)}
    return out


def load_gains_file(path: str | Path) -> dict[str, float]:
    """The ``gains`` table of a ``best_gains.json`` (or any JSON with a top-level ``gains``)."""
    data = json.loads(Path(path).read_text())
    if not isinstance(data, dict) or not isinstance(data.get("gains"), dict):
        raise ValueError(f"{path}: expected a JSON object with a 'gains' table")
    return {k: float(v) for k, v in data["gains"].items()}
