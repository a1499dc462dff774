"""Open-loop commands: constant valve openings, or openings that follow a profile in time."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp
import numpy as np

from .._pytree import pytree_dataclass
from .._scenario import Profile
from .._signals import Command, ControllerInfo
from ._base import Controller


@pytree_dataclass
class ConstantGains:
    """The held valve openings (dimensionless, the actuator clips to [0, 1])."""

    X_p: Any = 0.113  # the bench pump's steady opening at 12 kW (docs/parameters.md §3.6)
    X_f: Any = 0.49  # the bench fan's steady opening at 12 kW


@dataclasses.dataclass(frozen=True)
class ConstantCommand(Controller):
    """X_p, X_f held constant: the trivial controller, for exercising the plant."""

    name = "constant"

    def default_gains(self) -> ConstantGains:
        return ConstantGains()

    def __call__(self, t, meas, ref, state, params, gains, dt):
        z = jnp.zeros_like(meas.T_e)
        return Command(X_p=gains.X_p + z, X_f=gains.X_f + z), state, ControllerInfo.quiet(z)


@pytree_dataclass
class OpenLoopGains:
    """Valve openings as profiles of time."""

    X_p: Profile
    X_f: Profile


@dataclasses.dataclass(frozen=True)
class OpenLoop(Controller):
    """X_p(t), X_f(t) from profiles: open-loop tests against reference solvers."""

    name = "open-loop"

    def default_gains(self) -> OpenLoopGains:
        t = np.array([0.0, 100.0, 200.0, 300.0])
        return OpenLoopGains(
            X_p=Profile(t, np.array([0.10, 0.10, 0.14, 0.12]), 0.02, 60.0),
            X_f=Profile(t, np.array([0.45, 0.55, 0.50, 0.40]), 0.05, 90.0),
        )

    def __call__(self, t, meas, ref, state, params, gains, dt):
        z = jnp.zeros_like(meas.T_e)
        return Command(X_p=gains.X_p(t) + z, X_f=gains.X_f(t) + z), state, ControllerInfo.quiet(z)
