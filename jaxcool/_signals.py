"""The signals that cross between plant, controller and simulator (SI units).

Plants and controllers both depend on this module and on nothing of each other: a plant turns
its state into a ``Measurement`` and holds a ``Command``; a controller maps a ``Measurement``
and a ``Reference`` to a ``Command`` and a ``ControllerInfo``; the scenario supplies the
``Disturbance``.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from ._pytree import pytree_dataclass


@pytree_dataclass
class Measurement:
    """What the sensors report at a control sample (SI; noise already added)."""

    T_e: Any  # engine outlet (radiator inlet) coolant temperature [K]
    T_r: Any  # radiator outlet coolant temperature [K]
    T_inf: Any  # ambient air temperature [K]
    omega_p: Any  # pump speed [rad/s]
    omega_f: Any  # fan speed [rad/s]
    P_Lp: Any  # pump motor load pressure [Pa]
    P_Lf: Any  # fan motor load pressure [Pa]


@pytree_dataclass
class Reference:
    """The set-point at a control sample."""

    T_ed: Any  # desired engine temperature [K]


@pytree_dataclass
class Command:
    """Requested valve openings X = x / x_m (dimensionless; the actuator clips to [0, 1])."""

    X_p: Any
    X_f: Any


@pytree_dataclass
class Disturbance:
    """Exogenous inputs at one time."""

    Q_in: Any  # engine heat into the coolant [W]
    Q_o: Any  # other heat losses of the radiator node [W]
    T_inf: Any  # ambient air temperature [K]


@pytree_dataclass
class ControllerInfo:
    """What a controller reports about one sample, besides its command.

    ``guard``: how many singularity guards acted (a floored denominator, ...); ``limit``: how
    many limits acted or laws were not realized (a clipped target or opening, a negative law
    the valve cannot produce). The simulator counts both per trajectory. ``signals``: any
    other scalars (targets, auxiliary laws), saved with the trajectory for inspection.
    """

    guard: Any
    limit: Any
    signals: dict

    @classmethod
    def quiet(cls, like: Any, **signals: Any) -> ControllerInfo:
        """No guard and no limit acted; ``like`` gives the dtype and shape."""
        z = jnp.zeros_like(like)
        return cls(guard=z, limit=z, signals=signals)
