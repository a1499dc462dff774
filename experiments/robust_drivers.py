"""The robust report's floor and drivers (``robust_report.py`` runs them):

- ``floor_analysis``: each sample's floor max(open-valve bound, |bias_Te|) (``jaxcool.sweep.
  bias_floor``: what it assumes), the p95 of the excess floor against the target, and the
  check that no sample beats its floor by more than the law's own mean residual.
- ``sensitivities``: for the worst samples of a sweep by excess error, d eta_ess / d each
  sampled quantity (forward mode, ``jaxcool.sweep.sample_gradients``) times that quantity's
  std in the spec, and one entry against a central finite difference.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

#: Draws of the spec's own sampler that estimate each quantity's std (its spread in the spec).
SPREAD_DRAWS = 16384
#: A sample "beats" its floor when eta_ess < floor - this [K]: rounding and the settled
#: window's own mean residual (below) are far smaller on a regulated sample.
BEAT_TOL = 1e-3


def floor_analysis(c: dict, bound: np.ndarray, excess: np.ndarray, folder: Path) -> dict:
    """The floor figures of one sweep: ``c`` its samples.csv columns, ``bound`` and
    ``excess`` per sample, ``folder`` its output (envelope.npz: the decimated T_e traces that
    give each sample's mean settled error)."""
    from jaxcool.sweep import bias_floor, excess_floor

    b = c["sensor.bias_Te"]
    eta = c["eta_ess_K"]
    floor = bias_floor(b, bound)
    xfloor = excess_floor(b, bound)
    mean_err = settled_mean_error(folder)
    res = mean_err - b  # the law's residual mean: the floor assumes it ~0
    beat = np.flatnonzero(np.isfinite(floor) & (eta < floor - BEAT_TOL))
    return {
        "floor_K": floor.tolist(), "excess_floor_K": xfloor.tolist(),
        "excess_floor_p95_K": float(np.nanpercentile(xfloor, 95)),
        "eta_floor_p95_K": float(np.nanpercentile(floor, 95)),
        "n_bias_above_bound": int(np.sum(np.abs(b) > bound)),
        # the floor's margin: eta_ess - floor (>= 0 on every sample the floor covers)
        "margin_K": {"min": float(np.nanmin(eta - floor)),
                     "p50": float(np.nanmedian(eta - floor))},
        "beat": [{"index": int(c["index"][i]), "eta_ess_K": float(eta[i]),
                  "floor_K": float(floor[i]), "bound_K": float(bound[i]),
                  "bias_Te_K": float(b[i]), "mean_error_K": float(mean_err[i]),
                  "residual_K": float(mean_err[i] - b[i])} for i in beat],
        # mean settled true error minus bias_Te: the law's residual mean (measured error and
        # sensor lag); the floor assumes it is ~0
        "residual_abs_p50_K": float(np.nanmedian(np.abs(res))),
        "residual_abs_p95_K": float(np.nanpercentile(np.abs(res), 95)),
        "residual_abs_p95_unlimited_K": float(np.nanpercentile(np.abs(res[~(bound > 0)]), 95)),
        "residual_abs_max_K": float(np.nanmax(np.abs(res))),
        # the largest residuals, with the share of samples at an actuator limit
        "residual_worst": [{"index": int(c["index"][i]), "residual_K": float(res[i]),
                            "bound_K": float(bound[i]),
                            "saturation_fraction": float(c["saturation_fraction"][i])}
                           for i in np.argsort(-np.nan_to_num(np.abs(res)))[:5]],
        "excess_over_floor_p95_K": float(np.nanpercentile(excess - xfloor, 95)),
    }  # fmt: skip


def settled_mean_error(folder: Path) -> np.ndarray:
    """Each sample's mean of T_ed - T_e [K] over the last full period of the set-point's
    sinusoid (paper-test2: 300 .. 600 s) if the settled window holds one, else over the
    settled window; from the sweep's decimated traces (envelope.npz; config.toml gives the
    settling time and the period). Over a full period of a periodic response the law's
    integrator, and the sensor lag's element, return to their start, so the mean measured
    error and the lag's mean error are 0 there: what is left is the bias."""
    import tomllib

    z = np.load(folder / "envelope.npz")
    sc = tomllib.loads((folder / "config.toml").read_text())["scenario"]
    t, end, period = z["t_s"], float(sc["duration"]), float(sc["T_ed"]["period"])
    start = end - period if 0 < period <= end - float(sc["settle"]) else float(sc["settle"])
    on = t >= start
    return np.mean(z["T_ed_K"][None, on] - z["T_e_K"][:, on], axis=1)


def study(gains_file: str, duration: float | None = None) -> tuple:
    """(plant, controller, params (float64), gains, scenario, config) as
    ``jaxcool sweep --gains FILE [--duration D]`` builds them with the bundled sweep defaults."""
    import jax.numpy as jnp

    from jaxcool import cast
    from jaxcool.setup import load_gains_file, resolve
    from jaxcool.sweep import read_sweep_config

    cfg = read_sweep_config(None)
    f = load_gains_file(gains_file)
    s = resolve(cfg.plant, f.controller or cfg.controller, cfg.params, cfg.scenario,
                gains={**cfg.gains, **f.gains}, load=cfg.load, settle=cfg.settle,
                sim={"noise": cfg.noise, **cfg.sim, **f.sim},
                duration=cfg.duration if duration is None else duration)  # fmt: skip
    plant, controller, params, gains, scenario = s.loop
    return plant, controller, cast(params, jnp.float64), gains, scenario, s.sim


def spec_spread(spec: Any, params: Any, scenario: Any, key: Any, noise_sigma: float) -> dict:
    """Each quantity's std under ``spec`` [its unit], from SPREAD_DRAWS draws of the sampler."""
    from jaxcool.uncertainty import sample

    s = sample(spec, params, scenario, key, np.arange(SPREAD_DRAWS, dtype=np.int32), noise_sigma)
    return {k: float(np.std(np.asarray(v))) for k, v in s.values.items()}


def worst(excess: np.ndarray, k: int) -> np.ndarray:
    """Positions of the ``k`` largest finite ``excess`` values, largest first."""
    ok = np.flatnonzero(np.isfinite(excess))
    return ok[np.argsort(-excess[ok], kind="stable")[:k]]


def sensitivities(c: dict, excess: np.ndarray, gains_file: str, spec_name: str, seed: int,
                  first: int, count: int, fd_rel: float = 1e-3,
                  duration: float | None = None) -> dict:  # fmt: skip
    """d eta_ess / d quantity x its spec std for the worst samples ``first`` ..
    ``first + count - 1`` by ``excess`` (the sweep's samples.csv columns ``c``), re-run
    exactly as the sweep ran them (their eta_ess is returned to check against the sweep's).
    With ``first = 0`` also central finite differences of the worst sample's largest entry,
    at steps ``fd_rel`` and ``fd_rel / 10`` x its spread. ``duration``: a shorter run (a smoke
    test; its eta_ess is not the sweep's)."""
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    from jaxcool import cast, metrics, simulate
    from jaxcool.sweep import noise_key, sample_gradients
    from jaxcool.uncertainty import apply, load_spec, sample

    plant, controller, params, gains, scenario, config = study(gains_file, duration)
    spec = load_spec(spec_name)
    key = jax.random.PRNGKey(seed)
    pos = worst(excess, first + count)[first:]
    index = c["index"][pos].astype(np.int32)
    s = jax.device_get(sample(spec, params, scenario, key, index, config.noise_sigma))
    spread = spec_spread(spec, params, scenario, jax.random.PRNGKey(seed + 1), config.noise_sigma)
    t0 = time.perf_counter()
    eta, grad = sample_gradients(plant, controller, params, gains, scenario, spec, key, config,
                                 s.values, index, "eta_ess_K")  # fmt: skip
    wall = time.perf_counter() - t0
    names = list(spec.names)
    scaled = {nm: (grad[nm] * spread[nm]).tolist() for nm in names}
    out = {
        "index": index.tolist(), "excess_K": excess[pos].tolist(),
        "eta_ess_K": c["eta_ess_K"][pos].tolist(), "eta_ess_rerun_K": eta.tolist(),
        "values": {q: np.asarray(s.values[q]).tolist() for q in names},
        "spread": spread, "grad": {q: grad[q].tolist() for q in names}, "scaled_K": scaled,
        "wall_s": [wall],
    }  # fmt: skip
    if first > 0:
        return out
    nm = max(names, key=lambda q: abs(scaled[q][0]))
    p0, s0 = params, cast(scenario, jnp.float64)

    @jax.jit
    def eta_at(v: dict) -> Any:
        p, sc, ns = apply(spec, p0, s0, v, config.noise_sigma)
        traj = simulate(plant, controller, p, gains, sc, noise_key(key, int(index[0])), config,
                        noise_scale=ns, controller_params=p0)  # fmt: skip
        return metrics(traj)["eta_ess_K"]

    v0 = {q: jnp.asarray(s.values[q][0]) for q in names}
    t1 = time.perf_counter()
    fds = []
    for h in (fd_rel * spread[nm], 0.1 * fd_rel * spread[nm]):
        up, dn = float(eta_at({**v0, nm: v0[nm] + h})), float(eta_at({**v0, nm: v0[nm] - h}))
        fds.append({"h": h, "fd": (up - dn) / (2 * h)})
    ad = float(grad[nm][0])
    out["fd"] = {"name": nm, "index": int(index[0]), "ad": ad, "steps": fds,
                 "rel_err": [abs(f["fd"] - ad) / max(abs(f["fd"]), 1e-300) for f in fds],
                 "wall_s": time.perf_counter() - t1}  # fmt: skip
    return out


def merge(parts: list[dict]) -> dict:
    """The batches of ``sensitivities`` as one: per-sample lists joined, the top three
    quantities per sample, the largest rerun difference, the first batch's check."""
    out: dict[str, Any] = {"spread": parts[0]["spread"], "fd": parts[0].get("fd")}
    for key in ("index", "excess_K", "eta_ess_K", "eta_ess_rerun_K", "wall_s"):
        out[key] = [x for p in parts for x in p[key]]
    for key in ("values", "grad", "scaled_K"):
        out[key] = {q: [x for p in parts for x in p[key][q]] for q in parts[0][key]}
    out["k"] = len(out["index"])
    sc = out["scaled_K"]
    out["top"] = [sorted(sc, key=lambda q: -abs(sc[q][j]))[:3] for j in range(out["k"])]
    out["rerun_max_diff_K"] = float(np.max(np.abs(np.subtract(out["eta_ess_rerun_K"],
                                                              out["eta_ess_K"]))))  # fmt: skip
    return out
