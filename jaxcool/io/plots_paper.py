"""Figures in the manner of the paper's Figs. 3-5."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .files import save_png  # noqa: E402
from .plots import mark_settle  # noqa: E402


def plot_study(runs: dict[str, dict[str, Any]], path: Path, title: str,
               disturbances: bool = False) -> None:  # fmt: skip
    """Temperatures, tracking error, pump and fan speeds (and Q_in, Q_o) for each run."""
    n = 6 if disturbances else 4
    fig, axes = plt.subplots(n // 2, 2, figsize=(11, 2.6 * n // 2), sharex=True)
    ax = axes.ravel()
    first = next(iter(runs.values()))
    k = 0
    if disturbances:
        ax[0].plot(first["t"], first["Q_in"] / 1e3)
        ax[0].set_ylabel("(a) $Q_{in}$ [kW]")
        ax[1].plot(first["t"], first["Q_o"] / 1e3)
        ax[1].set_ylabel("(b) $Q_o$ [kW]")
        k = 2
    ax[k].plot(first["t"], first["T_ed"], "k--", lw=1, label="$T_{ed}$")
    # one colour per run in every panel (T_r dashed in its run's colour)
    for i, (name, r) in enumerate(runs.items()):
        col = f"C{i}"
        ax[k].plot(r["t"], r["T_e"], color=col, label=f"$T_e$ {name}")
        ax[k].plot(r["t"], r["T_r"], color=col, ls="--", lw=0.8, label=f"$T_r$ {name}")
        ax[k + 1].plot(r["t"], r["T_ed"] - r["T_e"], color=col, lw=0.8, label=name)
        ax[k + 2].plot(r["t"], r["omega_p"], color=col, lw=0.8, label=name)
        ax[k + 3].plot(r["t"], r["omega_f"], color=col, lw=0.8, label=name)
        for a in ax[k:k + 4]:
            mark_settle(a, r.get("settle") if i == 0 else None)
    ax[k].set_ylabel("temperature [K]")
    ax[k + 1].set_ylabel(r"$\eta_e$ [K]")
    ax[k + 2].set_ylabel(r"pump $\omega_p$ [rad/s]")
    ax[k + 3].set_ylabel(r"fan $\omega_f$ [rad/s]")
    # one legend for the figure, below the panels, outside the data
    handles, labels = ax[k].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(4, len(labels)), fontsize=7,
               bbox_to_anchor=(0.5, 0.0))  # fmt: skip
    for a in ax[-2:]:
        a.set_xlabel("time [s]")
    fig.suptitle(title, fontsize=10)
    rows = -(-len(labels) // min(4, len(labels)))
    fig.tight_layout(rect=(0, 0.03 + 0.03 * rows, 1, 1))
    save_png(fig, path, dpi=100)
    plt.close(fig)
