"""The controller interface shared by every controller.

A controller is a frozen (hashable, static) dataclass holding its design settings; its gains are a
separate pytree (dynamic: tuned, vmapped, differentiated). Once per control sample the simulator
calls

    command, state, info = controller(t, meas, ref, state, params, gains)

with the (noisy) measurement. The command is the pair of requested valve openings; the actuator
model clips them to [0, 1] and the plant holds them for the whole sample (zero-order hold).
``info`` is a dict of scalars: ``guard`` (number of singularity guards that acted this sample) and
``limit`` (number of actuator-range limits or unrealized laws) are counted per trajectory by the
simulator; any other entries are saved with the trajectory for inspection.
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar

import jax.numpy as jnp

from .._pytree import pytree_dataclass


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


class Controller(abc.ABC):
    """Base class. Subclasses are ``@dataclasses.dataclass(frozen=True)`` with static settings."""

    name: ClassVar[str]

    @abc.abstractmethod
    def default_gains(self) -> Any:
        """The gain pytree used when the user gives none (documented per controller)."""

    def init_state(self, params: Any, gains: Any, dtype: Any) -> Any:
        """Internal controller state at t = 0 (integrators, filters). Stateless by default."""
        del params, gains
        return jnp.zeros((), dtype)

    @abc.abstractmethod
    def __call__(
        self, t: Any, meas: Measurement, ref: Reference, state: Any, params: Any, gains: Any
    ) -> tuple[Command, Any, dict[str, Any]]:
        """One control sample: returns (command, new state, info)."""
