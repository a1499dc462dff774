"""Batch throughput of the closed loop at several git revisions, each in its own process:

    python benchmarks/revision_throughput.py 5b1a8cc HEAD --horizon 10 --batch 64
    python benchmarks/revision_throughput.py HEAD --plant hydraulic/eq2   # the paper's radiator
    python benchmarks/revision_throughput.py HEAD --set sensor.sigma_P=0 --no-trust-check
    python benchmarks/revision_throughput.py HEAD --air-side exact --air-side per-sample

For each revision, its ``jaxcool`` package (``git archive``) runs the same loop: the first
``--horizon`` seconds of paper-test2, the ``--plant`` (default hydraulic), backstepping with its default gains,
sensor noise on, the revision's default solver and sub-steps, float64, ``jit(vmap(simulate))``
over ``--batch`` noise keys with the parameters, gains and keys as jit arguments. Compile and
run are timed apart (the run: fastest of 2). Only public API present at every revision since
the first robust report (5b1a8cc) is used. The machine is shared and noisy: compare revisions
measured in one call, and rerun before quoting a ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import dataclasses, json, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import jaxcool as jc
H, B, name, sets, trust = float(sys.argv[1]), int(sys.argv[2]), sys.argv[3], json.loads(sys.argv[4]), sys.argv[5] == "1"
extra = json.loads(sys.argv[6])
sc = dataclasses.replace(jc.get_scenario("paper-test2"), duration=H)
plant, ctrl = jc.get_plant(name), jc.get_controller("backstepping")
p = jc.with_overrides(jc.bench(), sets) if sets else jc.bench()
g = ctrl.default_gains()
cfg = jc.SimConfig(noise=True, **extra) if trust else jc.SimConfig(noise=True, trust_check=False, **extra)
pb = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x), (B,) + jnp.shape(x)), p)
keys = jax.random.split(jax.random.PRNGKey(0), B)
def run(pb, g, keys):
    one = lambda pp, k: jc.metrics(jc.simulate(plant, ctrl, pp, g, sc, k, cfg))["p_sys_W"]
    return jax.vmap(one)(pb, keys)
t0 = time.perf_counter(); exe = jax.jit(run).lower(pb, g, keys).compile()
compile_s = time.perf_counter() - t0
best = float("inf")
for _ in range(2):
    t0 = time.perf_counter(); v = jax.block_until_ready(exe(pb, g, keys))
    best = min(best, time.perf_counter() - t0)
n = round(H / cfg.control_dt)
print(json.dumps({"compile_s": compile_s, "run_s": best, "samples_per_s": B * n / best,
                  "s_per_600s_trajectory": 600.0 / H * best / B,
                  "mean_p_sys_W": float(jnp.mean(v))}))
"""


def measure(rev: str, horizon: float, batch: int, plant: str, sets: dict, trust: bool,
            air_side: str | None = None) -> dict:  # fmt: skip
    sha = subprocess.run(["git", "rev-parse", "--short", rev], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout.strip()  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        tar = Path(tmp) / "src.tar"
        subprocess.run(["git", "archive", "-o", str(tar), sha, "jaxcool"], cwd=ROOT, check=True)
        with tarfile.open(tar) as t:
            t.extractall(tmp, filter="data")
        env = {**os.environ, "PYTHONPATH": tmp, "JAX_COMPILATION_CACHE_DIR": ""}
        out = subprocess.run([sys.executable, "-c", CHILD, str(horizon), str(batch), plant,
                              json.dumps(sets), "1" if trust else "0",
                              json.dumps({"air_side": air_side} if air_side else {})], env=env,
                             cwd=tmp, check=True, capture_output=True, text=True).stdout  # fmt: skip
    label = sha + (f" air_side={air_side}" if air_side else "")
    return {"revision": label, **json.loads(out.strip().splitlines()[-1])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("revisions", nargs="+")
    ap.add_argument("--horizon", type=float, default=10.0, help="seconds of paper-test2")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--plant", default="hydraulic", help="a plant name of every revision")
    ap.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                    help="a parameter override (jaxcool.with_overrides; revisions that have it)")
    ap.add_argument("--no-trust-check", action="store_true",
                    help="SimConfig(trust_check=False) (revisions that have it)")
    ap.add_argument("--air-side", action="append", default=None, metavar="MODE",
                    help="SimConfig(air_side=MODE), repeatable: each revision once per mode "
                         "(revisions that have it; default: the revision's own)")  # fmt: skip
    a = ap.parse_args()
    sets = {k: float(v) for k, v in (x.split("=", 1) for x in a.set)}
    rows = [measure(r, a.horizon, a.batch, a.plant, sets, not a.no_trust_check, mode)
            for r in a.revisions for mode in (a.air_side or [None])]  # fmt: skip
    print("| revision | compile [s] | run [s] | samples/s | s per 600 s trajectory | mean P_sys [W] |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['revision']} | {r['compile_s']:.1f} | {r['run_s']:.2f} | "
              f"{r['samples_per_s']:.3g} | {r['s_per_600s_trajectory']:.2f} | "
              f"{r['mean_p_sys_W']:.1f} |")


if __name__ == "__main__":
    main()
