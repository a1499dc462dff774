"""One CPU device per core for the sweep, set before JAX starts (standard library only)."""

from __future__ import annotations

import os


def one_host_device_per_core() -> None:
    """Before JAX starts its backends: make one CPU device per core, unless XLA_FLAGS already
    sets the count. XLA runs a vmapped batch on one CPU device on about one core, so the sweep
    shards its samples over these devices (``python benchmarks/sweep_devices.py --counts 0,2``
    measures the gain). On a GPU machine the GPUs stay the default devices."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" in flags:
        return
    try:  # deferred: a private JAX hook, asked without starting a backend
        from jax._src import xla_bridge

        started = xla_bridge.backends_are_initialized()
    except (ImportError, AttributeError):  # a JAX without this private hook: leave it alone
        return
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if not started and cores and cores > 1:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={cores}".strip()
