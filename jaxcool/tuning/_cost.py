"""The tuning cost: tracking error + lambda * power + optional penalties, from a trajectory.

    J = w_rms * rms(eta_e, t >= settle) / e_ref
      + w_peak * softpeak(eta_e, t >= settle) / e_ref
      + lam * P_sys / P_ref
      + w_sat * (fraction of samples at an actuator limit)
      + w_guard * (fraction of samples where a control-law guard acted)

eta_e = T_ed - T_e at every control sample (5 ms), after the scenario's settling time. P_sys is
Remark 3's mean hydraulic power P_Lp Q_Lp + P_Lf Q_Lf over the whole run (the figure Table 3
reports). The soft peak is ``jaxcool._metrics.soft_peak`` (a log-sum-exp of |eta_e|, below the
true peak |eta_ess|), the differentiable stand-in for the max. The last two terms are sample
counts: they change the cost's value (and so which iterate is kept as best) but have zero
gradient; they flag gains that live at a limit, they do not steer the descent.

The weights are a pytree of arrays, so a batch of weights (a lambda sweep for the Pareto front)
vmaps like any other input.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from .._metrics import metrics
from .._pytree import pytree_dataclass

#: Names of the cost terms, in the order of ``cost_terms``.
TERMS = ("tracking_rms", "tracking_peak", "power", "saturation", "guard")


@pytree_dataclass
class CostWeights:
    """Weights and reference scales of the tuning cost (see the module docstring).

    ``rms``, ``peak``: weights of the settled RMS and soft-peak tracking error [-];
    ``power``: lambda, the weight of P_sys / P_ref [-]; ``saturation``, ``guard``: weights of
    the limit and guard fractions [-]; ``e_ref`` [K] and ``P_ref`` [W] make the terms
    dimensionless.
    """

    rms: Any = 1.0
    peak: Any = 0.0
    power: Any = 0.5
    saturation: Any = 0.0
    guard: Any = 0.0
    e_ref: Any = 1.0
    P_ref: Any = 200.0


def cost_terms(traj: Any, w: CostWeights) -> dict[str, Any]:
    """Each weighted term of J (dimensionless), plus the raw metrics it came from."""
    m = metrics(traj)
    terms = {
        "tracking_rms": w.rms * m["rms_error_settled_K"] / w.e_ref,
        "tracking_peak": w.peak * m["soft_peak_K"] / w.e_ref,
        "power": w.power * m["p_sys_W"] / w.P_ref,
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
              "p_fan_W", "saturation_fraction", "guard_fraction"):  # fmt: skip
        aux[k] = m[k]
    aux["finite"] = jnp.asarray(traj.sound)  # sound: finite and within the physical bounds
    return sum(t[k] for k in TERMS), aux
