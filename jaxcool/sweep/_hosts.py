"""One sweep run by several processes (one per host, or several on one host) through
``jax.distributed``: joining the run before JAX starts its backends. Afterwards ``run_sweep``
shards the samples over ``jax.devices()`` (the devices of every process, ``_shard``), each
process feeds its own devices and every process gets the full, all-gathered result."""

from __future__ import annotations

import jax


def join_processes(coordinator: str, num_processes: int, process_id: int,
                   timeout_s: int = 300) -> None:  # fmt: skip
    """Make this process ``process_id`` of the ``num_processes`` that run one sweep.

    Call it in every process before anything starts JAX's backends (any computation,
    ``jax.devices()``). ``coordinator``: ``"HOST:PORT"``, the address of process 0's host
    (which runs the coordinator) and a free port there, the same in every process;
    ``timeout_s``: how long to wait for the others to join. CPU devices exchange the results
    through gloo collectives, set here (without them the all-gather of ``run_sweep`` fails on
    CPU). Write files from ``jax.process_index() == 0`` only.

    Raises ``ValueError`` for arguments out of range, ``RuntimeError`` (from JAX) if its
    backends have already started.
    """
    host, _, port = coordinator.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"coordinator = {coordinator!r} must be HOST:PORT (process 0's host "
                         "and a free port on it)")  # fmt: skip
    if not isinstance(num_processes, int) or num_processes < 1:
        raise ValueError(f"num_processes = {num_processes!r} must be an integer >= 1")
    if not isinstance(process_id, int) or not 0 <= process_id < num_processes:
        raise ValueError(f"process_id = {process_id!r} must be an integer in "
                         f"0 .. {num_processes - 1} (num_processes - 1)")  # fmt: skip
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                               process_id=process_id, initialization_timeout=timeout_s)  # fmt: skip
