"""The open-valve lower bound of each sample's eta_ess (docs/sweeps.md), and its excess error.

Sample i's bound is max(0, max over the settled control samples of T_e,open - T_ed), where
T_e,open is the same sample (same drawn parameters, scenario, noise key and level) run with
both valves held fully open (``constant`` at X_p = X_f = 1): the most coolant and air flow the
hardware gives, so no controller keeps the engine cooler, and eta_ess (the settled peak of
|T_ed - T_e|) is at least the bound. ``excess_K`` = eta_ess - bound is the part of the error a
controller could still remove. The bound is one-sided: it bounds the overheating a law cannot
avoid, not over-cooling (``docs/sweeps.md``).

The twin batch runs through the sweep's own runner (``_shard``) and returns the
``overheat_settled_K`` metric, accumulated at the control rate as eta_ess is.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..controllers import ConstantCommand, ConstantGains
from ..plants import HydraulicPlant, Plant

#: The twin's controller and gains: both valves fully open from t = 0.
OPEN_VALVES = ConstantCommand()
OPEN_GAINS = ConstantGains(X_p=1.0, X_f=1.0)


def bound_skip_reason(plant: Plant) -> str | None:
    """Why the open-valve bound does not apply to ``plant`` (None: it does). It needs a plant
    on which opening a valve speeds its motor up: the physical ones (``hydraulic`` and
    ``hydraulic+valves``, with either radiator). On ``paper`` the load pressure is held fixed
    and X slows the motor (eq. 14, docs/model.md §5.1), so open valves are not its coolest run."""
    if isinstance(plant, HydraulicPlant):
        return None
    return (f"no open-valve bound on the {plant.label} plant: its valve opening slows the "
            "motor (eq. 14 with P_L held fixed), so open valves are not its most cooling")  # fmt: skip


def bound_from_peak(peak: Any, sound: Any) -> np.ndarray:
    """The bound [K] from the twin's ``overheat_settled_K`` (NaN where the twin is not sound)."""
    return np.where(np.asarray(sound, bool), np.asarray(peak, float), np.nan)


def bound_lines(summary: dict[str, Any]) -> list[str]:
    """The printed lines of the bound: capacity-limited count, excess statistics, its time."""
    b = summary.get("bound")
    if b is None:
        return []
    e, n = summary["excess_K"], summary["n"]
    lines = [f"  open-valve lower bound (both valves fully open, same samples): "
             f"{b['n_capacity_limited']} of {n - b['n_failed']} capacity-limited (bound > 0)"
             + (f", {b['n_failed']} open-valve runs failed" if b["n_failed"] else "")
             + f"; {b['run_s']:.1f} s (compile {b['compile_s']:.1f} s)",
             f"  {'excess_K':<20} mean {e['mean']:.4g}  p50 {e['p50']:.4g}  p95 {e['p95']:.4g}"
             f"  p99 {e['p99']:.4g}  worst {e['worst']:.4g} (sample {e['worst_index']})"
             f"  min {e['min']:.4g}"]  # fmt: skip
    if b["n_excess_negative"]:
        lines.append(f"  warning: eta_ess below its open-valve bound on {b['n_excess_negative']} "
                     "sound sample(s): the open valves did not cool those most")  # fmt: skip
    return lines


def bias_floor(bias_Te: Any, bound: Any = 0.0) -> np.ndarray:
    """Each sample's floor of eta_ess [K] for a law that regulates the measured engine
    temperature to T_ed: max(bound, |bias_Te|), with the open-valve ``bound`` (capacity).

    The T_e sensor reads T_e,lag + bias_Te + noise (``plants/_sensors.py``), so at every
    control sample the true error is T_ed - T_e = e_m + bias_Te + (T_e,lag - T_e) + noise,
    with e_m the measured error. eta_ess, the settled peak of |T_ed - T_e|, is at least the
    absolute mean of the true error over any stretch of the settled window. Over a full
    period of a periodic set-point (or any stretch between two equal states), once the
    response is periodic, a law with integral action on the measured error (backstepping with
    K_Ie > 0) ends with its integrator where it started, so the mean of e_m is 0; so is the
    lag's (its element ends where it started) and the zero-mean noise's. Then eta_ess >=
    |bias_Te| whatever the gains: no feedback on that sensor can tell the bias from the plant.
    Not covered: a law without integral action (its own offset cancels a bias it does not
    know only by chance), and a stretch spent at an actuator limit (the anti-windup freezes
    the integrator; the capacity bound covers that case). The two floors hold each on its
    own, so their max does. NaN where ``bound`` is NaN.
    """
    return np.maximum(np.asarray(bound, float), np.abs(np.asarray(bias_Te, float)))


def excess_floor(bias_Te: Any, bound: Any) -> np.ndarray:
    """The floor of the excess error eta_ess - bound [K] that ``bias_floor`` gives:
    max(0, |bias_Te| - bound)."""
    return bias_floor(bias_Te, bound) - np.asarray(bound, float)
