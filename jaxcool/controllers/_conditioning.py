"""Signal conditioning a controller on a vehicle needs: a temperature-measurement filter and a
smooth rate limit on its targets (docs/controllers.md §5).

Both are off at their default setting (a time constant or a rate of 0) and then return their
input exactly, so adding them changes no untuned result. Both are smooth in their settings, so
the time constant and the rate can be tuned by gradient.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from .._pytree import pytree_dataclass, replace


@pytree_dataclass
class FilteredTemperatures:
    """The filter's state: the filtered T_e, T_r, T_inf [K], and 0 before the first sample."""

    T_e: Any
    T_r: Any
    T_inf: Any
    started: Any

    @classmethod
    def zeros(cls, dtype: Any) -> FilteredTemperatures:
        z = jnp.zeros((), dtype)
        return cls(z, z, z, z)


def filter_temperatures(meas: Any, s: FilteredTemperatures, tau: Any, dt: float
                        ) -> tuple[Any, FilteredTemperatures]:  # fmt: skip
    """First-order low-pass of time constant ``tau`` [s] on the three temperature channels of
    ``meas``, sampled every ``dt`` [s]: x <- x + a (y - x) with a = dt / (tau + dt) (backward
    Euler, exact for tau = 0), started at the first measurement. Returns (``meas`` with the
    filtered temperatures, new state). ``tau = 0``: ``meas`` unchanged, bit for bit.

    Why: the paper's sensor noise (sigma = 0.045 K per 5 ms sample) reaches the fan target
    through dF/dT_e = M + K_e K_r / M; with large thermal gains it drives the targets from clip
    to clip every sample. A filter of tau costs ~tau of extra lag in the thermal loop, whose
    own time constants are C_e / K_e ~ 1-10 s.
    """
    a = dt / (tau + dt)
    on = tau > 0

    def step(x: Any, y: Any) -> Any:
        return jnp.where(s.started > 0, x + a * (y - x), y)

    T_e, T_r, T_inf = step(s.T_e, meas.T_e), step(s.T_r, meas.T_r), step(s.T_inf, meas.T_inf)
    new = FilteredTemperatures(T_e=T_e, T_r=T_r, T_inf=T_inf, started=jnp.ones_like(s.started))
    out = replace(meas, T_e=jnp.where(on, T_e, meas.T_e), T_r=jnp.where(on, T_r, meas.T_r),
                  T_inf=jnp.where(on, T_inf, meas.T_inf))
    return out, new


def soft_rate_limit(target: Any, previous: Any, started: Any, rate: Any, dt: float) -> Any:
    """``target`` moved from ``previous`` by at most ``rate * dt`` per sample, smoothly:
    previous + r dt tanh((target - previous) / (r dt)) (slope 1 for small steps, so a slow
    target passes unchanged). ``rate`` [unit/s] <= 0, or the first sample (``started`` 0):
    ``target`` unchanged. Bounds the valve activity that a noisy target causes."""
    on = (rate > 0) & (started > 0)
    step = jnp.where(rate > 0, rate, 1.0) * dt  # a safe denominator: finite gradients when off
    limited = previous + step * jnp.tanh((target - previous) / step)
    return jnp.where(on, limited, target)
