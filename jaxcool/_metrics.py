"""Per-run metrics, accumulated at every control sample inside the simulation scan.

The running sums make every metric exact at the control rate whatever the trajectory's
decimation, and keep memory bounded on long runs. Every metric is a differentiable JAX function
of the trajectory (``metrics``); the max-type ones are differentiable almost everywhere.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any

import jax.numpy as jnp

from ._pytree import pytree_dataclass, replace


class Outcome(enum.IntEnum):
    """How a trajectory ended; ``Trajectory.outcome`` holds the code, ``first_bad`` the sample.

    A run that is not ``SOUND`` is frozen at its last sound state from ``first_bad`` on, so its
    arrays stay finite; its metrics describe that frozen run and must not be trusted.
    """

    SOUND = 0  #: every step finite, within the physical bounds and trusted
    NONFINITE = 1  #: a step produced NaN or inf
    OUT_OF_BOUNDS = 2  #: a step left the physical bounds (``Plant.within_bounds``): blown up
    #: the trust check (``SimConfig.trust_check``, ``docs/solvers.md`` §4) found a sample
    #: whose step disagrees with the same sample at half the step: the integrator is past its
    #: accuracy or stability limit there. The run is not frozen (its state is finite and within
    #: bounds), but its metrics must not be trusted.
    UNTRUSTED_STEP = 3


@pytree_dataclass
class Accumulator:
    """Running sums over control samples; ``_s`` sums cover only t >= the settling time."""

    n: Any
    sum_abs: Any
    sum_sq: Any
    peak: Any
    n_s: Any
    sum_abs_s: Any
    sum_sq_s: Any
    peak_s: Any
    over_s: Any  # max(0, T_e - T_ed) after settling: the peak of the overheating side [K]
    hyd_energy_s: Any  # hydraulic energy after settling [J]
    sat: Any  # samples where any actuator limit acted
    guard: Any  # samples where any controller guard acted
    limit: Any  # total limit events (valve clips + controller-reported limits)
    lse_s: Any  # log sum exp(|err| / tau) after settling (the smooth peak, see ``soft_peak``)
    # Valve activity: the applied openings' change dX between consecutive samples (none at the
    # first sample), squared (the smooth cost term) and absolute (the travel, in strokes).
    X_p_prev: Any  # the applied pump-valve opening of the previous sample [-]
    X_f_prev: Any  # the applied fan-valve opening of the previous sample [-]
    dX2_p: Any  # sum of dX_p^2
    dX2_f: Any  # sum of dX_f^2
    travel_p: Any  # sum of |dX_p| [strokes]
    travel_f: Any  # sum of |dX_f| [strokes]
    travel_p_s: Any  # sum of |dX_p| after settling [strokes]
    travel_f_s: Any  # sum of |dX_f| after settling [strokes]
    excess: Any  # sum of the controller-reported squared target excess (``TARGET_EXCESS``)


#: Start of the running log-sum-exp: a finite stand-in for log(0), so that values and gradients
#: stay finite before the first settled sample (exp(-1e30) underflows to exactly 0).
_LSE_FLOOR = -1.0e30
#: Below this |err| [K] the smooth |err| = sqrt(err^2 + eps^2) of the soft peak is rounded.
_ABS_EPS = 1.0e-6


#: The ``ControllerInfo.signals`` key under which a controller reports the squared excess of
#: its unclipped speed targets beyond their limits, each normalised by its limit (sum over the
#: targets, 0 when none is clipped); the ``target_excess`` metric is its mean over samples.
#: A controller that reports nothing adds 0.
TARGET_EXCESS = "target_excess"


def init_accumulator(dtype: Any) -> Accumulator:
    z = jnp.zeros((), dtype)
    zeros = {f.name: z for f in dataclasses.fields(Accumulator)}
    return Accumulator(**{**zeros, "lse_s": z + _LSE_FLOOR})


def accumulate(acc: Accumulator, err: Any, settled: Any, d_energy: Any, sat: Any, guard: Any,
               limit: Any, tau: float = 0.05, X: Any = None, excess: Any = 0.0
               ) -> Accumulator:  # fmt: skip
    """Add one control sample: tracking error ``err`` = T_ed - T_e [K] at the sample instant;
    ``tau`` [K] is the temperature of the soft peak; ``X``: the applied openings (X_p, X_f)
    (None: no valve accounting); ``excess``: the controller's ``TARGET_EXCESS`` signal."""
    a = jnp.abs(err)
    s = settled.astype(err.dtype)
    smooth_abs = jnp.sqrt(err * err + _ABS_EPS**2)
    lse_s = jnp.where(settled, jnp.logaddexp(acc.lse_s, smooth_abs / tau), acc.lse_s)
    X_p, X_f = (acc.X_p_prev, acc.X_f_prev) if X is None else X
    first = acc.n == 0  # no change before the first sample
    dX_p = jnp.where(first, 0.0, X_p - acc.X_p_prev)
    dX_f = jnp.where(first, 0.0, X_f - acc.X_f_prev)
    return replace(
        acc,
        n=acc.n + 1.0, sum_abs=acc.sum_abs + a, sum_sq=acc.sum_sq + err * err,
        peak=jnp.maximum(acc.peak, a),
        n_s=acc.n_s + s, sum_abs_s=acc.sum_abs_s + s * a, sum_sq_s=acc.sum_sq_s + s * err * err,
        peak_s=jnp.maximum(acc.peak_s, s * a), over_s=jnp.maximum(acc.over_s, -s * err),
        hyd_energy_s=acc.hyd_energy_s + s * d_energy,
        sat=acc.sat + sat.astype(err.dtype), guard=acc.guard + (guard > 0).astype(err.dtype),
        limit=acc.limit + limit, lse_s=lse_s,
        X_p_prev=X_p, X_f_prev=X_f, dX2_p=acc.dX2_p + dX_p * dX_p,
        dX2_f=acc.dX2_f + dX_f * dX_f, travel_p=acc.travel_p + jnp.abs(dX_p),
        travel_f=acc.travel_f + jnp.abs(dX_f), travel_p_s=acc.travel_p_s + s * jnp.abs(dX_p),
        travel_f_s=acc.travel_f_s + s * jnp.abs(dX_f), excess=acc.excess + excess,
    )  # fmt: skip


def soft_peak(acc: Accumulator, tau: float) -> Any:
    """A smooth stand-in for ``eta_ess`` [K]: tau * log(mean exp(|err| / tau)) over the settled
    samples, differentiable everywhere. It lies below the true peak and tends to it as
    tau -> 0; the gap is about tau * log(1 / fraction of samples near the peak) (with tau =
    0.05 K and a sinusoidal error, ~0.2 K). Use it for gradients, and report ``eta_ess_K``.
    """
    n_s = jnp.maximum(acc.n_s, 1.0)
    return jnp.where(acc.n_s > 0, tau * (acc.lse_s - jnp.log(n_s)), 0.0)


def metrics(traj: Any) -> dict[str, Any]:
    """The run's metrics as JAX scalars (vmapped trajectories give arrays).

    ``eta_ess_K``: max |T_ed - T_e| after the scenario's settling time; ``mean_abs_error_K``,
    ``rms_error_K``, ``peak_error_K``: over the whole run (the ``_settled`` variants after the
    settling time); ``p_sys_W``: Remark 3, the mean of P_Lp Q_Lp + P_Lf Q_Lf over the whole run
    (``p_sys_settled_W`` after settling); ``energy_J``: its integral; ``p_motoring_W``: the mean
    of max(P_L Q_L, 0) per motor, summed (braking is not recovered energy);
    ``p_supply_W``: the mean of P_S Q_S drawn from the two supplies (valve throttling included); ``saturation_fraction``: the
    fraction of control samples at which an actuator limit acted; ``soft_peak_K``: the smooth
    peak of ``soft_peak`` (differentiable, below ``eta_ess_K``).

    Valve activity, from the applied openings' change dX between consecutive control samples:
    ``valve_travel_p_per_s``, ``valve_travel_f_per_s``: sum |dX| / duration, full strokes per
    second (``_settled`` after the settling time); ``valve_activity_per_s2``: the mean squared
    opening rate (dX_p / dt)^2 + (dX_f / dt)^2 over the samples [1/s^2], a smooth measure of
    the same activity for a cost (the travel's |dX| has no gradient at dX = 0).
    ``overheat_settled_K``: max(0, max of T_e - T_ed after settling), the overheating side of
    ``eta_ess_K`` (the open-valve bound of a sweep, ``jaxcool.sweep``).
    ``target_excess``: the mean over samples of the controller's ``TARGET_EXCESS`` signal, the
    squared excess of its unclipped speed targets beyond their limits (smooth, unlike
    ``saturation_fraction``, which counts samples).
    """
    acc = traj.acc
    T = traj.duration
    energy = traj.quad.hyd_p + traj.quad.hyd_f
    n_s = jnp.maximum(acc.n_s, 1.0)
    return {
        "eta_ess_K": acc.peak_s,
        "mean_abs_error_K": acc.sum_abs / acc.n,
        "rms_error_K": jnp.sqrt(acc.sum_sq / acc.n),
        "peak_error_K": acc.peak,
        "overheat_settled_K": acc.over_s,
        "mean_abs_error_settled_K": acc.sum_abs_s / n_s,
        "rms_error_settled_K": jnp.sqrt(acc.sum_sq_s / n_s),
        "p_sys_W": energy / T,
        "p_sys_settled_W": acc.hyd_energy_s / (n_s * traj.control_dt),
        "p_pump_W": traj.quad.hyd_p / T,
        "p_fan_W": traj.quad.hyd_f / T,
        "p_motoring_W": (traj.quad.mot_p + traj.quad.mot_f) / T,
        "p_supply_W": (traj.quad.sup_p + traj.quad.sup_f) / T,
        "energy_J": energy,
        "saturation_fraction": acc.sat / acc.n,
        "guard_fraction": acc.guard / acc.n,
        "soft_peak_K": soft_peak(acc, traj.soft_peak_tau),
        "valve_travel_p_per_s": acc.travel_p / T,
        "valve_travel_f_per_s": acc.travel_f / T,
        "valve_travel_p_settled_per_s": acc.travel_p_s / (n_s * traj.control_dt),
        "valve_travel_f_settled_per_s": acc.travel_f_s / (n_s * traj.control_dt),
        "valve_activity_per_s2": (acc.dX2_p + acc.dX2_f) / (acc.n * traj.control_dt**2),
        "target_excess": acc.excess / acc.n,
    }


def status(traj: Any) -> dict[str, Any]:
    """Per-trajectory health (arrays under vmap).

    ``outcome``: the ``jaxcool.Outcome`` code (0 sound, 1 non-finite, 2 out of the physical
    bounds, 3 an untrusted step); ``sound``: outcome 0, the run can be trusted; ``finite``: no step produced NaN or
    inf (a run that blew up within floating-point range is finite but not sound);
    ``first_bad_sample``: the control sample where the run stopped being sound, -1 if none;
    ``motoring_resolved``: whether the trust check found ``p_motoring_W`` resolved (it is left
    out of ``outcome``, ``docs/solvers.md`` §4);
    ``guard_samples``, ``saturated_samples``: samples where a controller guard, or any actuator
    limit, acted; ``limit_events``: every limit that acted, summed over samples.
    """
    return {
        "outcome": traj.outcome,
        "sound": traj.outcome == Outcome.SOUND,
        "finite": traj.outcome != Outcome.NONFINITE,
        "first_bad_sample": traj.first_bad,
        "motoring_resolved": traj.motoring_resolved,
        "guard_samples": traj.acc.guard,
        "limit_events": traj.acc.limit,
        "saturated_samples": traj.acc.sat,
    }
