"""The tuning cost: tracking error + lambda * power + optional penalties, from a trajectory.

    J = w_rms   * rms(eta_e, t >= settle) / e_ref
      + w_peak  * softpeak(eta_e, t >= settle) / e_ref
      + lam     * P / P_ref                       (P: P_sys, P_motoring or P_supply)
      + w_valve * mean((dX_p/dt)^2 + (dX_f/dt)^2) / r_ref^2
      + w_excess * mean(squared speed-target excess beyond the clips, relative to the rating)
      + w_sat   * (fraction of samples at an actuator limit)
      + w_guard * (fraction of samples where a control-law guard acted)

eta_e = T_ed - T_e at every control sample (5 ms), after the scenario's settling time. The
power P is the metric ``power_metric`` names (``POWER_METRICS``), over the whole run: P_sys,
Remark 3's mean hydraulic power P_Lp Q_Lp + P_Lf Q_Lf (the figure Table 3 reports);
P_motoring, the mean of max(P_L Q_L, 0) per motor; P_supply, the mean power drawn from the two
supplies. The soft peak is ``jaxcool._metrics.soft_peak`` (a log-sum-exp of |eta_e|, below the
true peak |eta_ess|), the differentiable stand-in for the max. The valve term is the mean
squared opening rate of the applied valve commands (``valve_activity_per_s2``), in units of
``r_ref`` strokes/s; the excess term is ``target_excess`` (both smooth: they steer the descent
away from valve chatter and from the speed-target clips). The last two terms are sample counts:
they change the cost's value (and so which iterate is kept as best) but have zero gradient.

The weights are a pytree of arrays, so a batch of weights (a lambda sweep for the Pareto front)
vmaps like any other input; the power metric is static (part of the tree structure).
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from .._metrics import metrics
from .._pytree import pytree_dataclass, static_field

#: Names of the cost terms, in the order of ``cost_terms``.
TERMS = ("tracking_rms", "tracking_peak", "power", "valve", "excess", "saturation",
         "guard")  # fmt: skip
#: The power a cost may weigh (``CostWeights.power_metric``) -> its ``jaxcool.metrics`` key.
POWER_METRICS = {"p_sys": "p_sys_W", "p_motoring": "p_motoring_W", "p_supply": "p_supply_W"}


@pytree_dataclass
class CostWeights:
    """Weights and reference scales of the tuning cost (see the module docstring).

    ``rms``, ``peak``: weights of the settled RMS and soft-peak tracking error [-];
    ``power``: lambda, the weight of P / P_ref [-], P the metric ``power_metric`` names
    (``POWER_METRICS``); ``valve``: weight of the mean squared valve rate / ``rate_ref``^2
    [-]; ``excess``: weight of the target excess [-]; ``saturation``, ``guard``: weights of
    the limit and guard fractions [-]; ``e_ref`` [K], ``P_ref`` [W] and ``rate_ref``
    [strokes/s] make the terms dimensionless.
    """

    rms: Any = 1.0
    peak: Any = 0.0
    power: Any = 0.5
    saturation: Any = 0.0
    guard: Any = 0.0
    e_ref: Any = 1.0
    P_ref: Any = 200.0
    valve: Any = 0.0
    excess: Any = 0.0
    rate_ref: Any = 1.0
    power_metric: str = static_field(default="p_sys")


def cost_terms(traj: Any, w: CostWeights) -> dict[str, Any]:
    """Each weighted term of J (dimensionless), plus the raw metrics it came from."""
    m = metrics(traj)
    terms = {
        "tracking_rms": w.rms * m["rms_error_settled_K"] / w.e_ref,
        "tracking_peak": w.peak * m["soft_peak_K"] / w.e_ref,
        "power": w.power * m[POWER_METRICS[w.power_metric]] / w.P_ref,
        "valve": w.valve * m["valve_activity_per_s2"] / (w.rate_ref * w.rate_ref),
        "excess": w.excess * m["target_excess"],
        "saturation": w.saturation * m["saturation_fraction"],
        "guard": w.guard * m["guard_fraction"],
    }
    return terms


def cost_and_metrics(traj: Any, w: CostWeights) -> tuple[Any, dict[str, Any]]:
    """(J, aux) with aux = the terms and the headline metrics, for the tuner's history."""
    m = metrics(traj)
    t = cost_terms(traj, w)
    aux = dict(t)
    for k in ("eta_ess_K", "rms_error_settled_K", "soft_peak_K", "p_sys_W", "p_pump_W",
              "p_fan_W", "p_motoring_W", "p_supply_W", "saturation_fraction", "guard_fraction",
              "valve_travel_p_per_s", "valve_travel_f_per_s", "valve_activity_per_s2",
              "target_excess"):  # fmt: skip
        aux[k] = m[k]
    aux["finite"] = jnp.asarray(traj.sound)  # sound: finite, within the physical bounds, trusted
    if w.power_metric == "p_motoring":  # a cost on it needs it resolved (docs/solvers.md §4)
        aux["finite"] = aux["finite"] & traj.motoring_resolved
    return sum(t[k] for k in TERMS), aux
