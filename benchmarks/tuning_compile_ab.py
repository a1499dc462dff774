"""Compile and run time of the tuning's three programs against a reference revision, in one
process (``docs/solvers.md`` §6.5): the tuning objective J(theta), its forward-mode gradient
and its reverse-mode gradient (``jaxcool.tuning.value_and_grad``), for the working tree's
``jaxcool`` and a git revision's copy (``--against``, imported as ``jaxcool_ref`` by
``overhead_ab.import_revision``), compiled and timed in alternation so both see the same load.

Float64, the corrected backstepping law on the hydraulic plant (bench parameters), paper-test2
cut to ``--horizon`` seconds, 4 tuned gains (K_e, K_r, K_p, K_f), noise on, trust check on.
Compile = ``jit(...).lower(...).compile()``; run = the fastest of ``--repeats`` calls. The
values and gradients of the two revisions are compared too.

    python benchmarks/tuning_compile_ab.py --against main --horizon 5 --out DIR
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from overhead_ab import import_revision  # noqa: E402

TUNE = ("K_e", "K_r", "K_p", "K_f")


def programs(pkg: object, horizon: float) -> tuple[dict, tuple]:
    """{name: jitted function} of the three programs of ``pkg`` and their arguments."""
    tuning = importlib.import_module(pkg.__name__ + ".tuning")
    ctrl = pkg.get_controller("backstepping")
    sc = dataclasses.replace(pkg.get_scenario("paper-test2"), duration=horizon,
                             settle=horizon / 4)  # fmt: skip
    prob = tuning.Problem(plant=pkg.get_plant("hydraulic"), controller=ctrl,
                          sim=pkg.SimConfig(), tune=TUNE)  # fmt: skip
    data = tuning.Data(params=pkg.bench(), scenarios=(sc,), scenario_weights=jnp.ones(1),
                       base_gains=ctrl.default_gains())  # fmt: skip
    w = tuning.CostWeights(rms=1.0, peak=0.5, power=0.5)
    theta, key = prob.theta(data.base_gains), jax.random.PRNGKey(3)

    def objective(th, w, key, data):
        return tuning.objective(prob, th, w, key, data)[0]

    def grad(mode):
        vg = tuning.value_and_grad(prob, mode)
        return lambda th, w, key, data: vg(th, w, key, data)[2]

    fns = {"objective": jax.jit(objective), "forward-mode gradient": jax.jit(grad("forward")),
           "reverse-mode gradient": jax.jit(grad("reverse"))}  # fmt: skip
    return fns, (theta, w, key, data)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--against", required=True, help="git revision of the reference")
    ap.add_argument("--horizon", type=float, default=5.0, help="paper-test2 cut [s]")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    import jaxcool

    ref = import_revision(a.against)
    sides = {"ref": programs(ref, a.horizon), "new": programs(jaxcool, a.horizon)}
    rows = []
    for name in sides["ref"][0]:
        row = {"program": name}
        outs = {}
        for side, (fns, args) in sides.items():  # alternate: ref, then new, per program
            t0 = time.perf_counter()
            exe = fns[name].lower(*args).compile()
            row[f"{side}_compile_s"] = time.perf_counter() - t0
            times = []
            for _ in range(a.repeats):
                t0 = time.perf_counter()
                outs[side] = np.asarray(jax.block_until_ready(exe(*args)))
                times.append(time.perf_counter() - t0)
            row[f"{side}_run_s"] = min(times)
        scale = np.max(np.abs(outs["ref"])) or 1.0
        row["max_rel_diff"] = float(np.max(np.abs(outs["new"] - outs["ref"])) / scale)
        rows.append(row)
        print(f"{name}: compile {row['ref_compile_s']:.1f} -> {row['new_compile_s']:.1f} s, "
              f"run {row['ref_run_s']:.3f} -> {row['new_run_s']:.3f} s, "
              f"max rel. diff {row['max_rel_diff']:.1e}", flush=True)  # fmt: skip
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "tuning_compile_ab.json").write_text(json.dumps(
        {"against": a.against, "horizon_s": a.horizon, "load": os.getloadavg()[0],
         "rows": rows}, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
