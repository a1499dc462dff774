"""Temperature sensors with a first-order lag, integrated with the plant (docs/model.md §7.4).

T_e and T_r are each read by a thermistor in a thermowell: its element follows the coolant
with a first-order lag, tau_T dT_s/dt = T - T_s. The element temperatures are plant
states, integrated by the same solver steps as the rest of the plant, so the controller sees
the lagged value the sample it is taken (plus a constant bias; the simulator adds noise).
``tau_T = 0`` is the paper's ideal sensor: the true temperature is read and the element states
are frozen. The ambient sensor has a bias but no lag: ambient air changes over minutes, far
slower than any sensor lag, and a plant's initial state does not know the scenario's ambient.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from .._params import PlantParams
from .._pytree import pytree_dataclass
from .._signals import Disturbance


@pytree_dataclass
class SensorState:
    """Sensor element temperatures, as deviations from ``params.T_ref`` [K]."""

    T_e: Any
    T_r: Any


def sensor_init(dT_e: Any, dT_r: Any) -> SensorState:
    """Elements in equilibrium with the coolant at t = 0."""
    return SensorState(T_e=dT_e, T_r=dT_r)


def _lagging(params: PlantParams) -> tuple[Any, Any]:
    tau = params.sensor.tau_T
    lag = tau > 0.0
    return lag, jnp.where(lag, tau, 1.0)  # safe denominator (double where)


def sensor_rhs(s: SensorState, dT_e: Any, dT_r: Any, params: PlantParams) -> SensorState:
    """tau_T d(element)/dt = fluid - element; zero (frozen) for an ideal sensor."""
    lag, tau = _lagging(params)

    def rate(fluid: Any, element: Any) -> Any:
        return jnp.where(lag, (fluid - element) / tau, 0.0 * element)

    return SensorState(T_e=rate(dT_e, s.T_e), T_r=rate(dT_r, s.T_r))


def sensor_read(s: SensorState, dT_e: Any, dT_r: Any, dist: Disturbance,
                params: PlantParams) -> tuple[Any, Any, Any]:  # fmt: skip
    """What the three temperature sensors report [K]: the element (or, ideal, the fluid) plus
    its bias; the ambient sensor reads the air plus its bias."""
    lag, _ = _lagging(params)
    sp = params.sensor
    T_e = params.T_ref + jnp.where(lag, s.T_e, dT_e) + sp.bias_Te
    T_r = params.T_ref + jnp.where(lag, s.T_r, dT_r) + sp.bias_Tr
    T_inf = dist.T_inf + sp.bias_Tinf
    return T_e, T_r, T_inf
