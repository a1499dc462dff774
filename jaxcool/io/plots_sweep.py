"""PNG plots of a Monte Carlo sweep (matplotlib, Agg backend): metric histograms, the T_e
percentile envelope over time, and which sampled quantities drive the worst cases."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .plots import legend_outside, save_figure  # noqa: E402

_LABELS = {"eta_ess_K": r"$|\eta_{ess}|$ [K]", "rms_error_settled_K": "settled RMS error [K]",
           "p_sys_W": "$P_{sys}$ [W]"}  # fmt: skip


def plot_sweep(result: Any, summary: dict[str, Any], env: dict[str, Any], out: Path,
               title: str) -> list[Path]:  # fmt: skip
    """histograms.png, envelope.png and drivers.png for a ``jaxcool.sweep.SweepResult``."""
    paths: list[Path] = []
    ok = ~result.failed
    n_failed = int(result.failed.sum())
    note = f" ({n_failed} failed, excluded)" if n_failed else ""

    fig, axes = plt.subplots(1, len(_LABELS), figsize=(12, 3.6))
    for ax, (name, label) in zip(axes, _LABELS.items(), strict=True):
        v = np.asarray(result.metrics[name], float)[ok]
        v = v[np.isfinite(v)]
        if v.size:
            ax.hist(v, bins=max(5, min(50, int(np.sqrt(v.size)) * 2)), color="C0", alpha=0.8)
            s = summary[name]
            for key, style in (("p50", "-"), ("p95", "--"), ("worst", ":")):
                ax.axvline(s[key], color="k", ls=style, lw=1, label=f"{key} {s[key]:.3g}")
            # above the bars, outside the data
            ax.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=3,
                      frameon=False, handlelength=1.5)  # fmt: skip
        ax.set_xlabel(label)
    axes[0].set_ylabel("samples")
    save_figure(fig, out, "histograms.png", title + note, paths)

    fig, ax = plt.subplots(figsize=(8, 4))
    t = env["t_s"]
    if np.isfinite(env["p50"]).any():
        ax.fill_between(t, env["min"], env["max"], color="C0", alpha=0.12, label="min-max")
        ax.fill_between(t, env["p5"], env["p95"], color="C0", alpha=0.25, label="p5-p95")
        ax.fill_between(t, env["p25"], env["p75"], color="C0", alpha=0.45, label="p25-p75")
        ax.plot(t, env["p50"], color="C0", lw=1.2, label="median")
    ax.plot(t, env["T_ed_K"], "k--", lw=1, label="$T_{ed}$ (nominal)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("$T_e$ [K]")
    legend_outside(ax)
    save_figure(fig, out, "envelope.png", title + note, paths)

    rho = summary["spearman_eta_ess"]
    names = sorted(rho, key=lambda k: -abs(rho[k]) if np.isfinite(rho[k]) else 0.0)
    sens = summary.get("sensitivity")
    ncols = 2 if sens and sens["per_std"] else 1
    fig, axes = plt.subplots(1, ncols, figsize=(6 * ncols, 0.35 * len(names) + 1.6), squeeze=False)
    y = np.arange(len(names))
    vals = np.array([rho[k] for k in names], float)
    axes[0, 0].barh(y, np.nan_to_num(vals), color=np.where(vals >= 0, "C3", "C0"))
    axes[0, 0].set_yticks(y, names, fontsize=8)
    axes[0, 0].invert_yaxis()
    axes[0, 0].axvline(0, color="k", lw=0.8)
    axes[0, 0].set_xlim(-1, 1)
    axes[0, 0].set_xlabel(r"Spearman $\rho$ with $|\eta_{ess}|$")
    if ncols == 2:
        per = {k: np.asarray(v, float) for k, v in sens["per_std"].items()}
        sn = [k for k in names if k in per]
        ys = np.arange(len(sn))
        mean = np.array([np.mean(per[k]) for k in sn])
        axes[0, 1].barh(ys, mean, color="C2")
        for j, k in enumerate(sn):
            axes[0, 1].plot(per[k], np.full(per[k].shape, j), "k.", ms=3)
        axes[0, 1].set_yticks(ys, sn, fontsize=8)
        axes[0, 1].invert_yaxis()
        axes[0, 1].axvline(0, color="k", lw=0.8)
        axes[0, 1].set_xlabel(f"d {sens['metric']} per 1 std of the quantity "
                              f"({len(sens['index'])} worst samples)")  # fmt: skip
    save_figure(fig, out, "drivers.png", title, paths)
    return paths
