"""Actuator limits: valve openings and the speed-target ranges of pump and fan.

The limits belong to the actuators, not to any controller; controllers call these helpers for
their speed targets, and the simulator always clips the valve openings. Each helper also returns
whether the limit acted, so the simulator can report how often it did.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from ._motor import reachable_speed


def clip_opening(X: Any) -> tuple[Any, Any]:
    """Valve opening X = x/x_m limited to [0, 1]; returns (clipped, acted)."""
    Xc = jnp.clip(X, 0.0, 1.0)
    return Xc, (X < 0.0) | (X > 1.0)


def clip_pump_target(omega: Any, params: Any) -> tuple[Any, Any]:
    """Pump speed target limited to [omega_po, the pump's hardware limit] [rad/s]: its rating
    omega_p_max, or the lower speed its supply can drive (``reachable_speed``)."""
    top = jnp.maximum(reachable_speed(params.omega_p_max, params.pump), params.omega_po)
    oc = jnp.clip(omega, params.omega_po, top)
    return oc, (omega < params.omega_po) | (omega > top)


def clip_fan_target(omega: Any, params: Any) -> tuple[Any, Any]:
    """Fan speed target limited to [0, the fan's hardware limit] [rad/s] (as the pump's)."""
    top = reachable_speed(params.omega_f_max, params.fan)
    oc = jnp.clip(omega, 0.0, top)
    return oc, (omega < 0.0) | (omega > top)
