"""Sweep time against the number of CPU host devices (the README's "Devices and hosts" figures).

    python benchmarks/sweep_devices.py --counts 1,2,4 --n 256 --duration 30

Each count runs in a fresh process with ``XLA_FLAGS=--xla_force_host_platform_device_count=K``
(count 0: no flag, JAX's default single CPU device): the same ``run_sweep`` of ``--n`` samples
of the bundled uncertainty spec, backstepping on the hydraulic plant, paper-test2 cut to
``--duration`` seconds, float64, one chunk. Prints run and compile seconds and the p95 of
eta_ess (the same for every count).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

CHILD = """
import dataclasses, json, sys
import jax, numpy as np
jax.config.update("jax_enable_x64", True)
import jaxcool as jc
from jaxcool.sweep import run_sweep
from jaxcool import scenario_params
from jaxcool.uncertainty import load_spec
n, duration = int(sys.argv[1]), float(sys.argv[2])
sc = jc.shorten(jc.get_scenario("paper-test2"), duration, settle=duration / 3)
c = jc.get_controller("backstepping")
r = run_sweep(jc.get_plant("hydraulic"), c, scenario_params(jc.bench(), sc), c.default_gains(),
              sc, load_spec(), n, jax.random.PRNGKey(1), chunk=n, progress=False)
print(json.dumps({"devices": r.info["devices"], "run_s": r.info["run_s"],
                  "compile_s": r.info["compile_s"],
                  "p95_eta_K": float(np.percentile(r.metrics["eta_ess_K"], 95))}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--counts", default="0,1,2,4", help="device counts (0: no XLA_FLAGS)")
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--duration", type=float, default=30.0)
    a = ap.parse_args()
    print(f"{os.cpu_count()} cores; {a.n} samples x {a.duration:g} s")
    for k in (int(c) for c in a.counts.split(",")):
        env = {key: v for key, v in os.environ.items() if key != "XLA_FLAGS"}
        if k > 0:
            env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={k}"
        out = subprocess.run([sys.executable, "-c", CHILD, str(a.n), str(a.duration)], env=env,
                             capture_output=True, text=True, check=True).stdout  # fmt: skip
        r = json.loads(out.strip().splitlines()[-1])
        label = "default" if k == 0 else f"{k} forced"
        print(f"  {label:>9}: {r['devices']} device(s), run {r['run_s']:.2f} s + compile "
              f"{r['compile_s']:.1f} s, p95 eta_ess {r['p95_eta_K']:.4f} K")  # fmt: skip


if __name__ == "__main__":
    main()
