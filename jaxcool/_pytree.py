"""A tiny helper: frozen dataclasses registered as JAX pytrees.

Every field is a pytree child (dynamic: it can be jitted, vmapped and differentiated) unless it is
declared with ``static_field()``, which makes it part of the tree structure (it changes shapes or
code paths, so changing it recompiles).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp


def static_field(**kwargs: Any) -> Any:
    """A dataclass field that is static (hashable metadata, not a pytree leaf)."""
    metadata = dict(kwargs.pop("metadata", {}))
    metadata["static"] = True
    return dataclasses.field(metadata=metadata, **kwargs)


def pytree_dataclass(cls: type) -> type:
    """Make ``cls`` a frozen dataclass and register it as a pytree."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    data = [f.name for f in fields if not f.metadata.get("static", False)]
    meta = [f.name for f in fields if f.metadata.get("static", False)]
    return jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)


def replace(obj: Any, **changes: Any) -> Any:
    """``dataclasses.replace`` re-exported so callers need not import dataclasses."""
    return dataclasses.replace(obj, **changes)


def stack(trees: Any) -> Any:
    """Stack equal-structure pytrees (parameter sets, gains, scenarios) along a new leading
    axis, for ``jax.vmap``: ``simulate`` vmapped over ``stack([bench(), other])``."""
    trees = list(trees)
    if not trees:
        raise ValueError("stack: give at least one pytree")
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)
