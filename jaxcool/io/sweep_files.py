"""The files of a Monte Carlo sweep: samples.csv, summary.json, envelope.npz, config.toml and
the PNG plots, from the arrays and summaries the sweep hands over."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np

from .files import write_json, write_toml
from .outdir import atomic_write, write_npz


def _csv_cell(v: Any) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return repr(float(v))


def write_sweep_files(result: Any, summary: dict[str, Any], env: dict[str, Any], out: Path,
                      config: dict[str, Any] | None = None, plots: bool = True) -> None:  # fmt: skip
    """``samples.csv``: one row per sample of ``result`` (a ``jaxcool.sweep.SweepResult``):
    index, sampled values (SI), metrics, status, failed. ``summary.json``: ``summary``.
    ``envelope.npz``: ``env`` and the decimated T_e of every sample (``T_e_K``, NaN rows for
    failed ones). ``config.toml``: ``config`` if given. PNG plots unless ``plots`` is false."""
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "samples.csv", lambda p: _write_samples(p, result))
    write_json(out / "summary.json", summary)
    T_e = np.where(result.failed[:, None], np.nan, result.T_e)
    write_npz(out / "envelope.npz", T_e_K=T_e, index=result.index,
              **{k: np.asarray(v) for k, v in env.items()})  # fmt: skip
    if config is not None:
        write_toml(out / "config.toml", config)
    if plots:
        from .plots_sweep import plot_sweep  # deferred: matplotlib loads only to draw

        title = (
            f"{result.info.get('scenario', '')} | {result.info.get('plant', '')} | "
            f"{result.info.get('controller', '')} | N = {result.index.size}"
        )
        plot_sweep(result, summary, env, out, title)


def _write_samples(path: Path, result: Any) -> None:
    metric_names = list(result.metrics)
    status_names = list(result.status)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["index", *result.values, "noise_scale", *metric_names, *status_names,
                    "failed"])  # fmt: skip
        for r in range(result.index.size):
            w.writerow([_csv_cell(result.index[r]),
                        *(_csv_cell(v[r]) for v in result.values.values()),
                        _csv_cell(result.noise_scale[r]),
                        *(_csv_cell(result.metrics[k][r]) for k in metric_names),
                        *(_csv_cell(result.status[k][r]) for k in status_names),
                        _csv_cell(result.failed[r])])  # fmt: skip
