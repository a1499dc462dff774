"""Derivative-free tuning from a tuning config, with the optimiser comparison's machinery:

    python experiments/dfree_tune.py --config tuning/paper-test2-vehicle-pwm.toml \\
        --method nelder_mead --max-evals 40 --out runs/tune-vehicle-pwm

For a controller whose cost has no useful gradient (the PWM of Table 3: its on/off valve makes
J piecewise constant in the gains). The config is built by the tuner (``jaxcool.tuning.build``),
so J, its coordinates (log gains, logits of bounded ones), the plant sets of
``cost.average_over`` and the noise are the tuner's; the search is
``optimizer_comparison.run_nelder_mead`` or ``run_cma`` on it, stopped after ``--max-evals``
cost evaluations. The config must fix its noise sample (``noise.resample = false``): a
derivative-free search needs the same function at every evaluation.

Before the search, the gradient check: the tuner's own step at the start gives dJ/dtheta (the
forward-mode sensitivities an Adam step would use), and central differences of J at
+-``--fd-step`` in each coordinate give the slope the search sees.

Writes ``best_gains.json`` to ``--out`` (loadable by ``jaxcool simulate --gains``): the gains,
J at the start and the best point on the tune's evaluation noise key (what ``jaxcool tune``
reports), the metrics there (the mean over the plant sets, as ``jaxcool tune`` records
them), the gradient check, the search trace and the command.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from optimizer_comparison import batch_fn, run_cma, run_nelder_mead  # noqa: E402

from jaxcool.io.files import write_json  # noqa: E402
from jaxcool.tuning import build, evaluate, initial_state, load_config  # noqa: E402

METHODS = {"nelder_mead": run_nelder_mead, "cma_es": run_cma}
#: What the tune records per scenario (tests/test_bundled_tuning.py reruns these).
KEYS = ("eta_ess_K", "rms_error_settled_K", "p_sys_W", "saturation_fraction",
        "valve_travel_f_per_s", "valve_travel_p_per_s", "target_excess")  # fmt: skip


def scenario_metrics(setup, x: np.ndarray) -> tuple[float, dict]:
    """J and the per-scenario metrics of ``x`` on the tune's evaluation key (seed + 10000)."""
    w = jax.tree_util.tree_map(lambda a: a[:1], setup.weights)
    key = jax.random.PRNGKey(setup.cfg.seed + 10_000)
    J, aux = evaluate(setup.problem, jnp.asarray(x)[None], w, key, setup.data)
    per = {name: {k: float(np.asarray(m[k])[0]) for k in KEYS}
           for name, m in zip(setup.scenario_names, aux["scenarios"], strict=True)}  # fmt: skip
    return float(np.asarray(J)[0]), per


def gradient_check(setup, fd_step: float) -> dict:
    """dJ/dtheta from the tuner's step at the start, and central differences of J."""
    t0 = time.perf_counter()
    _, info = setup.step(initial_state(setup), setup.weights, setup.seed_key, setup.data)
    grad = np.asarray(info["grad"])[0]
    step_s = time.perf_counter() - t0
    x0 = np.asarray(setup.theta0[0])
    p = len(x0)
    xs = np.vstack([x0 + s * fd_step * np.eye(p)[j] for j in range(p) for s in (1, -1)])
    t0 = time.perf_counter()
    J = batch_fn(setup, 2 * p)(xs)
    fd = (J[0::2] - J[1::2]) / (2 * fd_step)
    return {"J": float(np.asarray(info["J"])[0]), "grad": grad.tolist(),
            "grad_norm": float(np.linalg.norm(grad)), "step_with_compile_s": step_s,
            "fd_step": fd_step, "fd_slope": fd.tolist(), "fd_J_plus": J[0::2].tolist(),
            "fd_J_minus": J[1::2].tolist(), "fd_batch_with_compile_s": time.perf_counter() - t0,
            "coordinates": list(setup.problem.tune)}  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, required=True, help="tuning config TOML")
    ap.add_argument("--method", choices=tuple(METHODS), default="nelder_mead")
    ap.add_argument("--max-evals", type=int, default=40,
                    help="cost evaluations of the search (each: every plant set of "
                         "cost.average_over, every scenario)")  # fmt: skip
    ap.add_argument("--fd-step", type=float, default=0.05,
                    help="central-difference step of the gradient check, in the tuner's "
                         "coordinates (0.05: 5 %% of a log gain)")  # fmt: skip
    ap.add_argument("--no-gradient-check", action="store_true")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    cfg = load_config(a.config)
    if cfg.noise and cfg.noise_resample:
        print(f"{a.config}: noise.resample must be false for a derivative-free search (the "
              "same noise sample at every evaluation)", file=sys.stderr)  # fmt: skip
        return 2
    a.out.mkdir(parents=True, exist_ok=True)
    command = "python experiments/dfree_tune.py " + " ".join(sys.argv[1:])
    setup = build(cfg)
    x0 = np.asarray(setup.theta0[0])
    out: dict = {"controller": cfg.controller, "plant": cfg.plant, "tuned": list(cfg.tune),
                 "method": a.method, "max_evals": a.max_evals, "command": command,
                 "config": str(a.config)}  # fmt: skip
    if not a.no_gradient_check:
        print("gradient check ...", file=sys.stderr, flush=True)
        out["gradient_check"] = gradient_check(setup, a.fd_step)
        write_json(a.out / "best_gains.json", out)
    f = batch_fn(setup, 1) if a.method == "nelder_mead" else batch_fn(setup, 8)
    print(f"{a.method}, {a.max_evals} evaluations ...", file=sys.stderr, flush=True)
    clock = METHODS[a.method](f, x0, np.inf, a.max_evals)
    x = clock.best_x if clock.best_x is not None else x0
    J0, m0 = scenario_metrics(setup, x0)
    J1, m1 = scenario_metrics(setup, x)
    out.update(J=J1, J_initial=J0, J_search=clock.best_J, evaluations=clock.evals,
               wall_s=clock.elapsed(), gains=setup.gains_dict(x), initial=setup.gains_dict(x0),
               metrics=m1, initial_metrics=m0,
               evaluation="noise key PRNGKey(seed + 10000), 1 realisation, noise on",
               trace=clock.trace)  # fmt: skip
    write_json(a.out / "best_gains.json", out)
    print(f"J: start {J0:.4f} -> best {J1:.4f} ({clock.evals:g} evaluations, "
          f"{clock.elapsed():.0f} s); gains {setup.values(x)}")  # fmt: skip
    for name, m in m1.items():
        print(f"  {name}: |eta_ess| {m0[name]['eta_ess_K']:.3f} -> {m['eta_ess_K']:.3f} K, "
              f"P_sys {m0[name]['p_sys_W']:.1f} -> {m['p_sys_W']:.1f} W")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
