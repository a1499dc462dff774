"""Solver speed: batch-1 and batch-256 forward runs per solver configuration, a 256-sample
sweep and one tuning step with the default vs the fast solver (``docs/solvers.md`` §6).

Float64, sensor noise on, plant ``hydraulic``, controller ``backstepping``, paper-test2 with
the scenario's omega_po (``jaxcool.setup.resolve``). Compile time is measured apart
(``lower().compile()``) and every run is timed after it; each timing is the fastest of
``--repeats`` runs. Writes ``solver_speed.json`` and ``solver_speed.md`` to ``--out``.

    python benchmarks/solver_speed.py --out benchmarks/results/solvers
    python benchmarks/solver_speed.py --quick --out /tmp/speed     # 60 s batch-1, no sweep/tune

Figures from a shared machine are noisy: compare ratios within one run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jaxcool as jc  # noqa: E402
import jaxcool.sweep as sweep  # noqa: E402
import jaxcool.tuning as tuning  # noqa: E402
from jaxcool.setup import resolve  # noqa: E402
from jaxcool.uncertainty import load_spec  # noqa: E402

CONFIGS = ("rk4:40", "rk4:20", "implicit-euler:1", "rosenbrock-euler:1", "exp-euler:2")
TUNE_CONFIG = Path(__file__).resolve().parents[1] / "tuning" / "paper-test2-backstepping.toml"


def parse(c: str) -> tuple[str, int]:
    name, m = c.split(":")
    return name, int(m)


def sim_config(c: str, **kw) -> jc.SimConfig:
    name, m = parse(c)
    return jc.SimConfig(solver=name, substeps=m, noise=True, **kw)


def timed(fn, args, repeats: int) -> tuple[float, float]:
    """(compile s, fastest run s) of ``jax.jit(fn)`` on ``args``."""
    t0 = time.perf_counter()
    exe = jax.jit(fn).lower(*args).compile()
    comp = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(exe(*args))
        best = min(best, time.perf_counter() - t0)
    return comp, best


def forward(study, c: str, batch: int, repeats: int) -> dict:
    cfg = sim_config(c)
    keys = jax.random.split(jax.random.PRNGKey(0), batch)

    def run(keys):
        def one(k):
            tr = jc.simulate(study.plant, study.controller, study.params, study.gains,
                             study.scenario, k, cfg)  # fmt: skip
            return jc.metrics(tr)["p_sys_W"], tr.outcome

        return jax.vmap(one)(keys)

    comp, run_s = timed(run, (keys,), repeats)
    n = jc._simulate.n_samples(study.scenario, cfg)
    return {"config": c, "batch": batch, "horizon_s": n * cfg.control_dt, "compile_s": comp,
            "run_s": run_s, "samples_per_s": batch * n / run_s}  # fmt: skip


def sweep_time(study, c: str | None, n: int) -> dict:
    cfg = jc.SimConfig(noise=True) if c is None else sim_config(c)
    t0 = time.perf_counter()
    r = sweep.run_sweep(study.plant, study.controller, study.params, study.gains,
                        study.scenario, load_spec(), n, jax.random.PRNGKey(0), cfg,
                        progress=False)  # fmt: skip
    total = time.perf_counter() - t0
    del r
    return {"config": c or "default", "n": n, "total_s": total,
            "devices": len(jax.devices()), "per_4096_s_upper": total * 4096 / n}  # fmt: skip


def tune_step(c: str | None, duration: float | None) -> dict:
    cfg = tuning.load_config(TUNE_CONFIG)
    scale = 1.0
    if duration is not None:
        scale = 600.0 / duration  # the bundled config's one scenario is 600 s
        cfg = dataclasses.replace(cfg, scenarios=tuple(
            dataclasses.replace(sc, duration=float(duration)) for sc in cfg.scenarios))  # fmt: skip
    if c is not None:
        name, m = parse(c)
        cfg = dataclasses.replace(cfg, sim={**cfg.sim, "solver": name, "substeps": m})
    setup = tuning.build(cfg)
    state = tuning.initial_state(setup)
    record = tuning.new_record(setup)
    times = []

    def on_step(st, rows, msgs):
        times.append(time.perf_counter())
        return False

    t0 = time.perf_counter()
    try:
        tuning.iterate(setup, state, record, 2, on_step=on_step)
    except ValueError as e:  # a start whose run is not sound (e.g. flagged untrusted)
        return {"config": c or "default", "horizon_s": 600.0 / scale, "error": str(e)}
    first, second = times[0] - t0, times[1] - times[0]
    # a step's run time grows with the horizon, its compile does not
    return {"config": c or "default", "horizon_s": 600.0 / scale, "first_step_s": first,
            "step_s": second, "compile_s_est": first - second,
            "per_30_steps_600s_s": (first - second) + 30 * second * scale}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--configs", default=",".join(CONFIGS))
    ap.add_argument(
        "--fast", default="implicit-euler:1", help="the fast configuration for sweep/tune"
    )
    ap.add_argument("--horizon", type=float, default=600.0, help="batch-1 horizon [s]")
    ap.add_argument("--batch-horizon", type=float, default=60.0, help="batch-256 horizon [s]")
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--sweep-n", type=int, default=256)
    ap.add_argument(
        "--tune-duration",
        type=float,
        default=None,
        help="cut the tuning scenario to this horizon [s] (default: its 600 s)",
    )
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--only", default="forward,batch,sweep,tune")
    ap.add_argument("--quick", action="store_true", help="60 s batch-1, batch 64, no sweep/tune")
    a = ap.parse_args(argv)
    if a.quick:
        a.horizon, a.batch, a.only = 60.0, 64, "forward,batch"
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    only = set(a.only.split(","))
    res = {"load_start": os.getloadavg(), "devices": len(jax.devices()),
           "forward": [], "batch": [], "sweep": [], "tune": []}  # fmt: skip

    def save():
        res["load_end"] = os.getloadavg()
        (out / "solver_speed.json").write_text(json.dumps(res, indent=1))

    configs = a.configs.split(",")
    if "forward" in only:
        st = resolve("hydraulic", "backstepping", "bench", "paper-test2", duration=a.horizon)
        for c in configs:
            r = forward(st, c, 1, a.repeats)
            r["per_600_s"] = r["run_s"] * 600.0 / r["horizon_s"]
            res["forward"].append(r)
            print(
                f"batch 1   {c:20s} {r['run_s']:.3f} s per {r['horizon_s']:g} s "
                f"({r['per_600_s']:.2f} s per 600 s) compile {r['compile_s']:.1f} s",
                flush=True,
            )
            save()
    if "batch" in only:
        st = resolve("hydraulic", "backstepping", "bench", "paper-test2", duration=a.batch_horizon)
        for c in configs:
            r = forward(st, c, a.batch, 1)
            res["batch"].append(r)
            print(f"batch {a.batch} {c:20s} {r['samples_per_s']:.3g} samples/s "
                  f"({r['run_s']:.2f} s per {r['horizon_s']:g} s) compile {r['compile_s']:.1f} s",
                  flush=True)  # fmt: skip
            save()
    if "sweep" in only:
        st = resolve("hydraulic", "backstepping", "bench", "paper-test2")
        for c in (None, a.fast):
            r = sweep_time(st, c, a.sweep_n)
            res["sweep"].append(r)
            print(
                f"sweep {a.sweep_n} x 600 s {r['config']:20s} {r['total_s']:.1f} s incl. "
                f"compile (x{4096 // a.sweep_n}: {r['per_4096_s_upper']:.0f} s)",
                flush=True,
            )
            save()
    if "tune" in only:
        for c in ("rk4:40", None, a.fast):
            r = tune_step(c, a.tune_duration)
            res["tune"].append(r)
            if "error" in r:
                print(f"tune step {r['config']}: refused: {r['error']}", flush=True)
                continue
            print(f"tune step ({r['horizon_s']:g} s) {r['config']:20s} first "
                  f"{r['first_step_s']:.1f} s, then {r['step_s']:.1f} s/step: 30 steps at 600 s "
                  f"~{r['per_30_steps_600s_s']:.0f} s", flush=True)  # fmt: skip
            save()
    save()
    lines = [
        "# Solver speed (float64, noise on, hydraulic, backstepping, paper-test2)",
        "",
        f"Command: `python benchmarks/solver_speed.py {' '.join(sys.argv[1:] if argv is None else argv)}`; "
        f"devices {res['devices']}; load {res['load_start']} -> {res['load_end']}",
        "",
    ]
    if res["forward"]:
        lines += [
            "| config | batch 1 run [s] | horizon [s] | per 600 s [s] | compile [s] |",
            "|---|---|---|---|---|",
        ]
        lines += [
            f"| {r['config']} | {r['run_s']:.3f} | {r['horizon_s']:g} | "
            f"{r['per_600_s']:.2f} | {r['compile_s']:.1f} |"
            for r in res["forward"]
        ]
    if res["batch"]:
        lines += [
            "",
            f"| config | batch {a.batch} samples/s | run [s] per {a.batch_horizon:g} s "
            "| compile [s] |",
            "|---|---|---|---|",
        ]
        lines += [
            f"| {r['config']} | {r['samples_per_s']:.3g} | {r['run_s']:.2f} | "
            f"{r['compile_s']:.1f} |"
            for r in res["batch"]
        ]
    if res["sweep"]:
        lines += [
            "",
            "| sweep config | n | total incl. compile [s] | x 4096/n [s] |",
            "|---|---|---|---|",
        ]
        lines += [
            f"| {r['config']} | {r['n']} | {r['total_s']:.1f} | {r['per_4096_s_upper']:.0f} |"
            for r in res["sweep"]
        ]
    if res["tune"]:
        lines += [
            "",
            "| tune config | horizon [s] | first step [s] | later step [s] | "
            "30 steps at 600 s, extrapolated [s] |",
            "|---|---|---|---|---|",
        ]
        lines += [
            f"| {r['config']} | {r['horizon_s']:g} | {r['first_step_s']:.1f} | "
            f"{r['step_s']:.1f} | {r['per_30_steps_600s_s']:.0f} |"
            if "error" not in r
            else f"| {r['config']} | {r['horizon_s']:g} | refused: {r['error']} | | |"
            for r in res["tune"]
        ]
    (out / "solver_speed.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
