"""The controller interface shared by every controller.

A controller is a frozen (hashable, static) dataclass holding its design settings; its gains are a
separate pytree (dynamic: tuned, vmapped, differentiated). Once per control sample the simulator
calls

    command, state, info = controller(t, meas, ref, state, params, gains, dt)

with the (noisy) measurement and the sample period ``dt`` [s] (a static float: the simulator's
``SimConfig.control_dt``, the one source of the period; a controller never stores its own). The
command is the pair of requested valve openings; the actuator model clips them to [0, 1] and
the plant holds them for the whole sample (zero-order hold). ``info`` is a ``ControllerInfo``:
``guard`` and ``limit`` are counted per trajectory by the simulator, its ``signals`` are saved
with the trajectory for inspection.
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar

import jax.numpy as jnp

from .._signals import Command, ControllerInfo, Measurement, Reference


class Controller(abc.ABC):
    """Base class. Subclasses are ``@dataclasses.dataclass(frozen=True)`` with static settings."""

    name: ClassVar[str]
    #: True for laws built for the valve-controlled motors only (refused on the ``paper``
    #: plant, whose fictitious spool input acts with the opposite sign: docs/model.md).
    physical_plants_only: ClassVar[bool] = False
    #: Why (one clause, for the refusal message); empty: the sign of eq. (14).
    paper_plant_reason: ClassVar[str] = ""
    #: Gains the law needs strictly positive (a Lyapunov weight or a damping: a negative or
    #: zero value turns the loop into positive feedback or removes its stability margin).
    positive_gains: ClassVar[tuple[str, ...]] = ()
    #: Gains that may be zero (the term is switched off) but never negative.
    nonnegative_gains: ClassVar[tuple[str, ...]] = ()
    #: Gains that select a structure, 0 or 1, not a value: refused otherwise, and never tuned
    #: (no gradient flows through a switch).
    switches: ClassVar[tuple[str, ...]] = ()

    @staticmethod
    def is_switch_value(value: Any) -> bool:
        """Whether ``value`` is one a switch gain may take: 0 or 1."""
        return value in (0, 1)

    @abc.abstractmethod
    def default_gains(self) -> Any:
        """The gain pytree used when the user gives none (documented per controller)."""

    def init_state(self, params: Any, gains: Any, dtype: Any) -> Any:
        """Internal controller state at t = 0 (integrators, filters). Stateless by default."""
        del params, gains
        return jnp.zeros((), dtype)

    @abc.abstractmethod
    def __call__(
        self, t: Any, meas: Measurement, ref: Reference, state: Any, params: Any, gains: Any,
        dt: float,
    ) -> tuple[Command, Any, ControllerInfo]:
        """One control sample of period ``dt`` [s]: returns (command, new state, info)."""
