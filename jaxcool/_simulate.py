"""The sampled-data simulator: plant + controller + scenario -> trajectory.

A scan of scans: the outer ``lax.scan`` runs over saved points (every ``save_every`` control
samples), the middle over control samples (zero-order hold of the command), the inner over RK4
sub-steps. The middle loop holds every sample of a block, the first included: its record and
what the trust check needs of it leave the loop as outputs, and the check runs after the loop
(``check``), so the sample's code (controller, plant, integrator) is in the program once, not
twice (docs/solvers.md §6.5). Everything is jitted once per (plant, controller, config, scenario shape); parameters,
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

from ._continuous import CONTINUOUS_SOLVER, CONTROL_MODES, closed_loop_field, trusted_from_start
from ._integrate import PLANT_AWARE, SOLVERS, STABILITY_LIMIT, TIME_INPUTS
from ._metrics import TARGET_EXCESS, Accumulator, Outcome, accumulate, init_accumulator
from ._noise import PAPER_NOISE_SIGMA
from ._params import PlantParams, cast
from ._pytree import pytree_dataclass, static_field
from ._sample import control_step, disturbance_at, dtype_of
from ._scenario import Scenario
from ._signals import Command, ControllerInfo, Disturbance, Measurement
from ._stiff import disagreement
from .controllers._base import Controller
from .plants._base import AIR_SIDE_MODES, MOTORING_FLOWS, Flows, Plant, PlantState


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static simulation settings (changing them recompiles).

    ``control_dt``: controller sample period [s], the one source of the period (controllers
    receive it at every call); ``solver``: the integrator (``jaxcool.SOLVERS``: ``rk4``, ...;
    None: the plant's ``default_solver``); ``substeps``: its sub-steps per sample (None: the
    plant's default sub-step for that solver, ``n_substeps``); ``save_every``:
    keep every N-th sample in the trajectory; ``noise``: add sensor noise; ``noise_sigma``: its
    standard deviation (sensor units); ``checkpoint``: rematerialise each saved block in reverse
    mode (bounded memory); ``soft_peak_tau``: temperature [K] of the smooth peak error
    (``jaxcool.metrics`` key ``soft_peak_K``, the differentiable stand-in for ``eta_ess_K``);
    ``control``: ``"sampled"`` (the law once per sample, its command held) or
    ``"continuous"`` (the law at every integrator stage, the noise held over the sample;
    ``jaxcool._continuous``, docs/solvers.md §9); ``air_side``: ``"exact"`` (the plant's slow
    terms, the radiator's air side, at every integrator stage: the reference) or
    ``"per-sample"`` (once per control sample, to first order inside it, ``Plant.slow_context``,
    docs/solvers.md §6.4); None: the plant's ``default_air_side`` (continuous control: exact).
    """

    control_dt: float = 5.0e-3
    substeps: int | None = None
    save_every: int = 20
    noise: bool = True
    noise_sigma: float = PAPER_NOISE_SIGMA
    checkpoint: bool = True
    soft_peak_tau: float = 0.05
    solver: str | None = None
    #: Re-integrate the first sample of every saved block (RK4: at half the step; a stiff
    #: solver: by RK4 at the plant's ``default_dt``) and flag the run
    #: ``Outcome.UNTRUSTED_STEP`` where the two disagree (``docs/solvers.md`` §4; the
    #: motoring powers apart, ``Trajectory.trust_motoring``); costs one extra sample per
    #: ``save_every`` samples. The states and metrics are unchanged.
    trust_check: bool = True
    control: str = "sampled"
    air_side: str | None = None

    def __post_init__(self) -> None:
        # a value of the wrong type (from a file) is named like a bad value, not a TypeError
        def real(v: Any) -> bool:
            return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

        if not (real(self.control_dt) and self.control_dt > 0):
            raise ValueError(f"control_dt = {self.control_dt!r} s must be finite and > 0")
        if self.substeps is not None and (not isinstance(self.substeps, int) or self.substeps < 1):
            raise ValueError(f"substeps = {self.substeps!r} must be an integer >= 1")
        if not isinstance(self.save_every, int) or self.save_every < 1:
            raise ValueError(f"save_every = {self.save_every!r} must be an integer >= 1")
        if not (real(self.noise_sigma) and self.noise_sigma >= 0):
            raise ValueError(f"noise_sigma = {self.noise_sigma!r} must be finite and >= 0")
        if not (real(self.soft_peak_tau) and self.soft_peak_tau > 0):
            raise ValueError(f"soft_peak_tau = {self.soft_peak_tau!r} K must be finite and > 0")
        if self.solver is not None and (not isinstance(self.solver, str)
                                        or self.solver not in SOLVERS):  # fmt: skip
            raise ValueError(f"solver = {self.solver!r}; valid: {', '.join(SOLVERS)}")
        if not isinstance(self.control, str) or self.control not in CONTROL_MODES:
            raise ValueError(f"control = {self.control!r}; valid: "
                             f"{', '.join(CONTROL_MODES)}")  # fmt: skip
        if self.air_side is not None and (not isinstance(self.air_side, str)
                                          or self.air_side not in AIR_SIDE_MODES):  # fmt: skip
            raise ValueError(f"air_side = {self.air_side!r}; valid: {', '.join(AIR_SIDE_MODES)}")
        if self.air_side == "per-sample" and self.continuous:
            raise ValueError("air_side = 'per-sample' needs control = 'sampled' (continuous "
                             "control has no samples to expand about); valid with continuous: "
                             "'exact'")  # fmt: skip

    def solver_name(self, plant: Plant) -> str:
        """The integrator of a run: ``solver``, or if None the plant's ``default_solver``
        (continuous control: ``CONTINUOUS_SOLVER``)."""
        if self.solver is not None:
            return self.solver
        return CONTINUOUS_SOLVER if self.continuous else plant.default_solver

    def per_sample_air_side(self, plant: Plant) -> bool:
        """Whether the run takes the plant's slow terms once per sample (``air_side``, or if
        None the plant's ``default_air_side``; continuous control: never). The one rule."""
        if self.continuous:
            return False
        return (self.air_side or plant.default_air_side) == "per-sample"

    @property
    def continuous(self) -> bool:
        """Whether the law is evaluated at every integrator stage (``control``)."""
        return self.control == "continuous"

    def n_substeps(self, plant: Plant) -> int:
        """Sub-steps per sample: ``substeps``, or (None) as many as the plant's default
        sub-step for the run's solver needs: ``default_dt`` for an explicit solver,
        ``stiff_dt`` for a stiff one (``PLANT_AWARE``). The one rule for defaults."""
        if self.substeps is not None:
            return self.substeps
        dt = plant.stiff_dt if self.solver_name(plant) in PLANT_AWARE else plant.default_dt
        return max(1, math.ceil(self.control_dt / dt - 1e-9))


@pytree_dataclass
class Trajectory:
    """A simulated run. Arrays have a leading axis of saved points (after any vmap axes)."""

    t: Any  # saved sample times [s]
    state: PlantState  # plant state at the saved samples
    meas: Measurement  # what the controller saw (noisy)
    command: Command  # valve openings applied (clipped to [0, 1])
    T_ed: Any  # reference [K]
    dist: Disturbance  # Q_in, Q_o [W], T_inf [K]
    info: ControllerInfo  # controller signals at the saved samples
    final_state: PlantState
    quad: Flows  # time integrals of the flows over the run [J]
    acc: Accumulator  # running metric sums at the control rate
    outcome: Any  # an ``Outcome`` code (int32)
    first_bad: Any  # first control sample whose step was not sound, -1 if none
    T_ref: Any  # offset of the temperature states [K]
    trust: Any  # largest trust-check disagreement of the verdict's states and flows (<= 1 trusted)
    #: the same for the motoring powers, which the verdict leaves out (docs/solvers.md §4):
    #: ``p_motoring_W`` is resolved where it is <= 1
    trust_motoring: Any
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

    @property
    def motoring_resolved(self) -> Any:
        """Whether the trust check found the motoring powers (``p_motoring_W``) resolved."""
        return self.trust_motoring <= 1.0

    @property
    def sound(self) -> Any:
        """Whether every step was finite, within the physical bounds and trusted."""
        return self.outcome == Outcome.SOUND


def _all_finite(tree: Any) -> Any:
    leaves = jax.tree_util.tree_leaves(tree)
    return functools.reduce(jnp.logical_and, [jnp.all(jnp.isfinite(x)) for x in leaves])


#: Largest |state component| (SI: K, rad/s, Pa, A, m, m/s) the vector field is ever evaluated
#: at. Far beyond every physical bound (``Plant.within_bounds``), it only keeps a blowing-up
#: step's arithmetic finite.
STATE_CLAMP = 1.0e12


def _clamped(tree: Any) -> Any:
    """The state clipped to +-STATE_CLAMP (the identity, with gradient 1, on a sound run). The
    vector field of a run that is blowing up then never sees an overflow: every value in the
    step stays finite, so the zero cotangent that the freeze gives the failed step yields a zero
    gradient, not 0 * inf = NaN (a failed Monte Carlo sample must not poison the gradient)."""
    return jax.tree_util.tree_map(lambda x: jnp.clip(x, -STATE_CLAMP, STATE_CLAMP), tree)


def n_samples(scenario: Scenario, config: SimConfig) -> int:
    """Number of control samples of a run (time is an integer sample count)."""
    return int(round(scenario.duration / config.control_dt))


@pytree_dataclass
class _Carry:
    """The scan carry: everything one control sample hands to the next."""

    state: PlantState
    quad: Flows
    cstate: Any
    acc: Accumulator
    outcome: Any
    first_bad: Any
    trust: Any
    trust_motoring: Any


@pytree_dataclass
class _Record:
    """What a saved sample keeps."""

    t: Any
    state: PlantState
    meas: Measurement
    command: Command
    T_ed: Any
    dist: Disturbance
    info: ControllerInfo


@pytree_dataclass
class _Probe:
    """What the trust check needs of a sample (``simulate``'s ``check``): the run's step
    before the freeze, whether it was sound, and the inputs that fix its vector field."""

    run: tuple  # (state, quad) at the sample's end, as the run's solver gave them
    ok: Any
    u: Any
    aux: Any
    meas: Any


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
    dtype = dtype_of(params)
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
    sigma = config.noise_sigma * jnp.asarray(noise_scale, dtype) if config.noise else None
    solver = config.solver_name(plant)
    per_sample = config.per_sample_air_side(plant)
    solve = SOLVERS[solver]
    if solver in PLANT_AWARE:
        solve = functools.partial(solve, storage=lambda s: plant.stored_energy(s, params),
                                  scale=plant.state_scale(params))  # fmt: skip
    trust_tol = plant.trust_tolerance(params)
    # The trust check's second integration of a sample: a stiff solver against the plant's
    # explicit reference (RK4 at ``default_dt``: its error at 5 ms is not O(h) on every plant,
    # so its own half step can agree with it while both are wrong, docs/solvers.md §4); RK4
    # against itself at half the step. Continuous control: the same closed-loop field and
    # solver at twice the sub-steps (an explicit reference is unstable on the law's fast
    # loops, docs/solvers.md §9).
    # ``f(t, y)`` is the sample's vector field; ``held(t, y, dist)`` the same with the
    # disturbances given, for a solver that evaluates them before its loop (``TIME_INPUTS``;
    # None under continuous control).
    def dist_of(t: Any) -> Disturbance:
        return disturbance_at(scenario, t)

    def solve_sample(f: Any, held: Any, t: Any, y: Any, h: Any, n_sub: int) -> Any:
        """The run's solver over ``n_sub`` sub-steps of ``h``, given the disturbances at every
        stage time up front where it takes them."""
        if held is not None and solver in TIME_INPUTS:
            return solve(held, t, y, h, n_sub, inputs=dist_of)
        return solve(f, t, y, h, n_sub)

    if solver in PLANT_AWARE and not config.continuous:
        m_fine = max(1, math.ceil(config.control_dt / plant.default_dt - 1e-9))

        def fine_solve(f: Any, held: Any, t: Any, y: Any) -> Any:
            return SOLVERS["rk4"](held, t, y, Ts / m_fine, m_fine, inputs=dist_of)
    else:

        def fine_solve(f: Any, held: Any, t: Any, y: Any) -> Any:
            return solve_sample(f, held, t, y, dt / 2, 2 * m)

    def fields(cstate: Any, u: Any, meas: Measurement, aux: Any) -> tuple[Any, Any]:
        """A sample's vector field ``f(t, y)`` and, under sampled control, ``held(t, y,
        dist)`` (None under continuous control), from what the sample fixed: the controller's
        state at its start, the held input ``u``, the measurement and ``aux`` (continuous
        control: the noise-free measurement; sampled: the slow context, or None)."""
        if config.continuous:  # the law inside the vector field, the noise held
            return closed_loop_field(plant, controller, cstate, (aux, meas), params, model,
                                     gains, scenario, config.control_dt, disturbance_at,
                                     _clamped), None  # fmt: skip

        def held(t: Any, y: tuple, dist: Disturbance) -> tuple:
            return plant.vector_field(t, _clamped(y[0]), u, params, dist, aux)

        def f(t: Any, y: tuple) -> tuple:
            return held(t, y, disturbance_at(scenario, t))

        return f, held

    def sample(c: _Carry, k: Any) -> tuple[_Carry, tuple[_Record, _Probe | None]]:
        """One control sample k: measure, control, hold, integrate, account. Returns the next
        carry, the sample's record and what the trust check needs of it (``block``; None
        without the check)."""
        cs = control_step(plant, controller, k, c.state, c.cstate, params, model, gains,
                          scenario, key, sigma, config.control_dt)  # fmt: skip
        if config.continuous:
            aux = None if sigma is None else plant.measure(c.state, params, cs.dist)
        else:
            # the slow terms once, at the sample's start (the state's and disturbances' of
            # its first stage), for every stage of the run's and the trust check's steps
            aux = plant.slow_context(c.state, params, cs.dist) if per_sample else None
        f, held = fields(c.cstate, cs.u, cs.meas, aux)
        new_state, new_quad = solve_sample(f, held, cs.t, (c.state, c.quad), dt, m)
        finite = _all_finite((new_state, new_quad))
        ok = finite & plant.within_bounds(new_state, params)
        # only a checked run's loop stacks them (``block`` reads the first)
        probe = _Probe(run=(new_state, new_quad), ok=ok, u=cs.u, aux=aux,
                       meas=cs.meas if config.continuous else None) \
            if config.trust_check else None  # fmt: skip
        # An unsound step freezes the run at its last sound state and is reported.
        new_state = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new_state, c.state)
        new_quad = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new_quad, c.quad)
        # An unsound step supersedes an earlier untrusted one.
        first = ((c.first_bad < 0) | (c.outcome == Outcome.UNTRUSTED_STEP)) & ~ok
        outcome = jnp.where(first, jnp.where(finite, Outcome.OUT_OF_BOUNDS, Outcome.NONFINITE),
                            c.outcome).astype(c.outcome.dtype)  # fmt: skip
        first_bad = jnp.where(first, k.astype(c.first_bad.dtype), c.first_bad)
        limit, guard = cs.info.limit, cs.info.guard
        d_energy = (new_quad.hyd_p + new_quad.hyd_f) - (c.quad.hyd_p + c.quad.hyd_f)
        T_e = params.T_ref + c.state.dT_e
        acc = accumulate(c.acc, cs.T_ed - T_e, cs.t >= settle, d_energy,
                         (cs.n_clipped > 0) | (limit > 0), guard, limit + cs.n_clipped,
                         config.soft_peak_tau, (cs.applied.X_p, cs.applied.X_f),
                         cs.info.signals.get(TARGET_EXCESS, 0.0))  # fmt: skip
        record = _Record(t=cs.t, state=c.state, meas=cs.meas, command=cs.applied, T_ed=cs.T_ed,
                         dist=cs.dist, info=cs.info)  # fmt: skip
        return (_Carry(new_state, new_quad, cs.cstate, acc, outcome, first_bad, c.trust,
                       c.trust_motoring), (record, probe))  # fmt: skip

    def rest(c: _Carry, k: Any) -> tuple[_Carry, None]:
        return sample(c, k)[0], None

    def check(c0: _Carry, k0: Any, probe: _Probe, carry: _Carry) -> _Carry:
        """The trust check of a block's first sample k0 (from the block's start ``c0``), run
        after the block: the sample is integrated again (``fine_solve``) and ``carry``, the
        block's end, is flagged untrusted at k0 where the two disagree, unless a step of the
        block was unsound (an unsound step supersedes an untrusted one). The same verdict as
        checking at k0 itself, with the sample's code traced once per block, not twice."""
        t = k0.astype(dtype) * Ts
        f, held = fields(c0.cstate, probe.u, probe.meas, probe.aux)
        fine = fine_solve(f, held, t, (c0.state, c0.quad))
        ratio, ratio_mot = disagreement((c0.state, c0.quad), probe.run, fine, trust_tol,
                                        lambda s: plant.stored_energy(s, params), Ts,
                                        MOTORING_FLOWS)  # fmt: skip
        # carry.first_bad < 0: nothing flagged before k0 nor unsound in the block
        untrusted = probe.ok & (carry.first_bad < 0) & ~(ratio <= 1.0)  # NaN: untrusted
        return dataclasses.replace(
            carry,
            outcome=jnp.where(untrusted, Outcome.UNTRUSTED_STEP,
                              carry.outcome).astype(carry.outcome.dtype),
            first_bad=jnp.where(untrusted, k0.astype(carry.first_bad.dtype), carry.first_bad),
            trust=jnp.where(probe.ok, jnp.maximum(c0.trust, ratio), c0.trust),
            trust_motoring=jnp.where(probe.ok, jnp.maximum(c0.trust_motoring, ratio_mot),
                                     c0.trust_motoring))  # fmt: skip

    def block(carry: _Carry, b: Any) -> tuple[_Carry, _Record]:
        """``save_every`` samples in one loop; records the first of them and checks it."""
        k0 = b * config.save_every
        c0 = carry
        carry, (records, probes) = jax.lax.scan(sample, carry,
                                                k0 + jnp.arange(config.save_every))
        first = jax.tree_util.tree_map(lambda x: x[0], (records, probes))
        if config.trust_check:
            carry = check(c0, k0, first[1], carry)
        return carry, first[0]

    if config.checkpoint:
        block = jax.checkpoint(block)

    state0 = plant.init_state(params, scenario.init, dtype)
    z = jnp.zeros((), dtype)
    # A stiff solver on a plant it was not validated on is untrusted from the start, and so
    # is an explicit sub-step past its stability limit on the plant's stiffest known mode.
    flagged = jnp.asarray(not trusted_from_start(plant, solver in PLANT_AWARE, config.continuous))
    if solver in STABILITY_LIMIT:
        flagged |= ~(plant.stiffest_rate(params) * dt < STABILITY_LIMIT[solver])
    carry0 = _Carry(state=state0, quad=Flows.zeros(z),
                    cstate=controller.init_state(model, gains, dtype), acc=init_accumulator(dtype),
                    outcome=jnp.where(flagged, Outcome.UNTRUSTED_STEP,
                                      Outcome.SOUND).astype(jnp.int32),
                    first_bad=jnp.where(flagged, 0, -1).astype(jnp.int32), trust=z,
                    trust_motoring=z)  # fmt: skip
    carry, rec = jax.lax.scan(block, carry0, jnp.arange(n_blocks))
    if rem:
        carry, _ = jax.lax.scan(rest, carry, n_blocks * config.save_every + jnp.arange(rem))
    return Trajectory(
        t=rec.t, state=rec.state, meas=rec.meas, command=rec.command, T_ed=rec.T_ed,
        dist=rec.dist, info=rec.info, final_state=carry.state, quad=carry.quad, acc=carry.acc,
        outcome=carry.outcome, first_bad=carry.first_bad, T_ref=params.T_ref, trust=carry.trust,
        trust_motoring=carry.trust_motoring,
        duration=n * config.control_dt, control_dt=config.control_dt,
        save_dt=config.save_every * config.control_dt, settle=float(scenario.settle),
        soft_peak_tau=config.soft_peak_tau,
    )  # fmt: skip


def hydraulic_power(plant: Plant, traj: Trajectory, params: PlantParams) -> Any:
    """Instantaneous P_Lp Q_Lp + P_Lf Q_Lf [W] at the saved samples of ``traj``."""
    params = cast(params, dtype_of(params))

    def one(state: PlantState, cmd: Command, dist: Disturbance) -> Any:
        _, flows = plant.vector_field(0.0, state, plant.hold(cmd, state, params), params, dist)
        return flows.hyd_p + flows.hyd_f

    return jax.vmap(one)(traj.state, traj.command, traj.dist)
