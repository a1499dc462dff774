"""PNG plots of a tuning run: the cost history and tuned vs initial trajectories."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .files import save_png  # noqa: E402
from .plots import legend_outside, moving_mean  # noqa: E402


def plot_cost_history(rows: list[dict[str, Any]], path: Path) -> None:
    """J per iteration for every run (rejected steps marked)."""
    fig, ax = plt.subplots(1, 2, figsize=(13, 4))
    runs = sorted({r["run"] for r in rows})
    for run in runs:
        rr = [r for r in rows if r["run"] == run]
        it = np.array([r["iteration"] for r in rr])
        J = np.array([r["J"] for r in rr])
        lab = f"run {run} (start {rr[0]['start']}, λ={rr[0]['lambda']:g})"
        # markers: one iteration is a point, not an empty line
        ax[0].plot(it, J, "o-", ms=4, label=lab)
        bad = [not r["accepted"] for r in rr]
        if any(bad):
            ax[0].plot(it[bad], J[bad], "rx")
        ax[1].plot([r["p_sys_W"] for r in rr], [r["eta_ess_K"] for r in rr], ".-", ms=3)
    ax[0].set_xlabel("iteration")
    ax[0].set_ylabel("cost J (evaluated gains, this iteration's noise)")
    ax[0].set_yscale("log")
    if len({r["iteration"] for r in rows}) < 2:
        ax[0].set_xticks(sorted({r["iteration"] for r in rows}))
        ax[0].set_title("one iteration: J at the start only", fontsize=9)
    legend_outside(ax[0], ncol=1 if len(runs) <= 8 else 2)
    ax[1].set_xlabel("P_sys [W] (first scenario)")
    ax[1].set_ylabel("|η_ess| [K] (first scenario)")
    ax[1].set_title("path of each run", fontsize=9)
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)


def plot_tuned_vs_initial(curves: dict[str, list[dict[str, Any]]], settles: list[float],
                          names: list[str], path: Path) -> None:  # fmt: skip
    """T_e against T_ed and the hydraulic power on each tuning scenario, initial vs tuned
    gains. ``curves["initial"|"tuned"][i]``: arrays ``t``, ``T_e``, ``T_ed``, ``power`` and the
    save interval ``save_dt`` [s] of scenario i."""
    n = len(names)
    fig, ax = plt.subplots(2, n, figsize=(6 * n, 6), squeeze=False, sharex="col")
    for i in range(n):
        for lab, style in (("initial", "--"), ("tuned", "-")):
            c = curves[lab][i]
            t, P = c["t"], c["power"]
            ax[0, i].plot(t, c["T_e"], style, label=f"$T_e$ {lab}")
            # the instantaneous power swings by +-500 W with the sensor noise; show a 5 s mean
            ax[1, i].plot(t, moving_mean(P, round(5.0 / c["save_dt"])), style, lw=1, label=lab)
        ax[0, i].plot(t, c["T_ed"], "k:", lw=1, label="$T_{ed}$")
        ax[0, i].axvline(settles[i], color="grey", lw=0.5)
        ax[0, i].set_title(names[i], fontsize=9)
        ax[0, i].set_ylabel("temperature [K]")
        ax[0, i].ticklabel_format(axis="y", useOffset=False)  # kelvin, not 3.22e2 + offsets
        legend_outside(ax[0, i])
        ax[1, i].set_ylabel("hydraulic power, 5 s mean [W]")
        ax[1, i].set_xlabel("time [s]")
        legend_outside(ax[1, i])
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)


def plot_front(rows: list[dict[str, Any]], path: Path, scenario: str) -> None:
    """|eta_ess| against P_sys: tuned fronts (lambda labelled), untuned defaults, Table 3."""
    fig, ax = plt.subplots(figsize=(9, 5))
    colours = {"backstepping": "C0", "pid": "C1", "pwm": "C2"}
    for c in sorted({r["controller"] for r in rows}):
        col = colours.get(c, "C3")
        tuned = sorted((r for r in rows if r["controller"] == c and r["kind"] == "tuned"),
                       key=lambda r: r["p_sys_W"])  # fmt: skip
        if tuned:
            ax.plot([r["p_sys_W"] for r in tuned], [r["eta_ess_K"] for r in tuned], "o-",
                    color=col, label=f"{c} tuned")  # fmt: skip
            # alternate the label offsets: points of a flat front sit on top of each other
            for j, r in enumerate(tuned):
                ax.annotate(f"λ={r['lambda']:g}", (r["p_sys_W"], r["eta_ess_K"]), fontsize=7,
                            textcoords="offset points", xytext=(6, 10 - 9 * (j % 4)),
                            arrowprops={"arrowstyle": "-", "lw": 0.4, "color": col})  # fmt: skip
        for kind, mk in (("untuned", "s"), ("paper Table 3", "*")):
            pts = [r for r in rows if r["controller"] == c and r["kind"] == kind]
            if pts:
                ax.plot([r["p_sys_W"] for r in pts], [r["eta_ess_K"] for r in pts], mk,
                        color=col, ms=10 if mk == "*" else 7, mfc="none" if mk == "s" else col,
                        label=f"{c} {kind}")  # fmt: skip
    ax.set_xlabel("P_sys [W] (Remark 3, mean over the run)")
    ax.set_ylabel("|η_ess| [K] (after the settling time)")
    ax.set_title(f"tracking-power trade-off, {scenario}", fontsize=10)
    legend_outside(ax)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)
