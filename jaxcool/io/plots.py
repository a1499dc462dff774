"""PNG plots of a run (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .files import save_png  # noqa: E402


def save_figure(fig: Any, out: Path, name: str, title: str, paths: list[Path]) -> None:
    """Title, lay out, write ``out/name`` (PNG, 110 dpi), close, and record the path."""
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    p = out / name
    save_png(fig, p)
    plt.close(fig)
    paths.append(p)


def legend_outside(ax: Any, **kw: Any) -> Any:
    """A legend to the right of ``ax``, outside the data (it never hides a curve)."""
    return ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
                     fontsize=8, **kw)  # fmt: skip


def mark_settle(ax: Any, settle: float | None) -> None:
    """A vertical line at the settling time: the settled metrics are taken right of it."""
    if settle is not None and settle > 0:
        ax.axvline(settle, color="0.4", ls=":", lw=1, label=f"settle {settle:g} s", gid="settle")


def moving_mean(x: np.ndarray, w: int) -> np.ndarray:
    """Centred moving mean over ``w`` points (same length; the ends average what exists)."""
    w = max(1, min(int(w), x.size))
    k = np.ones(w)
    return np.convolve(x, k, "same") / np.convolve(np.ones_like(x), k, "same")


def plot_run(arrays: dict[str, np.ndarray], hyd_power: np.ndarray | None, out: Path,
             title: str, settle: float | None = None, limits: dict[str, float] | None = None,
             p_sys: float | None = None) -> list[Path]:  # fmt: skip
    """temperatures.png (T_e, T_r, T_ed; the error), actuators.png (speeds with their limits,
    valve openings with 0 and 1), hydraulic_power.png (the raw power faint, a 5 s moving mean
    and P_sys as a line). ``settle`` [s]: marked on every time axis; ``limits``: ``X_min``,
    ``X_max``, ``omega_p_max``, ``omega_f_max``, ``omega_po`` (SI)."""
    t = arrays["t_s"]
    lim = limits or {}
    paths: list[Path] = []

    def save(fig: Any, name: str) -> None:
        save_figure(fig, out, name, title, paths)

    fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    ax[0].plot(t, arrays["T_e_K"], label="$T_e$")
    ax[0].plot(t, arrays["T_r_K"], label="$T_r$")
    ax[0].plot(t, arrays["T_ed_K"], "k--", lw=1, label="$T_{ed}$")
    ax[0].set_ylabel("temperature [K]")
    ax[1].plot(t, arrays["T_ed_K"] - arrays["T_e_K"], label=r"$\eta_e$")
    ax[1].axhline(0.0, color="k", lw=0.5)
    ax[1].set_ylabel(r"$\eta_e = T_{ed} - T_e$ [K]")
    ax[1].set_xlabel("time [s]")
    for a in ax:
        mark_settle(a, settle)
        legend_outside(a)
    save(fig, "temperatures.png")

    fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for name, key, col in (("pump", "omega_p", "C0"), ("fan", "omega_f", "C1")):
        ax[0].plot(t, arrays[f"{key}_rad_s"], color=col, label=rf"{name} $\omega_{key[-1]}$")
        if f"{key}_max" in lim:
            ax[0].axhline(lim[f"{key}_max"], color=col, ls="--", lw=1, gid="limit",
                          label=f"{name} speed cap {lim[f'{key}_max']:g} rad/s")  # fmt: skip
    if "omega_po" in lim:
        ax[0].axhline(lim["omega_po"], color="C0", ls=":", lw=1, gid="limit",
                      label=f"pump minimum {lim['omega_po']:g} rad/s")  # fmt: skip
    ax[0].set_ylabel("speed [rad/s]")
    ax[1].plot(t, arrays["X_p"], label="$X_p$")
    ax[1].plot(t, arrays["X_f"], label="$X_f$")
    for k in ("X_min", "X_max"):
        if k in lim:
            ax[1].axhline(lim[k], color="k", ls="--", lw=1, gid="limit",
                          label="valve limits 0, 1" if k == "X_max" else None)  # fmt: skip
    ax[1].set_ylabel("valve opening X [-]")
    ax[1].set_xlabel("time [s]")
    for a in ax:
        mark_settle(a, settle)
        legend_outside(a)
    save(fig, "actuators.png")

    if hyd_power is not None:
        fig, ax = plt.subplots(figsize=(9, 3.8))
        P = np.asarray(hyd_power, float)
        dt = float(t[1] - t[0]) if t.size > 1 else 1.0
        # the instantaneous power swings by hundreds of W with the sensor noise and the valve
        # chatter: draw it faint, and its 5 s moving mean on top
        ax.plot(t, P, color="C0", lw=0.4, alpha=0.3, label="instantaneous")
        ax.plot(t, moving_mean(P, round(5.0 / dt)), color="C0", lw=1.5, label="5 s moving mean")
        if p_sys is not None and np.isfinite(p_sys):
            ax.axhline(p_sys, color="C3", ls="--", lw=1.2, gid="p_sys",
                       label=f"$P_{{sys}}$ = {p_sys:.1f} W (mean over the run)")  # fmt: skip
        lo, hi = np.nanpercentile(P, [1, 99]) if P.size else (0.0, 1.0)
        pad = 0.1 * (hi - lo + 1.0)
        ax.set_ylim(lo - pad, hi + pad)  # the 1-99 % range: a few spikes do not flatten it
        mark_settle(ax, settle)
        ax.set_ylabel("$P_{Lp}Q_{Lp} + P_{Lf}Q_{Lf}$ [W]")
        ax.set_xlabel("time [s]")
        legend_outside(ax)
        save(fig, "hydraulic_power.png")
    return paths
