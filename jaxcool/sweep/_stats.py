"""Statistics of a sweep, NaN-safe (failed samples are excluded): percentiles and the worst
case of the headline metrics, the T_e envelope, and Spearman rank correlations."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ._result import SweepResult

#: Metrics that summaries report (mean, percentiles and worst: the largest value).
SUMMARY_METRICS = ("eta_ess_K", "rms_error_settled_K", "p_sys_W")
#: Percentiles of the T_e envelope [%].
ENVELOPE_PERCENTILES = (1.0, 5.0, 25.0, 50.0, 75.0, 95.0, 99.0)


def ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 1..n with ties given their average rank."""
    order = np.argsort(x, kind="stable")
    xs = x[order]
    ranks = np.empty(len(x))
    i = 0
    while i < len(x):
        j = i
        while j + 1 < len(x) and xs[j + 1] == xs[i]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2 + 1
        i = j + 1
    return ranks


def spearman(x: Any, y: Any) -> float:
    """Spearman rank correlation over the pairs where both are finite (NaN if < 3 pairs or a
    constant column)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3:
        return math.nan
    rx, ry = ranks(x[ok]), ranks(y[ok])
    rx, ry = rx - rx.mean(), ry - ry.mean()
    den = math.sqrt(float(np.sum(rx * rx) * np.sum(ry * ry)))
    return float(np.sum(rx * ry) / den) if den > 0 else math.nan


def stats(x: Any, ok: Any) -> dict[str, float]:
    """mean, p50, p90, p95, p99 and worst (max) of ``x`` over ``ok`` and finite (NaN if none)."""
    x = np.asarray(x, float)
    good = np.asarray(ok, bool) & np.isfinite(x)
    keys = ("mean", "p50", "p90", "p95", "p99", "worst")
    if not good.any():
        return {k: math.nan for k in keys} | {"worst_index": -1}
    v = x[good]
    q = np.percentile(v, [50, 90, 95, 99])
    return {"mean": float(v.mean()), "p50": float(q[0]), "p90": float(q[1]),
            "p95": float(q[2]), "p99": float(q[3]), "worst": float(v.max()),
            "worst_index": int(np.flatnonzero(good)[np.argmax(v)])}  # fmt: skip


def envelope(result: SweepResult, percentiles: tuple = ENVELOPE_PERCENTILES) -> dict[str, Any]:
    """T_e percentiles over the finite samples at each envelope time [K], plus min and max."""
    T = result.T_e[~result.failed]
    out: dict[str, Any] = {"t_s": result.t, "T_ed_K": result.T_ed}
    if T.shape[0] == 0:
        nan = np.full(result.t.shape, np.nan)
        return out | {f"p{p:g}": nan for p in percentiles} | {"min": nan, "max": nan}
    q = np.percentile(T, percentiles, axis=0)
    out |= {f"p{p:g}": q[i] for i, p in enumerate(percentiles)}
    return out | {"min": T.min(axis=0), "max": T.max(axis=0)}


def summarize(result: SweepResult) -> dict[str, Any]:
    """The sweep's summary: stats of ``SUMMARY_METRICS`` over the finite samples (``worst_index``
    is the sample index), failure count, Spearman correlation of each sampled quantity with
    eta_ess (the drivers of the worst cases), and the gradient sensitivity if computed."""
    ok = ~result.failed
    out: dict[str, Any] = {"n": int(result.index.size), "n_failed": int(result.failed.sum()),
                           "failed_indices": result.index[result.failed].tolist()}  # fmt: skip
    for name in SUMMARY_METRICS:
        s = stats(result.metrics[name], ok)
        if s["worst_index"] >= 0:
            s["worst_index"] = int(result.index[s["worst_index"]])
        out[name] = s
    eta = np.where(ok, result.metrics["eta_ess_K"], np.nan)
    out["spearman_eta_ess"] = {k: spearman(v, eta) for k, v in result.values.items()}
    if result.sensitivity is not None:
        sens = result.sensitivity
        out["sensitivity"] = {"metric": sens["metric"], "index": np.asarray(sens["index"]).tolist(),
                              "grad": {k: v.tolist() for k, v in sens["grad"].items()},
                              "per_std": {k: v.tolist() for k, v in sens["per_std"].items()}}  # fmt: skip
    out["info"] = dict(result.info)
    return out
