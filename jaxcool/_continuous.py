"""The continuous-time controller mode (``SimConfig(control="continuous")``, docs/solvers.md §9).

In the default ``"sampled"`` mode the law runs once per control sample and its command is held
(zero-order hold) while the plant is integrated over the sample: a digital controller. In the
``"continuous"`` mode the law is part of the right-hand side: at every integrator stage the
plant state is measured, the law evaluated and its clipped command applied, so the closed loop
is the ODE a Simulink model with continuous blocks integrates. Two things stay per sample:

- the **sensor noise**: the paper's band-limited white noise has a 5 ms sampling time
  (Sec. 5.1), so sample k's draw (``add_noise`` from ``fold_in(key, k)``) is held over
  [t_k, t_k + control_dt) and added to the continuous measurement at every stage;
- the controller's **internal state** (integrators, filters, rate limits): every stage sees the
  state of the sample's start and the state update of the evaluation at t_k is kept, i.e. the
  controller's own states are integrated by forward Euler at ``control_dt`` (as in the sampled
  mode); only the memoryless part of the law is continuous. The published backstepping law is
  stateless, so for it the mode is the continuous law exactly.

A stiff solver's Jacobian (``jax.jacfwd`` on the flattened state) then includes the law, so an
L-stable step carries speed loops far faster than the step (the printed gains' 15 us pump loop
on the ``paper`` plant). The trust check integrates the sample a second time with the same
closed-loop field and solver at twice the sub-steps (an explicit reference at the plant's
``default_dt`` is unstable on such loops).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax

from ._actuator import clip_opening
from ._signals import Command, Measurement, Reference

#: The controller modes of ``SimConfig.control``.
CONTROL_MODES = ("sampled", "continuous")
#: The integrator a continuous-mode run uses when ``SimConfig.solver`` is None: backward Euler
#: by line-searched Newton (``_implicit_ls``: L-stable, and it finds the narrow band between
#: the law's clips where plain Newton cycles; docs/solvers.md §9).
CONTINUOUS_SOLVER = "implicit-euler-ls"
#: Plants on which a stiff solver in continuous mode was measured against a fast sampled run
#: (``tests/test_continuous.py``); on the others a continuous stiff run keeps the plant's
#: ``stiff_validated`` flag.
CONTINUOUS_VALIDATED = frozenset({"paper"})


def closed_loop_field(plant: Any, controller: Any, cstate: Any,
                      start: tuple[Measurement | None, Measurement], params: Any, model: Any,
                      gains: Any, scenario: Any, control_dt: float, disturbance_at: Callable,
                      clamp: Callable) -> Callable:  # fmt: skip
    """``f(t, (state, quad)) -> (d state/dt, flows)`` of the closed loop over one sample:
    measure (+ the sample's noise, ``noisy - clean`` of ``start = (clean, noisy)``, the
    measurements at the sample's start; clean None: no noise), the law with the sample-start
    ``cstate``, the actuator clip, the plant's hold and vector field at time t."""
    clean, noisy = start
    noise = None if clean is None else jax.tree_util.tree_map(lambda a, b: b - a, clean, noisy)

    def f(t: Any, y: tuple) -> tuple:
        state = clamp(y[0])
        dist = disturbance_at(scenario, t)
        meas = plant.measure(state, params, dist)
        if noise is not None:
            meas = jax.tree_util.tree_map(lambda a, b: a + b, meas, noise)
        cmd, _, _ = controller(t, meas, Reference(T_ed=scenario.T_ed(t)), cstate, model, gains,
                               control_dt)  # fmt: skip
        applied = Command(X_p=clip_opening(cmd.X_p)[0], X_f=clip_opening(cmd.X_f)[0])
        return plant.vector_field(t, state, plant.hold(applied, state, params), params, dist)

    return f


def trusted_from_start(plant: Any, solver_is_stiff: bool, continuous: bool) -> bool:
    """Whether a run may start ``SOUND``: not a stiff solver on a plant where it was not
    measured to meet the targets (``Plant.stiff_validated``; in continuous mode also
    ``CONTINUOUS_VALIDATED``)."""
    if not solver_is_stiff:
        return True
    return plant.stiff_validated or (continuous and plant.name in CONTINUOUS_VALIDATED)
