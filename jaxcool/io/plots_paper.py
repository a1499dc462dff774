"""Figures in the manner of the paper's Figs. 3-5."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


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
    for name, r in runs.items():
        ax[k].plot(r["t"], r["T_e"], label=f"$T_e$ {name}")
        ax[k].plot(r["t"], r["T_r"], lw=0.8, label=f"$T_r$ {name}")
        ax[k + 1].plot(r["t"], r["T_ed"] - r["T_e"], lw=0.8, label=name)
        ax[k + 2].plot(r["t"], r["omega_p"], lw=0.8, label=name)
        ax[k + 3].plot(r["t"], r["omega_f"], lw=0.8, label=name)
    ax[k].set_ylabel("temperature [K]")
    ax[k + 1].set_ylabel(r"$\eta_e$ [K]")
    ax[k + 2].set_ylabel(r"pump $\omega_p$ [rad/s]")
    ax[k + 3].set_ylabel(r"fan $\omega_f$ [rad/s]")
    for a in ax[k:]:
        a.legend(fontsize=7)
    for a in ax[-2:]:
        a.set_xlabel("time [s]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
