"""The one batched runner of sampled closed loops (sweeps and robust tuning), and the split of a
batched scenario into the leaves that vary between samples and those the batch shares.

Only the varying leaves are batched: a profile's sinusoid shared by every sample is then
evaluated once per time for the whole batch instead of once per sample, which made a sweep
about 3x faster (``benchmarks/sweep_devices.py`` measures it).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax

from ._scenario import Scenario
from ._simulate import SimConfig, simulate


def varying_scenario_leaves(spec: Any, scenario: Scenario) -> tuple[bool, ...]:
    """Which leaves of ``scenario`` (in ``jax.tree_util`` order) differ between samples of the
    uncertainty ``spec``: the ``values`` of a sampled profile and, in relative mode, its
    ``amplitude`` (what ``uncertainty.apply`` writes)."""
    mode = {e.name.split(".", 1)[1]: e.mode for e in spec.entries if e.name.startswith("scenario.")}
    flags = []
    for path, _ in jax.tree_util.tree_flatten_with_path(scenario)[0]:
        names = [k.name for k in path if isinstance(k, jax.tree_util.GetAttrKey)]
        field, leaf = names[0], names[-1]
        flags.append(field in mode and (leaf == "values"
                                        or (leaf == "amplitude" and mode[field] == "relative")))
    return tuple(flags)


def split_scenarios(batch: Scenario, flags: tuple[bool, ...]) -> tuple[list, list]:
    """A batched ``Scenario`` -> (its varying leaves, batched; the others, from sample 0)."""
    leaves = jax.tree_util.tree_leaves(batch)
    return ([x for x, f in zip(leaves, flags, strict=True) if f],
            [x[0] for x, f in zip(leaves, flags, strict=True) if not f])  # fmt: skip


def merge_scenario(treedef: Any, flags: tuple[bool, ...], rows: list, shared: list) -> Scenario:
    """One sample's ``Scenario`` from ``split_scenarios``'s parts (``rows`` already indexed)."""
    r, s = iter(rows), iter(shared)
    return jax.tree_util.tree_unflatten(treedef, [next(r) if f else next(s) for f in flags])


def simulate_batch(plant: Any, controller: Any, params: Any, gains: Any, treedef: Any,
                   flags: tuple[bool, ...], rows: list, shared: list, keys: Any,
                   noise_scale: Any, config: SimConfig, controller_params: Any = None,
                   reduce: Callable[[Any], Any] = lambda traj: traj) -> Any:  # fmt: skip
    """``reduce(simulate(...))`` vmapped over a batch of sampled ``params``, scenario ``rows``
    (``split_scenarios``; ``treedef`` and ``flags`` static), noise ``keys`` and
    ``noise_scale``, with the same ``gains`` for all. ``controller_params``: the model the
    controller knows (None: each sample's own ``params``)."""

    def one(p: Any, r: list, k: Any, ns: Any) -> Any:
        sc = merge_scenario(treedef, flags, r, shared)
        return reduce(simulate(plant, controller, p, gains, sc, k, config, noise_scale=ns,
                               controller_params=controller_params))  # fmt: skip

    return jax.vmap(one)(params, rows, keys, noise_scale)
