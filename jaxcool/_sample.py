"""One control sample before the plant is integrated over it: measure (+ noise), control,
clip, hold (``control_step``). ``simulate`` runs it at every sample; a user's own loop can too."""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from ._actuator import clip_opening
from ._noise import PAPER_NOISE_SIGMA, add_noise
from ._params import PlantParams
from ._pytree import pytree_dataclass
from ._scenario import Scenario
from ._signals import Command, ControllerInfo, Disturbance, Measurement, Reference
from .controllers._base import Controller
from .plants._base import Plant, PlantState


def dtype_of(params: PlantParams) -> Any:
    return jnp.asarray(params.C_e).dtype


def disturbance_at(scenario: Scenario, t: Any) -> Disturbance:
    """The scenario's exogenous inputs at time ``t`` [s]."""
    Q_in, Q_o, T_inf = scenario.disturbances(t)
    return Disturbance(Q_in=Q_in, Q_o=Q_o, T_inf=T_inf)


@pytree_dataclass
class ControlSample:
    """What happens at a control sample before the plant is integrated over it."""

    t: Any  # sample time [s]
    meas: Measurement  # what the controller saw
    applied: Command  # the clipped openings
    u: Any  # the plant input held over the sample (``Plant.hold``)
    cstate: Any  # the controller's new state
    info: ControllerInfo
    n_clipped: Any  # how many openings the actuator clipped (0, 1 or 2)
    T_ed: Any  # reference [K]
    dist: Disturbance  # disturbances at t


def control_step(plant: Plant, controller: Controller, k: Any, state: PlantState, cstate: Any,
                 params: PlantParams, model: PlantParams, gains: Any, scenario: Scenario,
                 key: Any, sigma: Any, control_dt: float) -> ControlSample:  # fmt: skip
    """One control sample k: measure (+ noise of standard deviation ``sigma`` from ``key``,
    and ``params.sensor.sigma_P`` times ``sigma / PAPER_NOISE_SIGMA`` on the pressures;
    ``sigma=None``: no noise), control (the law sees ``model``, the plant runs on ``params``),
    clip, hold. ``simulate`` runs this, then integrates the plant over the sample with the
    input held."""
    dtype = dtype_of(params)
    t_k = k.astype(dtype) * jnp.asarray(control_dt, dtype)
    dist = disturbance_at(scenario, t_k)
    T_ed = scenario.T_ed(t_k)
    meas = plant.measure(state, params, dist)
    if sigma is not None:
        meas = add_noise(meas, key, k, sigma, params.sensor.sigma_P * (sigma / PAPER_NOISE_SIGMA))
    cmd, cstate_new, info = controller(t_k, meas, Reference(T_ed=T_ed), cstate, model, gains,
                                       control_dt)  # fmt: skip
    X_p, sat_p = clip_opening(cmd.X_p)
    X_f, sat_f = clip_opening(cmd.X_f)
    applied = Command(X_p=X_p, X_f=X_f)
    return ControlSample(t=t_k, meas=meas, applied=applied, u=plant.hold(applied, state, params),
                         cstate=cstate_new, info=info,
                         n_clipped=sat_p.astype(dtype) + sat_f.astype(dtype), T_ed=T_ed,
                         dist=dist)  # fmt: skip
