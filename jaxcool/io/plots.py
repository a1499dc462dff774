"""PNG plots of a run (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def save_figure(fig: Any, out: Path, name: str, title: str, paths: list[Path]) -> None:
    """Title, lay out, write ``out/name`` (PNG, 110 dpi), close, and record the path."""
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    p = out / name
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)


def plot_run(arrays: dict[str, np.ndarray], hyd_power: np.ndarray | None, out: Path,
             title: str) -> list[Path]:  # fmt: skip
    """Temperatures with reference, pump and fan speeds, valve openings, hydraulic power."""
    t = arrays["t_s"]
    paths = []

    def save(fig: Any, name: str) -> None:
        save_figure(fig, out, name, title, paths)

    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ax[0].plot(t, arrays["T_e_K"], label="$T_e$")
    ax[0].plot(t, arrays["T_r_K"], label="$T_r$")
    ax[0].plot(t, arrays["T_ed_K"], "k--", lw=1, label="$T_{ed}$")
    ax[0].set_ylabel("temperature [K]")
    ax[0].legend()
    ax[1].plot(t, arrays["T_ed_K"] - arrays["T_e_K"])
    ax[1].set_ylabel(r"$\eta_e = T_{ed} - T_e$ [K]")
    ax[1].set_xlabel("time [s]")
    save(fig, "temperatures.png")

    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ax[0].plot(t, arrays["omega_p_rad_s"], label=r"pump $\omega_p$")
    ax[0].plot(t, arrays["omega_f_rad_s"], label=r"fan $\omega_f$")
    ax[0].set_ylabel("speed [rad/s]")
    ax[0].legend()
    ax[1].plot(t, arrays["X_p"], label="$X_p$")
    ax[1].plot(t, arrays["X_f"], label="$X_f$")
    ax[1].set_ylabel("valve opening X [-]")
    ax[1].set_xlabel("time [s]")
    ax[1].legend()
    save(fig, "actuators.png")

    if hyd_power is not None:
        fig, ax = plt.subplots(figsize=(8, 3.5))
        ax.plot(t, hyd_power)
        ax.set_ylabel("$P_{Lp}Q_{Lp} + P_{Lf}Q_{Lf}$ [W]")
        ax.set_xlabel("time [s]")
        save(fig, "hydraulic_power.png")
    return paths
