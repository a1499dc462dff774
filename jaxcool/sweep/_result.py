"""A finished sweep on the host, and which of its samples failed."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np


@dataclasses.dataclass
class SweepResult:
    """A finished sweep, on the host (NumPy). N samples, n_env envelope times.

    ``index`` (N,): sample indices; ``values``: each sampled quantity (N,) in the spec's order
    (a parameter's SI value, a scenario level [W or K], a noise sigma); ``noise_scale`` (N,);
    ``metrics``, ``status``: ``jaxcool.metrics`` and ``jaxcool.status`` per sample, (N,)
    each (``run_sweep(bound=True)`` adds the metrics ``bound_K`` and ``excess_K``);
    ``failed`` (N,) bool; ``t`` (n_env,) [s], ``T_ed`` (n_env,) [K] (nominal reference) and
    ``T_e`` (N, n_env) [K]: the decimated engine temperature; ``info``: how it ran (n, chunk,
    chunks, devices, compile and run seconds); ``sensitivity``: see ``run_sweep``'s
    ``grad_worst``.
    """

    index: np.ndarray
    values: dict[str, np.ndarray]
    noise_scale: np.ndarray
    metrics: dict[str, np.ndarray]
    status: dict[str, np.ndarray]
    failed: np.ndarray
    t: np.ndarray
    T_ed: np.ndarray
    T_e: np.ndarray
    info: dict[str, Any]
    sensitivity: dict[str, Any] | None = None


def failed_mask(m: dict[str, Any], st: dict[str, Any]) -> np.ndarray:
    """True where a sample is not finite or any of its metrics is not."""
    bad = ~np.asarray(st.get("sound", st["finite"]), bool)  # sound: finite and in bounds
    for v in m.values():
        bad |= ~np.isfinite(np.asarray(v, float))
    return bad
