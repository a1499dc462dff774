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


def indexed_stats(result: SweepResult, x: Any, ok: Any) -> dict[str, float]:
    """``stats`` with ``worst_index`` as the sample index of ``result`` (-1 if none)."""
    s = stats(x, ok)
    if s["worst_index"] >= 0:
        s["worst_index"] = int(result.index[s["worst_index"]])
    return s


#: Below this [K], excess = eta_ess - bound < 0 is rounding (the two peaks are ~1e-13 K apart
#: when the controller under test is itself the open-valve command).
EXCESS_ROUNDING_K = 1e-9


def bound_summary(result: SweepResult) -> dict[str, Any]:
    """``bound_K`` and ``excess_K`` stats over the sound samples whose open-valve run is sound
    too (``excess_K`` adds its ``min``), and ``bound``: the capacity-limited samples (bound > 0,
    over every sample whose open-valve run is sound, the closed loop's failures included), the
    open-valve runs that failed, the sound samples with eta_ess below their bound, and the
    twin's compile and run seconds."""
    b = np.asarray(result.metrics["bound_K"], float)
    e = np.asarray(result.metrics["excess_K"], float)
    have = np.isfinite(b)
    ok = ~result.failed & have
    out = {"bound_K": indexed_stats(result, b, ok), "excess_K": indexed_stats(result, e, ok)}
    out["excess_K"]["min"] = float(e[ok].min()) if ok.any() else math.nan
    limited = have & (np.where(have, b, 0.0) > 0.0)
    info = result.info
    out["bound"] = {
        "n_capacity_limited": int(limited.sum()),
        "capacity_limited_indices": result.index[limited].tolist(),
        "n_capacity_limited_sound": int((limited & ~result.failed).sum()),
        "n_failed": int((~have).sum()), "failed_indices": result.index[~have].tolist(),
        "n_excess_negative": int((ok & (e < -EXCESS_ROUNDING_K)).sum()),
        "compile_s": float(info.get("bound_compile_s", math.nan)),
        "run_s": float(info.get("bound_run_s", math.nan)),
    }  # fmt: skip
    return out


def summarize(result: SweepResult) -> dict[str, Any]:
    """The sweep's summary: stats of ``SUMMARY_METRICS`` over the finite samples (``worst_index``
    is the sample index), failure count, Spearman correlation of each sampled quantity with
    eta_ess (the drivers of the worst cases), the open-valve bound and excess error if computed
    (``bound_summary``), and the gradient sensitivity if computed."""
    ok = ~result.failed
    out: dict[str, Any] = {"n": int(result.index.size), "n_failed": int(result.failed.sum()),
                           "failed_indices": result.index[result.failed].tolist()}  # fmt: skip
    for name in SUMMARY_METRICS:
        out[name] = indexed_stats(result, result.metrics[name], ok)
    if "bound_K" in result.metrics:
        out |= bound_summary(result)
    eta = np.where(ok, result.metrics["eta_ess_K"], np.nan)
    out["spearman_eta_ess"] = {k: spearman(v, eta) for k, v in result.values.items()}
    if result.sensitivity is not None:
        sens = result.sensitivity
        out["sensitivity"] = {"metric": sens["metric"], "index": np.asarray(sens["index"]).tolist(),
                              "grad": {k: v.tolist() for k, v in sens["grad"].items()},
                              "per_std": {k: v.tolist() for k, v in sens["per_std"].items()}}  # fmt: skip
    out["info"] = dict(result.info)
    return out
