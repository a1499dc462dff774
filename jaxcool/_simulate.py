"""The sampled-data simulator: plant + controller + scenario -> trajectory.

A scan of scans: the outer ``lax.scan`` runs over saved points (every ``save_every`` control
samples), the middle over control samples (zero-order hold of the command), the inner over RK4
sub-steps. Everything is jitted once per (plant, controller, config, scenario shape); parameters,
gains, scenario values and keys are dynamic, so new values never recompile, and any of them can
be vmapped (Monte Carlo) or differentiated. Each saved block is a ``jax.checkpoint`` boundary, so
reverse mode stores one carry per saved point and recomputes inside a block: memory grows with
duration / (save_every * control_dt), not with the number of sub-steps.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp

from ._actuator import clip_opening
from ._integrate import rk4_steps
from ._metrics import Accumulator, accumulate, init_accumulator
from ._params import PlantParams, cast
from ._pytree import pytree_dataclass, static_field
from ._scenario import Scenario
from .controllers._base import Command, Controller, Measurement, Reference
from .plants._base import Disturbance, Flows, Plant, PlantState

#: Sensor noise of the paper: band-limited white noise of power 1e-5 sampled at 5 ms, i.e. a
#: variance of 1e-5 / 5e-3 = 2e-3 (sigma = 0.0447) in each sensor's unit.
PAPER_NOISE_SIGMA = math.sqrt(1e-5 / 5e-3)
#: The measured channels that get noise (T_e, T_r, T_inf [K], omega_p, omega_f [rad/s]); the
#: pressure transducers are taken as noise-free (the paper does not say which sensors are noisy).
NOISY_CHANNELS = ("T_e", "T_r", "T_inf", "omega_p", "omega_f")


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static simulation settings (changing them recompiles).

    ``control_dt``: controller sample period [s]; ``substeps``: RK4 sub-steps per sample (None:
    the plant's default sub-step); ``save_every``: keep every N-th sample in the trajectory;
    ``noise``: add sensor noise; ``noise_sigma``: its standard deviation (sensor units);
    ``checkpoint``: rematerialise each saved block in reverse mode (bounded memory);
    ``soft_peak_tau``: temperature [K] of the smooth peak error (``jaxcool.metrics`` key
    ``soft_peak_K``, the differentiable stand-in for ``eta_ess_K`` used by tuning costs).
    """

    control_dt: float = 5.0e-3
    substeps: int | None = None
    save_every: int = 20
    noise: bool = True
    noise_sigma: float = PAPER_NOISE_SIGMA
    checkpoint: bool = True
    soft_peak_tau: float = 0.05

    def __post_init__(self) -> None:
        if not (math.isfinite(self.control_dt) and self.control_dt > 0):
            raise ValueError(f"control_dt = {self.control_dt!r} s must be finite and > 0")
        if self.substeps is not None and (not isinstance(self.substeps, int) or self.substeps < 1):
            raise ValueError(f"substeps = {self.substeps!r} must be an integer >= 1")
        if not isinstance(self.save_every, int) or self.save_every < 1:
            raise ValueError(f"save_every = {self.save_every!r} must be an integer >= 1")
        if not (math.isfinite(self.noise_sigma) and self.noise_sigma >= 0):
            raise ValueError(f"noise_sigma = {self.noise_sigma!r} must be finite and >= 0")
        if not (math.isfinite(self.soft_peak_tau) and self.soft_peak_tau > 0):
            raise ValueError(f"soft_peak_tau = {self.soft_peak_tau!r} K must be finite and > 0")

    def n_substeps(self, plant: Plant) -> int:
        if self.substeps is not None:
            return self.substeps
        return max(1, math.ceil(self.control_dt / plant.default_dt - 1e-9))


@pytree_dataclass
class Trajectory:
    """A simulated run. Arrays have a leading axis of saved points (after any vmap axes)."""

    t: Any  # saved sample times [s]
    state: PlantState  # plant state at the saved samples
    meas: Measurement  # what the controller saw (noisy)
    command: Command  # valve openings applied (clipped to [0, 1])
    T_ed: Any  # reference [K]
    dist: Disturbance  # Q_in, Q_o [W], T_inf [K]
    info: dict  # controller signals at the saved samples
    final_state: PlantState
    quad: Flows  # time integrals of the flows over the run [J]
    acc: Accumulator  # running metric sums at the control rate
    first_nonfinite: Any  # first control sample whose step was not finite (or left
    #                       STATE_BOUND), -1 if none
    T_ref: Any  # offset of the temperature states [K]
    duration: float = static_field(default=0.0)  # simulated time [s]
    control_dt: float = static_field(default=5e-3)
    save_dt: float = static_field(default=0.1)
    settle: float = static_field(default=0.0)
    soft_peak_tau: float = static_field(default=0.05)

    @property
    def T_e(self) -> Any:
        """Engine temperature at the saved samples [K]."""
        return self.state.dT_e + jnp.expand_dims(self.T_ref, -1)

    @property
    def T_r(self) -> Any:
        """Radiator temperature at the saved samples [K]."""
        return self.state.dT_r + jnp.expand_dims(self.T_ref, -1)


def _dtype_of(params: PlantParams) -> Any:
    return jnp.asarray(params.C_e).dtype


def _all_finite(tree: Any) -> Any:
    leaves = jax.tree_util.tree_leaves(tree)
    return functools.reduce(jnp.logical_and, [jnp.all(jnp.isfinite(x)) for x in leaves])


#: Largest |state component| (SI: K, rad/s, Pa) of a sound run; the physical ones stay below
#: ~1e8. Past it a run has blown up (an RK4 step beyond its stability limit) and is frozen.
STATE_BOUND = 1.0e12


def _within_bound(tree: Any) -> Any:
    leaves = jax.tree_util.tree_leaves(tree)
    return functools.reduce(jnp.logical_and,
                            [jnp.all(jnp.abs(x) <= STATE_BOUND) for x in leaves])  # fmt: skip


def _bounded(tree: Any) -> Any:
    """The state clipped to +-STATE_BOUND (the identity, with gradient 1, on a sound run). The
    vector field of a run that is blowing up then never sees an overflow: every value in the
    step stays finite, so the zero cotangent that the freeze gives the failed step yields a zero
    gradient, not 0 * inf = NaN (a failed Monte Carlo sample must not poison the gradient)."""
    return jax.tree_util.tree_map(lambda x: jnp.clip(x, -STATE_BOUND, STATE_BOUND), tree)


def _noisy(meas: Measurement, key: Any, k: Any, sigma: float, dtype: Any) -> Measurement:
    z = sigma * jax.random.normal(jax.random.fold_in(key, k), (len(NOISY_CHANNELS),), dtype)
    return dataclasses.replace(
        meas, **{name: getattr(meas, name) + z[i] for i, name in enumerate(NOISY_CHANNELS)}
    )


def n_samples(scenario: Scenario, config: SimConfig) -> int:
    """Number of control samples of a run (time is an integer sample count)."""
    return int(round(scenario.duration / config.control_dt))


@functools.partial(jax.jit, static_argnames=("plant", "controller", "config"))
def simulate(
    plant: Plant,
    controller: Controller,
    params: PlantParams,
    gains: Any,
    scenario: Scenario,
    key: Any,
    config: SimConfig = SimConfig(),
    noise_scale: Any = 1.0,
    controller_params: PlantParams | None = None,
) -> Trajectory:
    """Simulate the closed loop over ``scenario.duration``.

    **Arguments:**
    - ``plant``, ``controller``: static model objects (``get_plant``, ``get_controller``).
    - ``params``: a ``PlantParams`` pytree; its dtype (float32 or float64) sets the run's dtype.
    - ``gains``: the controller's gain pytree (``controller.default_gains()``).
    - ``scenario``: disturbances, reference and initial state.
    - ``key``: PRNG key for the sensor noise; sample k uses ``fold_in(key, k)``.
    - ``config``: a static ``SimConfig``.
    - ``noise_scale``: a dynamic factor on ``config.noise_sigma`` (a Monte Carlo sample's
      sensor quality; vmappable). New values do not recompile, but a Python float and an
      array are different input types to ``jit``: pass arrays of the run's dtype throughout.
    - ``controller_params``: the plant model the controller was designed with, when the real
      plant (``params``) differs from it: a Monte Carlo sample of the bench controlled by gains
      and a law that only know the nominal model (``jaxcool.sweep`` does this). Default: the
      controller knows ``params`` exactly.

    **Returns:** a ``Trajectory``; ``jaxcool.metrics(traj)`` gives the metrics.

    Example:
        >>> traj = simulate(get_plant("hydraulic"), get_controller("constant"), bench(),
        ...                 get_controller("constant").default_gains(), paper_test2(),
        ...                 jax.random.PRNGKey(0))
    """
    dtype = _dtype_of(params)
    params = cast(params, dtype)
    model = params if controller_params is None else cast(controller_params, dtype)
    gains = cast(gains, dtype)
    scenario = cast(scenario, dtype)
    Ts = jnp.asarray(config.control_dt, dtype)
    m = config.n_substeps(plant)
    dt = Ts / m
    n = n_samples(scenario, config)
    n_blocks, rem = divmod(n, config.save_every)
    settle = jnp.asarray(scenario.settle, dtype)
    noise_scale = jnp.asarray(noise_scale, dtype)

    def dist_at(t: Any) -> Disturbance:
        Q_in, Q_o, T_inf = scenario.disturbances(t)
        return Disturbance(Q_in=Q_in, Q_o=Q_o, T_inf=T_inf)

    def sample(carry: tuple, k: Any) -> tuple[tuple, tuple]:
        """One control sample k: measure, control, hold, integrate, account."""
        state, quad, cstate, acc, bad = carry
        t_k = k.astype(dtype) * Ts
        dist = dist_at(t_k)
        T_ed = scenario.T_ed(t_k)
        meas = plant.measure(state, params, dist)
        if config.noise:
            meas = _noisy(meas, key, k, config.noise_sigma * noise_scale, dtype)
        cmd, cstate_new, info = controller(t_k, meas, Reference(T_ed=T_ed), cstate, model, gains)
        X_p, sat_p = clip_opening(cmd.X_p)
        X_f, sat_f = clip_opening(cmd.X_f)
        applied = Command(X_p=X_p, X_f=X_f)
        u = plant.hold(applied, state, params)

        def f(t: Any, y: tuple) -> tuple:
            return plant.vector_field(t, _bounded(y[0]), u, params, dist_at(t))

        new_state, new_quad = rk4_steps(f, t_k, (state, quad), dt, m)
        ok = _all_finite((new_state, new_quad)) & _within_bound(new_state)
        # A non-finite or blown-up step freezes the run at its last sound state and is reported.
        new_state = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new_state, state)
        new_quad = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new_quad, quad)
        bad = jnp.where((bad < 0) & ~ok, k.astype(bad.dtype), bad)
        limit = info.get("limit", jnp.zeros((), dtype))
        guard = info.get("guard", jnp.zeros((), dtype))
        d_energy = (new_quad.hyd_p + new_quad.hyd_f) - (quad.hyd_p + quad.hyd_f)
        T_e = params.T_ref + state.dT_e
        acc = accumulate(acc, T_ed - T_e, t_k >= settle, d_energy,
                         sat_p | sat_f | (limit > 0), guard,
                         limit + sat_p.astype(dtype) + sat_f.astype(dtype),
                         config.soft_peak_tau)  # fmt: skip
        record = (t_k, state, meas, applied, T_ed, dist, info)
        return (new_state, new_quad, cstate_new, acc, bad), record

    def block(carry: tuple, b: Any) -> tuple[tuple, tuple]:
        """``save_every`` samples; records the first of them."""
        k0 = b * config.save_every
        carry, record = sample(carry, k0)

        def rest(c: tuple, k: Any) -> tuple[tuple, None]:
            return sample(c, k)[0], None

        carry, _ = jax.lax.scan(rest, carry, k0 + jnp.arange(1, config.save_every))
        return carry, record

    if config.checkpoint:
        block = jax.checkpoint(block)

    state0 = plant.init_state(params, scenario.init, dtype)
    z = jnp.zeros((), dtype)
    carry0 = (state0, Flows(z, z, z, z), controller.init_state(model, gains, dtype),
              init_accumulator(dtype), jnp.asarray(-1, jnp.int32))  # fmt: skip
    carry, rec = jax.lax.scan(block, carry0, jnp.arange(n_blocks))
    if rem:

        def tail(c: tuple, k: Any) -> tuple[tuple, None]:
            return sample(c, k)[0], None

        carry, _ = jax.lax.scan(tail, carry, n_blocks * config.save_every + jnp.arange(rem))
    state, quad, _, acc, bad = carry
    t, st, meas, cmd, T_ed, dist, info = rec
    return Trajectory(
        t=t, state=st, meas=meas, command=cmd, T_ed=T_ed, dist=dist, info=info,
        final_state=state, quad=quad, acc=acc, first_nonfinite=bad, T_ref=params.T_ref,
        duration=n * config.control_dt, control_dt=config.control_dt,
        save_dt=config.save_every * config.control_dt, settle=float(scenario.settle),
        soft_peak_tau=config.soft_peak_tau,
    )  # fmt: skip


def hydraulic_power(plant: Plant, traj: Trajectory, params: PlantParams) -> Any:
    """Instantaneous P_Lp Q_Lp + P_Lf Q_Lf [W] at the saved samples of ``traj``."""
    params = cast(params, _dtype_of(params))

    def one(state: PlantState, cmd: Command, dist: Disturbance) -> Any:
        _, flows = plant.vector_field(0.0, state, plant.hold(cmd, state, params), params, dist)
        return flows.hyd_p + flows.hyd_f

    return jax.vmap(one)(traj.state, traj.command, traj.dist)
